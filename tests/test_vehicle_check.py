"""The order tracker's vehicle check: a changed tyre is told from many windows, not one."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from brakedist.cli import app
from brakedist.models.ordertrack.config import OrderTrackConfig
from brakedist.models.ordertrack.vehicle_check import apply_vehicle_check, vehicle_check

CFG = OrderTrackConfig()  # threshold 25 % over at least 100 windows


def _det(ood, fallback=None):
    n = len(ood)
    return {
        "distance_ft": np.full(n, 20.0),
        "coarse_distance_ft": np.full(n, 25.0),
        "speed_mps": np.full(n, 9.0),
        "coarse_speed_mps": np.full(n, 10.0),
        "ood": np.asarray(ood, bool),
        "fallback": np.asarray(ood if fallback is None else fallback, bool),
    }


def test_the_verdict_is_the_share_of_ood_windows_against_the_threshold():
    ood = np.zeros(200, bool)
    ood[:49] = True  # 24.5 %: below
    v = vehicle_check(ood, CFG)
    assert v["windows"] == 200 and v["ood_share"] == pytest.approx(0.245) and v["refit"] is False
    ood[49] = True  # 25 %: at the threshold
    assert vehicle_check(ood, CFG)["refit"] is True
    # Fewer windows than the minimum: no verdict, whatever the share.
    assert vehicle_check(np.ones(99, bool), CFG)["refit"] is None
    assert vehicle_check(np.zeros(0, bool), CFG) == {
        "windows": 0,
        "ood_share": None,
        "threshold": 0.25,
        "min_windows": 100,
        "refit": None,
    }


def test_a_vehicle_out_of_fit_falls_back_whole_and_says_which_windows_moved():
    ood = np.r_[np.ones(40, bool), np.zeros(60, bool)]
    fallback = ood.copy()
    fallback[40:50] = True  # on a fallback surface already: not moved by the check
    det, v = apply_vehicle_check(_det(ood, fallback), CFG)
    assert v["refit"] is True
    assert np.all(det["distance_ft"] == 25.0) and np.all(det["speed_mps"] == 10.0)
    assert det["fallback"].all()
    assert det["vehicle"].sum() == 50 and not det["vehicle"][:50].any()


def test_a_vehicle_that_fits_keeps_every_window_as_it_was():
    ood = np.zeros(150, bool)
    ood[:10] = True
    raw = _det(ood)
    det, v = apply_vehicle_check(raw, CFG)
    assert v["refit"] is False
    assert det["distance_ft"] is raw["distance_ft"] and not det["vehicle"].any()


def test_check_vehicle_reads_a_data_set_with_the_model_of_a_reproduction(quick_reproduction):
    """The CLI over a reproduction's own tracker and its fresh sessions of the same car."""
    out, code, _ = quick_reproduction
    assert code == 0
    model = next((out / "runs" / "ordertrack" / "session").glob("fold*/model.npz"))
    res = CliRunner().invoke(app, ["check-vehicle", str(model), str(out / "fresh_data"), "--json"])
    assert res.exit_code == 0, res.output
    v = json.loads(res.output)
    assert v["sessions"] > 0 and v["windows"] > 0 and 0 <= v["ood_share"] <= 1
    assert set(v["by_surface"]) == {"asphalt", "concrete"}
    # The same car's fresh sessions: no refit (or too few windows to say).
    assert v["refit"] in (False, None)
    text = CliRunner().invoke(app, ["check-vehicle", str(model.parent), str(out / "fresh_data")])
    assert text.exit_code == 0 and "windows" in text.output and "threshold 25%" in text.output


def test_docs_tracker_example_runs(quick_reproduction, tmp_path, monkeypatch, capsys):
    """The order-tracker example of docs/ordertrack.md, exactly as shown, on a
    reproduction's tracker (RUN) and its fresh sessions' windows (X)."""
    import re
    from pathlib import Path

    from brakedist.data import build_windows, gather, load_dataset

    out, code, _ = quick_reproduction
    assert code == 0
    page = Path(__file__).resolve().parents[1] / "docs" / "ordertrack.md"
    section = page.read_text().split("## Using it", 1)[1].split("\n## ", 1)[0]
    (block,) = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    # RUN: a tracker's run folder, as `brakedist train` writes it (one of the reproduction's)
    (tmp_path / "RUN").symlink_to(out / "runs" / "ordertrack" / "session" / "fold0")
    monkeypatch.chdir(tmp_path)
    ds = load_dataset(out / "fresh_data")
    X = gather(ds, build_windows(ds, range(ds.n_sessions), 6288, hop=6288))
    exec(compile(block, str(page), "exec"), {"__name__": "__docs__", "X": X})
    share, refit = capsys.readouterr().out.split()
    assert 0 <= float(share) <= 1 and refit in ("True", "False", "None")


