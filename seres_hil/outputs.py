"""The one rule for the files a command writes, used by every command.

* An output never replaces an input of the same command, not even with ``--force``.
* Two outputs of one command never name the same file.
* An existing output is refused unless ``--force`` is given.
* An output is written whole or not at all: to a temporary file beside it, then renamed over it.
* Appending is a different act and stays allowed where it is documented (``trial --log``, ``--capture``,
  ``sweep --resume``); ``check_capture`` refuses only a file that is plainly not a capture.

Every refusal is an :class:`OutputError` (a ``ValueError``) whose message is one line naming the option and
the file at fault; the commands print it and exit 2.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import IO, TextIO

PathLike = str | os.PathLike

#: how much of a file's head ``describe_file`` and ``check_capture`` look at, bytes
HEAD_BYTES = 64 * 1024


class OutputError(ValueError):
    """An output file that must not be written: the message names the option and the file, in one line."""


def same_file(a: PathLike, b: PathLike) -> bool:
    """True when two paths name one file: the same resolved path, or (both existing) the same inode."""
    pa, pb = Path(a), Path(b)
    try:
        if pa.resolve() == pb.resolve():
            return True
        return pa.exists() and pb.exists() and os.path.samefile(pa, pb)
    except OSError:
        return False


def check_outputs(
    outputs: Sequence[tuple[str, PathLike]], inputs: Sequence[PathLike] = (), force: bool = False
) -> list[Path]:
    """Check the files a command is about to write, before it does any work; returns them as paths.

    ``outputs`` are ``(option, path)`` pairs, e.g. ``[("-o", "model.json"), ("--report", "r.png")]``;
    ``inputs`` the files the command reads. Raises :class:`OutputError` for an output that is a directory,
    lies in a missing directory, is one of the inputs, is named twice, or exists (unless ``force``).
    """
    seen: list[tuple[str, Path]] = []
    for opt, raw in outputs:
        p = Path(raw)
        if p.is_dir():
            raise OutputError(f"{opt} {p}: is a directory; give a file name")
        if not p.parent.is_dir():  # a typo must not create a directory tree
            raise OutputError(f"{opt} {p}: cannot write: directory {p.parent} does not exist")
        for inp in inputs:
            if same_file(p, inp):
                raise OutputError(
                    f"{opt} {p}: is an input of this command; writing it would destroy it (choose another name)"
                )
        for other_opt, other in seen:
            if same_file(p, other):
                raise OutputError(f"{other_opt} and {opt} both name {p}; give them different files")
        if not force and (p.exists() or p.is_symlink()):
            raise OutputError(f"{opt} {p}: exists; pass --force to replace it, or choose another name")
        seen.append((opt, p))
    return [p for _, p in seen]


def _new_file_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


@contextlib.contextmanager
def atomic_path(path: PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` for a writer that takes a file name (e.g. ``savefig``).

    When the block ends normally the temporary file is fsynced and renamed over ``path``; on an exception
    it is removed and ``path`` is left as it was.
    """
    dst = Path(path)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{dst.name}.", suffix=".tmp", dir=dst.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.chmod(tmp, _new_file_mode())
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, dst)
    finally:
        tmp.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_open(path: PathLike, mode: str = "w", **open_kw: object) -> Iterator[IO]:
    """``open(path, mode)`` that writes a temporary file and renames it over ``path`` at the end.

    ``mode`` is ``"w"`` or ``"wb"`` (plus open's keywords, e.g. ``newline=""``). A failure inside the block
    leaves ``path`` untouched and no temporary file behind.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open: mode {mode!r}, expected 'w' or 'wb'")
    with atomic_path(path) as tmp:
        with open(tmp, mode, **open_kw) as fh:  # type: ignore[call-overload]
            yield fh


def describe_file(path: PathLike) -> str | None:
    """What a file plainly is, from its head: "a sweep data file", "a calibration file", ..., or None.

    Used to say what a wrong file is instead of only that it is wrong.
    """
    try:
        with open(path, "rb") as fh:
            head = fh.read(HEAD_BYTES)
    except OSError:
        return None
    if head.startswith(b"\x89PNG"):
        return "a PNG image"
    if not head or b"\x00" in head:
        return None
    text = head.decode("utf-8", errors="replace")
    first = text.lstrip().split("\n", 1)[0]
    try:
        rec = json.loads(first)
    except (ValueError, RecursionError):
        rec = None
    if isinstance(rec, dict) and isinstance(rec.get("record"), str):
        kind = rec.get("kind")
        return f"a {kind} data file (JSON Lines)" if isinstance(kind, str) else "a JSON Lines data file"
    if '"seres-hil.calibration"' in text:
        return "a calibration file (a model written by `seres-hil calibrate -o`)"
    if text.lstrip().startswith(("{", "[")):
        return "a JSON file"
    if first.startswith("#") or first.count(",") >= 2:
        return "a CSV or text file"
    return "a text file"


def check_capture(path: PathLike | None, others: Sequence[tuple[str, PathLike]] = ()) -> None:
    """Check a ``--capture FILE`` before anything is appended to it.

    A capture holds raw received bytes; appending onto an existing capture is allowed. Refused: a
    directory, a file another option of the same command names (``others``: ``(option, path)`` pairs),
    and an existing non-empty file with no NUL byte in its head: every frame ends in one, so such a file
    is text (a data file, a model, a CSV), not a capture.
    """
    if path is None:
        return
    p = Path(path)
    if p.is_dir():
        raise OutputError(f"--capture {p}: is a directory; give a file name")
    if not p.parent.is_dir():
        raise OutputError(f"--capture {p}: cannot write: directory {p.parent} does not exist")
    for opt, other in others:
        if same_file(p, other):
            raise OutputError(f"--capture and {opt} both name {p}; give them different files")
    try:
        with open(p, "rb") as fh:
            head = fh.read(HEAD_BYTES)
    except FileNotFoundError:
        return
    except OSError as e:
        raise OutputError(f"--capture {p}: cannot read: {e.strerror}") from None
    if head and b"\x00" not in head:
        what = describe_file(p) or "not a capture"
        raise OutputError(
            f"--capture {p}: is {what}, not a capture of raw bytes; appending would corrupt it (choose another file)"
        )


def wrote(path: PathLike, what: str = "", stream: TextIO | None = None) -> None:
    """Announce a written file: ``wrote PATH`` (optionally ``wrote PATH (what)``) on ``stream`` (stderr)."""
    print(f"wrote {path}" + (f" ({what})" if what else ""), file=stream or sys.stderr)


__all__ = [
    "OutputError",
    "atomic_open",
    "atomic_path",
    "check_capture",
    "check_outputs",
    "describe_file",
    "same_file",
    "wrote",
]
