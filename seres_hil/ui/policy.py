"""What the dashboard's page may name: files inside the data directory, and the ports a bench needs.

A browser is the dashboard's attack surface (see ``security.py`` for who may connect at all). So whatever a
page sends as a file name or a Connect URL is checked here first:

- **files** (Save model, Load model, a mock's ``response_table``): a name relative to the data directory,
  or an absolute path inside it; ``..`` and symlinks may not lead out of it (``confine``);
- **Connect URLs** (``ConnectPolicy``): a device path that resolves under ``/dev/``; ``mock://`` (its
  ``response_table`` confined as above, and rewritten to the absolute path actually opened);
  ``socket://`` to a loopback address only, unless the dashboard was started with
  ``--allow-remote-socket``; nothing else (``rfc2217://``, ``loop://``, ``spy://`` ... are refused). The
  port given on the command line is always allowed: the operator typed it.

The data directory is ``--data-dir``, else ``$SERES_DATA``, else ``./seres-hil-data`` (``default_data_dir``).
"""

from __future__ import annotations

import os
from pathlib import Path
from urllib.parse import parse_qsl, urlencode, urlsplit

from .security import is_loopback_host

DATA_ENV = "SERES_DATA"
DEFAULT_DATA_DIR = "seres-hil-data"


class Refused(ValueError):
    """A name from the page is not allowed; ``str(e)`` is one line naming it and the rule."""


def default_data_dir() -> Path:
    """``$SERES_DATA`` if set and not empty, else ``./seres-hil-data`` (relative to the working directory)."""
    return Path(os.environ.get(DATA_ENV) or DEFAULT_DATA_DIR)


def confine(root: str | Path, name: str, what: str = "file") -> Path:
    """The absolute path ``name`` means inside ``root``; ``Refused`` if it is empty or leads outside.

    Relative names are taken from ``root``; ``~`` is not expanded. The result is resolved (symlinks
    followed), so a link inside ``root`` that points out of it is refused too.
    """
    text = (name or "").strip()
    if not text:
        raise Refused(f"no {what} name given: enter a name inside the data directory {Path(root).resolve()}")
    if "\0" in text:
        raise Refused(f"{what} name refused: it contains a NUL character")
    base = Path(root).resolve()
    p = Path(text)
    target = (p if p.is_absolute() else base / p).resolve()
    if target != base and base not in target.parents:
        raise Refused(
            f"{what} {text} refused: the dashboard reads and writes only inside the data directory "
            f"{base}; give a name inside it, e.g. model.json"
        )
    if target == base:
        raise Refused(f"{what} {text} refused: that is the data directory itself; give a file name")
    return target


def unique_path(path: Path) -> Path:
    """``path`` if nothing is there, else the first free ``stem-2.suffix``, ``stem-3.suffix``, ..."""
    if not os.path.lexists(path):
        return path
    n = 2
    while os.path.lexists(cand := path.with_name(f"{path.stem}-{n}{path.suffix}")):
        n += 1
    return cand


class ConnectPolicy:
    """Which Connect URLs the page may open (see the module docstring). ``check`` returns the URL to open."""

    def __init__(self, data_dir: str | Path, allow_remote_socket: bool = False, trusted: tuple[str, ...] = ()):
        self.data_dir = Path(data_dir)
        self.allow_remote_socket = allow_remote_socket
        self.trusted = set(trusted)  # exact URLs given on the command line

    def trust(self, port: str) -> None:
        """Allow exactly ``port`` (what the operator gave on the command line)."""
        self.trusted.add(port.strip())

    def check(self, port: str) -> str:
        """The port to open for ``port`` as the page gave it, or ``Refused`` naming the rule."""
        port = port.strip()
        if port in self.trusted:
            return port
        if port.startswith("mock://"):
            return self._mock(port)
        if port.startswith("socket://"):
            return self._socket(port)
        if "://" in port:
            scheme = port.split("://", 1)[0]
            raise Refused(
                f"port {port} refused: the dashboard opens device paths, mock:// and socket:// "
                f"(loopback) only, not {scheme}://; start seres-hil ui --port {scheme}://... to use it"
            )
        return self._device(port)

    def _device(self, port: str) -> str:
        if not port.startswith("/"):
            raise Refused(
                f"port {port} refused: give a device path such as /dev/ttyUSB0, or a mock:// or socket:// URL"
            )
        real = os.path.realpath(port)
        if not real.startswith("/dev/"):
            raise Refused(f"port {port} refused: it is not a device (it resolves to {real}, outside /dev/)")
        return port

    def _socket(self, port: str) -> str:
        host = urlsplit(port).hostname or ""
        if not self.allow_remote_socket and not is_loopback_host(host):
            raise Refused(
                f"port {port} refused: the dashboard opens socket:// to this machine only "
                "(127.0.0.1, ::1, localhost); start seres-hil ui --allow-remote-socket to allow "
                "other hosts"
            )
        return port

    def _mock(self, port: str) -> str:
        if "#" in port:
            raise Refused(f"port {port} refused: a mock:// URL has no #fragment")
        head, _, qs = port.partition("?")
        query = parse_qsl(qs, keep_blank_values=True)
        tables = [v for k, v in query if k == "response_table"]
        if not tables:
            return port
        if len(tables) > 1:
            raise Refused(f"port {port} refused: response_table given {len(tables)} times")
        path = confine(self.data_dir, tables[0], "response_table")
        rest = [(k, v) for k, v in query if k != "response_table"] + [("response_table", str(path))]
        return f"{head}?{urlencode(rest)}"
