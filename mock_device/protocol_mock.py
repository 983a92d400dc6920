"""pyserial URL handler ``mock://``: an in-process ``MockModule`` behind a ``serial.SerialBase``.

Enable it once with ``serial.protocol_handler_packages.append("mock_device")``, then::

    serial.serial_for_url("mock://?preset=bench&source=17,17&seed=1&time_scale=0", timeout=1)

Query parameters (all optional): ``preset`` (ideal | bench), ``source`` (YAW,PITCH degrees), ``distance``
(cm), ``seed``, ``time_scale`` (real s per virtual s; 0 = instant; default 1), ``baud`` (emulated output
wire rate; 0 = none), ``module_id``, ``response_table`` (CSV path), and the faults ``drop``, ``flip``,
``dup``, ``garbage``, ``delay``, ``jitter``, ``reset_after``, ``disconnect_after`` (see ``faults.py``), or
all of them at once as ``faults=drop=0.1,dup=0.1`` (URL-encode the inner ``=`` as ``%3D``).

``mock://?instance=NAME`` attaches to a module registered with ``mock_device.register_instance`` instead
(no other parameter is allowed then). Closing such a port leaves the module running.

Opening flushes input, as pyserial does on a real port, so the boot HELLO (seq 0) of a new module is not
seen; a reset while the port is open is (HELLO seq 0 with a higher ``boot_count``).

A module created from a URL lives as long as the port is open. After the fault ``disconnect_after``, read,
write and ``in_waiting`` raise ``serial.SerialException`` until the port is closed and opened again (the
same object, or a new one from the same URL): the module is kept for that URL in the meantime, so its
state survives the reconnection, as a real module's would when its USB cable is replugged.

Modelled on pyserial's own ``protocol_loop.py``.
"""

from __future__ import annotations

import threading
import time
import urllib.parse
from typing import TYPE_CHECKING

from serial.serialutil import PortNotOpenError, SerialBase, SerialException

from .device import MockModule
from .options import OptionError, options_from_query
from .registry import get_instance

if TYPE_CHECKING:
    from typing_extensions import Buffer

MAX_BUFFER_BYTES = 1 << 20  # host-side input buffer; beyond it output is dropped (a host that never reads)

_parked_lock = threading.Lock()
_parked: dict[str, MockModule] = {}  # URL -> module whose port was cut by a disconnect fault


def forget_parked() -> None:
    """Stop and forget the modules kept for reconnection after a disconnect fault."""
    with _parked_lock:
        devices = list(_parked.values())
        _parked.clear()
    for d in devices:
        d.stop()


class _HostEnd:
    """The link the module writes to: the host side's input buffer."""

    def __init__(self, port: Serial) -> None:
        self._port = port

    def write(self, data: bytes) -> None:
        self._port._receive(data)

    def disconnect(self) -> None:
        self._port._cut()


