"""The port under ``Module`` (a mixin): open it, write request frames, read and decode what arrives.

The port is anything pyserial's ``serial_for_url`` opens (a path, ``socket://``, ``rfc2217://``, ``loop://``
and our in-process ``mock://``); a local tty is read and written through its descriptor directly. Every byte
received goes to the capture file, if one is set, and to a ``protocol.Decoder``: bad frames are dropped and
counted, good ones queued for the request that waits. Used only by ``seres_hil.link``.
"""

from __future__ import annotations

import os
import select
import time
from typing import TYPE_CHECKING, BinaryIO

import serial

import protocol as p
from protocol import messages as m

from .link_types import LinkCounters, LinkError, PortError, port_error

POLL_S = 0.02  # longest a read blocks before the deadline is checked again
POLL_MS = round(POLL_S * 1000)

if "mock_device" not in serial.protocol_handler_packages:
    # lets serial_for_url open mock:// URLs; pyserial imports mock_device.protocol_mock only when asked.
    serial.protocol_handler_packages.append("mock_device")


class PortMixin:
    """``Module``'s port and frames; the attributes it uses are ``Module``'s."""

    if TYPE_CHECKING:  # what the mixin uses of ``Module`` (seres_hil.link), declared for the type checker
        port: str
        baudrate: int
        capture: str | None
        counters: LinkCounters
        _capture_fh: BinaryIO | None
        _ser: serial.SerialBase | None
        _fd: int | None
        _poller: select.poll | None
        _dec: p.Decoder
        _pending: list[p.Frame]
        _seq: int
        _crc_seen: bool

        def _saw_boot(self, boot_count: int) -> None: ...

    # -- the port -----------------------------------------------------------------------------------------
    def _open_port(self) -> None:
        try:
            self._ser = serial.serial_for_url(self.port, baudrate=self.baudrate, timeout=POLL_S, exclusive=True)
        except ValueError as e:  # bad URL or parameters
            raise port_error(self.port, str(e)) from None
        except (serial.SerialException, OSError) as e:
            reason = str(e)
            en = getattr(e, "errno", None) or (e.args[0] if e.args and isinstance(e.args[0], int) else None)
            if "No such file" in reason or en == 2:
                reason = "no such device"
            elif "Permission denied" in reason or en == 13:
                reason = "permission denied (is your user in the dialout group?)"
            elif "busy" in reason.lower() or "lock" in reason.lower():
                reason = f"busy (another program has it open: {reason})"
            raise port_error(self.port, reason) from None
        self._dec = p.Decoder()
        self._pending.clear()
        if self.capture and self._capture_fh is None:
            try:
                self._capture_fh = open(self.capture, "ab", buffering=0)
            except OSError as e:
                self._ser.close()
                self._ser = None
                raise PortError(f"{self.capture}: cannot write the capture file: {e.strerror}") from None
        fd = getattr(self._ser, "fd", None)
        self._fd = fd if type(self._ser) is serial.Serial and isinstance(fd, int) else None
        if self._fd is not None:
            self._poller = select.poll()
            self._poller.register(self._fd, select.POLLIN)

    # -- framing ------------------------------------------------------------------------------------------
    def _require_open(self) -> None:
        """Raise LinkError if the port is closed (e.g. closed by another thread at shutdown)."""
        if self._ser is None:
            raise LinkError(f"{self.port}: port is not open")

    def _next_seq(self) -> int:
        self._seq = self._seq % 0xFFFF + 1  # 1..65535, never 0
        return self._seq

    def _send(self, msg: m.Message, seq: int) -> None:
        self._require_open()
        assert self._ser is not None
        # a leading delimiter ends any half frame left in the module's receiver (noise, an overrun), so it
        # can never swallow this request (SPEC §2: empty runs are ignored)
        data = b"\x00" + p.encode(msg, seq)
        if self._fd is not None:  # a local tty: write directly (pyserial adds a select per write)
            try:
                view = memoryview(data)
                while view:
                    view = view[os.write(self._fd, view) :]
            except BlockingIOError:
                self._ser.write(bytes(view))
            except OSError as e:
                raise serial.SerialException(f"write failed: {e}") from None
        else:
            self._ser.write(data)
        self.counters.frames_tx += 1

    def _poll(self, until: float) -> p.Frame | None:
        """The next good frame received before the monotonic deadline ``until``, or None. Also None as soon
        as a frame fails its CRC (``_crc_seen`` says so): that may have been the reply, so ask again."""
        if self._pending:
            return self._pending.pop(0)
        self._require_open()
        self._crc_seen = False
        while True:
            if time.monotonic() >= until:
                return None
            # the port's read timeout stays at POLL_S: setting it per call would reconfigure the tty each time
            chunk = self._read_chunk()
            if not chunk:
                continue
            if self._capture_fh is not None:
                self._capture_fh.write(chunk)
            for item in self._dec.feed(chunk):
                if isinstance(item, p.FrameError):
                    if item.reason == "crc":
                        self.counters.crc_errors += 1
                        self._crc_seen = True
                    elif item.reason in ("cobs", "short", "oversize"):
                        self.counters.framing_errors += 1
                    else:
                        self.counters.other_errors += 1
                    continue
                self.counters.frames_rx += 1
                if item.seq == 0 and isinstance(item.msg, m.Hello):
                    self._saw_boot(item.msg.boot_count)
                self._pending.append(item)
            if self._pending:
                return self._pending.pop(0)
            if self._crc_seen:
                return None

    def _read_chunk(self) -> bytes:
        """Whatever has arrived, waiting at most POLL_S. Raises SerialException if the port went away."""
        if self._fd is not None:  # a local tty: one poll and one read, no per-byte syscalls
            assert self._poller is not None
            if not self._poller.poll(POLL_MS):
                return b""
            try:
                data = os.read(self._fd, 4096)
            except OSError as e:
                raise serial.SerialException(f"read failed: {e}") from None
            if not data:
                raise serial.SerialException("device disconnected (read returned nothing)")
            return data
        self._require_open()
        assert self._ser is not None
        # every pyserial port class defines in_waiting; SerialBase (serial_for_url's declared type) does not
        waiting = self._ser.in_waiting  # type: ignore[attr-defined]
        return self._ser.read(waiting if waiting else 1)
