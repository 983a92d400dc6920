"""The dashboard session's connection jobs: open a port (as ``policy`` allows), disconnect, close.

`ConnectJobs` is a mixin of `seres_hil.ui.session.Session` (moved out of session.py as it was).
"""

from __future__ import annotations

from typing import Any

from ..link import LinkError, Module
from .policy import Refused
from .session_core import SessionCore

__all__ = ["ConnectJobs"]


class ConnectJobs(SessionCore):
    """Connect, disconnect and close: see the module docstring."""

    # -- connection -------------------------------------------------------------------------------------------
    def connect(self, port: str, client: Any = None) -> str | None:
        """Open ``port`` on the worker thread, if ``self.policy`` allows it. Returns None, or why refused."""
        port = (port or "").strip()
        if not port:
            return "Enter a port: a device path such as /dev/ttyUSB0 or a URL (socket://, mock://...)."
        try:
            target = self.policy.check(port)
        except Refused as e:
            return f"Connect refused: {e}"

        def job() -> str:
            self._close()
            mod = Module(target, baudrate=self.baudrate, reconnect_s=0.0)
            try:
                mod.open()
            except (LinkError, ValueError, OSError) as e:
                if "response_table=" not in target:
                    raise
                self.console(f"seres-hil ui: connect {target}: {e}")  # may quote the table: terminal only
                raise LinkError(
                    f"cannot open {port}: its response_table is missing or not a valid response "
                    "table (details in the dashboard's terminal)"
                ) from None
            with self._lock:
                self.module, self.port = mod, port
                self.identity = mod.identity.to_dict() if mod.identity else None
            self._set_pose(*self._status_pose())
            self.emit("connected", identity=self.identity, port=port)
            return "connected"

        return self.submit("connect", job, client)

    def _status_pose(self) -> tuple[float, float]:
        try:
            assert self.module is not None
            st = self.module.status()
            return float(st["yaw"]), float(st["pitch"])
        except (LinkError, KeyError):
            return self.pose

    def disconnect(self, client: Any = None) -> str | None:
        def job() -> str:
            self._close()
            return "disconnected"

        return self.submit("disconnect", job, client)

    def _close(self) -> None:
        with self._lock:
            mod, self.module, self.port, self.identity = self.module, None, None, None
        if mod is not None:
            try:
                mod.close()
            finally:
                self.emit("disconnected")

    def close(self) -> None:
        """Abort, wait, close the port (for shutdown)."""
        if self.busy:
            self.abort()
            self.wait(5.0)
        self._close()
