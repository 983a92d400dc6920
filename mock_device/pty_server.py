"""Serve a ``MockModule`` on a pseudo-terminal, as a USB-serial adapter would appear.

The slave path (``/dev/pts/N``) is what a host opens with pyserial. The server is a *polled* link (see
``device.Link``): it has no thread of its own; the module's firmware thread reads the master side in
``receive`` whenever it waits, so a request reaches the firmware with no hand-off between threads. It

* puts both sides in raw mode (a fresh pty is cooked, and would echo and translate bytes);
* keeps a slave fd open itself, so the master never sees EIO when a client closes: any number of clients
  may open and close the port in turn (each open flushes what the mock sent in between, as pyserial does);
* never blocks the module for long: if nobody reads and the pty buffer (~20 KB) is full, output is dropped
  after ``write_timeout_s``, like bytes sent down a cable with nothing at the other end;
* on the fault ``disconnect`` replaces the pty by a new one at the next ``receive`` (the old master is
  closed, so a client sees the port vanish: pyserial raises ``SerialException``), calls ``on_path`` with
  the new path, and keeps the optional symlink ``link_path`` pointing at the current pty, like
  ``/dev/serial/by-id/...``. It only ever creates, replaces or removes a symlink of its own: a path that
  is a file, a directory, or a symlink to anything that still exists (another mock's live pty) is
  refused at ``start()`` with ``LinkPathError``; a dangling symlink (a crashed mock's) is taken over.
"""

from __future__ import annotations

import math
import os
import select
import sys
import threading
import time
import tty
from collections.abc import Callable
from pathlib import Path

from .device import MockModule


class LinkPathError(ValueError):
    """``link_path`` cannot be used; the message names it and says why."""


