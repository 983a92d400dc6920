"""Dashboard security (issue 17, Severe 2; Save model of item 3): only the served page with this launch's
token drives the dashboard, and whatever the page names stays inside the data directory.

Live tests run a real ``seres-hil ui`` (viser) in a subprocess; the browser tests drive Debian's chromium
through Playwright, with a second local HTTP server playing the foreign web page.
"""

from __future__ import annotations

import contextlib
import http.server
import json
import os
import re
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import pytest

from seres_hil.ui.policy import ConnectPolicy, Refused, confine
from seres_hil.ui.session import Session

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                  "--host-resolver-rules=MAP evil.example 127.0.0.1"]  # a foreign site that resolves here
SECRET = "root:x:0:0:the-first-line-of-a-secret-file"


# ------------------------------------------------------------------------------------- files and ports
def test_confine_keeps_every_name_inside_the_data_dir(tmp_path):
    root = tmp_path / "data"
    root.mkdir()
    assert confine(root, "model.json") == (root / "model.json").resolve()
    assert confine(root, "sub/m.json") == (root / "sub" / "m.json").resolve()
    assert confine(root, str(root / "m.json")) == (root / "m.json").resolve()
    (root / "out").symlink_to(tmp_path)  # a link inside that leads out
    for bad in ("/etc/passwd", "../model.json", "sub/../../x.json", str(tmp_path / "x.json"), "out/x.json", "",
                ".", "a\0b"):
        with pytest.raises(Refused):
            confine(root, bad)
    with pytest.raises(Refused, match=r"data directory .*data"):
        confine(root, "/etc/passwd")


def test_connect_policy_allows_what_a_bench_needs_and_nothing_else(tmp_path):
    pol = ConnectPolicy(tmp_path)
    assert pol.check("mock://?preset=bench&seed=1") == "mock://?preset=bench&seed=1"
    assert pol.check("mock://?instance=demo-1") == "mock://?instance=demo-1"
    assert pol.check("socket://127.0.0.1:5555") == "socket://127.0.0.1:5555"
    assert pol.check("socket://localhost:5555") == "socket://localhost:5555"
    assert pol.check("socket://[::1]:5555") == "socket://[::1]:5555"
    assert pol.check("/dev/ttyUSB0") == "/dev/ttyUSB0"  # a device path (missing or not, open says which)
    # a response_table is taken from the data directory, and the URL opened names it absolutely
    opened = pol.check("mock://?preset=bench&response_table=t.csv&seed=2")
    assert opened.startswith("mock://?") and parse_qs(urlsplit(opened).query) == {
        "preset": ["bench"], "seed": ["2"], "response_table": [str((tmp_path / "t.csv").resolve())]}
    link = tmp_path / "link"
    link.symlink_to("/etc/passwd")
    for bad, why in [("mock://?response_table=/etc/passwd", "data directory"),
                     ("mock://?preset=bench&response_table=../../../etc/passwd", "data directory"),
                     ("mock://?response_table=a.csv&response_table=/etc/passwd", "2 times"),
                     ("mock://#?response_table=/etc/passwd", "fragment"),
                     ("socket://10.1.2.3:5555", "this machine only"),
                     ("socket://evil.example:80", "this machine only"),
                     ("rfc2217://10.1.2.3:5555", "not rfc2217://"),
                     ("loop://", "not loop://"),
                     ("spy://127.0.0.1:1", "not spy://"),
                     (str(link), "outside /dev/"),
                     ("/etc/passwd", "outside /dev/"),
                     ("ttyUSB0", "device path")]:
        with pytest.raises(Refused, match=re.escape(why)):
            pol.check(bad)
    assert ConnectPolicy(tmp_path, allow_remote_socket=True).check("socket://10.1.2.3:5555") == "socket://10.1.2.3:5555"
    pol.trust("socket://10.1.2.3:5555")  # the port given on the command line
    assert pol.check("socket://10.1.2.3:5555") == "socket://10.1.2.3:5555"


