"""Limits: the shipped defaults, partial override files, judgement, and the printed file round trip."""

from __future__ import annotations

from pathlib import Path

import pytest

from seres_hil.limits import FAIL, INFO, MARGINAL, PASS, Limit, LimitsError, load_limits, worst


def test_defaults_load_and_name_the_fit_rms():
    lim = load_limits()
    assert lim["fit_rms_over_sigma"].unit == "1"
    assert lim["fit_rms_over_sigma"].max == 2.0
    assert len(lim.positions) == 3 and all(abs(y) <= 15 and abs(p) <= 15 for y, p in lim.positions)


@pytest.mark.parametrize("value, expected", [(1.0, PASS), (1.5, PASS), (1.7, MARGINAL), (2.0, MARGINAL),
                                             (2.01, FAIL), (None, FAIL), (float("nan"), FAIL)])
def test_judge_max_with_marginal_band(value, expected):
    assert Limit("x", "1", max=2.0, marginal_max=1.5).judge(value) == expected


@pytest.mark.parametrize("value, expected", [(9.0, FAIL), (10.0, MARGINAL), (49.0, MARGINAL), (50.0, PASS)])
def test_judge_min_with_marginal_band(value, expected):
    assert Limit("x", "counts", min=10.0, marginal_min=50.0).judge(value) == expected


def test_worst_ignores_info():
    assert worst([PASS, INFO]) == PASS
    assert worst([PASS, MARGINAL, INFO]) == MARGINAL
    assert worst([MARGINAL, FAIL]) == FAIL
    assert worst([]) == PASS


def test_partial_override_keeps_the_rest(tmp_path: Path):
    f = tmp_path / "l.toml"
    f.write_text("[fit_rms_over_sigma]\nmax = 0.01\n")
    lim = load_limits(f)
    assert lim["fit_rms_over_sigma"].max == 0.01
    assert lim["fit_rms_over_sigma"].marginal_max is None  # max given alone: its marginal band dropped
    assert lim["fit_rms_over_sigma"].judge(1.0) == FAIL
    assert lim["heldout_rms_over_sigma"] == load_limits()["heldout_rms_over_sigma"]
    assert lim.positions == load_limits().positions
    assert lim.sources[-1] == str(f)


def test_positions_override(tmp_path: Path):
    f = tmp_path / "l.toml"
    f.write_text("[verification]\npositions = [[1, 2], [-3.5, 4]]\n")
    assert load_limits(f).positions == [(1.0, 2.0), (-3.5, 4.0)]


def test_printed_file_round_trips(tmp_path: Path):
    lim = load_limits()
    f = tmp_path / "printed.toml"
    f.write_text(lim.to_toml())
    again = load_limits(f)
    assert again.table == lim.table
    assert again.positions == lim.positions


@pytest.mark.parametrize("text, needle", [
    ("[nonesuch]\nmax = 1\n", "[nonesuch] is not a measurement"),
    ("[fit_rms_over_sigma]\nmax = 'big'\n", "max: must be a finite number"),
    ("[fit_rms_over_sigma]\nmaximum = 1\n", "unknown key 'maximum'"),
    ("[oor_width_yaw_deg]\nmin = 40\nmax = 30\n", "min 40 is above max 30"),
    ("[fit_rms_over_sigma]\nmax = 1\nmarginal_max = 3\n", "marginal_max 3 lies outside"),
    ("[fit_rms_over_sigma]\nunit = 'deg'\n", "unit 'deg' differs"),
    ("[verification]\npositions = [[70, 0]]\n", "outside the ±50° workspace"),
    ("not toml [", "not valid TOML"),
])
def test_bad_files_are_named(tmp_path: Path, text, needle):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(LimitsError) as e:
        load_limits(f)
    assert str(f) in str(e.value) and needle in str(e.value)


def test_missing_file_is_named(tmp_path: Path):
    with pytest.raises(LimitsError, match="nope.toml: cannot read"):
        load_limits(tmp_path / "nope.toml")


def test_trial_verdict_matches_the_old_hard_coded_rule():
    lim = load_limits()
    assert [lim.trial_verdict(c) for c in (0, 1, 2, 3, None)] == [PASS, PASS, MARGINAL, FAIL, FAIL]
    assert lim.trial_verdict(0, 20.0) == FAIL  # the worse of cells and degrees


def test_measure_informational_is_info_whatever_the_value():
    lim = load_limits()
    m = lim.measure("oblique_anomaly_1d_counts", 99.0, informational=True, phase="checks")
    assert m.outcome == INFO and m.limits["max"] == 10.0
    assert lim.measure("verification_error_cells[1]", 3, limit="verification_error_cells").outcome == FAIL
