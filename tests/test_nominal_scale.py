"""The common speed scale pinned by the nominal column (``models.ordertrack.scale.pin_scale``)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import trim_mean

from brakedist.models.ordertrack.scale import MIN_SESSIONS, pin_scale
from brakedist.units import MPH

NOMINAL = np.repeat([15.0, 20.0, 25.0], 17)[:50] * MPH
TRUE_LOG_FACTOR = np.log(1.03)  # the tracker's speeds read 3 % slow


def _draws(errors_mph, n=40, seed=0, noise=0.002):
    """(nominal, tracker speeds) of ``n`` simulated data sets: exact speed = nominal + the
    drivers' error, read by the tracker 3 % slow with a little per-session noise."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        v = NOMINAL + errors_mph(rng, NOMINAL.size) * MPH
        yield NOMINAL, v * np.exp(rng.normal(0, noise, v.size)) / 1.03


def _rms(errors_mph, estimator, **kw):
    e = [estimator(vn, est) - TRUE_LOG_FACTOR for vn, est in _draws(errors_mph, **kw)]
    return float(np.sqrt(np.mean(np.square(e))))


def new(vn, est):
    return pin_scale(vn, est, n_boot=0)["log_factor"]


def old(vn, est):
    return trim_mean(np.log(vn) - np.log(est), 0.2)


def flat(rng, n):
    return rng.uniform(-2, 2, n)


def central(rng, n):
    return np.clip(rng.normal(0, 0.8, n), -2, 2)


def test_a_flat_band_pins_the_scale_several_times_tighter_than_its_mean():
    """Drivers spread evenly over +-2 mph: the band's edges pin the factor ~1/n, not 1/sqrt(n)."""
    r_new, r_old = _rms(flat, new), _rms(flat, old)
    assert r_new < 0.5 * r_old, (r_new, r_old)


def test_errors_crowding_the_centre_lose_nothing_against_the_mean():
    """Normal-like errors: the fitted shape is ~normal and the location ~the mean."""
    r_new, r_old = _rms(central, new), _rms(central, old)
    assert r_new < 1.1 * r_old, (r_new, r_old)


@pytest.mark.parametrize("stray", [1.05, 1.3])
def test_a_session_tracked_on_the_wrong_peak_does_not_undo_it(stray):
    """One session 5 % (within reach of the band) or 30 % (left out) off: still well under
    the trimmed mean's error on clean and stray data alike."""

    def with_stray(estimator):
        def f(vn, est):
            est = est.copy()
            est[0] *= stray
            return estimator(vn, est)

        return f

    r_new, r_old = _rms(flat, with_stray(new)), _rms(flat, with_stray(old))
    assert r_new < 0.75 * r_old, (r_new, r_old)
    assert r_new < 0.75 * _rms(flat, old)


@pytest.mark.parametrize("errors_mph", [flat, central], ids=["flat", "central"])
def test_stated_standard_error_matches_the_spread_of_the_estimate(errors_mph):
    se = [pin_scale(vn, est, n_boot=60)["se"] for vn, est in _draws(errors_mph, n=8, seed=1)]
    rms = _rms(errors_mph, new, seed=2)
    assert 0.6 < np.mean(se) / rms < 1.6, (np.mean(se), rms)


def test_exact_speeds_give_the_factor_and_the_shape():
    rng = np.random.default_rng(3)
    v = NOMINAL + rng.uniform(-2, 2, NOMINAL.size) * MPH
    fit = pin_scale(NOMINAL, v / 1.03)
    assert fit["log_factor"] == pytest.approx(TRUE_LOG_FACTOR, abs=0.004)
    assert fit["beta"] >= 8
    assert 0 < fit["se"] < 0.005


def test_too_few_sessions_keep_the_trimmed_mean():
    vn, est = NOMINAL[: MIN_SESSIONS - 1], NOMINAL[: MIN_SESSIONS - 1] * 0.97
    fit = pin_scale(vn, est)
    assert fit["beta"] is None
    assert fit["log_factor"] == pytest.approx(old(vn, est))
