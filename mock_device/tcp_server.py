"""Serve a ``MockModule`` on a TCP port, for hosts that open ``socket://127.0.0.1:PORT`` with pyserial.

One controller at a time, as on the pty (where the host opens the port exclusively): while a client is
connected, another connection is accepted and closed at once, so the second host's handshake fails (its
``seres-hil`` command says the port is busy) and the first one keeps the link. When a client goes away (it
closed the socket, or its process died), the next one is accepted. Output while no client is connected is
lost. The fault ``disconnect`` drops the current client (pyserial raises ``SerialException``); the host
reconnects to the same URL.
"""

from __future__ import annotations

import select
import socket
import threading
import time

from .device import MockModule


class TcpServer:
    """A TCP transport for one module, listening on ``host:port`` (port 0 picks a free one)."""

    def __init__(
        self,
        device: MockModule,
        port: int = 0,
        host: str = "127.0.0.1",
        write_timeout_s: float = 0.5,
        outages: tuple[float, float] | None = None,
    ) -> None:
        """``outages=(every_s, for_s)``: a silent link for ``for_s`` real seconds in every ``every_s`` (the
        first one ``every_s - for_s`` after the first client connected): bytes both ways are lost, the
        connection stays up, as with a cable that loses contact. For testing hosts; the module notices nothing."""
        self.device = device
        self.host = host
        self.write_timeout_s = write_timeout_s
        if outages is not None and not 0 < outages[1] < outages[0]:
            raise ValueError(f"outages {outages}: need 0 < for_s < every_s")
        self.outages = outages
        self._t0: float | None = None  # when the first client connected (the outages' clock)
        self.bytes_silenced = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._sock.bind((host, port))
        except OSError as e:
            self._sock.close()
            raise OSError(e.errno, f"{host}:{port}: {e.strerror}") from None
        self.port = self._sock.getsockname()[1]
        self._lock = threading.Lock()
        self._conn: socket.socket | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.clients = 0
        self.refused = 0  # connections closed at once because another client held the link
        self.bytes_dropped = 0

    @property
    def url(self) -> str:
        """The pyserial URL of this server."""
        return f"socket://{self.host}:{self.port}"

    def start(self) -> str:
        """Listen, attach the module (starting it if needed), accept clients. Returns the URL."""
        self._sock.listen(4)
        self._sock.settimeout(0.2)
        self.device.attach(self)
        self.device.start()
        self.device.wait_ready()  # the boot HELLO goes nowhere: no client yet
        self._thread = threading.Thread(target=self._accept_loop, name="mock-tcp", daemon=True)
        self._thread.start()
        return self.url

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.device.detach(self)
        self._drop_client()
        self._sock.close()

    # ---- Link interface ---------------------------------------------------------------------------------
    def write(self, data: bytes) -> None:
        """Send to the client. A client that does not read for ``write_timeout_s`` (or whose connection
        failed) is dropped: part of a frame may have gone out, and the stream would stay garbled."""
        with self._lock:
            conn = self._conn
            if conn is None:
                self.bytes_dropped += len(data)
                return
            if self.silent():
                self.bytes_silenced += len(data)
                return
            try:
                conn.sendall(data)
                return
            except OSError:
                self.bytes_dropped += len(data)
        self._drop_client()

    def disconnect(self) -> None:
        """Fault: drop the current client."""
        self._drop_client()

    def silent(self) -> bool:
        """True during one of the ``outages``."""
        if self.outages is None or self._t0 is None:
            return False
        every, length = self.outages
        return (time.monotonic() - self._t0) % every >= every - length

    # ---- internals --------------------------------------------------------------------------------------
    def _drop_client(self) -> None:
        with self._lock:
            conn, self._conn = self._conn, None
        if conn is not None:
            try:
                conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            conn.close()

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except (TimeoutError, BlockingIOError):
                continue
            except OSError:
                return
            with self._lock:
                current = self._conn
            if current is not None and self._alive(current):
                self.refused += 1  # one controller: the host that has the link keeps it
                try:
                    conn.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
                conn.close()
                continue
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(self.write_timeout_s)
            self._drop_client()  # one that has closed its end, but whose reader has not noticed yet
            with self._lock:
                self._conn = conn
                if self._t0 is None:
                    self._t0 = time.monotonic()
            self.clients += 1
            threading.Thread(target=self._read_loop, args=(conn,), name="mock-tcp-client", daemon=True).start()

    @staticmethod
    def _alive(conn: socket.socket) -> bool:
        """False if the client has closed its end (a peek sees the end of the stream) or the socket failed."""
        try:
            readable, _, _ = select.select([conn], [], [], 0)
            if not readable:
                return True  # nothing to read: still connected
            return conn.recv(1, socket.MSG_PEEK) != b""
        except (BlockingIOError, TimeoutError):
            return True  # the reader took the bytes first
        except (OSError, ValueError):
            return False

    def _read_loop(self, conn: socket.socket) -> None:
        while not self._stop.is_set():
            try:
                data = conn.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                break
            if not data:
                break
            if self.silent():
                self.bytes_silenced += len(data)
                continue
            self.device.feed(data)
        with self._lock:
            if self._conn is conn:
                self._conn = None
        try:
            conn.close()
        except OSError:
            pass
