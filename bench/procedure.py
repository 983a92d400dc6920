"""Procedure and catalog speed: ``python bench/procedure.py [--json] [--repeats N]``.

* ``procedure_mock_s``: ``seres-hil procedure run`` on ``mock://?preset=bench&seed=1&time_scale=0`` with the
  raster, 3 verification trials and ``--yes``, as a subprocess (interpreter start to exit). Target ≤ 10 s.
* ``runs_list_10k_s``: ``seres-hil runs list`` over a catalog of 10⁴ runs, as a subprocess. Target ≤ 0.5 s.
  ``cli_startup_s`` (``seres-hil --version``) is most of it; ``runs_list_10k_inproc_s`` is the command's own
  work (query and print), in this process.
* ``reindex_1k_s``: ``seres-hil runs reindex`` of 10³ records (copies of the procedure's real record, new
  ids), as a subprocess. Target ≤ 5 s.

* ``ui_runs_tab_1k_s``: from clicking the dashboard's Runs tab to 10³ rows shown, in headless chromium
  (None without chromium/playwright). Target ≤ 2 s.

Each figure is the median of
``--repeats`` runs (default 3; the procedure once unless asked); every run is listed.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from seres_hil.catalog import Catalog  # noqa: E402

TARGETS = {"procedure_mock_s": 10.0, "runs_list_10k_s": 0.5, "reindex_1k_s": 5.0}
PORT = "mock://?preset=bench&seed=1&time_scale=0"


def timed(args: list[str]) -> tuple[float, subprocess.CompletedProcess]:
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "seres_hil", *args], capture_output=True, text=True, cwd=ROOT,
                       stdin=subprocess.DEVNULL)
    return time.perf_counter() - t0, r


def clone_records(rec: dict, ddir: Path, n: int, write_files: bool) -> None:
    """``n`` copies of ``rec`` with new ids and start times: as record files, or straight into the catalog."""
    recs = []
    for i in range(n):
        r = dict(rec, id=f"20250101T{i // 3600 % 24:02d}{i // 60 % 60:02d}{i % 60:02d}Z-procedure-{i:06x}",
                 started=f"2025-01-01T00:00:00.{i % 1000:03d}+00:00", outcome=("PASS", "FAIL", "MARGINAL")[i % 3])
        r["module"] = dict(rec["module"], id=i % 17)
        recs.append(r)
    if write_files:
        (ddir / "records").mkdir(parents=True, exist_ok=True)
        for r in recs:
            (ddir / "records" / f"{r['id']}.json").write_text(json.dumps(r, indent=1))
        return
    with Catalog(ddir) as cat, cat.db:
        for r in recs:
            cat._insert(r, ddir / "records" / f"{r['id']}.json")


def ui_runs_tab(ddir: Path) -> tuple[float, float] | None:
    """Seconds from clicking the dashboard's Runs tab to its table showing 10³ rows (headless chromium),
    and to the View tab (the page's baseline), or None when chromium or playwright is missing. The table is filled from the catalog when the page is
    built and on every Refresh, so this is the page's part; the query is in ``runs_list_10k_inproc_s``."""
    chromium = "/usr/bin/chromium"
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        return None
    if not Path(chromium).exists():
        return None
    flags = ["--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
    proc = subprocess.Popen([sys.executable, "-m", "seres_hil", "ui", "--port", PORT, "--http-port", "0", "--json",
                             "--data-dir", str(ddir)], cwd=ddir, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            text=True)
    try:
        url = json.loads(proc.stdout.readline())["url"]  # type: ignore[union-attr]
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=chromium, args=flags)
            page = b.new_page(viewport={"width": 1280, "height": 800})
            page.goto(url)
            page.get_by_text("Connected", exact=True).first.wait_for(timeout=30000)
            from ui import DRAWN_JS  # bench/ui.py: the workspace is drawn (the page has settled)

            page.wait_for_function(DRAWN_JS, polling=50, timeout=60000)
            t0 = time.perf_counter()  # the baseline: switching to a tab of three dropdowns
            page.get_by_text("View", exact=True).first.click()
            page.get_by_text("Heat-map scale").first.wait_for(state="visible", timeout=30000)
            baseline = time.perf_counter() - t0
            t0 = time.perf_counter()
            page.get_by_text("Runs", exact=True).first.click()
            page.locator("#seres-runs[data-rows='1000'] tr:nth-child(1000)").wait_for(state="visible", timeout=30000)
            t_tab = time.perf_counter() - t0
            b.close()
        return t_tab, baseline
    finally:
        proc.terminate()
        proc.wait(10)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--repeats", type=int, default=3, help="runs of the catalog commands (median reported)")
    ap.add_argument("--procedure-repeats", type=int, default=1, help="runs of the whole procedure")
    a = ap.parse_args()
    res: dict = {}
    runs: dict[str, list[float]] = {k: [] for k in TARGETS}
    with tempfile.TemporaryDirectory() as d:
        base = Path(d)
        rec = None
        for i in range(a.procedure_repeats):
            dd = base / f"proc{i}"
            t, r = timed(["procedure", "run", "--port", PORT, "--yes", "--operator", "bench", "--station", "bench",
                          "--data-dir", str(dd), "--json"])
            if r.returncode != 0:
                print(f"procedure run failed ({r.returncode}): {r.stderr[-500:]}", file=sys.stderr)
                return 2
            rec = json.loads(r.stdout)
            runs["procedure_mock_s"].append(t)
        assert rec is not None
        big = base / "list10k"
        clone_records(rec, big, 10_000, write_files=False)
        for _ in range(a.repeats):
            t, r = timed(["runs", "list", "--data-dir", str(big)])
            assert r.returncode == 0 and r.stdout.count("\n") == 10_002, r.stderr
            runs["runs_list_10k_s"].append(t)
        import contextlib
        import io

        from seres_hil.runs import main as runs_main

        with contextlib.redirect_stdout(io.StringIO()):
            t0 = time.perf_counter()
            runs_main(["list", "--data-dir", str(big)])
            res["runs_list_10k_inproc_s"] = round(time.perf_counter() - t0, 3)  # the command's own work
        t_json, _ = timed(["runs", "list", "--data-dir", str(big), "--json"])
        res["runs_list_10k_json_s"] = round(t_json, 3)
        t_mod, _ = timed(["runs", "list", "--data-dir", str(big), "--module", "3", "--outcome", "FAIL"])
        res["runs_list_10k_filtered_s"] = round(t_mod, 3)
        t_py, _ = timed(["--version"])
        res["cli_startup_s"] = round(t_py, 3)
        rx = base / "reindex1k"
        clone_records(rec, rx, 1_000, write_files=True)
        for _ in range(a.repeats):
            t, r = timed(["runs", "reindex", "--data-dir", str(rx)])
            assert r.returncode == 0 and "indexed 1000 records" in r.stdout, r.stdout + r.stderr
            runs["reindex_1k_s"].append(t)
    for k, target in TARGETS.items():
        med = statistics.median(runs[k])
        res[k] = round(med, 3)
        res[f"{k}_target"] = target
        res[f"{k}_met"] = med <= target
        res[f"{k}_runs"] = [round(v, 3) for v in runs[k]]
    with tempfile.TemporaryDirectory() as d:
        ui_dir = Path(d)
        clone_records(rec, ui_dir, 1_000, write_files=False)
        tt = ui_runs_tab(ui_dir)
    t = None if tt is None else tt[0]
    res["ui_runs_tab_1k_s"] = None if t is None else round(t, 3)
    res["ui_tab_switch_baseline_s"] = None if tt is None else round(tt[1], 3)
    res["ui_runs_tab_1k_s_target"] = 2.0
    res["ui_runs_tab_1k_s_met"] = None if t is None else t <= 2.0
    print(json.dumps(res) if a.json else "\n".join(f"{k:28s} {v}" for k, v in res.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