def test_a_connect_url_cannot_read_a_file(tmp_path):
    """mock://?response_table=/etc/passwd quoted the file's first line in its error; now: refused, and a bad
    table inside the data directory is named without its contents (the details go to the terminal only)."""
    s = Session(data_dir=tmp_path / "data")
    logged: list[str] = []
    s.console = logged.append
    seen: list[str] = []
    s.on(lambda ev, d: seen.append(d.get("text", "")) if ev == "message" else None)
    outside = tmp_path / "secret.csv"
    outside.write_text(SECRET + "\n")
    for url in (f"mock://?preset=bench&response_table={outside}", "mock://?response_table=/etc/passwd"):
        msg = s.connect(url)
        assert msg is not None and msg.startswith("Connect refused:") and "data directory" in msg
        assert "root:" not in msg and not s.busy
    inside = tmp_path / "data" / "table.csv"
    inside.write_text(SECRET + "\n1,2,3\n")
    assert s.connect("mock://?preset=bench&response_table=table.csv&time_scale=0") is None  # allowed: it's inside
    assert s.wait(10) and s.module is None and s.last_status == "connect: error"
    assert seen and "table.csv" in seen[-1] and "not a valid response table" in seen[-1]
    assert not any("root:" in m for m in seen)  # the page never sees the file's contents...
    assert any("root:" in line for line in logged)  # ...the operator's terminal gets the details
    s.close()


@pytest.fixture(scope="module")
def fitted_model():
    """A model fitted by a Session on an in-process mock (the same path the dashboard's Fit takes)."""
    from seres_hil.ui.mockpanel import _registry, build_mock

    dev = build_mock("bench", (0.0, 0.0), seed=3, time_scale=0.0)
    register, unregister, _ = _registry()
    url = register(f"test-sec-{os.getpid()}", dev)
    s = Session(auto_prompts=True)
    try:
        s.run_sync(lambda: s.connect(url))
        s.run_sync(lambda: s.calibrate(["yaw", "pitch"], step_deg=4.0, samples=2))
        assert s.model is not None
        yield s.model
    finally:
        s.close()
        unregister(f"test-sec-{os.getpid()}")
        dev.stop()


def test_save_model_stays_inside_and_never_overwrites(tmp_path, fitted_model):
    data = tmp_path / "data"
    s = Session(data_dir=data)
    s.model = fitted_model
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me\n")
    for bad in (str(victim), "../victim.txt", str(tmp_path / "newdir" / "m.json")):
        msg = s.save_model(bad)
        assert msg.startswith("Could not save:") and "data directory" in msg
    assert victim.read_text() == "keep me\n" and not (tmp_path / "newdir").exists()
    first = s.save_model("model.json")
    assert first == f"Saved the model to {(data / 'model.json').resolve()}"
    before = (data / "model.json").read_bytes()
    (data / "model.json").write_text("the operator's edited model\n")
    second = s.save_model("model.json")
    assert "model-2.json" in second and "model.json exists and was left as it is" in second
    assert (data / "model.json").read_text() == "the operator's edited model\n"
    assert (data / "model-2.json").read_bytes() == before
    assert "model-3.json" in s.save_model(str(data / "model.json"))
    assert sorted(p.name for p in data.iterdir()) == ["model-2.json", "model-3.json", "model.json"]  # no temp left


def test_load_model_from_the_page_is_confined_and_does_not_quote(tmp_path, fitted_model):
    data = tmp_path / "data"
    s = Session(data_dir=data)
    logged: list[str] = []
    s.console = logged.append
    (tmp_path / "outside.json").write_text("{}")
    msg = s.load_model(str(tmp_path / "outside.json"))
    assert msg.startswith("Could not load:") and "data directory" in msg and s.model is None
    (data / "bad.json").write_text(json.dumps({"kind": SECRET}))
    msg = s.load_model("bad.json")
    assert msg.startswith("Could not load") and "root:" not in msg and s.model is None
    assert any("root:" in line for line in logged)
    s.model = fitted_model
    assert s.save_model("good.json").startswith("Saved")
    s.model = None
    assert s.load_model("good.json") == f"Loaded the model from {(data / 'good.json').resolve()}"
    assert s.model is not None


def test_origins_follow_the_bind_address():
    from seres_hil.ui.security import Guard

    assert Guard("127.0.0.1").origins(8080, "evil.example:8080") == {
        "http://127.0.0.1:8080", "http://localhost:8080", "http://[::1]:8080"}  # Host is not trusted here
    assert Guard("192.168.1.5").origins(8080, None) == {"http://192.168.1.5:8080"}
    assert Guard("::1").origins(81, None) == {"http://127.0.0.1:81", "http://localhost:81", "http://[::1]:81"}
    wild = Guard("0.0.0.0")  # all addresses: the page's own Host, and loopback
    assert "http://192.168.1.5:8080" in wild.origins(8080, "192.168.1.5:8080")
    assert "http://[fe80::1]:8080" in wild.origins(8080, "[fe80::1]:8080")
    assert "http://evil.example:8080" not in wild.origins(8080, "192.168.1.5:8080")
    assert "http://127.0.0.1" in Guard("127.0.0.1").origins(80, None)  # a browser omits the default port
    g = Guard("127.0.0.1")
    assert g.token_ok(g.token) and not g.token_ok(g.token[:-1]) and not g.token_ok("") and not g.token_ok(None)
    assert Guard("127.0.0.1").token != g.token and len(g.token) == 32


