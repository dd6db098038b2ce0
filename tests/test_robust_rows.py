"""The robustness table's rows built from the real recordings' evidence (docs/evidence.md):
the real-cabin profile and the lower sample rates. Their settings only; the table itself is
trained by ``reproduce`` and ``benchmarks/robust_rows.py``, never in the default suite."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from brakedist.data.layout import PAPER_LENGTH, PAPER_SAMPLE_RATE
from brakedist.errors import InputError
from brakedist.experiments.profiles import get_profile
from brakedist.experiments.robust import ROBUSTNESS
from brakedist.sim import SimParams, load_params
from brakedist.sim.params import params_from_tables
from brakedist.sim.profiles import profile_path, profile_text

ROWS = {r.name: r for r in ROBUSTNESS}
CALIBRATION = (
    Path(__file__).resolve().parents[1]
    / "benchmarks"
    / "results"
    / "cabin_profile_calibration.json"
)


def test_real_cabin_profile_parses_and_changes_only_the_tyre_tones():
    p, d = load_params(profile_path("real_cabin")), SimParams()
    for surf in ("asphalt", "concrete"):
        assert 0 < p.surface(surf).tread_gain < 1  # the tread comb weakened, not removed
        # Everything else of the surface as in the default car.
        assert p.surface(surf).__class__(
            **{**vars(p.surface(surf)), "tread_gain": d.surface(surf).tread_gain}
        ) == d.surface(surf)
    harm = p.tire.rfv_harmonics_n
    assert len(harm) == 28  # orders 2-29
    assert all(a > 0 for a in harm[:13])  # orders 2-14 strengthened
    assert all(a == 0 for a in harm[13:])  # 15-29: the tread comb's spread already fills them
    assert p.tire.rfv_n == d.tire.rfv_n  # the first order stays the uniformity spec's
    assert (p.vehicle, p.brakes, p.sensor, p.powertrain) == (
        d.vehicle,
        d.brakes,
        d.sensor,
        d.powertrain,
    )


def test_real_cabin_profile_holds_the_calibrated_values():
    # The profile's numbers are the calibration's (benchmarks/calibrate_cabin_profile.py),
    # rounded: a hand edit of either shows here.
    cal = json.loads(CALIBRATION.read_text())
    p = load_params(profile_path("real_cabin"))
    assert p.surface("asphalt").tread_gain == pytest.approx(cal["tread_gain"], rel=0.01)
    assert p.tire.rfv_harmonics_n == pytest.approx(cal["rfv_harmonics_n"], rel=0.01, abs=0.01)


def test_real_cabin_profile_names_its_sources():
    text = profile_text("real_cabin")
    for source in ("PROVENANCE.md", "diagnose_evidence.json", "calibrate_cabin_profile.py"):
        assert source in text
    assert "proxy" in text  # the stated assumption: microphone pressure for the glass


def test_unknown_profile_is_one_input_error():
    with pytest.raises(InputError, match="real_cabin"):
        profile_path("no_such_profile")


def test_new_rows_are_in_the_robustness_table_with_their_settings():
    cabin = ROWS["real-cabin profile"]
    assert not cabin.test_only and cabin.sample_rate is None
    assert params_from_tables(__import__("tomllib").loads(cabin.toml), "row") == load_params(
        profile_path("real_cabin")
    )
    for name, rate, length in (
        ("sample rate 5 kHz", 5_000.0, 1258),
        ("sample rate 1 kHz", 1_000.0, 252),
        ("sample rate 500 Hz", 500.0, 126),
    ):
        row = ROWS[name]
        assert (row.sample_rate, row.toml, row.test_only) == (rate, "", False)
        # The same 0.25 s window: fewer samples at the lower rate.
        assert row.length == length
        assert row.length / rate == pytest.approx(PAPER_LENGTH / PAPER_SAMPLE_RATE, rel=2e-3)
    assert ROWS["baseline"].length == PAPER_LENGTH


def test_default_profile_runs_the_new_rows_and_quick_stays_small():
    assert {"real-cabin profile", "sample rate 500 Hz"} <= set(get_profile("default").robust_rows)
    assert get_profile("quick").robust_rows == ("baseline", "asphalt tread absent")


@pytest.mark.slow
def test_a_sample_rate_row_trains_and_tests_at_its_rate(tmp_path):
    from brakedist.experiments.robust import robustness

    rows = (ROWS["baseline"], ROWS["sample rate 1 kHz"])
    out = robustness(rows, {}, 3, 3, seed=0)
    base, low = out
    assert (base["sample_rate_hz"], base["window_samples"]) == (PAPER_SAMPLE_RATE, PAPER_LENGTH)
    assert (low["sample_rate_hz"], low["window_samples"]) == (1_000.0, 252)
    # The same sessions at another rate: the same labels, so nearly the same oracle (a
    # session's window count can differ by one where its span is cut at another rate).
    assert low["mae_ft"]["oracle"] == pytest.approx(base["mae_ft"]["oracle"], rel=0.05)
    assert low["n_test_sessions"] == base["n_test_sessions"] == 6


def test_rows_are_grouped_by_training_set_largest_group_first():
    from brakedist.experiments.robust import _groups

    names = ("noise x3", "baseline", "tyre 60 pitches", "sample rate 1 kHz", "noise x10")
    rows = tuple(ROWS[n] for n in names)
    # The baseline, a test-time-only row and a rate row share the default training set.
    assert _groups(rows) == [[1, 2, 3], [0], [4]]


@pytest.mark.slow
def test_rows_run_side_by_side_give_the_figures_they_give_one_after_another():
    from brakedist.experiments.robust import robustness

    rows = (ROWS["asphalt tread absent"], ROWS["baseline"], ROWS["tyre 60 pitches"])
    alone = robustness(rows, {}, 3, 2, seed=0, models=("ordertrack",), workers=1)
    side = robustness(rows, {}, 3, 2, seed=0, models=("ordertrack",), workers=2)
    assert [r["name"] for r in side] == [r.name for r in rows]
    for a, b in zip(alone, side, strict=True):
        a.pop("seconds"), b.pop("seconds")
        assert a == b


def test_rows_read_from_a_finished_run_carry_its_stage_time_not_zero(monkeypatch):
    """``robust_rows.py --existing``: rows run side by side in a pool carry no ``seconds``;
    their total is then the run's robustness stage (every row taken) or unknown (some)."""
    root = Path(__file__).resolve().parents[1]
    monkeypatch.syspath_prepend(str(root / "benchmarks"))
    from conftest import load_module

    mod = load_module(root / "benchmarks" / "robust_rows.py")
    results = {"timings": {"robustness_s": 320.44}, "robustness": [{"name": "a"}, {"name": "b"}]}
    assert mod._existing_total(results["robustness"], results, every=True) == 320.4
    assert mod._existing_total(results["robustness"][:1], results, every=False) is None
    timed = [{"name": "a", "seconds": 10.0}, {"name": "b", "seconds": 2.5}]
    assert mod._existing_total(timed, results, every=True) == 12.5
