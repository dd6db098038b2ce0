"""The order tracker's per-surface choice between the fine and the coarse speed."""

from __future__ import annotations

import numpy as np
import pytest

from brakedist.models.ordertrack.speedsource import choose_speed, distance_fit, distance_fit_shared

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


def test_shared_fit_recovers_one_a_and_a_b_per_surface_from_exact_data():
    v = np.tile(np.linspace(6, 12, 6), 2)
    group = np.repeat([0, 1], 6)
    b = np.array([B, 0.8 * B])
    coef = distance_fit_shared(v, A * v + b[group] * v * v, group, 2)
    np.testing.assert_allclose(coef, [[A, B], [A, 0.8 * B]], rtol=1e-10)


def test_one_lag_for_all_surfaces_predicts_better_where_the_lag_is_shared():
    """The physics the fit assumes (the brake lag does not depend on the road): with one
    ``a`` for all surfaces, trial scatter costs less on new speeds than with four
    parameters, averaged over 200 draws of 20 noisy sessions a surface."""
    grid = np.linspace(5.5, 12.5, 15)
    b = np.array([B, 0.9 * B])
    err = {"shared": [], "per_surface": []}
    for seed in range(200):
        rng = np.random.default_rng(seed)
        v = rng.uniform(5.8, 12.2, 40)
        group = np.repeat([0, 1], 20)
        y = A * v + b[group] * v * v + rng.normal(0, 1.5, 40)
        shared = distance_fit_shared(v, y, group, 2)
        for g in (0, 1):
            truth = A * grid + b[g] * grid**2
            per = distance_fit(v[group == g], y[group == g])
            for name, c in (("shared", shared[g]), ("per_surface", per)):
                err[name].append(np.mean((c[0] * grid + c[1] * grid**2 - truth) ** 2))
    assert np.mean(err["shared"]) < 0.8 * np.mean(err["per_surface"]), {
        k: np.mean(e) for k, e in err.items()
    }
