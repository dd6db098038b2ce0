"""The order tracker's per-surface choice between the fine and the coarse speed."""

from __future__ import annotations

import numpy as np
import pytest

from brakedist.models.speedsource import choose_speed, distance_fit

A, B = 0.7, 0.06  # d = a v + b v^2, ft with v in m/s


def _surface(rng, n_sessions=20, windows=4, label_sd=1.5):
    """Sessions at 15-25 mph, integer-ish labels with trial scatter, windows per session."""
    v = rng.uniform(6.7, 11.2, n_sessions)
    y_sess = A * v + B * v * v + rng.normal(0, label_sd, n_sessions)
    session = np.repeat(np.arange(n_sessions), windows)
    return v, y_sess, session


def _pick(cands, y_sess, session, z):
    return choose_speed(cands, y_sess[session], session, y_sess, z)[0]


def test_distance_fit_recovers_a_and_b_from_exact_data():
    v = np.linspace(6, 12, 9)
    np.testing.assert_allclose(distance_fit(v, A * v + B * v * v), [A, B], rtol=1e-10)


def test_a_tie_within_noise_keeps_the_fine_speed_where_the_plain_rule_flips():
    """Two nearly equal speeds: the plain rule hands the surface to whichever the label
    noise favours; the paired margin keeps the fine one unless the coarse clearly wins."""
    flips = 0
    for seed in range(40):
        rng = np.random.default_rng(seed)
        v, y_sess, session = _surface(rng)
        fine = v[session] * (1 + rng.normal(0, 0.002, session.size))
        coarse = v[session] * (1 + rng.normal(0, 0.02, session.size))  # 10x worse speed
        cands = {"fine": (fine, v), "coarse": (coarse, v)}
        plain = _pick(cands, y_sess, session, 0.0)
        margin = _pick(cands, y_sess, session, 2.0)
        flips += plain == "coarse"
        assert margin == "fine", seed
    assert flips >= 1  # the plain rule does flip on label noise alone (else: no test)


def test_a_fine_speed_locked_onto_noise_loses_to_the_coarse_one():
    for seed in range(10):
        rng = np.random.default_rng(100 + seed)
        v, y_sess, session = _surface(rng, n_sessions=12)
        lost = v[session] * (1 + rng.uniform(-0.25, 0.25, session.size))  # random peaks
        coarse = v[session] * (1 + rng.normal(0, 0.04, session.size))
        pick, coef, mae = choose_speed(
            {"fine": (lost, v), "coarse": (coarse, v)}, y_sess[session], session, y_sess, 2.0
        )
        assert pick == "coarse", seed
        assert mae["coarse"] < mae["fine"]
        np.testing.assert_allclose(coef, distance_fit(v, y_sess))


@pytest.mark.parametrize("z", [0.0, 2.0])
def test_the_returned_maes_are_over_windows_whatever_the_rule(z):
    rng = np.random.default_rng(7)
    v, y_sess, session = _surface(rng)
    fine = v[session]
    coarse = v[session] * 1.01
    _, _, mae = choose_speed(
        {"fine": (fine, v), "coarse": (coarse, v)}, y_sess[session], session, y_sess, z
    )
    c = distance_fit(v, y_sess)
    expect = np.mean(np.abs(c[0] * fine + c[1] * fine**2 - y_sess[session]))
    assert mae["fine"] == pytest.approx(expect)