class PtyServer:
    """A pty transport for one module. ``start()`` returns the slave path; ``stop()`` closes everything."""

    def __init__(
        self,
        device: MockModule,
        link_path: str | Path | None = None,
        on_path: Callable[[str], None] | None = None,
        write_timeout_s: float = 0.5,
    ) -> None:
        self.device = device
        self.link_path = Path(link_path) if link_path is not None else None
        self.on_path = on_path
        self.write_timeout_s = write_timeout_s
        self._lock = threading.Lock()  # guards _master/_slave (writes, reopen, stop)
        self._busy_lock = threading.Lock()  # guards _receiving
        self._busy = threading.Condition(self._busy_lock)  # stop() waits on it for receive() to end
        self._receiving = 0
        self._poller = select.poll()  # the master and the wake pipe (used by the firmware thread only)
        self._master: int | None = None
        self._slave: int | None = None
        self.path = ""
        self.paths: list[str] = []  # every pty served, oldest first
        self.bytes_dropped = 0
        self._stop = threading.Event()
        self._reopen_requested = threading.Event()
        self._wake_lock = threading.Lock()  # wake() never writes to a closed (maybe reused) fd
        wake_r, wake_w = os.pipe()  # stop() wakes the serving thread's poll by a byte; None once stopped
        self._wake_r: int | None = wake_r
        self._wake_w: int | None = wake_w
        os.set_blocking(wake_w, False)
        self._poller.register(wake_r, select.POLLIN)

    # ---- lifecycle --------------------------------------------------------------------------------------
    def start(self) -> str:
        """Open the first pty, attach the module (starting it if needed). Returns the slave path.

        The path is announced (``on_path``) only once the module's boot HELLO is out, so every client opens
        the port after it (and pyserial's flush on open discards it: hosts start with HELLO_REQ).
        """
        self._check_link_path()
        self._open_new(announce=False)
        self.device.attach(self)
        self.device.start()
        self.device.wait_ready()
        if self.on_path is not None:
            self.on_path(self.path)
        return self.path

    def stop(self) -> None:
        """Stop serving: detach the module, close the pty, remove the symlink if it is ours. Idempotent."""
        with self._busy_lock:
            if self._stop.is_set():
                return
            self._stop.set()
        self.wake()  # a receive in progress returns
        self.device.detach(self)
        with self._busy_lock:
            self._busy.wait_for(lambda: self._receiving == 0, timeout=2.0)  # its fds must not be reused
        with self._lock:
            self._close_fds(self._master, self._slave)
            self._master = self._slave = None
        if self.link_path is not None and self.link_path.is_symlink():
            try:
                if os.readlink(self.link_path) == self.path:
                    self.link_path.unlink()
            except OSError:
                pass
        with self._wake_lock:
            self._close_fds(self._wake_r, self._wake_w)
            self._wake_r = self._wake_w = None

    # ---- Link interface ---------------------------------------------------------------------------------
    def write(self, data: bytes) -> None:
        """Send bytes to the client; dropped if the pty stays full for ``write_timeout_s``."""
        with self._lock:
            fd = self._master
            if fd is None:
                self.bytes_dropped += len(data)
                return
            view = memoryview(data)
            deadline = None
            while view:
                try:
                    view = view[os.write(fd, view) :]
                except BlockingIOError:
                    if deadline is None:
                        deadline = time.monotonic() + self.write_timeout_s
                    remaining = deadline - time.monotonic()
                    if remaining <= 0:
                        break
                    select.select([], [fd], [], remaining)
                except OSError:
                    break
            self.bytes_dropped += len(view)

    def disconnect(self) -> None:
        """Fault: the port goes away and comes back as a new pty (at the next ``receive``)."""
        self._reopen_requested.set()
        self.wake()

    def wake(self) -> None:
        """Make a ``receive`` in progress (or the next one) return at once."""
        with self._wake_lock:
            if self._wake_w is None:  # stopped
                return
            try:
                os.write(self._wake_w, b"x")
            except BlockingIOError:  # the pipe is full of wake-ups already
                pass

    def receive(self, timeout: float) -> bytes:
        """What the client sent, waiting at most ``timeout`` real seconds; b"" if nothing, woken or stopped.

        Called by the module's firmware thread. A requested reopen (fault ``disconnect``) happens here."""
        with self._busy_lock:
            if self._stop.is_set():
                return b""
            self._receiving += 1
        try:
            if self._reopen_requested.is_set():
                self._reopen_requested.clear()
                try:
                    self._open_new()
                except LinkPathError as e:  # the new pty serves; only its symlink could not follow
                    print(f"mock_device: warning: {e}", file=sys.stderr, flush=True)
                return b""
            fd = self._master
            try:
                events = self._poller.poll(math.ceil(timeout * 1000.0))
            except OSError:
                return b""
            data = b""
            for efd, _ in events:
                if efd == self._wake_r:
                    os.read(self._wake_r, 4096)
                elif efd == fd:
                    try:
                        data = os.read(fd, 4096)
                    except BlockingIOError:
                        pass
                    except OSError:  # EIO: no slave open at all (cannot happen while we hold one): start over
                        self._reopen_requested.set()
            return data
        finally:
            with self._busy_lock:
                self._receiving -= 1
                if not self._receiving and self._stop.is_set():  # only stop() waits for this
                    self._busy.notify_all()

    # ---- internals --------------------------------------------------------------------------------------
    def _open_new(self, announce: bool = True) -> None:
        master, slave = os.openpty()
        for fd in (master, slave):
            tty.setraw(fd)
        os.set_blocking(master, False)
        path = os.ttyname(slave)
        with self._lock:
            old = (self._master, self._slave)
            self._master, self._slave = master, slave  # the new pty exists before the old one closes,
            self.path = path  # so its number always differs
            if old[0] is not None:
                self._poller.unregister(old[0])
            self._poller.register(master, select.POLLIN)
            self._close_fds(*old)
        self.paths.append(path)
        if self.link_path is not None:
            tmp = self.link_path.with_name(f".{self.link_path.name}.{os.getpid()}.tmp")
            try:
                tmp.unlink(missing_ok=True)
                os.symlink(path, tmp)
                os.replace(tmp, self.link_path)  # atomic: a client never finds the link missing
            except OSError as e:
                tmp.unlink(missing_ok=True)
                raise LinkPathError(f"{self.link_path}: cannot point it at {path}: {e.strerror}") from None
        if announce and self.on_path is not None:
            self.on_path(path)

    def _check_link_path(self) -> None:
        """Refuse a ``link_path`` that is not ours to replace (see the module docstring)."""
        link = self.link_path
        if link is None:
            return
        if not link.parent.is_dir():
            raise LinkPathError(f"{link}: no such directory {link.parent}")
        if link.is_symlink():
            if link.exists():
                raise LinkPathError(
                    f"{link}: is a symlink to {os.readlink(link)}, which exists (another mock's "
                    "port?); not replacing it"
                )
        elif link.exists():
            kind = "a directory" if link.is_dir() else "a file"
            raise LinkPathError(f"{link}: exists and is {kind}, not a symlink; not replacing it")

    @staticmethod
    def _close_fds(*fds: int | None) -> None:
        for fd in fds:
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
