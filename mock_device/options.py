"""Options of a mock module, parsed and checked in one place for the CLI and the ``mock://`` URL handler.

Every parse error is an ``OptionError`` whose message names the option and the value at fault, in one line.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from .device import MockModule
from .faults import FAULT_NAMES, FaultSpec, FaultSpecError
from .physics import PRESETS


class OptionError(ValueError):
    """A bad option value; the message names the option."""


@dataclass(frozen=True)
class MockOptions:
    """How to build a ``MockModule``. Angles in degrees, distance in cm, ``time_scale`` real s per virtual s."""

    preset: str = "bench"
    source: tuple[float, float] | None = (0.0, 0.0)  # None: no beacon (source=none)
    distance_cm: float = 30.0
    seed: int | None = None
    time_scale: float = 1.0
    baud: int = 0
    module_id: int = 1
    response_table: str | None = None
    faults: FaultSpec = field(default_factory=FaultSpec)
    extra_sources: tuple[tuple[float, float], ...] = ()  # more beacons (source=Y1,P1;Y2,P2)
    path: str | None = None  # a moving beacon (mock_device.paths), e.g. circle:20,30

    def build(self) -> MockModule:
        """A new, not yet started module. Raises ``OptionError`` if the response table cannot be read."""
        try:
            return MockModule(
                self.preset, source=self.source, distance_cm=self.distance_cm,
                response_table=self.response_table, seed=self.seed, time_scale=self.time_scale,
                baud=self.baud, module_id=self.module_id, faults=self.faults,
                extra_sources=self.extra_sources, path=self.path,
            )  # fmt: skip
        except ValueError as e:
            raise OptionError(str(e)) from None  # physics names the table file and what is wrong with it


def parse_preset(text: str, name: str = "preset") -> str:
    if text not in PRESETS:
        raise OptionError(f"{name}: unknown preset {text!r}; choose one of {', '.join(PRESETS)}")
    return text


def parse_source(text: str, name: str = "source") -> tuple[float, float] | None:
    """``"YAW,PITCH"`` in degrees -> (yaw, pitch); ``"none"`` -> None (no beacon in the scene)."""
    if text.strip().lower() == "none":
        return None
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        yaw, pitch = float(parts[0]), float(parts[1])
    except ValueError:
        raise OptionError(f"{name}: expected YAW,PITCH in degrees or none, got {text!r}") from None
    if not (math.isfinite(yaw) and math.isfinite(pitch)):
        raise OptionError(f"{name}: angles must be finite, got {text!r}")
    return yaw, pitch


def parse_sources(
    text: str, name: str = "source"
) -> tuple[tuple[float, float] | None, tuple[tuple[float, float], ...]]:
    """``"Y1,P1;Y2,P2;..."`` degrees -> (first beacon, the others); ``"none"`` -> (None, ())."""
    parts = text.split(";")
    if len(parts) > 1 and any(p.strip().lower() == "none" for p in parts):
        raise OptionError(f"{name}: none cannot be combined with beacons, got {text!r}")
    got = [parse_source(p, name) for p in parts]
    return got[0], tuple(g for g in got[1:] if g is not None)


def parse_path_option(text: str, name: str = "path") -> str:
    """Check a moving-beacon path (``mock_device.paths``); returns it unchanged."""
    from .paths import parse_path

    try:
        parse_path(text, 0, name)
    except ValueError as e:
        raise OptionError(str(e)) from None
    return text


def parse_float(text: str, name: str, minimum: float, exclusive: bool = False) -> float:
    try:
        value = float(text)
    except ValueError:
        raise OptionError(f"{name}: expected a number, got {text!r}") from None
    if not math.isfinite(value) or value < minimum or (exclusive and value == minimum):
        rel = ">" if exclusive else ">="
        raise OptionError(f"{name}: must be a finite number {rel} {minimum:g}, got {text!r}")
    return value


def parse_int(text: str, name: str, lo: int, hi: int | None = None) -> int:
    try:
        value = int(text)
    except ValueError:
        raise OptionError(f"{name}: expected a whole number, got {text!r}") from None
    if value < lo or (hi is not None and value > hi):
        rng = f"{lo}..{hi}" if hi is not None else f">= {lo}"
        raise OptionError(f"{name}: must be {rng}, got {text!r}")
    return value


def parse_faults(text: str, name: str = "faults") -> FaultSpec:
    try:
        return FaultSpec.parse(text)
    except FaultSpecError as e:
        raise OptionError(f"{name}: {e}") from None


def options_from_query(params: Mapping[str, str]) -> MockOptions:
    """``mock://`` query parameters -> options. Fault names may be given one by one or as ``faults=``."""
    kw: dict = {}
    fault_items: dict[str, str] = {}
    for key, value in params.items():
        if key == "preset":
            kw["preset"] = parse_preset(value)
        elif key == "source":
            kw["source"], kw["extra_sources"] = parse_sources(value)
        elif key == "path":
            kw["path"] = parse_path_option(value)
        elif key == "distance":
            kw["distance_cm"] = parse_float(value, "distance", 0.0, exclusive=True)
        elif key == "seed":
            kw["seed"] = parse_int(value, "seed", 0)
        elif key == "time_scale":
            kw["time_scale"] = parse_float(value, "time_scale", 0.0)
        elif key == "baud":
            kw["baud"] = parse_int(value, "baud", 0)
        elif key == "module_id":
            kw["module_id"] = parse_int(value, "module_id", 0, 0xFFFF)
        elif key == "response_table":
            kw["response_table"] = value
        elif key == "faults":
            fault_items.update(_fault_items(parse_faults(value)))
        elif key in FAULT_NAMES:
            fault_items[key] = value
        else:
            known = ["preset", "source", "path", "distance", "seed", "time_scale", "baud", "module_id",
                     "response_table", "faults", "instance", *FAULT_NAMES]  # fmt: skip
            raise OptionError(f"unknown option {key!r}; known options: {', '.join(known)}")
    if fault_items:
        try:
            kw["faults"] = FaultSpec.from_mapping(fault_items)
        except FaultSpecError as e:
            raise OptionError(f"faults: {e}") from None
    return MockOptions(**kw)


def _fault_items(spec: FaultSpec) -> dict[str, str]:
    return dict(part.split("=", 1) for part in str(spec).split(",") if part)
