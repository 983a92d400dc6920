"""What the host side of the link hands out: errors, results and counters (re-exported by ``seres_hil.link``).

Degrees in, degrees out; ADC counts as integers; times in seconds unless a name says ``_ms``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import serial.tools.list_ports


# --- errors -------------------------------------------------------------------------------------------
class LinkError(Exception):
    """Any failure of the link. ``str(e)`` is one line that names the port and what went wrong."""


class PortError(LinkError):
    """The port cannot be opened (missing, busy, not permitted, bad URL)."""


class DeviceTimeout(LinkError):
    """No reply after all retries (and, with ``reconnect_s``, after waiting that long for the link)."""


class DeviceError(LinkError):
    """The module answered ERROR."""

    def __init__(self, message: str, code: int, detail: int):
        super().__init__(message)
        self.code = code
        self.detail = detail


class HandshakeError(LinkError):
    """The module speaks another protocol version or schema."""


class ModuleBusy(LinkError):
    """The module is still running a sweep nobody is reading (a host was killed mid-sweep)."""


class SweepAborted(LinkError):
    """A sweep was aborted (by ``request_abort``, ABORT from elsewhere, or the caller stopping early)."""


class Disconnected(LinkError):
    """The port went away and did not come back in time."""


class ResetStorm(LinkError):
    """The module kept resetting: no reading could be proven to come from the pose it was asked for."""


def available_ports() -> list[str]:
    """Device paths of the serial ports that exist (``serial.tools.list_ports``; ptys are not listed)."""
    return sorted(pi.device for pi in serial.tools.list_ports.comports())


def port_error(port: str, reason: str) -> PortError:
    ports = available_ports()
    listing = ", ".join(ports) if ports else "none found"
    return PortError(f"cannot open port {port}: {reason}; ports that exist: {listing}")


# --- results ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Pose:
    """A servo pose in degrees."""

    yaw: float
    pitch: float


@dataclass(frozen=True)
class Identity:
    """What the module said in HELLO, in host units (degrees)."""

    protocol_version: int
    schema_hash: int
    firmware: str
    module_id: int
    adc_bits: int
    yaw_limits: tuple[float, float]
    pitch_limits: tuple[float, float]
    dock_faces: int
    boot_count: int

    def to_dict(self) -> dict:
        d = asdict(self)
        d["schema_hash"] = f"0x{self.schema_hash:08X}"
        return d


@dataclass(frozen=True)
class Reading:
    """``n`` ADC samples from one face. ``samples`` is None when only statistics came (n > 28).

    ``yaw``/``pitch``: the pose (degrees) the module reported when it arrived where the samples were taken,
    proven to be the pose of this boot of the module (see ``Module.read``). Store these, not an earlier
    ``move()``'s return value: after a module reset the pose is re-established and may differ slightly.
    """

    face: int
    count: int
    mean: float
    std: float
    min: int
    max: int
    device_time_ms: int
    samples: tuple[int, ...] | None = None
    yaw: float | None = None
    pitch: float | None = None


@dataclass(frozen=True)
class SweepPoint:
    """One point of a sweep: its plan index, the reported pose (degrees) and the raw samples (counts)."""

    index: int
    yaw: float
    pitch: float
    face: int
    samples: tuple[int, ...]
    device_time_ms: int


@dataclass
class LinkCounters:
    """Host-side link statistics, for the CLI, the runner and the dashboard.

    ``boot_checks``: HELLOs sent to prove that a reading was taken in the same boot as its pose;
    ``reposes``: MOVEs re-sent because the module reset between a MOVE and its READ; ``outages``: silent
    links ridden out (no reply to any re-send, then an answer within ``reconnect_s``).
    """

    frames_tx: int = 0
    frames_rx: int = 0
    crc_errors: int = 0
    framing_errors: int = 0
    other_errors: int = 0
    retries: int = 0
    timeouts: int = 0
    stale_frames: int = 0
    lost_samples: int = 0
    duplicate_samples: int = 0
    sweep_restarts: int = 0
    resets_seen: int = 0
    reconnects: int = 0
    boot_checks: int = 0
    reposes: int = 0
    outages: int = 0

    def to_dict(self) -> dict:
        return asdict(self)

    def anomalies(self) -> int:
        """How many things have gone wrong on the link so far (any loss, corruption, re-send or reset)."""
        return (
            self.crc_errors
            + self.framing_errors
            + self.other_errors
            + self.retries
            + self.timeouts
            + self.stale_frames
            + self.lost_samples
            + self.duplicate_samples
            + self.sweep_restarts
            + self.resets_seen
            + self.reconnects
            + self.outages
        )


def deg_to_cdeg(deg: float) -> int:
    return int(round(deg * 100.0))


def cdeg_to_deg(cdeg: int) -> float:
    return cdeg / 100.0
