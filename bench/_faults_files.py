"""Issue 17 item 3, measured: the CLI refuses to write over users' files, and leaves the inputs unchanged.

``measure()`` runs the real ``seres-hil`` command line (subprocesses) on sweep files made on the mock in a
temporary directory, tries each overwrite of the issue, and checks that each is refused (exit 2, one line
on stderr) and that no file in the directory changed. ``bench/faults.py`` reports the result under
``overwrite_refusals``; run alone: ``python bench/_faults_files.py``.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MOCK = "mock://?preset=ideal&seed=1&time_scale=0"

#: (name, argv after ``seres-hil``); file names are relative to the temporary directory
CASES: list[tuple[str, list[str]]] = [
    ("export onto another data file", ["export", "yaw.jsonl", "-o", "pitch.jsonl"]),
    ("export onto its input, --force", ["export", "yaw.jsonl", "-o", "yaw.jsonl", "--force"]),
    ("calibrate -o an input", ["calibrate", "yaw.jsonl", "pitch.jsonl", "-o", "yaw.jsonl"]),
    ("calibrate -o an input, --force", ["calibrate", "yaw.jsonl", "pitch.jsonl", "-o", "yaw.jsonl", "--force"]),
    ("calibrate --report an input", ["calibrate", "yaw.jsonl", "pitch.jsonl", "-o", "new.json", "--report",
                                     "pitch.jsonl"]),
    ("calibrate -o x --report x", ["calibrate", "yaw.jsonl", "pitch.jsonl", "-o", "x.out", "--report", "x.out"]),
    ("calibrate -o an existing model", ["calibrate", "yaw.jsonl", "pitch.jsonl", "-o", "model.json"]),
    ("sweep --csv onto an existing CSV", ["sweep", "--port", MOCK, "--axis", "yaw", "--step", "5", "--out",
                                          "yaw2.jsonl", "--csv", "--no-progress"]),  # yaw2.csv exists
    ("--capture onto a data file", ["hello", "--port", MOCK, "--capture", "pitch.jsonl"]),
    ("--capture onto a model file", ["sweep", "--port", MOCK, "--axis", "yaw", "--step", "5", "--out",
                                     "yaw3.jsonl", "--capture", "model.json", "--no-progress"]),
]


def _cli(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "seres_hil", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=300, env=_env())


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("SERES_PORT", "SERES_BAUD")}
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _hashes(d: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.iterdir()) if p.is_file()}


def _prepare(d: Path) -> None:
    for axis in ("yaw", "pitch"):
        r = _cli(["sweep", "--port", MOCK, "--axis", axis, "--step", "5", "--out", f"{axis}.jsonl",
                  "--no-progress"], d)
        if r.returncode != 0:
            raise RuntimeError(f"sweep {axis} failed: {r.stderr.strip()}")
    r = _cli(["calibrate", "yaw.jsonl", "pitch.jsonl", "-o", "model.json"], d)
    if r.returncode != 0:
        raise RuntimeError(f"calibrate failed: {r.stderr.strip()}")
    (d / "yaw2.csv").write_text("# a spreadsheet the user keeps\nindex,note\n0,keep me\n")


def measure() -> dict:
    """Run every case of ``CASES``; returns ``{"overwrite_refusals": {"cases", "refused", "inputs_unchanged",
    "details"}}``. A case counts as refused when it exits 2 with one line on stderr."""
    details = []
    with tempfile.TemporaryDirectory(prefix="seres-faults-files-") as tmp:
        d = Path(tmp)
        _prepare(d)
        before = _hashes(d)
        for name, args in CASES:
            r = _cli(args, d)
            lines = r.stderr.strip().splitlines()
            refused = r.returncode == 2 and len(lines) == 1
            details.append({"case": name, "refused": refused, "exit": r.returncode,
                            "message": lines[-1] if lines else ""})
        after = _hashes(d)
    unchanged = before == after  # nothing changed, and nothing new was left behind (no temporary files)
    return {"overwrite_refusals": {"cases": len(CASES), "refused": sum(x["refused"] for x in details),
                                   "inputs_unchanged": unchanged, "details": details}}


if __name__ == "__main__":
    res = measure()
    if "--json" in sys.argv:
        print(json.dumps(res))
    else:
        o = res["overwrite_refusals"]
        for x in o["details"]:
            print(f"{'refused' if x['refused'] else 'NOT REFUSED':12s} {x['case']:36s} {x['message']}")
        print(f"overwrite_refusals: {o['refused']}/{o['cases']} refused, inputs unchanged: {o['inputs_unchanged']}")
