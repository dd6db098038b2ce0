"""Split-conformal intervals by session, Mondrian by surface (stats.conformal, deploy.intervals)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from brakedist.deploy.intervals import interval
from brakedist.errors import InputError
from brakedist.stats.conformal import (
    Calibration,
    coverage,
    fit_calibration,
    interval_columns,
    session_quantile,
)


def test_quantile_is_the_corrected_order_statistic_of_sessions():
    # 9 sessions, each with errors all equal to its id: the pooled CDF steps by 1/9, and
    # level 0.8 needs F >= 0.8 * 10 / 9 = 0.889: the 8th session's error.
    err = np.repeat(np.arange(1.0, 10.0), [3, 5, 2, 7, 1, 4, 6, 2, 3])
    ses = np.repeat(np.arange(9), [3, 5, 2, 7, 1, 4, 6, 2, 3])
    assert session_quantile(err, ses, 0.8) == 8.0


def test_each_session_counts_once_however_many_windows():
    # One long session of large errors must not dominate nine short ones of small errors.
    err = np.concatenate([np.full(500, 50.0), np.arange(1.0, 10.0)])
    ses = np.concatenate([np.zeros(500, int), np.arange(1, 10)])
    q = session_quantile(err, ses, 0.8)
    assert q < 10.0
    assert np.quantile(err, 0.8) == 50.0  # what a per-window quantile would say


def test_too_few_sessions_withhold_the_level():
    err, ses = np.arange(10.0), np.arange(10)
    assert np.isfinite(session_quantile(err, ses, 0.9))  # 0.9 * 11 / 10 = 0.99 <= 1
    assert session_quantile(err, ses, 0.95) == np.inf  # 0.95 * 11 / 10 > 1
    cal = fit_calibration(err, ses, ["asphalt"] * 10, (10.0, 30.0))
    d = json.loads(json.dumps(cal.to_dict(), allow_nan=False))  # strict JSON
    assert d["half_width_ft"]["asphalt"]["95"] is None
    ivl = interval(20.0, [], Calibration.from_dict(d), "asphalt")
    assert ivl["95"] is None and ivl["80"] is not None


def _sessions(rng, n, sigma_session, sigma_window, surface):
    """n sessions of 5-40 windows: a session offset (its label's scatter) plus window noise."""
    m = rng.integers(5, 40, size=n)
    ses = np.repeat(np.arange(n), m)
    err = rng.normal(0, sigma_session, n)[ses] + rng.normal(0, sigma_window, ses.size)
    return 20.0 + err, np.full(ses.size, 20.0), ses, np.full(ses.size, surface)


def test_coverage_on_new_sessions_is_nominal_per_surface():
    rng = np.random.default_rng(0)
    parts = [_sessions(rng, 300, 1.0, 0.5, "asphalt"), _sessions(rng, 300, 2.0, 0.3, "concrete")]
    cal = fit_calibration(
        np.concatenate([np.abs(p - y) for p, y, _, _ in parts]),
        np.concatenate([s + 1000 * i for i, (_, _, s, _) in enumerate(parts)]),
        np.concatenate([f for _, _, _, f in parts]),
        (10.0, 30.0),
    )
    assert cal.half_width_ft["concrete"]["90"] > 1.5 * cal.half_width_ft["asphalt"]["90"]
    test = [_sessions(rng, 3000, 1.0, 0.5, "asphalt"), _sessions(rng, 3000, 2.0, 0.3, "concrete")]
    for i, (p, y, s, f) in enumerate(test):
        cov = coverage(p, y, s + 10_000 * i, f, cal)[f[0]]
        for k, lv in (("80", 0.8), ("90", 0.9), ("95", 0.95)):
            assert abs(cov[k]["coverage"] - lv) < 0.03, (f[0], k, cov[k])
    # Without the surface, the wider (concrete's) interval: asphalt is over-covered.
    p, y, s, f = test[0]
    cov = coverage(p, y, s, f, cal, surface_known=False)["asphalt"]
    assert cov["90"]["coverage"] > 0.97


def test_interval_rules_withhold_and_widen():
    cal = Calibration(
        {
            "asphalt": {"80": 1.0, "90": 2.0, "95": 3.0},
            "concrete": {"80": 2.0, "90": 4.0, "95": 5.0},
        },
        {"asphalt": 30, "concrete": 30},
        (10.0, 40.0),
    )
    assert interval(20.0, [], cal, "asphalt")["90"] == [18.0, 22.0]
    assert interval(20.0, [], cal, None)["90"] == [16.0, 24.0]  # the wider surface
    assert interval(20.0, ["resampled"], cal, "asphalt")["90"] == [17.0, 23.0]
    for flag in ("nonfinite", "clipped", "flat", "ood_spectrum", "gap"):
        assert interval(20.0, [flag], cal, "asphalt") is None
    assert interval(None, [], cal, "asphalt") is None
    assert interval(20.0, [], None, "asphalt") is None
    with pytest.raises(InputError, match="not calibrated"):
        interval(20.0, [], cal, "gravel")
    cols = interval_columns(np.array([20.0, 30.0]), ["asphalt", "concrete"], cal)
    assert list(cols) == ["lo80_ft", "hi80_ft", "lo90_ft", "hi90_ft", "lo95_ft", "hi95_ft"]
    assert cols["hi95_ft"].tolist() == [23.0, 35.0]


def test_from_dict_refuses_other_files():
    with pytest.raises(InputError):
        Calibration.from_dict({"format": "something else"})
    with pytest.raises(InputError):
        Calibration.from_dict({"format": "brakedist-calibration-1", "half_width_ft": 3})


def test_interval_figure_has_a_panel_per_surface(tmp_path, monkeypatch):
    monkeypatch.setenv("MPLCONFIGDIR", str(tmp_path))
    from brakedist.report.figures import intervals_figure, to_png

    ses = np.repeat(np.array(["a", "b", "c", "d"]), 3)
    surf = np.repeat(np.array(["asphalt", "asphalt", "concrete", "concrete"]), 3)
    y = np.repeat([10.0, 20.0, 15.0, 30.0], 3)
    p = y + np.tile([-1.0, 0.0, 1.0], 4)
    fig = intervals_figure(y, p, p - 2, p + 2, ses, surf)
    assert len(fig.axes) == 2
    assert "cover 100%" in fig.axes[0].get_title()
    assert to_png(fig)[:4] == b"\x89PNG"
