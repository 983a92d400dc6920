"""`seres-hil ui` binds to 127.0.0.1 by default and warns when told to bind elsewhere (issue: Faults, "Dashboard")."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from urllib.parse import urlsplit


def listening_addresses(port: int) -> set[str]:
    """Local IPv4 addresses with a socket listening on ``port``, from /proc/net/tcp."""
    out = set()
    for line in open("/proc/net/tcp").read().splitlines()[1:]:
        f = line.split()
        addr, st = f[1], f[3]
        ip_hex, port_hex = addr.split(":")
        if int(port_hex, 16) == port and st == "0A":  # 0A = LISTEN
            b = bytes.fromhex(ip_hex)[::-1]
            out.add(".".join(str(x) for x in b))
    return out


def start_ui(*args: str) -> tuple[subprocess.Popen, dict]:
    proc = subprocess.Popen([sys.executable, "-m", "seres_hil", "ui", "--http-port", "0", "--json", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert line, proc.stderr.read()
    return proc, json.loads(line)


def stop(proc: subprocess.Popen) -> str:
    proc.terminate()
    try:
        _, err = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return err


def test_default_bind_is_loopback_only():
    proc, info = start_ui()
    try:
        url = info["url"]
        assert url.startswith("http://127.0.0.1:")
        port = urlsplit(url).port
        deadline = time.monotonic() + 10
        while not (addrs := listening_addresses(port)) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert addrs == {"127.0.0.1"}
    finally:
        err = stop(proc)
    assert "warning" not in err.lower()


def test_binding_elsewhere_warns():
    proc, info = start_ui("--host", "127.0.0.2")
    err = stop(proc)
    assert info["url"].startswith("http://127.0.0.2:")
    assert ("warning: binding to 127.0.0.2: anyone who can reach this address and has the printed URL (its token) "
            "can move the robot") in err
