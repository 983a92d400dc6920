"""The link's retry policy as command-line options, the same on every command that opens a port.

* ``--timeout S``: the first wait for a reply, seconds (motion and sampling time are added per request);
* ``--retries N``: re-sends of a request before the link counts as silent;
* ``--backoff F``: each re-send waits F times longer than the one before (at most 8 × ``--timeout``);
* ``--reconnect-s S``: how long a port that went away, or a link that fell silent, may take to come back
  before the command gives up (0 = give up at once);
* ``--take-over``: if the module is still running a sweep no host reads (a host was killed mid-sweep),
  abort it and go on; without it the command refuses and says how to take over.

``add_link_options`` adds them to a parser; ``link_kwargs`` turns them into ``Module`` keyword arguments;
``policy_flags`` gives the non-default ones back as command-line text, for a resume hint.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import Any

from .link import DEFAULT_BACKOFF, DEFAULT_RECONNECT_S, DEFAULT_RETRIES, DEFAULT_TIMEOUT_S


def _checked(convert: Callable[[str], float], ok: Callable[[float], bool], must: str) -> Callable[[str], Any]:
    def parse(text: str) -> float:
        try:
            v = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not ok(v):
            raise argparse.ArgumentTypeError(f"must be {must}, got {text!r}")
        return v

    return parse


timeout_s = _checked(float, lambda v: math.isfinite(v) and 0 < v <= 60, "a number of seconds in (0, 60]")
retries = _checked(int, lambda v: 0 <= v <= 100, "a whole number 0..100")
backoff = _checked(float, lambda v: math.isfinite(v) and 1 <= v <= 10, "a factor 1..10")
reconnect_s = _checked(float, lambda v: math.isfinite(v) and 0 <= v <= 86400, "a number of seconds 0..86400")

#: (dest, option, default) of the policy options that a resumed run should repeat
_POLICY = (
    ("timeout", "--timeout", DEFAULT_TIMEOUT_S),
    ("retries", "--retries", DEFAULT_RETRIES),
    ("backoff", "--backoff", DEFAULT_BACKOFF),
)


def add_link_options(
    ap: argparse.ArgumentParser, reconnect_default: float = DEFAULT_RECONNECT_S, take_over: bool = True
) -> None:
    """Add the retry policy (and ``--take-over``) to a command that opens a port."""
    g = ap.add_argument_group(
        "link policy",
        "how long to wait and how often to re-send before giving up. A request is re-sent "
        "after --timeout, each re-send waiting --backoff times longer (at most 8 x --timeout); after --retries "
        "re-sends the link counts as silent, and the command waits up to --reconnect-s for the module to "
        "answer again (or for a lost port to come back) before it gives up",
    )
    g.add_argument(
        "--timeout",
        type=timeout_s,
        default=DEFAULT_TIMEOUT_S,
        help=f"first wait for a reply, s (default {DEFAULT_TIMEOUT_S:g})",
    )
    g.add_argument(
        "--retries",
        type=retries,
        default=DEFAULT_RETRIES,
        help=f"re-sends of a request before the link counts as silent (default {DEFAULT_RETRIES})",
    )
    g.add_argument(
        "--backoff",
        type=backoff,
        default=DEFAULT_BACKOFF,
        help=f"each re-send waits this many times longer than the last (default {DEFAULT_BACKOFF:g})",
    )
    g.add_argument(
        "--reconnect-s",
        type=reconnect_s,
        default=reconnect_default,
        help=f"wait this long for a silent link or a lost port to come back, s "
        f"(default {reconnect_default:g}; 0 = give up at once)",
    )
    if take_over:
        g.add_argument(
            "--take-over",
            action="store_true",
            help="if the module is still running a sweep that no host reads (a killed host's), abort "
            "it and go on (default: refuse, and say so)",
        )


def link_kwargs(args: argparse.Namespace, on_busy: str | None = None) -> dict[str, Any]:
    """``Module`` keyword arguments from the options (``on_busy`` overrides what ``--take-over`` says)."""
    if on_busy is None:
        on_busy = "abort" if getattr(args, "take_over", False) else "refuse"
    return {
        "timeout": args.timeout,
        "retries": args.retries,
        "backoff": args.backoff,
        "reconnect_s": args.reconnect_s,
        "on_busy": on_busy,
    }


def policy_flags(args: argparse.Namespace, reconnect_default: float = DEFAULT_RECONNECT_S) -> str:
    """The policy options given with other values than the defaults, as command-line text (leading space)."""
    parts = [f" {opt} {getattr(args, dest):g}" for dest, opt, default in _POLICY if getattr(args, dest) != default]
    if args.reconnect_s != reconnect_default:
        parts.append(f" --reconnect-s {args.reconnect_s:g}")
    return "".join(parts)
