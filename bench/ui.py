"""Dashboard benchmark: belief-map updates applied in a headless browser, and time to first paint.

    python bench/ui.py [--json] [--runs 3] [--seconds 5]

Needs Debian's chromium at /usr/bin/chromium (Playwright drives it; no browser download). It renders WebGL
in software (SwiftShader) here, so frame times are a pessimistic bound for a desktop with a GPU.

* ``first_paint_s`` (target ≤ 3 s): median over ``--runs`` of the time from starting the process
  ``seres-hil ui --port mock://... --http-port 0`` to the first browser frame in which the workspace is
  drawn — a browser is already running (as a user's would be); the page is opened as soon as the process
  prints its URL, and the WebGL canvas is read back in the page (``preserveDrawingBuffer``) every 50 ms
  until at least 10 % of the view is the (opaque, dark) heat map. ``url_s`` and ``connected_s`` are the steps on the
  way (URL printed, viser's "Connected").
* ``belief_updates_per_s`` (target ≥ 20 /s sustained, no growing backlog): the dashboard (in this process)
  pushes belief-map updates (576 cells × 16 points of colour, plus the update's sequence number in the same
  viser message window) to one connected headless page. A MutationObserver in the page timestamps every
  sequence number the page *applies* (the DOM shows it; the colours travel in the same window and are drawn
  on the next frame — the last frame is checked for the last update's colours). Offered at ``--rate`` (30 /s)
  for ``--seconds``: the applied rate, the lag (applied − pushed, clock offset taken from a round trip) at
  the start and the end of the run — a growing backlog shows as a growing lag or a falling applied count.
  Then flat out (as fast as Python can push): ``max_applied_per_s`` and ``max_pushed_per_s``; viser
  replaces a not-yet-sent update by a newer one, so flat out the page skips updates instead of queueing.
  ``no_webgl_control_applied_per_s``: the sequence number alone at ``--rate``, no map change — the same path
  (server, websocket, message handling, DOM) without a WebGL redraw; when it keeps up and the map does not,
  the software renderer's frame time is the limit.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
MOCK_URL = "mock://?preset=bench&source=17,17&seed=1&time_scale=0"

DRAWN_JS = """() => {
  const c = Array.from(document.querySelectorAll('canvas')).find(c => c.width > 0);  // the WebGL view
  if (!c) return false;
  const w = 96, h = 60, o = document.createElement('canvas');
  o.width = w; o.height = h;
  const g = o.getContext('2d');
  g.drawImage(c, 0, 0, c.width * 0.66, c.height, 0, 0, w, h);
  const d = g.getImageData(0, 0, w, h).data;
  let dark = 0;
  for (let i = 0; i < d.length; i += 4) if (d[i + 3] > 200 && d[i] + d[i + 1] + d[i + 2] < 240) dark++;
  return dark / (w * h) > 0.10;
}"""

RED_JS = """() => {
  const c = Array.from(document.querySelectorAll('canvas')).find(c => c.width > 0);
  const o = document.createElement('canvas');
  o.width = 96; o.height = 60;
  const g = o.getContext('2d');
  g.drawImage(c, 0, 0, c.width * 0.66, c.height, 0, 0, 96, 60);
  const d = g.getImageData(0, 0, 96, 60).data;
  let r = 0;
  for (let i = 0; i < d.length; i += 4) if (d[i + 3] > 200 && d[i] > 200 && d[i + 1] < 60 && d[i + 2] < 60) r++;
  return r / (96 * 60);
}"""

OBSERVER_JS = """() => {
  window.__applied = [];
  let last = -1;
  const check = () => {
    const e = document.querySelector('#seres-belief-seq');
    if (!e) return;
    const s = parseInt(e.dataset.seq);
    if (s !== last) { last = s; window.__applied.push([s, performance.now()]); }
  };
  new MutationObserver(check).observe(document.body, {subtree: true, childList: true, characterData: true,
                                                      attributes: true});
  check();
}"""


def first_paint(browser, runs: int) -> dict:
    out = []
    for i in range(runs):
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        t0 = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-m", "seres_hil", "ui", "--port", MOCK_URL, "--http-port", "0",
                                 "--json", "--data-dir", ""], cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True)
        try:
            url = json.loads(proc.stdout.readline())["url"]
            t_url = time.perf_counter() - t0
            page.goto(url)
            page.get_by_text("Connected", exact=True).first.wait_for(timeout=30000)
            t_conn = time.perf_counter() - t0
            page.wait_for_function(DRAWN_JS, polling=50, timeout=30000)
            t_drawn = time.perf_counter() - t0
            out.append((t_url, t_conn, t_drawn))
        finally:
            page.close()
            proc.terminate()
            proc.wait(10)
    med = [statistics.median(v) for v in zip(*out)]
    return {"first_paint_s": round(med[2], 3), "url_s": round(med[0], 3), "connected_s": round(med[1], 3),
            "first_paint_runs_s": [round(r[2], 3) for r in out]}


def belief_updates(browser, seconds: float, rate: float, viewport: tuple[int, int] = (1280, 800)) -> dict:
    import viser

    from seres_hil.grid import Grid
    from seres_hil.ui import geometry as geo
    from seres_hil.ui.dashboard import Dashboard
    from seres_hil.ui.session import Session

    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    dash = Dashboard(server, Session())
    page = browser.new_page(viewport={"width": viewport[0], "height": viewport[1]})
    try:
        page.goto(f"http://127.0.0.1:{server.get_port()}/")
        page.get_by_text("Connected", exact=True).first.wait_for(timeout=30000)
        page.wait_for_function(DRAWN_JS, polling=50, timeout=30000)
        time.sleep(1.0)
        page.evaluate(OBSERVER_JS)
        # clock offset: browser performance.now() (ms) -> our perf_counter (s), from a round trip
        offs = []
        for _ in range(5):
            a = time.perf_counter()
            pn = page.evaluate("performance.now()")
            b = time.perf_counter()
            offs.append(((a + b) / 2 - pn / 1000.0, b - a))
        offset = min(offs, key=lambda t: t[1])[0]
        g = Grid()
        yy, pp = g.yaw_deg, g.pitch_deg
        pushed: dict[int, float] = {}

        def push(k: int) -> None:
            cy, cp = 30 * np.sin(k / 7.0), 30 * np.cos(k / 11.0)  # a moving peak: every map differs
            belief = np.exp(-((yy - cy) ** 2 + (pp - cp) ** 2) / 200.0)
            colors = geo.colormap(geo.belief_display(belief, True, "log")).reshape(-1, 3)
            t = time.perf_counter()
            seq = dash.show_colors(colors, f"bench {k}")
            pushed[seq] = t

        # 1) offered load
        n = int(seconds * rate)
        t_start = time.perf_counter()
        for k in range(n):
            target = t_start + k / rate
            while (dt := target - time.perf_counter()) > 0:
                time.sleep(min(dt, 0.005))
            push(k)
        t_end = time.perf_counter()
        time.sleep(1.0)
        applied = page.evaluate("window.__applied")
        seqs = [s for s, _ in applied if s in pushed]
        lags = [(pn / 1000.0 + offset) - pushed[s] for s, pn in applied if s in pushed]
        n_ok = len(seqs)
        q = max(len(lags) // 5, 1)
        offered = {
            "offered_per_s": round(n / (t_end - t_start), 2),
            "belief_updates_per_s": round(n_ok / (t_end - t_start), 2),
            "applied_fraction": round(n_ok / n, 3),
            "lag_ms_first_fifth_median": round(1000 * statistics.median(lags[:q]), 1) if lags else None,
            "lag_ms_last_fifth_median": round(1000 * statistics.median(lags[-q:]), 1) if lags else None,
            "lag_ms_p95": round(1000 * float(np.percentile(lags, 95)), 1) if lags else None,
        }
        # 2) flat out
        page.evaluate("window.__applied = []")
        pushed.clear()
        t_start = time.perf_counter()
        k = 0
        while time.perf_counter() - t_start < seconds:
            push(100000 + k)
            k += 1
        t_end = time.perf_counter()
        # last update: a uniform red map, checked in the final frame
        seq = dash.show_colors(np.tile(np.array([255, 0, 0], np.uint8), (g.n_cells, 1)), "bench last")
        pushed[seq] = time.perf_counter()
        page.wait_for_function(f"document.querySelector('#seres-belief-seq').dataset.seq == '{seq}'", timeout=30000)
        time.sleep(0.5)
        red = page.evaluate(RED_JS)
        applied = page.evaluate("window.__applied")
        got = [s for s, _ in applied if s in pushed]
        # 3) control: the same pipeline (server, websocket, message handling, DOM) without a WebGL redraw — the
        # sequence number alone, offered at the same rate
        page.evaluate("window.__applied = []")
        base = seq + 1
        t0 = time.perf_counter()
        for j in range(n):
            while (dt := t0 + j / rate - time.perf_counter()) > 0:
                time.sleep(min(dt, 0.005))
            dash.belief_seq_html.content = dash._seq_html(base + j, "bench control")
        t1 = time.perf_counter()
        time.sleep(1.0)
        ctrl = [s_ for s_, _ in page.evaluate("window.__applied") if s_ >= base]
        flat = {"no_webgl_control_applied_per_s": round(len(ctrl) / (t1 - t0), 2),
                "max_pushed_per_s": round(k / (t_end - t_start), 1),
                "max_applied_per_s": round(len(got) / (t_end - t_start), 1),
                "last_update_drawn_red_fraction": round(red, 3)}
        return {**offered, **flat}
    finally:
        page.close()
        dash.stop()
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--runs", type=int, default=3, help="first-paint runs (median)")
    ap.add_argument("--seconds", type=float, default=5.0, help="duration of each belief-update phase")
    ap.add_argument("--rate", type=float, default=30.0, help="offered belief updates per second")
    a = ap.parse_args()
    if not Path(CHROMIUM).exists():
        print(f"bench/ui.py: {CHROMIUM} is missing (apt-get install chromium)", file=sys.stderr)
        return 2
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        try:
            res = {**belief_updates(browser, a.seconds, a.rate), **first_paint(browser, a.runs)}
            small = belief_updates(browser, a.seconds, a.rate, (640, 400))
            keep = ("belief_updates_per_s", "lag_ms_last_fifth_median", "max_applied_per_s")
            res["small_viewport_640x400"] = {k: small[k] for k in keep}
        finally:
            browser.close()
    res["viewport"] = "1280x800"
    res["targets"] = {"belief_updates_per_s": ">= 20 with lag not growing", "first_paint_s": "<= 3"}
    res["note"] = ("headless chromium with software WebGL (SwiftShader); 'applied' = the page's DOM shows the "
                   "update's sequence number, sent in the same viser message window as its colours")
    if a.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:34s} {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