class Serial(SerialBase):
    """A serial port whose other end is a mock SeReS module in this process."""

    BAUDRATES = (50, 75, 110, 134, 150, 200, 300, 600, 1200, 1800, 2400, 4800,
                 9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)  # fmt: skip

    def __init__(self, *args, **kwargs) -> None:
        self._cond = threading.Condition()
        self._buf = bytearray()
        self._device: MockModule | None = None
        self._owned = False
        self._key: str | None = None
        self._link = _HostEnd(self)
        self._disconnected = False
        self._cancel = False
        self.bytes_dropped = 0
        super().__init__(*args, **kwargs)

    # ---- open / close -----------------------------------------------------------------------------------
    def open(self) -> None:
        if self.is_open:
            raise SerialException("Port is already open.")
        url = self.port
        if url is None:
            raise SerialException("Port must be configured before it can be used.")
        device, owned = self._device_for_url(url)
        self._reconfigure_port()
        with self._cond:
            self._buf.clear()
            self._disconnected = False
        self._device, self._owned, self._key = device, owned, url
        self.is_open = True
        device.attach(self._link)
        device.start()
        device.wait_ready()
        with self._cond:
            self._buf.clear()  # like pyserial on a real port: opening flushes input (the boot HELLO)

    def close(self) -> None:
        if self.is_open:
            self.is_open = False
            device = self._device
            if device is not None:
                device.detach(self._link)
                if self._owned and not self._disconnected:
                    device.stop()
            with self._cond:
                self._cond.notify_all()
        super().close()

    def _device_for_url(self, url: str) -> tuple[MockModule, bool]:
        parts = urllib.parse.urlsplit(url)
        if parts.scheme != "mock":
            raise SerialException(f"expected a URL of the form mock://?preset=bench&..., got {url!r}")
        params = {k: v[-1] for k, v in urllib.parse.parse_qs(parts.query, keep_blank_values=True).items()}
        if "instance" in params:
            if len(params) > 1:
                raise SerialException(f"mock://?instance=NAME takes no other options, got {url!r}")
            try:
                return get_instance(params["instance"]), False
            except KeyError:
                raise SerialException(f"no mock module registered as {params['instance']!r}") from None
        with _parked_lock:
            parked = _parked.pop(url, None)
        if parked is not None:
            return parked, True
        try:
            return options_from_query(params).build(), True
        except OptionError as e:
            raise SerialException(f"mock:// {e}") from None

    def _reconfigure_port(self) -> None:
        baud = self.baudrate
        if not isinstance(baud, int) or not 0 < baud < 2**32:
            raise ValueError(f"invalid baudrate: {baud!r}")

    @property
    def device(self) -> MockModule | None:
        """The module at the other end (for tests and demos; a host has no business using it)."""
        return self._device

    # ---- the module's side ------------------------------------------------------------------------------
    def _receive(self, data: bytes) -> None:
        with self._cond:
            if not self.is_open or self._disconnected or len(self._buf) + len(data) > MAX_BUFFER_BYTES:
                self.bytes_dropped += len(data)
                return
            self._buf += data
            self._cond.notify_all()

    def _cut(self) -> None:
        """Fault: the cable goes away. Raise on use until reopened; keep an owned module for the URL."""
        with self._cond:
            self._disconnected = True
            self._buf.clear()
            self._cond.notify_all()
        device = self._device
        if device is not None:
            device.detach(self._link)
            if self._owned and self._key is not None:
                with _parked_lock:
                    _parked[self._key] = device

    def _check(self) -> None:
        if not self.is_open:
            raise PortNotOpenError()
        if self._disconnected:
            raise SerialException("mock module disconnected (injected fault); close and reopen the port")

    # ---- the host's side --------------------------------------------------------------------------------
    @property
    def in_waiting(self) -> int:
        self._check()
        return len(self._buf)

    def read(self, size: int = 1) -> bytes:
        self._check()
        timeout = self.timeout
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            self._cancel = False
            while len(self._buf) < size and self.is_open and not self._cancel:
                if self._disconnected:
                    raise SerialException("mock module disconnected (injected fault); close and reopen the port")
                if deadline is None:
                    self._cond.wait()
                    continue
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self._cond.wait(remaining)
            if self._disconnected:
                raise SerialException("mock module disconnected (injected fault); close and reopen the port")
            data = bytes(self._buf[:size])
            del self._buf[:size]
        return data

    def write(self, data: Buffer) -> int:
        self._check()
        data = bytes(data)
        assert self._device is not None
        self._device.feed(data)
        return len(data)

    def cancel_read(self) -> None:
        with self._cond:
            self._cancel = True
            self._cond.notify_all()

    def reset_input_buffer(self) -> None:
        self._check()
        with self._cond:
            self._buf.clear()

    def reset_output_buffer(self) -> None:
        self._check()

    @property
    def out_waiting(self) -> int:
        self._check()
        return 0

    # ---- modem lines (no meaning here) ------------------------------------------------------------------
    def _update_break_state(self) -> None:
        pass

    def _update_rts_state(self) -> None:
        pass

    def _update_dtr_state(self) -> None:
        pass

    @property
    def cts(self) -> bool:
        return True

    @property
    def dsr(self) -> bool:
        return True

    @property
    def ri(self) -> bool:
        return False

    @property
    def cd(self) -> bool:
        return True
