"""reproduce's intervals stage: out-of-fold calibration, coverage on fresh sessions, report.

Stand-in predictions with known errors, so every coverage has a closed form; no training.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from brakedist.experiments.fresh_intervals import (
    CSV_NAME,
    cv_plus,
    expected_spread,
    interval_stage,
    intervals_markdown,
)
from brakedist.results import Results, plain
from brakedist.stats.conformal import session_quantile

SURFACES = ("asphalt", "concrete")
FOLDS = (0, 1, 2, 3, 4)


def _stand_in():
    """25 calibration sessions a surface (rank r has error r ft, on r % 3 + 1 windows) in
    5 folds; 50 fresh sessions a surface, 2 windows each, off by j / 2 ft (session j):
    above the label for even fold models, below it for odd ones."""
    labels, surfaces, oof = [], [], {f: ([], []) for f in FOLDS}
    for s in SURFACES:
        for r in range(1, 26):
            sid = len(labels)
            labels.append(30.0 + r % 4)
            surfaces.append(s)
            f = r % 5
            for _ in range(r % 3 + 1):
                oof[f][0].append(sid)
                oof[f][1].append(labels[sid] + (r if r % 2 else -r))
    ds = SimpleNamespace(labels=np.array(labels), surfaces=np.array(surfaces))
    oof = {f: (np.array(a), np.array(b)) for f, (a, b) in oof.items()}
    sess, surf, err = [], [], []
    for i, s in enumerate(SURFACES):
        for j in range(1, 51):
            sess += [100 * i + j] * 2
            surf += [s] * 2
            err += [j / 2] * 2
    y = np.full(len(sess), 40.0)
    e = np.array(err)
    fresh = {
        "label": y,
        "session": np.array(sess),
        "surface": np.array(surf),
        "file": np.array([f"fresh_{k}.csv" for k in sess]),
        "pred": {"stand_in": {f: y + (e if f % 2 == 0 else -e) for f in FOLDS}},
    }
    return ds, {"stand_in": oof}, fresh


@pytest.fixture
def section(tmp_path):
    ds, oof, fresh = _stand_in()
    return interval_stage(ds, oof, fresh, {"stand_in": "ours"}, FOLDS, tmp_path, "stand_in")


def test_coverage_on_fresh_sessions_has_its_closed_form(section, tmp_path):
    # Session-weighted order statistics of the errors 1..25: ceil(0.8 * 26) = 21st,
    # ceil(0.9 * 26) = 24th, ceil(0.95 * 26) = 25th; windows per session do not matter.
    q = {"80": 21.0, "90": 24.0, "95": 25.0}
    # Fresh session j is covered iff j / 2 <= q: 42, 48 and 50 of the 50 sessions.
    cov = {"80": 0.84, "90": 0.96, "95": 1.0}
    rows = {(r["surface"], r["level"]): r for r in section["rows"]}
    assert set(rows) == {(s, k) for s in SURFACES for k in q}
    for (_, k), r in rows.items():
        assert r["half_width_ft"] == q[k]
        assert r["n_calibration_sessions"] == 25 and r["n_fresh_sessions"] == 50
        assert r["coverage"] == pytest.approx(cov[k])
        assert r["coverage_min"] == pytest.approx(cov[k]) == r["coverage_max"]
        # The upper bound alone: always above for the 3 even fold models, as two-sided
        # for the 2 odd ones.
        assert r["upper_coverage"] == pytest.approx((3 + 2 * cov[k]) / 5)
        assert r["mean_width_ft"] == pytest.approx(2 * q[k])
        assert r["n_fold_models"] == 5
        assert 0.0 <= r["cvplus_coverage"] <= 1.0
    assert section["figure_model"] == "stand_in" and section["csv"] == CSV_NAME
    lines = (tmp_path / CSV_NAME).read_text().splitlines()
    assert len(lines) == 1 + 5 * 200  # every fold model's fresh windows
    head = lines[0].split(",")
    first = dict(zip(head, lines[1].split(","), strict=True))
    assert float(first["hi90_ft"]) - float(first["prediction_ft"]) == pytest.approx(24.0)


def test_section_passes_the_schema_and_reaches_results_md(section):
    typed = Results.from_dict(plain(_results(section)))
    assert typed.intervals is not None and len(typed.intervals.rows) == 6
    md = "\n".join(intervals_markdown(typed.to_dict()["intervals"]))
    assert "## Calibrated intervals on the fresh sessions" in md
    assert "| stand_in | asphalt | 80 % | 25 / 50 | 21.00 | 84.0 [84.0, 84.0] |" in md
    assert "planner uses the upper bound" in md


def test_cv_plus_is_the_order_statistic_over_fold_models():
    # 9 sessions in 3 folds, errors 1..9; fold models predict 10, 20, 30 at the fresh
    # window. 80 %: the 8th of 9 (ceil(0.8 * 10)) of {p_k(i) + R_i} is 38, of
    # {p_k(i) - R_i} from the top 8. Session 0's three windows still count once.
    err = np.array([1, 1, 1, 2, 3, 4, 5, 6, 7, 8, 9], float)
    session = np.array([0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8])
    fold = session // 3
    surface = np.array(["a"] * err.size)
    lo, hi = cv_plus(
        np.array([[10.0], [20.0], [30.0]]), np.array(["a"]), err, fold, session, surface, 0.8
    )
    assert (lo[0], hi[0]) == (8.0, 38.0)
    # Equal fold predictions: CV+ is the prediction +- the split-conformal half-width.
    lo, hi = cv_plus(np.full((3, 1), 20.0), np.array(["a"]), err, fold, session, surface, 0.8)
    q = session_quantile(err, session, 0.8)
    assert q == 8.0 and (lo[0], hi[0]) == (20.0 - q, 20.0 + q)
    # Too few sessions for the level (95 % needs 19): withheld; an uncalibrated surface too.
    lo, hi = cv_plus(np.full((3, 2), 20.0), np.array(["a", "b"]), err, fold, session, surface, 0.95)
    assert np.isnan(lo).all() and np.isnan(hi).all()


def test_expected_spread_matches_split_conformal_by_simulation():
    mu, sd = expected_spread(25, 50, 0.8)
    assert mu == pytest.approx(21 / 26)
    assert expected_spread(18, 50, 0.95) is None and expected_spread(19, 50, 0.95) is not None
    rng = np.random.default_rng(0)
    got = []
    for _ in range(4000):  # one window per session, continuous scores
        cal, test = rng.random(25), rng.random(50)
        got.append(np.mean(test <= session_quantile(cal, np.arange(25), 0.8)))
    assert np.mean(got) == pytest.approx(mu, abs=0.005)
    assert np.std(got) == pytest.approx(sd, rel=0.05)


def _results(section: dict | None) -> dict:
    """A minimal results.json around an intervals section."""
    return {
        "profile": "quick",
        "profile_note": "stand-in",
        "data": "/nonexistent",
        "dataset": {},
        "seed": 0,
        "config": {},
        "versions": {},
        "timings": {"total_s": 1.0},
        "paper": {},
        "leak": "leak",
        "sweep": {},
        "rows": [],
        "intervals": section,
    }


def test_report_shows_the_interval_figure_and_table(section, tmp_path, monkeypatch):
    monkeypatch.setenv("MPLCONFIGDIR", str(tmp_path / "mpl"))
    from brakedist.report import write_report

    Results.from_dict(plain(_results(section))).save(tmp_path / "results.json")
    text = Path(write_report(tmp_path)).read_text(encoding="utf-8")
    assert 'id="fig-intervals"' in text and "stand_in&#39;s fold-0 model" in text
    assert text.count('<tr class="kind-ours') == 6  # the table: a row per surface and level
    assert "A planner uses the upper bound" in text
    # Without the per-window file: the table, but no figure.
    (tmp_path / CSV_NAME).unlink()
    text = Path(write_report(tmp_path)).read_text(encoding="utf-8")
    assert 'id="intervals-table"' in text and 'id="fig-intervals"' not in text


def test_quick_reproduction_writes_the_section(quick_reproduction):
    """The quick profile's 2 of 5 folds hold out 4 of its 10 sessions: a level is withheld
    exactly where a surface has too few of them, and says so rather than showing a width."""
    out, code, output = quick_reproduction
    assert code == 0, output
    sec = json.loads((out / "results.json").read_text())["intervals"]
    models = {r["model"] for r in sec["rows"]}
    assert {"ordertrack", "specnet", "nominal_speed"} <= models and "oracle" not in models
    for m in models:
        rows = [r for r in sec["rows"] if r["model"] == m and r["level"] == "80"]
        assert sum(r["n_calibration_sessions"] for r in rows) == 4
    for r in sec["rows"]:
        n = r["n_calibration_sessions"]
        withheld = int(r["level"]) / 100 * (n + 1) / n > 1
        assert (r["half_width_ft"] is None) == withheld, r
        assert (r["coverage"] is None) == withheld, r
    assert (out / sec["csv"]).is_file()
    assert "## Calibrated intervals on the fresh sessions" in (out / "results.md").read_text()
