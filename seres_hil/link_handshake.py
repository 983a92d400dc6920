"""The handshake of ``Module`` (a mixin): HELLO, the module's identity, and the settings it runs with.

HELLO checks the protocol version and the schema hash and tells the boot count (another one than before
means the module reset). After it, STATUS gives the pose (and whether a sweep nobody reads is still
running: ``on_busy``), and CONFIG the servo speed, settle time and ADC averaging the timeouts depend on;
the settings the host made are restored after a reset. Used only by ``seres_hil.link``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, TypeVar

import protocol as p
from protocol import messages as m

from .link_types import DeviceError, HandshakeError, Identity, LinkCounters, ModuleBusy, cdeg_to_deg

if TYPE_CHECKING:
    import threading
    from collections.abc import Callable

T = TypeVar("T")


class HandshakeMixin:
    """``Module.hello`` and what the handshake learns; the attributes it uses are ``Module``'s."""

    if TYPE_CHECKING:  # what the mixin uses of ``Module`` (seres_hil.link), declared for the type checker
        port: str
        on_busy: str
        counters: LinkCounters
        identity: Identity | None
        stale_sweep: bool
        speed_cdeg_s: int  # centidegrees per second
        settle_ms: int
        adc_averaging: int
        _lock: threading.RLock
        _pose_cdeg: tuple[int, int]
        _commanded: tuple[int, int] | None
        _config_applied: dict[int, int]
        _boot_count: int | None
        _epoch: int
        _pose_epoch: int
        _clean_since: int

        def abort(self) -> None: ...
        def config_get(self, key: int) -> int: ...
        def request(self, msg: m.Message, extra_s: float = 0.0, reply: tuple[type, ...] | None = None) -> m.Message: ...
        def _notice(self, line: str) -> None: ...
        def _call(self, fn: Callable[[], T]) -> T: ...
        def _on_reset(self, boot_count: int | None) -> None: ...
        def _request_once(
            self,
            msg: m.Message,
            extra_s: float,
            reply: tuple[type, ...] | None,
            attempts: int | None = None,
            backoff: float | None = None,
        ) -> m.Message: ...

    def hello(self) -> Identity:
        """Handshake: check protocol version and schema hash; return the module's identity."""
        with self._lock:
            return self._call(lambda: self._hello_once())

    def _hello_once(self, backoff: float | None = None, attempts: int | None = None) -> Identity:
        h = self._request_once(m.HelloRequest(p.PROTOCOL_VERSION), 0.0, (m.Hello,), attempts, backoff)
        assert isinstance(h, m.Hello)
        if h.protocol_version != p.PROTOCOL_VERSION:
            raise HandshakeError(
                f"{self.port}: module speaks protocol v{h.protocol_version}, this host speaks v{p.PROTOCOL_VERSION}"
            )
        if h.schema_hash != p.SCHEMA_HASH:
            raise HandshakeError(
                f"{self.port}: module schema hash 0x{h.schema_hash:08X} differs from the host's 0x{p.SCHEMA_HASH:08X}"
                " (firmware and host built from different protocol definitions)"
            )
        self.identity = Identity(
            protocol_version=h.protocol_version,
            schema_hash=h.schema_hash,
            firmware=f"{h.fw_major}.{h.fw_minor}.{h.fw_patch}",
            module_id=h.module_id,
            adc_bits=h.adc_bits,
            yaw_limits=(cdeg_to_deg(h.yaw_min_cdeg), cdeg_to_deg(h.yaw_max_cdeg)),
            pitch_limits=(cdeg_to_deg(h.pitch_min_cdeg), cdeg_to_deg(h.pitch_max_cdeg)),
            dock_faces=h.dock_faces,
            boot_count=h.boot_count,
        )
        if self._boot_count is None:
            self._boot_count = h.boot_count
        elif h.boot_count != self._boot_count:
            self._on_reset(h.boot_count)
        return self.identity

    def _read_config(self) -> None:
        """Learn the pose and what the timeouts depend on (servo speed, settle time, ADC averaging); deal
        with a sweep left running (``on_busy``)."""
        st = self.request(m.StatusRequest(), reply=(m.Status,))
        assert isinstance(st, m.Status)
        self._pose_cdeg = (st.yaw_cdeg, st.pitch_cdeg)
        if st.busy:
            self.stale_sweep = True
            if self.on_busy == "refuse":
                raise ModuleBusy(
                    f"{self.port}: the module is still running a sweep that no host is reading (one was killed "
                    "or stopped mid-sweep); nothing was changed. Add --take-over to abort that sweep and go on, "
                    f"or run: seres-hil abort --port {self.port}"
                )
            if self.on_busy == "ignore":
                self._notice(
                    f"{self.port}: the module is still running a sweep that no host reads (a killed "
                    "host's?); `seres-hil abort` or --take-over ends it"
                )
                return
            self._notice(
                f"{self.port}: the module was still running a sweep left by an earlier host; "
                "aborting it and parking the servos (--take-over)"
            )
            self.abort()
            st = self.request(m.StatusRequest(), reply=(m.Status,))
            assert isinstance(st, m.Status)
            self._pose_cdeg = (st.yaw_cdeg, st.pitch_cdeg)
        try:
            self.speed_cdeg_s = self.config_get(m.ConfigKey.SERVO_SPEED)
            self.settle_ms = self.config_get(m.ConfigKey.SETTLE_MS)
            self.adc_averaging = self.config_get(m.ConfigKey.ADC_AVERAGING)
        except DeviceError:
            pass
        self._commanded = self._pose_cdeg
        self._pose_epoch, self._clean_since = self._epoch, self.counters.anomalies()

    def _restore_config(self) -> None:
        for key, value in self._config_applied.items():
            self.request(m.ConfigSet(key, value), reply=(m.Config,))
