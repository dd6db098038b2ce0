"""The simulated protocol: schedule, label sizes, causality, determinism and the CLI.

Figures checked against /work/shared/DESIGN.md section 3. Sessions are simulated at
low sample rates where only labels, plans or bytes matter (the labels come from the
stop's integration, which is exact to well under 0.1 ft at 2 kHz).
"""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from brakedist.cli import app
from brakedist.sim import ProtocolConfig, SimParams, simulate_dataset
from brakedist.sim.plan import SessionPlan, plan_sessions, session_counts
from brakedist.sim.protocol import make_vehicle, session_seeds, simulate_session
from brakedist.units import MPH

PARAMS = SimParams()


@pytest.fixture(scope="module")
def protocol_2k():
    """The paper's protocol (50 sessions) at 2 kHz: labels and truth only (~2 s)."""
    cfg = ProtocolConfig(sample_rate=2000.0)
    car = make_vehicle(cfg, PARAMS)
    return [simulate_session(p, cfg, PARAMS, car) for p in plan_sessions(cfg)]


# ---- schedule -------------------------------------------------------------------------


def test_session_counts_paper_and_equal():
    assert session_counts(25, (15.0, 20.0, 25.0)) == [10, 10, 5]
    assert session_counts(5, (15.0, 20.0, 25.0)) == [2, 2, 1]
    assert session_counts(12, (10.0, 30.0)) == [6, 6]
    assert session_counts(9, (12.0, 18.0, 24.0)) == [3, 3, 3]
    # Largest remainder: still sums to the total, no count differs by more than one.
    counts = session_counts(10, (12.0, 18.0, 24.0))
    assert sum(counts) == 10 and max(counts) - min(counts) == 1


def test_plan_puts_asphalt_first_then_concrete():
    plans = plan_sessions(ProtocolConfig())
    assert len(plans) == 50
    assert [p.surface for p in plans[:25]] == ["asphalt"] * 25
    assert [p.surface for p in plans[25:]] == ["concrete"] * 25
    assert [p.index for p in plans] == list(range(50))
    assert plans[0].file == "session_001.csv" and plans[-1].file == "session_050.csv"
    for surf in ("asphalt", "concrete"):
        speeds = [p.speed_mph for p in plans if p.surface == surf]
        assert [speeds.count(s) for s in (15.0, 20.0, 25.0)] == [10, 10, 5]


# ---- labels ---------------------------------------------------------------------------

# DESIGN: 11-14 / 20-23 / 31-34 ft at 15 / 20 / 25 mph for 0.85 g. Our asphalt is
# mu 0.80 (longer) and the +-2 mph spread skews the mean up (d ~ v^2): allow 3 ft
# beyond the DESIGN range on each side of a class mean.
DESIGN_FT = {15.0: (11.0, 14.0), 20.0: (20.0, 23.0), 25.0: (31.0, 34.0)}
CLASS_SLACK_FT = 3.0


def test_label_class_means_plausible_and_ordered(protocol_2k):
    for surf in ("asphalt", "concrete"):
        means = []
        for mph, (lo, hi) in DESIGN_FT.items():
            lab = [
                s.label_ft
                for s in protocol_2k
                if s.plan.surface == surf and s.plan.speed_mph == mph
            ]
            m = float(np.mean(lab))
            assert lo - CLASS_SLACK_FT <= m <= hi + CLASS_SLACK_FT, (surf, mph, m)
            means.append(m)
        # Classes are ordered and separated by more than the trial scatter (~1.5 ft).
        assert np.all(np.diff(means) > 5.0), (surf, means)


def test_labels_are_whole_feet(protocol_2k):
    labels = np.array([s.label_ft for s in protocol_2k])
    assert np.all(labels == np.round(labels)) and labels.min() >= 1