def test_a_data_set_at_another_sample_rate_is_one_clear_error(quick_reproduction, tiny_dataset):
    from brakedist.data import load_dataset
    from brakedist.errors import InputError
    from brakedist.models.ordertrack import OrderTracker
    from brakedist.models.ordertrack.vehicle_check import check_dataset

    out, code, _ = quick_reproduction
    assert code == 0
    tracker = OrderTracker.load(next((out / "runs" / "ordertrack").glob("*/fold*/model.npz")))
    tracker.sample_rate = 2 * tracker.sample_rate  # as if fitted on a 50 kS/s recorder
    with pytest.raises(InputError, match="sampled at"):
        check_dataset(tracker, load_dataset(tiny_dataset))


def test_check_vehicle_refuses_a_model_that_is_not_a_tracker(tmp_path, tiny_dataset):
    bad = tmp_path / "model.onnx"
    bad.write_bytes(b"x")
    res = CliRunner().invoke(app, ["check-vehicle", str(bad), str(tiny_dataset)])
    assert res.exit_code == 2 and "ordertrack model.npz" in res.output
    res = CliRunner().invoke(app, ["check-vehicle", str(tmp_path / "gone.npz"), str(tiny_dataset)])
    assert res.exit_code == 2 and "no such model file" in res.output


@pytest.mark.slow
def test_another_tyre_is_caught_on_simulated_sessions_and_the_same_one_is_not(tmp_path):
    """Trained on the default tyre (8 sessions a surface), tested on 6 a surface: the same
    tyre fits, 75 pitches (tones +11 %) does not; concrete shows it most. On the bright
    profile: the check reads the tread comb, which the cabin family's faint default car
    barely carries (there a pitch change is not caught: docs/ordertrack.md)."""
    from brakedist.data import build_windows, load_dataset
    from brakedist.models.contract import fit_windows
    from brakedist.models.ordertrack.vehicle_check import check_dataset
    from brakedist.sim import ProtocolConfig, load_params, simulate_dataset
    from brakedist.sim.profiles import profile_text

    def sim(name, seed, n, toml=""):
        (tmp_path / f"{name}.toml").write_text(profile_text("bright") + "\n" + toml)
        cfg = ProtocolConfig(seed=seed, car_seed=0, sessions_per_surface=n)
        params = load_params(tmp_path / f"{name}.toml")
        return load_dataset(simulate_dataset(tmp_path / name, cfg, params, progress=False))

    tr = sim("train", 0, 8)
    tracker = fit_windows("ordertrack", tr, build_windows(tr, range(tr.n_sessions), 6288))
    same_ds, other_ds = sim("same", 900, 6), sim("p75", 900, 6, "[tire]\npitches = 75\n")
    same, other = check_dataset(tracker, same_ds), check_dataset(tracker, other_ds)
    assert same["refit"] is False and other["refit"] is True
    assert other["by_surface"]["concrete"] > 2 * same["by_surface"]["concrete"]

    # The same on a stream of whole sessions (run-up, brake, standstill), as `brakedist
    # stream model.npz` reads them: only the steady hops count.
    import io

    from brakedist.data.layout import SESSIONS_DIR
    from brakedist.deploy.runtime import load_predictor
    from brakedist.deploy.stream import Streamer, run_stream

    tracker.save(tmp_path / "model.npz")
    for ds, refit in ((same_ds, False), (other_ds, True)):
        lines = [b"time_s,ax_g,ay_g,az_g\n"]
        for e in ds.entries:
            lines += (ds.root / SESSIONS_DIR / e.file).read_bytes().splitlines(True)[1:]
        buf = io.StringIO()
        run_stream(Streamer(load_predictor(tmp_path / "model.npz")), lines, buf)
        last = json.loads(buf.getvalue().splitlines()[-1])["vehicle"]
        assert last["hops"] == 200 and last["refit"] is refit, last


# ---- on a stream: steady hops only, over the span of vehicle_min_windows windows ----------

L = 6288


def _windows(n, ax_mean=0.0, vib=0.01, seed=0):
    """``n`` windows: noise of ``vib`` g rms on each axis, ``ax_mean`` g on the first."""
    x = vib * np.random.default_rng(seed).standard_normal((n, 3, L)).astype(np.float32)
    x[:, 0] += ax_mean
    return x


