"""Issue 17 item 3: outputs never replace users' files.

An output never replaces an input; an existing output is refused unless --force; two outputs never name one
file; outputs are written through a temporary file and a rename; --capture appends only onto a capture.
Each refusal is one line naming the conflict, exit 2, and every file is left as it was.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import shutil
from pathlib import Path

import pytest

from seres_hil.cli import main
from seres_hil.outputs import (OutputError, atomic_open, atomic_path, check_capture, check_outputs,
                               describe_file, same_file)

ROOT = Path(__file__).resolve().parent.parent
MOCK = "mock://?preset=ideal&seed=1&time_scale=0"


def run(capsys, *argv: str) -> tuple[int, str, str]:
    try:
        code = main(list(argv))
    except SystemExit as e:
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err


def hashes(d: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.iterdir()) if p.is_file()}


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    d = tmp_path_factory.mktemp("made")
    for axis in ("yaw", "pitch"):
        assert main(["sweep", "--port", MOCK, "--axis", axis, "--step", "5", "--out", str(d / f"{axis}.jsonl"),
                     "--no-progress"]) == 0
    assert main(["calibrate", str(d / "yaw.jsonl"), str(d / "pitch.jsonl"), "-o", str(d / "model.json")]) == 0
    return d


@pytest.fixture
def work(made, tmp_path, monkeypatch):
    for f in made.iterdir():
        shutil.copy(f, tmp_path / f.name)
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("SERES_PORT", raising=False)
    return tmp_path


def refused(code: int, err: str, *needles: str) -> None:
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for n in needles:
        assert n in lines[0], (n, lines[0])


CASES = [
    (["export", "yaw.jsonl", "-o", "pitch.jsonl"], ("-o pitch.jsonl", "exists", "--force")),
    (["export", "yaw.jsonl", "-o", "yaw.jsonl", "--force"], ("-o yaw.jsonl", "input")),
    (["calibrate", "yaw.jsonl", "pitch.jsonl", "-o", "yaw.jsonl"], ("-o yaw.jsonl", "input")),
    (["calibrate", "yaw.jsonl", "pitch.jsonl", "-o", "./yaw.jsonl", "--force"], ("yaw.jsonl", "input")),
    (["calibrate", "yaw.jsonl", "pitch.jsonl", "-o", "m2.json", "--report", "pitch.jsonl"],
     ("--report pitch.jsonl", "input")),
    (["calibrate", "yaw.jsonl", "pitch.jsonl", "-o", "x", "--report", "x"], ("-o and --report both name x",)),
    (["calibrate", "yaw.jsonl", "pitch.jsonl", "-o", "model.json"], ("-o model.json", "exists")),
    (["calibrate", "yaw.jsonl", "pitch.jsonl", "--holdout", "m3.json", "-o", "m3.json"], ("-o m3.json", "input")),
    (["hello", "--port", MOCK, "--capture", "pitch.jsonl"], ("--capture pitch.jsonl", "sweep data file")),
    (["sweep", "--port", MOCK, "--axis", "yaw", "--step", "5", "--out", "y2.jsonl", "--capture", "model.json"],
     ("--capture model.json", "calibration file")),
    (["sweep", "--port", MOCK, "--axis", "yaw", "--step", "5", "--out", "y2.jsonl", "--capture", "y2.jsonl"],
     ("--capture and --out both name y2.jsonl",)),
]


@pytest.mark.parametrize("argv,needles", CASES, ids=[" ".join(c[0]) for c in CASES])
def test_overwrite_is_refused_and_files_are_unchanged(work, capsys, argv, needles):
    before = hashes(work)
    code, _, err = run(capsys, *argv)
    refused(code, err, *needles)
    assert hashes(work) == before  # nothing changed, nothing new (no temporary file, no half sweep)


def test_sweep_csv_refused_before_the_sweep_runs(work, capsys):
    (work / "y2.csv").write_text("mine\n")
    before = hashes(work)
    code, _, err = run(capsys, "sweep", "--port", MOCK, "--axis", "yaw", "--step", "5", "--out", "y2.jsonl",
                       "--csv", "--no-progress")
    refused(code, err, "--csv y2.csv", "exists")
    assert hashes(work) == before and not (work / "y2.jsonl").exists()
    code, _, err = run(capsys, "sweep", "--port", MOCK, "--axis", "yaw", "--step", "5", "--out", "y2.jsonl",
                       "--csv", "--force", "--no-progress")
    assert code == 0, err
    text = (work / "y2.csv").read_text()
    assert "mine" not in text and "\nindex," in "\n" + text and "wrote y2.csv" in err


def test_force_replaces_an_output_whole(work, capsys):
    code, _, err = run(capsys, "export", "yaw.jsonl")
    assert code == 0, err
    first = (work / "yaw.csv").read_bytes()
    refused(*run(capsys, "export", "yaw.jsonl")[::2], "-o yaw.csv", "exists")
    assert (work / "yaw.csv").read_bytes() == first
    assert run(capsys, "export", "yaw.jsonl", "--force")[0] == 0
    assert (work / "yaw.csv").read_bytes() == first
    code, out, err = run(capsys, "calibrate", "yaw.jsonl", "pitch.jsonl", "-o", "model.json", "--force",
                         "--report", "r.png")
    assert code == 0, err
    assert out.splitlines()[-2:] == ["wrote model.json (calibration)", "wrote r.png (report)"]
    assert json.loads((work / "model.json").read_text())["kind"] == "seres-hil.calibration"
    assert (work / "r.png").read_bytes().startswith(b"\x89PNG")
    assert not [p for p in work.iterdir() if p.name.endswith(".tmp")]


def test_capture_appends_onto_a_capture(work, capsys):
    assert run(capsys, "hello", "--port", MOCK, "--capture", "rx.bin")[0] == 0
    one = (work / "rx.bin").read_bytes()
    code, _, err = run(capsys, "hello", "--port", MOCK, "--capture", "rx.bin")
    assert code == 0 and "wrote rx.bin" in err
    both = (work / "rx.bin").read_bytes()
    assert both.startswith(one) and len(both) > len(one)  # appended, as documented


# --- the module ---------------------------------------------------------------------------------------------
def test_check_outputs_rules(tmp_path):
    a, b = tmp_path / "a.jsonl", tmp_path / "b.json"
    a.write_text("{}\n")
    with pytest.raises(OutputError, match="is an input"):
        check_outputs([("-o", a)], inputs=[a], force=True)
    link = tmp_path / "link.jsonl"
    link.symlink_to(a)
    with pytest.raises(OutputError, match="is an input"):  # the same file under another name
        check_outputs([("-o", link)], inputs=[a], force=True)
    with pytest.raises(OutputError, match="exists; pass --force"):
        check_outputs([("-o", a)])
    assert check_outputs([("-o", a)], force=True) == [a]
    with pytest.raises(OutputError, match="-o and --report both name"):
        check_outputs([("-o", b), ("--report", b)])
    with pytest.raises(OutputError, match="is a directory"):
        check_outputs([("-o", tmp_path)], force=True)
    with pytest.raises(OutputError, match="does not exist"):
        check_outputs([("-o", tmp_path / "no" / "x.json")])
    assert same_file(a, link) and not same_file(a, b)


def test_atomic_open_keeps_the_old_file_on_failure(tmp_path):
    f = tmp_path / "out.csv"
    f.write_text("old\n")
    with pytest.raises(RuntimeError):
        with atomic_open(f, newline="") as fh:
            fh.write("half a new fi")
            raise RuntimeError("interrupted")
    assert f.read_text() == "old\n" and [p.name for p in tmp_path.iterdir()] == ["out.csv"]
    with atomic_open(f) as fh:
        fh.write("new\n")
        assert f.read_text() == "old\n"  # not visible until the rename
    assert f.read_text() == "new\n" and [p.name for p in tmp_path.iterdir()] == ["out.csv"]
    with atomic_path(tmp_path / "r.png") as tmp:
        tmp.write_bytes(b"\x89PNG...")
        assert tmp.parent == tmp_path and tmp.name != "r.png"
    assert (tmp_path / "r.png").read_bytes() == b"\x89PNG..."


def test_check_capture_and_describe_file(made, tmp_path):
    check_capture(tmp_path / "new.bin")  # a new capture is fine
    cap = tmp_path / "rx.bin"
    cap.write_bytes(b"\x05\x01\x02\x00garbage\x00")
    check_capture(cap)  # an existing capture may be appended to
    with pytest.raises(OutputError, match="sweep data file"):
        check_capture(made / "yaw.jsonl")
    with pytest.raises(OutputError, match="calibration file"):
        check_capture(made / "model.json")
    csv = tmp_path / "x.csv"
    csv.write_text("index,yaw,pitch\n1,2,3\n")
    with pytest.raises(OutputError, match="CSV"):
        check_capture(csv)
    with pytest.raises(OutputError, match="both name"):
        check_capture(cap, [("--out", cap)])
    assert describe_file(made / "model.json").startswith("a calibration file")
    assert describe_file(cap) is None


def test_bench_overwrite_refusals_measured():
    spec = importlib.util.spec_from_file_location("_faults_files", ROOT / "bench" / "_faults_files.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    o = mod.measure()["overwrite_refusals"]
    assert o["cases"] == len(mod.CASES) >= 6
    assert o["refused"] == o["cases"], [x for x in o["details"] if not x["refused"]]
    assert o["inputs_unchanged"] is True
