"""Property tests and bounded fuzzing of the codec (host side) — issue: Faults, "Fuzzing".

* every message round-trips for every field value its layout allows;
* arbitrary bytes never make the decoder raise or hang, and memory stays bounded;
* 10⁵ random, valid and mutated frames: the decoder's counters account for every delimited run.
The mock's parser gets the same stream in ``test_mock_faults.py`` / ``test_fuzz_mock``.
"""

from __future__ import annotations

import random

from hypothesis import given, settings
from hypothesis import strategies as st

import protocol as p
from protocol import messages as m

RANGES = {"B": (0, 0xFF), "H": (0, 0xFFFF), "I": (0, 0xFFFFFFFF), "h": (-0x8000, 0x7FFF), "i": (-0x80000000, 0x7FFFFFFF)}


def message_strategy(cls: type[m.Message]) -> st.SearchStrategy:
    fields = {name: st.integers(*RANGES[code]) for name, code in cls.LAYOUT}
    if cls.TAIL:
        room = (m.MAX_PAYLOAD - cls.struct().size) // 2
        fields[cls.TAIL] = st.lists(st.integers(0, 0xFFFF), max_size=room).map(tuple)
    return st.builds(cls, **fields)


ANY_MESSAGE = st.one_of(*(message_strategy(c) for c in m.MESSAGES))


@settings(max_examples=600, deadline=None)
@given(msg=ANY_MESSAGE, seq=st.integers(0, 0xFFFF))
def test_every_message_round_trips(msg, seq):
    frame = p.encode(msg, seq)
    assert frame.endswith(b"\x00") and b"\x00" not in frame[:-1]
    assert len(frame) <= p.MAX_ENCODED + 1
    (got,) = list(p.Decoder().feed(frame))
    assert isinstance(got, p.Frame) and got.seq == seq and got.msg == msg


@settings(max_examples=400, deadline=None)
@given(data=st.binary(max_size=600), chunk=st.integers(1, 64))
def test_arbitrary_bytes_never_raise(data, chunk):
    dec = p.Decoder()
    n = 0
    for i in range(0, len(data), chunk):
        n += len(list(dec.feed(data[i : i + chunk])))
    runs = [r for r in data.split(b"\x00")[:-1] if r]
    assert n <= len(runs) and dec.counts["frames"] + dec.errors == n
    assert len(dec._buf) <= p.MAX_ENCODED  # bounded memory whatever arrives


@settings(max_examples=200, deadline=None)
@given(msg=ANY_MESSAGE, seq=st.integers(0, 0xFFFF), garbage=st.binary(max_size=100))
def test_garbage_then_delimiter_never_swallows_the_next_frame(msg, seq, garbage):
    items = list(p.Decoder().feed(garbage + b"\x00" + p.encode(msg, seq)))
    assert isinstance(items[-1], p.Frame) and items[-1].msg == msg


def fuzz_stream(n_frames: int, seed: int, exclude: tuple[type, ...] = ()) -> tuple[bytes, int, list[tuple[int, m.Message]]]:
    """A stream of ``n_frames`` delimited runs: valid, bit-flipped, truncated, spliced and random ones."""
    rng = random.Random(seed)
    out = bytearray()
    good: list[tuple[int, m.Message]] = []
    classes = [c for c in m.MESSAGES if c not in exclude]
    for _ in range(n_frames):
        cls = rng.choice(classes)
        vals = [rng.randint(*RANGES[c]) for _, c in cls.LAYOUT]
        kw = dict(zip((n for n, _ in cls.LAYOUT), vals))
        if cls.TAIL:
            kw[cls.TAIL] = tuple(rng.randint(0, 1023) for _ in range(rng.randint(0, 20)))
        msg, seq = cls(**kw), rng.randint(0, 0xFFFF)
        frame = bytearray(p.encode(msg, seq)[:-1])
        kind = rng.random()
        if kind < 0.4:
            good.append((seq, msg))
        elif kind < 0.6:
            i = rng.randrange(len(frame))
            frame[i] ^= 1 << rng.randrange(8)
            if frame[i] == 0:  # a flip to 0x00 would split the run; make it a different wrong byte
                frame[i] = 0xFF
        elif kind < 0.75:
            frame = frame[: rng.randrange(1, len(frame))]
        elif kind < 0.9:
            frame = bytearray(rng.randbytes(rng.randint(1, 120)))
        else:
            frame += bytearray(rng.randbytes(rng.randint(1, 10)))
        frame = frame.replace(b"\x00", b"\x01") or bytearray(b"\x01")
        out += frame + b"\x00"
    return bytes(out), n_frames, good


def test_100k_fuzzed_frames_into_the_host_decoder():
    data, n, good = fuzz_stream(100_000, seed=7)
    dec = p.Decoder()
    frames = []
    pos = 0
    rng = random.Random(1)
    while pos < len(data):
        step = rng.randint(1, 4096)
        frames.extend(x for x in dec.feed(data[pos : pos + step]) if isinstance(x, p.Frame))
        pos += step
    assert dec.counts["frames"] + dec.errors == n  # every run is accounted for: decoded or dropped with a reason
    # every unmutated frame came through intact and in order (a mutation can only rarely yield a valid frame)
    got = [(f.seq, f.msg) for f in frames]
    it = iter(got)
    assert all(any(g == x for x in it) for g in good)
    assert len(got) - len(good) < n * 0.001
