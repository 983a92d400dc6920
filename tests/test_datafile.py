"""JSON Lines data files: writing as we go, precise errors, tolerated partial last lines."""

from __future__ import annotations

import json

import pytest

from seres_hil.datafile import DataFileError, RecordWriter, check_fields, read_file, read_records

START = {"record": "start", "kind": "sweep", "schema": 1}


def write(path, recs):
    path.write_text("".join(json.dumps(r) + "\n" for r in recs))


def test_writer_flushes_each_record(tmp_path):
    p = tmp_path / "a.jsonl"
    w = RecordWriter(p)
    w.write(START)
    w.write({"record": "point", "index": 0})
    # readable while still open: nothing waits for close()
    assert [r["record"] for r in read_records(p)] == ["start", "point"]
    w.close()


def test_writer_refuses_to_overwrite(tmp_path):
    p = tmp_path / "a.jsonl"
    write(p, [START])
    with pytest.raises(DataFileError, match="exists"):
        RecordWriter(p)


def test_partial_last_line_is_reported_or_tolerated(tmp_path):
    p = tmp_path / "a.jsonl"
    p.write_text(json.dumps(START) + "\n" + '{"record": "point", "ind')
    with pytest.raises(DataFileError, match=r"a\.jsonl:2: partial last line"):
        read_records(p)
    res = read_file(p, tolerate_partial=True)
    assert res.partial_line == 2 and len(res.records) == 1 and "partial" in res.warnings[0]


def test_append_truncates_partial_line(tmp_path):
    p = tmp_path / "a.jsonl"
    p.write_text(json.dumps(START) + "\n" + '{"record": "po')
    with RecordWriter(p, append=True) as w:
        w.write({"record": "point", "index": 0})
    assert [r["record"] for r in read_records(p)] == ["start", "point"]


def test_corrupt_middle_line_names_file_and_line(tmp_path):
    p = tmp_path / "b.jsonl"
    p.write_text(json.dumps(START) + "\nnot json\n" + json.dumps({"record": "stop"}) + "\n")
    with pytest.raises(DataFileError, match=r"b\.jsonl:2: invalid JSON"):
        read_records(p, tolerate_partial=True)


@pytest.mark.parametrize("first,msg", [
    ({"record": "point"}, "expected 'start'"),
    ({"record": "start", "kind": "sweep", "schema": 9}, "schema 9"),
    ({"record": "start", "kind": "trials", "schema": 1}, "expected a 'sweep' file"),
])
def test_wrong_header(tmp_path, first, msg):
    p = tmp_path / "c.jsonl"
    write(p, [first])
    with pytest.raises(DataFileError, match=msg):
        read_records(p, kind="sweep")


def test_wrong_field_type_names_line(tmp_path):
    p = tmp_path / "d.jsonl"
    recs = [START, {"record": "point", "index": 0, "samples": [1]}, {"record": "point", "index": "1", "samples": [1]}]
    write(p, recs)
    with pytest.raises(DataFileError, match=r"d\.jsonl:3: field 'index' is '1', expected int"):
        check_fields(p, read_records(p), "point", {"index": int, "samples": list})


def test_missing_and_empty_files(tmp_path):
    with pytest.raises(DataFileError, match="cannot read"):
        read_records(tmp_path / "nope.jsonl")
    (tmp_path / "e.jsonl").write_text("")
    with pytest.raises(DataFileError, match="empty"):
        read_records(tmp_path / "e.jsonl")


def test_append_keeps_a_complete_last_record_without_newline(tmp_path):
    p = tmp_path / "a.jsonl"
    p.write_text(json.dumps(START) + "\n" + json.dumps({"record": "point", "index": 0}))  # no final newline
    assert len(read_records(p)) == 2
    with RecordWriter(p, append=True) as w:
        w.write({"record": "point", "index": 1})
    assert [r.get("index") for r in read_records(p)] == [None, 0, 1]


def test_deeply_nested_line_is_one_error(tmp_path):
    p = tmp_path / "a.jsonl"
    p.write_text(json.dumps(START) + "\n" + '{"record": "point", "x": ' + "[" * 50_000 + "]" * 50_000 + "}\n")
    with pytest.raises(DataFileError, match=r"a.jsonl:2: JSON nested too deeply"):
        read_file(p)


def test_other_kinds_of_file_are_named(tmp_path):
    model = tmp_path / "m.json"
    model.write_text(json.dumps({"kind": "seres-hil.calibration", "schema_version": 1, "axes": {}}, indent=1))
    with pytest.raises(DataFileError, match="is a calibration file"):
        read_file(model)
    png = tmp_path / "r.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe")
    with pytest.raises(DataFileError, match="is a PNG image"):
        read_file(png)


def test_damaged_last_line_hint_only_for_the_last_line(tmp_path):
    p = tmp_path / "a.jsonl"
    write(p, [START, {"record": "point", "index": 0}])
    with open(p, "a") as fh:
        fh.write("{oops\n")
    with pytest.raises(DataFileError, match=r":3: invalid JSON .*delete line 3 \(sed -i '3d'"):
        read_file(p, tolerate_partial=True)
    with open(p, "a") as fh:
        fh.write(json.dumps({"record": "stop"}) + "\n")
    with pytest.raises(DataFileError) as e:
        read_file(p)
    assert ":3: invalid JSON" in str(e.value) and "sed -i" not in str(e.value)  # a middle line: no blind advice