# -------------------------------------------------------------------------------------- a live server
def _start(cmd: list[str], cwd: Path) -> tuple[subprocess.Popen, dict]:
    proc = subprocess.Popen([sys.executable, "-m", "seres_hil", *cmd], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if not line:
        proc.kill()
        raise RuntimeError(f"printed nothing: {proc.stderr.read()}")
    return proc, json.loads(line)


def _stop(proc: subprocess.Popen) -> tuple[str, str]:
    proc.terminate()
    try:
        return proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.communicate()


@pytest.fixture(scope="module")
def live_ui(tmp_path_factory):
    cwd = tmp_path_factory.mktemp("ui-sec")
    proc, info = _start(["ui", "--http-port", "0", "--json", "--data-dir", str(cwd / "data")], cwd)
    yield info["url"], proc
    _stop(proc)


def _wrong(token: str) -> str:
    """The token with its last character changed (a random token may already end in "x")."""
    return token[:-1] + ("y" if token[-1] == "x" else "x")


def _parts(url: str) -> tuple[str, int, str]:
    u = urlsplit(url)
    token = dict(q.split("=", 1) for q in u.query.split("&"))["token"]
    return u.hostname, u.port, token


def _ws(port: int, origin: str | None, cookie: str | None = None, path: str = "/"):
    """Open a raw websocket to the dashboard as viser's client does; returns the connection or raises."""
    import viser
    from websockets.sync.client import connect

    headers = {"Cookie": cookie} if cookie else None
    return connect(f"ws://127.0.0.1:{port}{path}", origin=origin, additional_headers=headers,
                   subprotocols=[f"viser-v{viser.__version__}"], open_timeout=10)


def _refused(port: int, origin: str | None, cookie: str | None = None, path: str = "/") -> bool:
    from websockets.exceptions import InvalidStatus

    try:
        conn = _ws(port, origin, cookie, path)
    except InvalidStatus as e:
        assert e.response.status_code == 403
        return True
    conn.close()
    return False


def test_raw_websocket_needs_the_served_origin_and_the_token(live_ui):
    url, _ = live_ui
    host, port, token = _parts(url)
    good_origin, cookie = f"http://127.0.0.1:{port}", f"seres-hil-token-{port}={token}"
    assert _refused(port, None)  # a raw client: no Origin, no token
    assert _refused(port, good_origin)  # the right Origin alone
    assert _refused(port, "http://evil.example", cookie)  # a foreign page, even with the cookie
    assert _refused(port, f"http://127.0.0.1:{port + 1}", cookie)  # another port of this host
    assert _refused(port, good_origin, f"seres-hil-token-{port}={_wrong(token)}")  # a wrong token
    assert _refused(port, good_origin, f"seres-hil-token-{port + 1}={token}")  # another dashboard's cookie
    for origin in (good_origin, f"http://localhost:{port}"):
        with _ws(port, origin, cookie) as conn:  # accepted: the viser client state arrives
            assert isinstance(conn.recv(timeout=10), bytes)
    with _ws(port, good_origin, path=f"/?token={token}") as conn:  # a raw client may pass it in the URL
        assert isinstance(conn.recv(timeout=10), bytes)


def test_the_printed_url_sets_the_cookie_and_a_bare_url_is_refused(live_ui):
    url, _ = live_ui
    _, port, token = _parts(url)

    class NoRedirect(urllib.request.HTTPRedirectHandler):
        def redirect_request(self, *a, **k):
            return None

    opener = urllib.request.build_opener(NoRedirect)
    with pytest.raises(urllib.error.HTTPError) as e:
        opener.open(url, timeout=10)
    assert e.value.code == 303 and e.value.headers["Location"] == "/"
    cookie = e.value.headers["Set-Cookie"]
    assert cookie.startswith(f"seres-hil-token-{port}={token};") and "HttpOnly" in cookie \
        and "SameSite=Strict" in cookie
    for bare, code in ((url.split("?")[0], 401), (url[:-1] + _wrong(token)[-1], 403)):
        with pytest.raises(urllib.error.HTTPError) as e:
            opener.open(bare, timeout=10)
        assert e.value.code == code and b"?token=" in e.value.read()
    req = urllib.request.Request(url.split("?")[0], headers={"Cookie": f"seres-hil-token-{port}={token}"})
    with opener.open(req, timeout=10) as r:  # with the cookie: viser's page
        assert r.status == 200 and b"<html" in r.read().lower()


@pytest.mark.parametrize("cmd", [["ui"], ["demo", "--seed", "3"]])
def test_only_the_url_with_the_token_is_printed(tmp_path, cmd):
    proc, info = _start([*cmd, "--http-port", "0", "--json"], tmp_path)
    time.sleep(0.5)
    out, err = _stop(proc)
    assert re.fullmatch(r"http://127\.0\.0\.1:\d+/\?token=[\w-]{32}", info["url"])
    urls = re.findall(r"(?:https?|wss?)://\S+", out + err)
    assert all("?token=" in u for u in urls), urls  # viser's banner (a bare URL) is not printed


# ------------------------------------------------------------------------------------------ the browser
@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).exists():
        pytest.skip(f"Debian chromium is not installed at {CHROMIUM}; the browser tests never download one")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install -e .[test])")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
        yield b
        b.close()