def test_label_minus_oracle_is_trial_scatter_only(protocol_2k):
    res = np.array([s.label_ft - s.expected_distance_ft for s in protocol_2k])
    speed = np.array([s.speed_mps for s in protocol_2k])
    # Mean: 3 standard errors of 50 draws of sigma ~1.5 ft is ~0.65 ft.
    assert abs(res.mean()) < 0.65, res.mean()
    # No speed trend left in the residual: |r| < 0.35 is ~2.5 sigma for n = 50.
    assert abs(np.corrcoef(res, speed)[0, 1]) < 0.35
    assert 1.0 < res.std() < 2.5, res.std()


def test_trial_scatter_at_one_exact_speed():
    """DESIGN: sigma of the label about the oracle at one exact speed is 1.3-2.1 ft."""
    cfg = ProtocolConfig(sample_rate=2000.0)
    car = make_vehicle(cfg, PARAMS)
    plan = SessionPlan(0, "x.csv", "asphalt", 20.0)
    cond, _, noise = session_seeds(cfg, 0)
    lab, true = [], []
    for k in range(60):
        s = simulate_session(
            plan,
            cfg,
            PARAMS,
            car,
            seeds=(cond, np.random.SeedSequence([99, k]), noise),
            exact_speed_mps=20 * MPH,
        )
        lab.append(s.label_ft - s.expected_distance_ft)
        true.append(s.true_distance_ft - s.expected_distance_ft)
    # Measured 1.48 (label) and 1.43 (true) ft; the std of a 60-draw std is ~9 %.
    assert 1.3 <= np.std(lab) <= 2.1, np.std(lab)
    assert 1.1 <= np.std(true) <= 2.0, np.std(true)
    # The oracle is the mean: 3 standard errors of 60 draws is ~0.6 ft.
    assert abs(np.mean(true)) < 0.6


# ---- causality ------------------------------------------------------------------------


@pytest.mark.parametrize("index", [0, 25])
def test_trial_stream_never_reaches_before_the_brake(index):
    cfg = ProtocolConfig(sessions_per_surface=25, sample_rate=5000.0)
    car = make_vehicle(cfg, PARAMS)
    plan = plan_sessions(cfg)[index]
    cond, trial, noise = session_seeds(cfg, index)
    a = simulate_session(plan, cfg, PARAMS, car)
    others = [
        simulate_session(
            plan, cfg, PARAMS, car, seeds=(cond, np.random.SeedSequence([7, k]), noise)
        )
        for k in range(3)
    ]
    k = a.brake_index
    assert 0 < a.valid_start < a.valid_stop <= k
    for b in others:
        assert b.brake_index == k and (b.valid_start, b.valid_stop) == (a.valid_start, a.valid_stop)
        assert np.array_equal(a.signal_g[:k], b.signal_g[:k])
        assert b.true_distance_ft != a.true_distance_ft
        # ... while the stop itself does differ.
        n = min(a.signal_g.shape[0], b.signal_g.shape[0])
        assert not np.array_equal(a.signal_g[k:n], b.signal_g[k:n])
    # Labels are whole feet, so one other trial may read the same marker; three rarely.
    assert any(b.label_ft != a.label_ft for b in others)


def test_signal_before_brake_carries_the_speed():
    cfg = ProtocolConfig(sample_rate=5000.0)
    car = make_vehicle(cfg, PARAMS)
    plan = SessionPlan(0, "x.csv", "asphalt", 20.0)
    a = simulate_session(plan, cfg, PARAMS, car, exact_speed_mps=8.9)
    b = simulate_session(plan, cfg, PARAMS, car, exact_speed_mps=9.1)
    k = min(a.valid_stop, b.valid_stop)
    assert not np.array_equal(a.signal_g[:k], b.signal_g[:k])
    assert b.expected_distance_ft > a.expected_distance_ft


# ---- data sets: determinism and the CLI -----------------------------------------------

TINY = ProtocolConfig(sessions_per_surface=2, sample_rate=5000.0, seed=3)


