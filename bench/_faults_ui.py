"""Dashboard security figures for ``bench/faults.py`` (issue 17): measured against a live ``seres-hil ui``.

``measure()`` starts ``seres-hil ui --http-port 0 --json`` in a temporary directory, reads the printed URL
(with its token), and opens the dashboard's websocket with the ``websockets`` client, as a browser page
would (viser's subprotocol, an ``Origin`` header, the token as the cookie the printed URL sets):

- ``foreign_origin_refused``: a handshake from ``Origin: http://evil.example`` *with* the valid token cookie,
  and one from another port of this host, are both refused (HTTP 403);
- ``no_token_refused``: a handshake from the dashboard's own Origin without a token, and with a wrong one,
  are both refused.

A control must pass first: the dashboard's Origin with the token is accepted and viser's state arrives.
If it does not, the figures would mean nothing, so ``measure`` raises RuntimeError instead.

    python bench/_faults_ui.py        # prints the dict as JSON
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

ROOT = Path(__file__).resolve().parents[1]


def _handshake(port: int, origin: str | None, cookie: str | None) -> str:
    """'accepted' (and a first message came), 'refused' (HTTP 403) or 'failed: ...'."""
    import viser
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    try:
        conn = connect(f"ws://127.0.0.1:{port}/", origin=origin,  # type: ignore[arg-type]
                       additional_headers={"Cookie": cookie} if cookie else None,
                       subprotocols=[f"viser-v{viser.__version__}"], open_timeout=10)  # type: ignore[list-item]
    except InvalidStatus as e:
        return "refused" if e.response.status_code == 403 else f"failed: HTTP {e.response.status_code}"
    except OSError as e:
        return f"failed: {e}"
    with conn:
        try:
            conn.recv(timeout=10)
        except Exception as e:  # noqa: BLE001 - any failure here means "not really accepted"
            return f"failed: accepted but nothing arrived ({type(e).__name__})"
    return "accepted"


def measure() -> dict[str, Any]:
    """``{"foreign_origin_refused": bool, "no_token_refused": bool}`` from a live dashboard (about 3 s)."""
    with tempfile.TemporaryDirectory(prefix="seres-faults-ui-") as tmp:
        proc = subprocess.Popen([sys.executable, "-m", "seres_hil", "ui", "--http-port", "0", "--json",
                                 "--data-dir", str(Path(tmp) / "data")], cwd=tmp, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=_env())
        try:
            assert proc.stdout is not None
            line = proc.stdout.readline()
            if not line:
                raise RuntimeError(f"seres-hil ui printed no URL: {proc.stderr.read() if proc.stderr else ''}")
            u = urlsplit(json.loads(line)["url"])
            port, token = int(u.port or 80), parse_qs(u.query)["token"][0]
            own, cookie = f"http://127.0.0.1:{port}", f"seres-hil-token-{port}={token}"
            control = _handshake(port, own, cookie)
            if control != "accepted":
                raise RuntimeError(f"control failed: the dashboard's own page with its token was {control}")
            foreign = [_handshake(port, "http://evil.example", cookie),
                       _handshake(port, f"http://127.0.0.1:{port + 1}", cookie)]
            no_token = [_handshake(port, own, None), _handshake(port, own, f"seres-hil-token-{port}=wrong")]
        finally:
            proc.terminate()
            try:
                proc.communicate(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()
    return {"foreign_origin_refused": all(r == "refused" for r in foreign),
            "no_token_refused": all(r == "refused" for r in no_token)}


def _env() -> dict[str, str]:
    import os

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    return env


if __name__ == "__main__":
    print(json.dumps(measure()))
