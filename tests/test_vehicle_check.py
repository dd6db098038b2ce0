"""The order tracker's vehicle check: a changed tyre is told from many windows, not one."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from brakedist.cli import app
from brakedist.models.ordertrack_config import OrderTrackConfig
from brakedist.models.vehicle_check import apply_vehicle_check, vehicle_check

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


def test_readme_tracker_example_runs(quick_reproduction, tmp_path, monkeypatch, capsys):
    """The README's order-tracker example, exactly as shown, on a reproduction's tracker
    (RUN) and its fresh sessions' windows (X)."""
    import re
    from pathlib import Path

    from brakedist.data import build_windows, gather, load_dataset

    out, code, _ = quick_reproduction
    assert code == 0
    readme = Path(__file__).resolve().parents[1] / "README.md"
    section = readme.read_text().split("## Python API", 1)[1].split("\n## ", 1)[0]
    block = re.findall(r"```python\n(.*?)```", section, flags=re.S)[1]
    (tmp_path / "RUN").symlink_to(out)
    monkeypatch.chdir(tmp_path)
    ds = load_dataset(out / "fresh_data")
    X = gather(ds, build_windows(ds, range(ds.n_sessions), 6288, hop=6288))
    exec(compile(block, str(readme), "exec"), {"__name__": "__readme__", "X": X})
    share, refit = capsys.readouterr().out.split()
    assert 0 <= float(share) <= 1 and refit in ("True", "False", "None")


def test_a_data_set_at_another_sample_rate_is_one_clear_error(quick_reproduction, tiny_dataset):
    from brakedist.data import load_dataset
    from brakedist.errors import InputError
    from brakedist.models.ordertrack import OrderTracker
    from brakedist.models.vehicle_check import check_dataset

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
    tyre fits, 75 pitches (tones +11 %) does not; concrete shows it most."""
    from brakedist.data import build_windows, load_dataset
    from brakedist.experiments.fresh import fit_ordertrack
    from brakedist.models.vehicle_check import check_dataset
    from brakedist.sim import ProtocolConfig, load_params, simulate_dataset

    def sim(name, seed, n, toml=""):
        (tmp_path / f"{name}.toml").write_text(toml)
        cfg = ProtocolConfig(seed=seed, car_seed=0, sessions_per_surface=n)
        params = load_params(tmp_path / f"{name}.toml")
        return load_dataset(simulate_dataset(tmp_path / name, cfg, params, progress=False))

    tr = sim("train", 0, 8)
    tracker = fit_ordertrack(tr, build_windows(tr, range(tr.n_sessions), 6288))
    same = check_dataset(tracker, sim("same", 900, 6))
    other = check_dataset(tracker, sim("p75", 900, 6, "[tire]\npitches = 75\n"))
    assert same["refit"] is False and other["refit"] is True
    assert other["by_surface"]["concrete"] > 2 * same["by_surface"]["concrete"]