OPEN_WS = """port => new Promise(resolve => {
  const ws = new WebSocket(`ws://127.0.0.1:${port}/`, [`viser-v${VISER_VERSION}`]);
  ws.onopen = () => { resolve("open"); ws.close(); };
  ws.onerror = () => resolve("error");
  ws.onclose = e => resolve(`closed ${e.code}`);
  setTimeout(() => resolve("timeout"), 10000);
})"""


@contextlib.contextmanager
def foreign_site():
    """A second local HTTP server on another port: the page of some other site the operator has open."""

    class Quiet(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            body = b"<!doctype html><title>some other site</title><p>hello</p>"
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *a):
            pass

    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Quiet)
    t = threading.Thread(target=srv.serve_forever, daemon=True)
    t.start()
    try:
        yield srv.server_address[1]
    finally:
        srv.shutdown()
        srv.server_close()


@pytest.mark.browser
def test_printed_url_opens_with_one_click_and_a_bare_one_does_not(live_ui, browser):
    url, _ = live_ui
    ctx = browser.new_context()
    page = ctx.new_page()
    page.goto(url)
    page.get_by_text("Connected", exact=True).first.wait_for(timeout=20000)
    assert "token" not in page.url  # the redirect dropped it from the address bar (and the history)
    page.reload()  # the cookie keeps this browser in
    page.get_by_text("Connected", exact=True).first.wait_for(timeout=20000)
    ctx.close()
    other = browser.new_context()  # a browser that never had the URL
    page = other.new_page()
    page.goto(url.split("?")[0])
    page.get_by_text("needs its token", exact=False).wait_for(timeout=10000)
    assert page.get_by_text("Connected", exact=True).count() == 0
    other.close()


@pytest.mark.browser
def test_a_foreign_page_cannot_open_the_dashboards_websocket(live_ui, browser):
    import viser

    url, proc = live_ui
    _, port, _ = _parts(url)
    js = OPEN_WS.replace("${VISER_VERSION}", viser.__version__)
    ctx = browser.new_context()
    dash = ctx.new_page()
    dash.goto(url)  # the operator's own tab: the cookie is set in this browser
    dash.get_by_text("Connected", exact=True).first.wait_for(timeout=20000)
    assert dash.evaluate(js, port) == "open"  # control: the dashboard's own page may open the socket
    with foreign_site() as other:
        for site in (f"http://127.0.0.1:{other}/", f"http://evil.example:{other}/"):
            page = ctx.new_page()
            page.goto(site)
            assert page.get_by_text("hello").is_visible()
            assert page.evaluate(js, port) != "open", f"a page from {site} opened the dashboard's websocket"
            page.close()
        # viser's own client served from the dashboard's port under another name (DNS rebinding): no page
        page = ctx.new_page()
        page.goto(f"http://evil.example:{port}/")
        page.get_by_text("needs its token", exact=False).wait_for(timeout=10000)
        page.close()
    assert dash.get_by_text("Connected", exact=True).first.is_visible()  # the operator's page is unaffected
    ctx.close()