def _digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_same_seed_same_bytes(tmp_path):
    a = simulate_dataset(tmp_path / "a", TINY, progress=False, workers=1)
    b = simulate_dataset(tmp_path / "b", TINY, progress=False, workers=2)
    da, db = _digest(a), _digest(b)
    assert len(da) >= 6 and da == db
    c = simulate_dataset(tmp_path / "c", dataclasses.replace(TINY, seed=4), progress=False)
    assert _digest(c) != da


TINY_ARGS = ["--sessions-per-surface", "1", "--sample-rate", "5000", "--quiet"]


def _run(*args: str):
    return CliRunner().invoke(app, ["simulate", *args])


def test_cli_simulate_writes_valid_data(tmp_path):
    out = tmp_path / "sim"
    r = _run(str(out), *TINY_ARGS)
    assert r.exit_code == 0, r.output
    assert (out / "data_entry.csv").is_file() and (out / "truth.csv").is_file()
    assert (out / "simulation.json").is_file()
    v = CliRunner().invoke(app, ["validate", str(out), "--quiet", "--json"])
    assert v.exit_code == 0, v.output


def test_cli_simulate_zip_validates(tmp_path):
    out = tmp_path / "simz"
    r = _run(str(out), *TINY_ARGS, "--zip")
    assert r.exit_code == 0, r.output
    assert (out / "brake_data_csv.zip").is_file() and not (out / "brake_data_csv").exists()
    v = CliRunner().invoke(app, ["validate", str(out), "--quiet", "--json"])
    assert v.exit_code == 0, v.output


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--speeds-mph", "abc"], "--speeds-mph"),
        (["--sessions-per-surface", "0"], "--sessions-per-surface"),
        (["--surfaces", "asphalt,gravel"], "gravel"),
        (["--speeds-mph", "1,20"], "tolerance"),
        (["--sample-rate", "10"], "--sample-rate"),
    ],
)
def test_cli_bad_options_exit_2_one_line(tmp_path, extra, needle):
    out = tmp_path / "bad"
    r = _run(str(out), "--quiet", *extra)
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], r.stderr
    assert not out.exists()


@pytest.mark.parametrize(
    ("toml", "needle"),
    [
        ("[tire]\nbogus = 1\n", "bogus"),
        ("[nonsense]\nx = 1\n", "nonsense"),
        ("[tire\npitches = 67\n", "TOML"),
        ("[tire]\npitches = 'many'\n", "pitches"),
    ],
)
def test_cli_bad_params_file_exit_2(tmp_path, toml, needle):
    pfile = tmp_path / "p.toml"
    pfile.write_text(toml)
    out = tmp_path / "bad"
    r = _run(str(out), *TINY_ARGS, "--params", str(pfile))
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], r.stderr
    assert not out.exists()


def test_cli_params_override_reaches_the_labels(tmp_path):
    pfile = tmp_path / "p.toml"
    pfile.write_text("[road.asphalt]\nmu_mean = 0.4\n")
    slow, fast = tmp_path / "slippery", tmp_path / "default"
    args = ["--surfaces", "asphalt", "--speeds-mph", "25", *TINY_ARGS]
    assert _run(str(slow), *args, "--params", str(pfile)).exit_code == 0
    assert _run(str(fast), *args).exit_code == 0
    lab = [
        float((d / "data_entry.csv").read_text().splitlines()[1].split(",")[0])
        for d in (slow, fast)
    ]
    # Half the friction, about twice the braking part of the distance.
    assert lab[0] > 1.5 * lab[1], lab


def test_cli_existing_folder_untouched_without_force(tmp_path):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    r = _run(str(out), *TINY_ARGS)
    assert r.exit_code == 2
    assert len([ln for ln in r.stderr.splitlines() if ln.strip()]) == 1
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    assert (out / "keep.txt").read_text() == "mine"
    r = _run(str(out), *TINY_ARGS, "--force")
    assert r.exit_code == 0, r.output
    assert (out / "data_entry.csv").is_file() and not (out / "keep.txt").exists()
