"""SeReS protocol v1: message dataclasses, frame codec and golden vectors. Knows nothing of the rest."""

from .codec import MAX_ENCODED, CodecError, Decoder, Frame, FrameError, crc16, decode_body, encode, encode_body
from .messages import *  # noqa: F401,F403
from .messages import BY_TYPE, IDEMPOTENT, MESSAGES, PROTOCOL_VERSION, SCHEMA_HASH, Message

__all__ = [
    "MAX_ENCODED", "CodecError", "Decoder", "Frame", "FrameError", "crc16", "decode_body", "encode",
    "encode_body", "BY_TYPE", "IDEMPOTENT", "MESSAGES", "PROTOCOL_VERSION", "SCHEMA_HASH", "Message",
]  # fmt: skip
