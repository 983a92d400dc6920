"""Helpers of the Range and Track browser tests: a real ``seres-hil ui`` subprocess and Debian's chromium.

As in tests/test_ui_locate.py: the printed ``?token=`` URL sets the token cookie; chromium is never
downloaded (the test skips without /usr/bin/chromium or playwright).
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


def start_ui(cwd: Path, model: Path, port: str) -> tuple[subprocess.Popen, str]:
    """``seres-hil ui --port PORT --model MODEL`` on a free HTTP port; returns (process, page URL)."""
    proc = subprocess.Popen([sys.executable, "-m", "seres_hil", "ui", "--port", port, "--http-port", "0",
                             "--json", "--data-dir", str(cwd / "data"), "--model", str(model)], cwd=cwd,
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
def browser_page(url: str) -> Iterator[Any]:
    """A chromium page on ``url``, once the page shows the module connected (the mock answered HELLO)."""
    if not Path(CHROMIUM).exists():
        pytest.skip(f"Debian chromium is not installed at {CHROMIUM} (apt-get install chromium); "
                    "the browser tests need it and never download a browser")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install -e .[test])")
    ARTIFACTS.mkdir(exist_ok=True)
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
        try:
            page = b.new_page(viewport={"width": 1280, "height": 800})
            page.goto(url)
            page.get_by_text("Connected", exact=True).first.wait_for(timeout=20000)
            page.get_by_text("module_id").wait_for(timeout=10000)
            yield page
            page.close()
        finally:
            b.close()
