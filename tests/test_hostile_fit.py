"""The tracker's distance fit keeps to the physics its own model file checks.

``d = a v + b v^2``: the file refuses a lag ``a < 0`` or a braking term ``b <= 0`` (distances
would be <= 0 at some speed), so the fit must never produce one, on any labels. On 3 and 5
sessions a surface the free least squares did (4 of 24 fits, 1 of 25); every fit here is
saved and loaded back.
"""

from __future__ import annotations

import numpy as np
import pytest

from brakedist.models.contract import WindowMeta
from brakedist.models.ordertrack import MPH, OrderTracker
from brakedist.models.ordertrack.speedsource import distance_fit, distance_fit_shared

FS, L = 25_000.0, 4096


def _labels_ok(coef: np.ndarray) -> bool:
    a, b = np.asarray(coef, float).reshape(-1, 2).T
    return bool(((a >= 0) & (b > 0)).all())


@pytest.mark.parametrize(
    "v, y",
    [
        ([5.0, 6.0, 7.0], [30.0, 20.0, 10.0]),  # distances falling with speed: a lag > 0 only
        ([5.0, 6.0, 7.0], [1.0, 40.0, 2.0]),
        ([6.7, 6.7, 6.8], [50.0, 1.0, 12.0]),  # nearly one speed
        ([8.9, 8.9, 8.9], [20.0, 21.0, 22.0]),  # exactly one speed: a rank-deficient fit
        ([6.7, 8.9, 11.2], [12.0, 21.0, 32.0]),  # a physical set: left as least squares
    ],
)
def test_distance_fits_are_physical_on_any_labels(v, y):
    c = distance_fit(np.array(v), np.array(y))
    assert _labels_ok(c), c
    free = np.linalg.lstsq(np.stack([v, np.square(v)], 1), y, rcond=None)[0]
    if _labels_ok(free):  # inside the bounds the bounded fit is least squares itself
        np.testing.assert_allclose(c, free, rtol=1e-9)
    g = np.array([0, 0, 0, 1, 1, 1])
    shared = distance_fit_shared(np.r_[v, v], np.r_[y, y[::-1]], g, 2)
    assert _labels_ok(shared) and shared[0, 0] == shared[1, 0], shared


def _tiny_sessions(rng: np.random.Generator, n_per: int):
    """White-noise windows with a wheel comb, and labels scattered by +-6 ft (what makes the
    free fit of few sessions leave the physical range)."""
    t = np.arange(L) / FS
    X, y, g, s, vnom = [], [], [], [], []
    for sid in range(2 * n_per):
        surface = ("asphalt", "concrete")[sid // n_per]
        nominal = (15.0, 20.0, 25.0)[sid % 3]
        v = (nominal + rng.uniform(-2, 2)) * MPH
        label = max(2.0, (0.2 * v + v * v / (2 * 0.8 * 9.81)) / 0.3048 + rng.uniform(-6, 6))
        for _ in range(2):
            comb = sum(np.sin(2 * np.pi * k * v / 2.03 * t + k) for k in range(60, 75))
            x = 1e-3 * comb + rng.normal(0, 1e-3, L)
            X.append(np.stack([x, 0.5 * x, 0.3 * x]))
            y.append(label)
            g.append(sid)
            s.append(surface)
            vnom.append(nominal)
    return np.asarray(X, np.float32), np.array(y), np.array(g), np.array(s), np.array(vnom)


@pytest.mark.parametrize("n_per", [3, 5])
def test_small_fits_round_trip_through_their_file(n_per, tmp_path):
    for seed in range(4):
        X, y, g, s, vnom = _tiny_sessions(np.random.default_rng([seed, n_per]), n_per)
        tracker = OrderTracker(FS).fit(X, y, WindowMeta(groups=g, surface=s, speed_mph=vnom))
        path = tmp_path / f"m{seed}.npz"
        tracker.save(path)
        again = OrderTracker.load(path)  # the file check that refused such fits before
        np.testing.assert_array_equal(again.predict(X), tracker.predict(X))
        assert (tracker.predict(X) > 0).all()
