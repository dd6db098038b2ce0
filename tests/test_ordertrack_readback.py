"""The order tracker's distance fit is made on the speeds its prediction reads
(``OrderTrackConfig.read_fit``, ``models.ordertrack.match.read_back``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import brakedist.models.ordertrack.fit as ot
from brakedist.models.contract import WindowMeta
from brakedist.models.ordertrack import OrderTracker
from brakedist.models.ordertrack.config import OrderTrackConfig
from brakedist.units import MPH
from test_ordertrack import FS, _car, _sessions


@pytest.fixture(scope="module")
def train():
    rng = np.random.default_rng(5)
    return _sessions(rng, _car(rng), 12)


def _fit_and_read(monkeypatch, train, cfg, last_pin_error=0.0):
    """Fit, capturing the session speeds the distance fit is made on; then read the training
    windows back through prediction; the asphalt sessions' median log gap between the two.
    ``last_pin_error``: added to the first surface's last pin of the template/speed
    alternation, as on the car where that alternation does not settle (the template stays
    where it was built, the speeds move)."""
    X, y, g, s, vnom, _ = train
    seen, calls = {}, {"n": 0}
    real_pin, real_fit = ot.trim_mean, ot.distance_fit_shared

    def pin(x, p):
        calls["n"] += 1
        return real_pin(x, p) + (last_pin_error if calls["n"] == cfg.n_iter else 0.0)

    def fit(v, *a):
        seen["v"] = np.array(v)
        return real_fit(v, *a)

    monkeypatch.setattr(ot, "trim_mean", pin)
    monkeypatch.setattr(ot, "distance_fit_shared", fit)
    tracker = OrderTracker(FS, cfg).fit(X, y, WindowMeta(groups=g, surface=s, speed_mph=vnom / MPH))
    monkeypatch.undo()
    det = tracker.predict_details(X)
    ids = np.unique(g)
    read = np.array([np.median(det["speed_mps"][g == i]) for i in ids])
    asphalt = np.array([s[g == i][0] == "asphalt" for i in ids])
    return float(np.median(np.log(read / seen["v"])[asphalt]))


def test_fit_speeds_are_the_read_speeds_where_the_alternation_does_not_settle(monkeypatch, train):
    on = OrderTrackConfig()
    off = dataclasses.replace(on, read_fit=False)
    # Without the read-back, a 2 % last pin on asphalt leaves the fit 2 % off what is read
    # (shared out with concrete by the pooled pin): the check below can fail.
    gap_off = _fit_and_read(monkeypatch, train, off, last_pin_error=0.02)
    assert abs(gap_off) > 0.008
    gap_on = _fit_and_read(monkeypatch, train, on, last_pin_error=0.02)
    assert abs(gap_on) < 0.002
    # And with nothing injected the two agree as closely.
    gap_plain = _fit_and_read(monkeypatch, train, on)
    assert abs(gap_plain) < 0.002


def test_read_back_reads_the_spectra_not_the_search_centre(train):
    X, y, g, s, vnom, v_true = train
    tracker = OrderTracker(FS).fit(X, y, WindowMeta(groups=g, surface=s, speed_mph=vnom / MPH))
    st, cfg = tracker.state, tracker.config
    from brakedist.models.ordertrack.logspec import spectra

    S, _ = spectra(X, FS, cfg, st.grid.lo_hz, st.grid.hi_hz)
    pick = np.array([tracker.surfaces.index(x) for x in s])
    kw = dict(kr=tuple(st.shift_range), band=tuple(st.band_bins), cfg=cfg)
    args = (S, st.fixed, st.templates, st.surface_offset, pick)
    exact = ot.read_back(*args, v_true, **kw)
    for factor in (0.97, 1.03):  # the centre 3 % off either way, within the search
        off = ot.read_back(*args, v_true * factor, **kw)
        # (a noisy window may find a chance peak in the moved range)
        assert np.isclose(off, exact, rtol=1e-6).mean() >= 0.95
    # And it is a reading: the true speeds, not the centres, up to one common factor for
    # most windows (this comb lets some lock one order, 1.5 %, off: test_ordertrack).
    ratio = np.log(exact / v_true)
    assert np.mean(np.abs(ratio - np.median(ratio)) < 0.003) >= 0.5
