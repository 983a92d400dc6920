"""``seres-hil ui``: serve the browser dashboard.

    seres-hil ui [--port PORT|URL] [--host 127.0.0.1] [--http-port N] [--model FILE] [--data-dir DIR]

Binds to 127.0.0.1 unless ``--host`` says otherwise. The page's websocket takes only the page this server
served (its Origin) with this launch's token, which the printed URL carries (``?token=``; see security.py).
Files the page names stay inside the data directory, and it may Connect only to what a bench needs (see
policy.py).
``--port`` connects at start; a ``mock://?preset=...`` URL makes an in-process mock and adds the Mock panel
(the only part of the page that knows the mock's truth). Serves until Ctrl-C, which aborts any run (parking
the servos) and closes the port.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any

from ..argtypes import add_baud, baud_of, tcp_port

LOOPBACK = ("127.0.0.1", "localhost", "::1")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="seres-hil ui",
        allow_abbrev=False,
        description="Serve the browser dashboard: connection, calibration sweeps with live plots, trials with "
        "the live belief map and EIM ellipses on the 100° × 100° workspace.",
        epilog="Example: seres-hil ui --port /dev/ttyUSB0 (then open the printed URL). "
        "With --port 'mock://?preset=bench&source=17,17&seed=1&time_scale=0' the page also gets a Mock panel.",
    )
    ap.add_argument(
        "--port",
        default=os.environ.get("SERES_PORT"),
        help="device path or URL to connect at start (default $SERES_PORT; else choose in the page)",
    )
    add_baud(ap)
    ap.add_argument(
        "--host", default="127.0.0.1", help="address to bind the web server to (default 127.0.0.1: this machine only)"
    )
    ap.add_argument(
        "--http-port", type=tcp_port, default=8080, help="web server port (default 8080; 0 = any free port)"
    )
    ap.add_argument("--model", help="calibration file to load at start")
    ap.add_argument(
        "--model-out",
        default="model.json",
        help="default name of the Save model button, in the data directory (default model.json)",
    )
    ap.add_argument(
        "--data-dir",
        default=os.environ.get("SERES_DATA") or "seres-hil-data",
        help="where sweeps and trials are logged as JSON Lines, and the only directory whose files the "
        "page may save or load (default $SERES_DATA, else ./seres-hil-data; '' = no logs, and files "
        "in $SERES_DATA or ./seres-hil-data)",
    )
    ap.add_argument(
        "--allow-remote-socket",
        action="store_true",
        help="let the page Connect to socket:// on other hosts (default: loopback only)",
    )
    ap.add_argument(
        "--bench-prompts",
        action="store_true",
        help="show operator prompts even on a mock (they are skipped on an in-process mock)",
    )
    ap.add_argument("--json", action="store_true", help="print one JSON line with the URL once serving")
    return ap


def make_server(host: str, http_port: int) -> Any:
    """A viser server on ``host:http_port`` behind ``security.Guard`` (served Origin + this launch's token)."""
    import contextlib
    import io

    import viser

    from .security import Guard, start_guarded

    if host not in LOOPBACK:
        print(
            f"warning: binding to {host}: anyone who can reach this address and has the printed URL (its "
            "token) can move the robot (connect, sweep, abort).",
            file=sys.stderr,
            flush=True,
        )
    # viser's banner prints the address without the token: dropped, so the only URL shown is url_of's
    with contextlib.redirect_stdout(io.StringIO()):
        return start_guarded(lambda: viser.ViserServer(host=host, port=http_port, verbose=False), Guard(host))


def url_of(server: Any, host: str) -> str:
    """The URL to open: ``http://HOST:PORT/?token=...`` (the token only for a server from ``make_server``)."""
    from .security import guard_of, url_with_token

    shown = "127.0.0.1" if host in ("0.0.0.0", "") else host
    if ":" in shown and not shown.startswith("["):
        shown = f"[{shown}]"
    return url_with_token(f"http://{shown}:{server.get_port()}/", guard_of(server))


def serve_forever(server: Any, session: Any, dash: Any) -> int:
    """Serve until Ctrl-C or SIGTERM; then abort any run (parking the servos), close the port, stop."""
    import signal
    import threading

    def _term(_sig: int, _frame: Any) -> None:
        raise KeyboardInterrupt

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _term)
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        print("\nstopping: aborting any run and parking the servos", file=sys.stderr, flush=True)
    finally:
        dash.stop()
        session.close()
        import contextlib

        with contextlib.redirect_stdout(sys.stderr):
            server.stop()
    return 0


def ui_main(argv: list[str]) -> int:
    a = build_parser().parse_args(argv)
    try:
        baudrate = baud_of(a)
    except ValueError as e:
        print(f"seres-hil ui: {e}", file=sys.stderr)
        return 2
    from .dashboard import Dashboard
    from .session import Session

    device = None
    port = a.port
    instance = f"ui-{os.getpid()}"
    if port and port.startswith("mock://"):
        from .mockpanel import mock_from_url

        try:
            made = mock_from_url(port, instance)
        except ValueError as e:
            print(f"seres-hil ui: {e}", file=sys.stderr)
            return 2
        if made is not None:
            device, port = made
    try:
        server = make_server(a.host, a.http_port)
    except RuntimeError as e:
        print(f"seres-hil ui: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"seres-hil ui: cannot serve on {a.host}:{a.http_port}: {e.strerror or e}", file=sys.stderr)
        return 2
    session = Session(
        data_dir=a.data_dir or None,
        auto_prompts=device is not None and not a.bench_prompts,
        baudrate=baudrate,
        allow_remote_socket=a.allow_remote_socket,
    )
    if port:
        session.policy.trust(port)  # the operator gave it on the command line: the page may reconnect to it
    dash = Dashboard(server, session, port_hint=port, model_path=a.model_out)

    def to_console(event: str, data: dict) -> None:  # errors also go to the terminal, not only to open pages
        if event == "message" and data.get("level") in ("error", "warning"):
            print(f"seres-hil ui: {data['level']}: {data['text']}", file=sys.stderr, flush=True)

    session.on(to_console)
    if device is not None:
        from .mockpanel import MockPanel

        MockPanel(
            server,
            dash,
            device,
            instance,
            preset=device.preset,
            seed=device.seed,
            time_scale=float(device.clock.time_scale),
        )
    if a.model:
        msg = session.load_model(a.model, confined=False)  # a path from the command line, not from the page
        if msg.startswith("Could not"):
            print(f"seres-hil ui: {msg}", file=sys.stderr)
            server.stop()
            return 2
    url = url_of(server, a.host)
    if a.json:
        import json

        print(json.dumps({"url": url, "port": port}), flush=True)
    else:
        where = "" if a.host in LOOPBACK else f"; bound to {a.host}, so other machines can reach it too"
        print(f"seres-hil ui: serving {url}  (Ctrl-C to stop{where})", flush=True)
    if port:
        refused = session.connect(port)
        if refused:
            print(f"seres-hil ui: {refused}", file=sys.stderr)
    return serve_forever(server, session, dash)
