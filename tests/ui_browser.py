"""Helpers of the dashboard's browser tests: a real ``seres-hil ui`` subprocess and Debian's chromium.

Used by tests/test_ui.py, test_ui_locate.py and test_ui_range.py. The printed ``?token=`` URL sets the
token cookie; chromium is never downloaded (the tests skip without /usr/bin/chromium or playwright).
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "test-artifacts"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


def start_ui(cwd: Path, port: str, *extra_args: str) -> tuple[subprocess.Popen, str]:
    """``seres-hil ui --port PORT EXTRA_ARGS...`` in ``cwd`` (data in ``cwd/data``) on a free HTTP port;
    returns (process, page URL: ``http://127.0.0.1:PORT/?token=...``, opening it sets the cookie)."""
    proc = subprocess.Popen([sys.executable, "-m", "seres_hil", "ui", "--port", port, "--http-port", "0",
                             "--json", "--data-dir", str(cwd / "data"), *extra_args], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if not line:
        proc.kill()
        raise RuntimeError(f"seres-hil ui printed nothing: {proc.stderr.read()}")
    return proc, json.loads(line)["url"]


def stop_ui(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()


@contextlib.contextmanager
def launch_browser() -> Iterator[Any]:
    """Debian's headless chromium through Playwright (skips the test without either); yields the browser."""
    if not Path(CHROMIUM).exists():
        pytest.skip(f"Debian chromium is not installed at {CHROMIUM} (apt-get install chromium); "
                    "the browser tests need it and never download a browser")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install -e .[test])")
    ARTIFACTS.mkdir(exist_ok=True)
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
        try:
            yield b
        finally:
            b.close()


def open_page(browser: Any, url: str, hello: bool = True) -> Any:
    """A new 1280 x 800 page of ``browser`` on ``url``, once viser's panel says "Connected" (the socket is
    up) and, with ``hello``, the page shows the module's HELLO (the mock answered)."""
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    page.goto(url)
    page.get_by_text("Connected", exact=True).first.wait_for(timeout=20000)
    if hello:
        page.get_by_text("module_id").wait_for(timeout=10000)
    return page


@contextlib.contextmanager
def browser_page(url: str) -> Iterator[Any]:
    """A chromium page on ``url``, once the page shows the module connected (the mock answered HELLO)."""
    with launch_browser() as b:
        page = open_page(b, url)
        yield page
        page.close()
