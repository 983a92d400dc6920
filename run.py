#!/usr/bin/env python3
"""The two Quick-start commands, needing nothing but Python 3.11 and pip.

    python3 run.py demo [ARGS...]   # set up .venv, then `seres-hil demo ARGS` on the mock device
    python3 run.py test [PYTEST ARGS...]   # set up .venv with the test extra and system packages, run
                                           # ruff (lint, format check) and mypy, then pytest

`.ci/run` calls `python3 run.py test`. System packages (Debian: chromium for the browser tests; gcc-avr,
avr-libc, simavr, libsimavr-dev for the firmware tests) are installed with apt-get when missing and the
user is root; otherwise their tests report the missing package and skip.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
PY = VENV / "bin" / "python"
PACKAGES = ("protocol", "mock_device", "calibration", "seres_hil")  # what the lint and type gate covers
DEBIAN_PACKAGES = {
    # binary or file that proves it is there -> Debian package
    "/usr/bin/chromium": "chromium",
    "/usr/bin/avr-gcc": "gcc-avr",
    "/usr/lib/avr/include/avr/io.h": "avr-libc",
    "/usr/bin/avr-objcopy": "binutils-avr",
    "/usr/bin/simavr": "simavr",
    "/usr/include/simavr/sim_avr.h": "libsimavr-dev",
    "/usr/include/libelf.h": "libelf-dev",
    "/usr/bin/pkg-config": "pkg-config",
    "/usr/bin/make": "make",
}


def sh(*cmd: str, **kw) -> None:
    print("+", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True, **kw)


def ensure_venv(extra: str | None) -> None:
    if not PY.exists():
        try:
            sh(sys.executable, "-m", "venv", str(VENV))
        except subprocess.CalledProcessError:
            shutil.rmtree(VENV, ignore_errors=True)
            sh(sys.executable, "-m", "pip", "install", "--user", "--quiet", "virtualenv")
            sh(sys.executable, "-m", "virtualenv", str(VENV))
    stamp = VENV / f".installed-{extra or 'base'}"
    pyproject = ROOT / "pyproject.toml"
    if not stamp.exists() or stamp.stat().st_mtime < pyproject.stat().st_mtime:
        spec = f".[{extra}]" if extra else "."
        print(f"installing seres-hil{' and its test tools' if extra else ''} into .venv "
              "(numpy, scipy, viser, ...; once, then only when pyproject.toml changes)", flush=True)
        t0 = time.monotonic()
        if not install_with_uv(spec):
            sh(str(PY), "-m", "pip", "install", "--quiet", "--disable-pip-version-check", "--progress-bar", "off",
               "-e", spec, cwd=ROOT)
        print(f"installed in {time.monotonic() - t0:.0f} s", flush=True)
        stamp.touch()


def install_with_uv(spec: str) -> bool:
    """Install with uv (parallel downloads: several times faster than pip on a fresh machine) when it can
    be had from the package index; False to fall back to pip."""
    uv = VENV / "bin" / "uv"
    try:
        if not uv.exists():
            sh(str(PY), "-m", "pip", "install", "--quiet", "--disable-pip-version-check", "--progress-bar", "off", "uv")
        sh(str(uv), "pip", "install", "--quiet", "--python", str(PY), "-e", spec, cwd=ROOT)
        return True
    except (subprocess.CalledProcessError, OSError) as e:
        print(f"uv unavailable ({e}); installing with pip", flush=True)
        return False


def ensure_debian_packages() -> None:
    missing = sorted({pkg for path, pkg in DEBIAN_PACKAGES.items() if not Path(path).exists()})
    if not missing:
        return
    if os.geteuid() != 0 or not shutil.which("apt-get"):
        print(f"note: missing system packages {' '.join(missing)}; their tests will skip "
              "(install them with apt-get as root)", flush=True)
        return
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    sh("apt-get", "update", "-qq", env=env)
    sh("apt-get", "install", "-y", "-qq", "--no-install-recommends", *missing, env=env)


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in ("demo", "test"):
        print(__doc__)
        return 2
    what, rest = argv[0], argv[1:]
    if what == "demo":
        ensure_venv(None)
        return subprocess.call([str(VENV / "bin" / "seres-hil"), "demo", *rest], cwd=ROOT)
    ensure_debian_packages()
    ensure_venv("test")
    # the lint and type gate first (configured in pyproject.toml), so that pytest's summary stays the last line
    for gate in (["ruff", "check", *PACKAGES], ["ruff", "format", "--check", *PACKAGES], ["mypy"]):
        print("+", " ".join(gate), flush=True)
        rc = subprocess.call([str(VENV / "bin" / gate[0]), *gate[1:]], cwd=ROOT)
        if rc != 0:
            print(f"{gate[0]} found problems (see above): fix them, then run the tests again", flush=True)
            return rc
    rc = subprocess.call([str(PY), "-m", "pytest", *rest], cwd=ROOT)
    if rc == 5:
        print("pytest collected no tests: that is a failure", flush=True)
    return rc


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
