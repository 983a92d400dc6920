"""The mock module's requests about itself: HELLO_REQ, PING, STATUS_REQ, CONFIG_GET/SET, CAPABILITIES_REQ.

None of them moves a servo or reads the detector; each is answered at once with one reply (SPEC §4).
"""

from __future__ import annotations

from protocol import CORE_REQUEST_TYPES, PROTOCOL_VERSION
from protocol.messages import (
    Capabilities,
    CapabilitiesRequest,
    Config,
    ConfigGet,
    ConfigKey,
    ConfigSet,
    ErrorCode,
    HelloRequest,
    Ping,
    Pong,
    Status,
    StatusRequest,
)

from .onboard import REQUEST_TYPES as ONBOARD_TYPES
from .servo import SETTLE_RANGE_MS, SPEED_RANGE_CDEG_S
from .uart import Uart

AVERAGING_RANGE = (1, 64)
CAPABILITIES = Capabilities.of(
    (*CORE_REQUEST_TYPES, CapabilitiesRequest.TYPE, *ONBOARD_TYPES)
)  # what this mock implements
CONFIG_RANGES: dict[int, tuple[int, int]] = {
    ConfigKey.SERVO_SPEED: SPEED_RANGE_CDEG_S,
    ConfigKey.SETTLE_MS: SETTLE_RANGE_MS,
    ConfigKey.ADC_AVERAGING: AVERAGING_RANGE,
}


class InfoRequests(Uart):
    """The handlers of ``MockModule`` for HELLO_REQ, PING, STATUS_REQ, CONFIG_GET/SET and CAPABILITIES_REQ."""

    def _on_hello_req(self, seq: int, msg: HelloRequest) -> None:
        if msg.host_version != PROTOCOL_VERSION:
            self._refuse(seq, msg.TYPE, ErrorCode.BAD_VERSION, PROTOCOL_VERSION)
        else:
            self._reply(seq, msg.TYPE, self._hello())

    def _on_ping(self, seq: int, msg: Ping) -> None:
        self._reply(seq, msg.TYPE, Pong(token=msg.token, uptime_ms=self._uptime_ms()))

    def _on_capabilities(self, seq: int, msg: CapabilitiesRequest) -> None:
        self._reply(seq, msg.TYPE, CAPABILITIES)

    def _on_status(self, seq: int, msg: StatusRequest) -> None:
        yaw, pitch = self.servos.reported_cdeg(self.clock.now())
        c = self.counters
        self._reply(seq, msg.TYPE, Status(
            yaw_cdeg=yaw, pitch_cdeg=pitch, busy=int(self._sweep is not None), uptime_ms=self._uptime_ms(),
            frames_rx=c.frames_rx, frames_tx=c.frames_tx, crc_errors=c.crc_errors,
            framing_errors=c.framing_errors, overruns=c.overruns, unknown_types=c.unknown_types,
        ))  # fmt: skip

    def _config_values(self) -> dict[ConfigKey, int]:
        return {
            ConfigKey.SERVO_SPEED: self.servos.speed_cdeg_s,
            ConfigKey.SETTLE_MS: self.servos.settle_ms,
            ConfigKey.ADC_AVERAGING: self.averaging,
        }

    def _on_config_get(self, seq: int, msg: ConfigGet) -> None:
        values = self._config_values()
        if msg.key not in values:
            return self._refuse(seq, msg.TYPE, ErrorCode.BAD_ARGUMENT, msg.key)
        self._reply(seq, msg.TYPE, Config(key=msg.key, value=values[ConfigKey(msg.key)]))

    def _on_config_set(self, seq: int, msg: ConfigSet) -> None:
        if msg.key not in CONFIG_RANGES:
            return self._refuse(seq, msg.TYPE, ErrorCode.BAD_ARGUMENT, msg.key)
        lo, hi = CONFIG_RANGES[msg.key]
        if not lo <= msg.value <= hi:
            return self._refuse(seq, msg.TYPE, ErrorCode.OUT_OF_RANGE, msg.key)
        if msg.key == ConfigKey.SERVO_SPEED:
            self.servos.speed_cdeg_s = msg.value
        elif msg.key == ConfigKey.SETTLE_MS:
            self.servos.settle_ms = msg.value
        else:
            self.averaging = msg.value
        self._reply(seq, msg.TYPE, Config(key=msg.key, value=self._config_values()[ConfigKey(msg.key)]))