def test_a_steady_window_is_neither_braking_nor_standing():
    from brakedist.models.ordertrack.vehicle_check import STEADY_AX_G, rolling_level, steady_windows

    cruise, braking, standing = _windows(4), _windows(4, ax_mean=-0.3), _windows(4, vib=0.001)
    floor = 0.5 * float(np.median(rolling_level(cruise)))
    assert steady_windows(cruise, floor).all()
    assert not steady_windows(braking, floor).any()
    assert not steady_windows(standing, floor).any()
    # A file from before the rolling floor: the longitudinal test alone.
    assert steady_windows(standing, None).all() and not steady_windows(braking, None).any()
    edge = _windows(2, ax_mean=STEADY_AX_G * 0.9)
    assert steady_windows(edge, floor).all()


def test_the_monitor_judges_the_last_steady_hops_and_follows_a_change():
    from brakedist.models.ordertrack.vehicle_check import VehicleMonitor

    mon = VehicleMonitor(CFG, 0.005, L, L // 2)
    assert mon.hops == 2 * CFG.vehicle_min_windows  # hops overlap by half
    steady, braking = _windows(1), _windows(1, ax_mean=-0.4)
    # Braking hops flagged ood do not count, whatever their number.
    for _ in range(300):
        assert not mon.update(braking, [True])[0]
    assert mon.verdict() == {"hops": 0, "ood_share": None, "refit": None}
    # Steady hops: no verdict before `hops` of them, then the share against the threshold.
    x = np.repeat(steady, 50, 0)
    for k in range(mon.hops // 50):
        refit = mon.update(x, np.arange(50) % 2 == 0)  # half ood
        last = k == mon.hops // 50 - 1  # the verdict comes with the last window of the span
        assert refit.tolist() == [False] * 49 + [last] and mon.verdict()["hops"] == 50 * (k + 1)
    assert mon.verdict()["refit"] is True and mon.verdict()["ood_share"] == 0.5
    # The vehicle fits again (the old tyre back on): once enough clean hops have rolled in.
    refit = mon.update(np.repeat(steady, mon.hops, 0), np.zeros(mon.hops, bool))
    assert refit[0] and not refit[-1] and mon.verdict()["refit"] is False


def test_a_watched_tracker_falls_back_whole_flags_vehicle_and_streams_the_verdict(
    quick_reproduction, monkeypatch
):
    """The plumbing, with the tracker's ood flags forced: under watch_vehicle a refit moves
    every window to the coarse distance, flagged; each stream line carries the verdict."""
    import io

    from brakedist.data import build_windows, gather, load_dataset
    from brakedist.deploy.runtime import load_predictor
    from brakedist.deploy.stream import Streamer, run_stream
    from brakedist.models.ordertrack.vehicle_check import steady_windows

    out, code, _ = quick_reproduction
    assert code == 0
    model = next((out / "runs" / "ordertrack" / "session").glob("fold*/model.npz"))
    ds = load_dataset(out / "fresh_data")
    X = gather(ds, build_windows(ds, range(ds.n_sessions), L))
    pred = load_predictor(model)
    assert pred.tracker.state.rolling_floor_g[0] > 0
    real = pred.tracker.predict_details
    monkeypatch.setattr(
        pred.tracker, "predict_details", lambda x: {**real(x), "ood": np.ones(len(x), bool)}
    )
    pred.watch_vehicle(L // 2)
    pred.monitor.hops = 8  # a short span, so that the test needs few windows
    est, flags = pred.predict_flagged(X[:12])
    steady = steady_windows(X[:12], pred.tracker.state.rolling_floor_g[0])
    want = np.cumsum(steady) >= 8
    assert steady.sum() >= 8  # the same car's constant-speed spans are steady
    assert ["vehicle" in f for f in flags] == want.tolist()
    np.testing.assert_allclose(est[want], real(X[:12])["coarse_distance_ft"][want])
    assert all("ood_tones" in f for f in flags)
    assert all("fallback" in f for f, w in zip(flags, want, strict=True) if w)

    # A stream of one session's constant-speed span: each line carries the verdict so far.
    sig = np.asarray(ds.valid(0))
    t = np.arange(len(sig)) / ds.sample_rate
    lines = [b"time_s,ax_g,ay_g,az_g\n"] + [
        b"%.9f,%.9g,%.9g,%.9g\n" % (ti, *row) for ti, row in zip(t, sig.tolist(), strict=True)
    ]
    spred = load_predictor(model)  # one predictor for both: the second stream is unwatched
    for check in (True, False):
        buf = io.StringIO()
        run_stream(Streamer(spred, vehicle_check=check), lines, buf)
        recs = [json.loads(s) for s in buf.getvalue().splitlines()]
        assert recs and all(("vehicle" in r) == check for r in recs)
        if check:
            hops = [r["vehicle"]["hops"] for r in recs]
            assert hops == sorted(hops) and 0 < hops[-1] <= len(recs)
            assert all(r["vehicle"]["refit"] is None for r in recs)  # too few hops to say
