"""Issue 17 items 5 (monitor) and 8, issue 13's abbreviations, issue 16's small CLI frictions.

Every bad input is one line on stderr and exit 2: never a traceback, never an out-of-memory.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
from pathlib import Path

import pytest

import protocol as p
from calibration import load_model
from calibration.model import CalibrationFileError
from seres_hil import cli, monitor
from seres_hil.link import Module
from seres_hil.plans import MAX_POINTS, SweepPlan

ROOT = Path(__file__).resolve().parent.parent
MOCK = "mock://?preset=ideal&seed=1&time_scale=0"
MEMORY_LIMIT = 1 << 30  # bytes of address space a bounded command may use


def run(capsys, *argv: str) -> tuple[int, str, str]:
    try:
        code = cli.main(list(argv))
    except SystemExit as e:
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err


def bounded(*argv: str, timeout: float = 60) -> subprocess.CompletedProcess:
    """``seres-hil ARGV`` in a subprocess limited to ``MEMORY_LIMIT`` of address space."""
    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))

    return subprocess.run([sys.executable, "-m", "seres_hil", *argv], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, preexec_fn=limit)


def one_line(code: int, err: str, *needles: str) -> None:
    assert code == 2, (code, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in lines[0], (n, lines[0])


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    for axis in ("yaw", "pitch"):
        assert cli.main(["sweep", "--port", MOCK, "--axis", axis, "--step", "5", "--out", str(d / f"{axis}.jsonl"),
                         "--no-progress"]) == 0
    assert cli.main(["calibrate", str(d / "yaw.jsonl"), str(d / "pitch.jsonl"), "-o", str(d / "model.json")]) == 0
    return d


# --- item 8: sizes -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("argv,needle", [
    (["--axis", "raster", "--cells", "200000", "--cell-deg", "0.0004"], "0.01°"),
    (["--axis", "raster", "--cells", "2000", "--cell-deg", "0.04"], "4000000 points"),
    (["--axis", "yaw", "--repeats", "100000000"], "10100000000 points"),
    (["--axis", "pitch", "--start=-1e12", "--stop", "1e12"], f"more than the {MAX_POINTS}"),
])
def test_huge_plans_are_refused_without_running_out_of_memory(argv, needle):
    r = bounded("sweep", *argv, "--dry-run", "--out", "never.jsonl")
    one_line(r.returncode, r.stderr, needle)
    assert not (ROOT / "never.jsonl").exists()


def test_plan_point_count_is_arithmetic_and_exact():
    for plan in (SweepPlan(), SweepPlan(axis="pitch", step=0.5, repeats=3, both_directions=True),
                 SweepPlan(axis="raster"), SweepPlan(axis="raster", n_cells=5, cell_deg=10, repeats=2,
                                                     both_directions=True),
                 SweepPlan(axis="yaw", start=-10, stop=10.07, step=0.03)):
        assert plan.n_points == len(list(plan.points()))
    with pytest.raises(ValueError, match="points"):
        SweepPlan(axis="raster", repeats=MAX_POINTS // 576 + 1)


def test_monitor_dev_zero_is_refused():
    r = bounded("monitor", "/dev/zero", timeout=30)
    one_line(r.returncode, r.stderr, "/dev/zero", "not a regular file")


def test_monitor_streams_a_capture_in_chunks(tmp_path, capsys, monkeypatch):
    frames = b"".join(p.encode(p.messages.HelloRequest(), seq) for seq in range(1, 40))
    cap = tmp_path / "rx.bin"
    cap.write_bytes(frames + b"\x07tail without delimiter")
    code, whole, _ = run(capsys, "monitor", str(cap), "--json")
    assert code == 0 and len(json.loads(whole)["frames"]) == 40  # 39 frames, 1 dropped tail
    monkeypatch.setattr(monitor, "CHUNK_BYTES", 7)  # frames cut across every chunk boundary
    code, chunked, _ = run(capsys, "monitor", str(cap), "--json")
    assert code == 0 and chunked == whole
    monkeypatch.setattr(monitor, "MAX_JSON_CAPTURE_BYTES", 100)
    code, _, err = run(capsys, "monitor", str(cap), "--json")
    one_line(code, err, str(cap), "too large for --json")
    code, out, _ = run(capsys, "monitor", str(cap))  # text mode streams any size
    assert code == 0 and out.count("HelloRequest") == 39


# --- item 8: tracebacks and garbage -----------------------------------------------------------------------
def test_deeply_nested_json_is_one_line(files, tmp_path, capsys):
    deep = "[" * 100_000 + "]" * 100_000
    lines = (files / "yaw.jsonl").read_text().splitlines()
    lines[2] = '{"record": "point", "x": ' + deep + "}"
    sweep = tmp_path / "deep.jsonl"
    sweep.write_text("\n".join(lines) + "\n")
    model = tmp_path / "deep.json"
    model.write_text(deep)
    one_line(*run(capsys, "calibrate", str(sweep), str(files / "pitch.jsonl"), "-o", str(tmp_path / "m.json"))[::2],
             f"{sweep}:3", "nested too deeply")
    one_line(*run(capsys, "export", str(sweep), "-o", "-")[::2], f"{sweep}:3", "nested too deeply")
    one_line(*run(capsys, "calibration", "show", str(model))[::2], str(model), "nested too deeply")
    one_line(*run(capsys, "trial", "--port", MOCK, "--model", str(model))[::2], str(model), "nested too deeply")
    one_line(*run(capsys, "trial", "--port", MOCK, "--model", str(files / "model.json"), "--plan", str(model))[::2],
             str(model), "nested too deeply")


def test_export_of_a_point_without_yaw_offset(files, tmp_path, capsys):
    lines = (files / "yaw.jsonl").read_text().splitlines()
    rec = json.loads(lines[3])
    del rec["yaw_offset"]
    lines[3] = json.dumps(rec)
    bad = tmp_path / "bad.jsonl"
    bad.write_text("\n".join(lines) + "\n")
    one_line(*run(capsys, "export", str(bad), "-o", str(tmp_path / "bad.csv"))[::2], f"{bad}:4", "yaw_offset")
    assert not (tmp_path / "bad.csv").exists()


@pytest.mark.parametrize("field,value,needle", [
    ("s0_counts", "NaN", "not a finite number"),
    ("s0_counts", "-0.5", "negative"),
    ("k_counts", "-1e-3", "negative"),
    ("k_counts", "Infinity", "not a finite number"),
    ("floor_counts", "NaN", "not a finite number"),
])
def test_model_with_nan_or_negative_noise_is_refused(files, tmp_path, capsys, field, value, needle):
    doc = json.loads((files / "model.json").read_text())
    doc["noise"][field] = "@@"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc).replace('"@@"', value))  # NaN / Infinity as JSON literals, as Python reads them
    with pytest.raises(CalibrationFileError, match=f"noise.{field}"):
        load_model(bad)
    one_line(*run(capsys, "calibration", "show", str(bad))[::2], str(bad), f"noise.{field}", needle)
    one_line(*run(capsys, "trial", "--port", MOCK, "--model", str(bad))[::2], str(bad), needle)


# --- item 5: the monitor on a live port ----------------------------------------------------------------------
def test_monitor_refuses_a_port_in_use_and_holds_it_while_listening(mock_port, capsys):
    with Module(mock_port) as mod:
        code, out, err = run(capsys, "monitor", "--port", mock_port, "--duration", "0.3")
        one_line(code, err, mock_port, "in use")
        assert out == ""
        assert mod.ping() > 0  # the host's link still works: no frame was taken from it
    proc = subprocess.Popen([sys.executable, "-m", "seres_hil", "monitor", "--port", mock_port, "--duration", "3"],
                            cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert "passive" in proc.stderr.readline()  # it says what it is, once it holds the port
        r = subprocess.run([sys.executable, "-m", "seres_hil", "hello", "--port", mock_port], cwd=ROOT,
                           capture_output=True, text=True, timeout=60)
        one_line(r.returncode, r.stderr, "busy")
    finally:
        proc.kill()
        proc.wait()


def test_monitor_prints_the_schema_hash_in_hex(tmp_path, capsys):
    cap = tmp_path / "rx.bin"
    assert run(capsys, "hello", "--port", MOCK, "--capture", str(cap))[0] == 0
    code, out, _ = run(capsys, "monitor", str(cap))
    assert code == 0 and f"schema_hash=0x{p.SCHEMA_HASH:08X} " in out


# --- issue 13: no abbreviations -----------------------------------------------------------------------------
ABBREVIATED = {  # every command, with its required arguments and "--jso" for --json
    "ports": [], "hello": [], "ping": [], "move": ["0", "0"], "read": [], "status": [], "abort": [],
    "monitor": [], "mock": [], "sweep": [], "calibrate": ["y.jsonl", "-o", "m.json"],
    "calibration": ["show", "m.json"], "export": ["y.jsonl"], "trial": ["--model", "m.json"],
    "trials": ["table", "log.jsonl"], "evaluate": [], "ui": [], "demo": [], "sim": [],
    "procedure": ["limits"], "runs": ["list"],
}


def commands() -> list[str]:
    sub = next(a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return list(sub.choices)


@pytest.mark.parametrize("name", sorted(ABBREVIATED))
def test_an_abbreviated_option_is_refused(name, capsys, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("SERES_PORT", raising=False)
    code, _, err = run(capsys, name, *ABBREVIATED[name], "--jso")
    assert code == 2 and "--jso" in err and "unrecognized" in err, err


def test_evaluate_source_is_not_source_range(capsys):
    code, _, err = run(capsys, "evaluate", "--source", "10")
    assert code == 2 and "unrecognized arguments: --source" in err


def test_every_parser_of_every_command_refuses_abbreviations(capsys, monkeypatch):
    """Every command (also ones added later): each parser its --help builds has allow_abbrev=False."""
    made: list[argparse.ArgumentParser] = []
    real = argparse.ArgumentParser.__init__

    def record(self, *a, **kw):
        real(self, *a, **kw)
        made.append(self)

    monkeypatch.setattr(argparse.ArgumentParser, "__init__", record)
    for name in commands():
        for argv in ([name, "--help"], *([[name, *ABBREVIATED[name][:1], "--help"]] if name in ("calibration", "trials") else [])):
            before = len(made)
            run(capsys, *argv)
            assert len(made) > before or name == "calibration", name
    loose = [p.prog for p in made if p.allow_abbrev]
    assert not loose, f"parsers that take abbreviations: {loose}"
    assert set(ABBREVIATED) <= set(commands())


# --- issue 16 part 5 ----------------------------------------------------------------------------------------
def test_mock_reports_a_random_seed():
    proc = subprocess.Popen([sys.executable, "-m", "seres_hil", "mock", "--time-scale", "0"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().startswith("/dev/pts/")
        line = proc.stderr.readline()
    finally:
        proc.terminate()
        proc.wait(10)
    seed = int(line.split("random seed ")[1].split()[0])
    assert f"--seed {seed}" in line
    d = subprocess.run([sys.executable, "-m", "mock_device", "--describe", "--json", "--seed", str(seed)],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert json.loads(d.stdout)["seed"] == seed


def test_truth_is_echoed_as_given(files, capsys):
    code, _, err = run(capsys, "trial", "--port", MOCK, "--model", str(files / "model.json"), "--truth", "70,0")
    one_line(code, err, "--truth 70,0 is outside")
