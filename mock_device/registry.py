"""Named in-process modules, so a program that built a ``MockModule`` can hand a host ``mock://?instance=NAME``.

The demo creates the module (and moves its beacon through the module's own Python API); the host opens the
URL and talks to that very module over the protocol, without importing anything from ``mock_device``.
"""

from __future__ import annotations

import threading

from .device import MockModule

_lock = threading.Lock()
_instances: dict[str, MockModule] = {}


def register_instance(name: str, device: MockModule) -> str:
    """Make ``device`` reachable as ``mock://?instance=NAME``; returns that URL. Replaces an earlier one."""
    if not name or any(c in name for c in "&=#?/ "):
        raise ValueError(f"instance name {name!r} must be non-empty and URL-safe")
    with _lock:
        _instances[name] = device
    return f"mock://?instance={name}"


def unregister_instance(name: str) -> None:
    """Forget a registered module (it keeps running; stop it yourself)."""
    with _lock:
        _instances.pop(name, None)


def get_instance(name: str) -> MockModule:
    """The module registered as ``name``; ``KeyError`` if there is none."""
    with _lock:
        return _instances[name]
