"""One-line errors for the commands: bad input, a file or a device at fault -> one line on stderr, exit 2."""

from __future__ import annotations

import sys
from collections.abc import Callable

from .link import LinkError

EXIT_ERROR = 2


def guarded(prog: str, fn: Callable[[], int]) -> int:
    """Run a command body; turn the errors a user can cause into ``prog: message`` and exit code 2.

    ``ValueError`` covers bad arguments and malformed files (``DataFileError``, calibration file errors);
    ``LinkError`` a port or device; ``OSError`` a path that cannot be read or written.
    """
    try:
        return fn()
    except (ValueError, LinkError) as e:
        print(f"{prog}: {e}", file=sys.stderr)
    except OSError as e:
        where = f"{e.filename}: " if e.filename else ""
        print(f"{prog}: {where}{e.strerror or e}", file=sys.stderr)
    return EXIT_ERROR
