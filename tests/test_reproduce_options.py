"""brakedist reproduce --devices: the option reaches every training, as train --devices does
(each training spawning its processes), and a distributed launcher is refused."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from typer.testing import CliRunner

from brakedist.cli import app

runner = CliRunner()


class _Stop(Exception):
    """Raised by the stand-in trainer: nothing is trained."""


class _Tracker:
    """A stand-in for the fitted order tracker (its fit is not this test's)."""

    speed_fusion = None  # fitted without a speed channel
    context_samples = 0  # reads its window alone

    def predict_details(self, x):
        return {"distance_ft": np.zeros(len(x)), "speed_mps": np.zeros(len(x))}

    def save(self, path):
        pass

    def macs_per_window(self, length):
        return {"total": 0}


def _stand_ins(monkeypatch) -> dict:
    """The reproduction's trainers and fits replaced; returns what the trainers were given."""
    import brakedist.experiments.reproduce as rp
    import brakedist.experiments.rows as rows

    seen: dict = {}

    def sweep(ds, data, out, *, overrides, **kw):
        seen["sweep"] = dict(overrides)
        return {"chosen_length": 6288}

    def train(spec, out, **kw):
        seen["train"] = spec
        raise _Stop

    monkeypatch.setattr(rp, "run_sweep", sweep)
    monkeypatch.setattr(rows, "train_run", train)
    monkeypatch.setattr(rows, "fit_peer", lambda *a, **k: None)
    monkeypatch.setattr(rows, "fit_windows", lambda *a, **k: _Tracker())
    return seen


@pytest.mark.parametrize("devices", [1, 2])
def test_reproduce_passes_devices_to_the_trainer(tiny_dataset, tmp_path, monkeypatch, devices):
    from brakedist.experiments.profiles import get_profile
    from brakedist.experiments.reproduce import reproduce

    seen = _stand_ins(monkeypatch)
    with pytest.raises(_Stop):
        reproduce(
            tiny_dataset, tmp_path / "r", "quick", devices=devices, progress=False, report=False
        )
    prof = get_profile("quick")
    spec = seen["train"]
    assert spec.model == prof.models[0].name  # the first model row's first fold
    if devices == 1:  # as train: the default leaves the runs' overrides as they were
        assert seen["sweep"] == prof.sweep_overrides
        assert spec.overrides == prof.models[0].overrides
    else:  # each training spawns its processes from the one running the reproduction
        scale = {"devices": devices, "strategy": "ddp_spawn"}
        assert seen["sweep"] == {**prof.sweep_overrides, **scale}
        assert spec.overrides == {**prof.models[0].overrides, **scale}
    # The trainer's own config takes it as `train --devices` sets it.
    from brakedist.train.config import TrainConfig

    cfg = TrainConfig.from_preset(spec.preset, **spec.overrides)
    assert cfg.devices == devices
    assert cfg.strategy == ("auto" if devices == 1 else "ddp_spawn")


def test_reproduce_cli_devices_reaches_reproduce(tmp_path, monkeypatch):
    import brakedist.experiments.reproduce as rp

    got = {}

    def fake(data, out, profile, **kw):
        got.update(kw, profile=profile)
        return SimpleNamespace(headline={})

    monkeypatch.setattr(rp, "reproduce", fake)
    res = runner.invoke(
        app,
        ["reproduce", "--profile", "quick", "--devices", "2", "--quiet", "--out", str(tmp_path)],
    )
    assert res.exit_code == 0, res.output
    assert got["devices"] == 2 and getattr(got["profile"], "name", got["profile"]) == "quick"
    res = runner.invoke(app, ["reproduce", "--profile", "quick", "--quiet", "--out", str(tmp_path)])
    assert res.exit_code == 0 and got["devices"] == 1


def test_reproduce_refuses_devices_below_one(tmp_path):
    res = runner.invoke(
        app, ["reproduce", "--profile", "quick", "--devices", "0", "--out", str(tmp_path / "r")]
    )
    assert res.exit_code == 2 and "--devices" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "r").exists()  # refused before anything was simulated


def test_reproduce_speed_channel_simulates_the_default_set_with_it(tmp_path, monkeypatch):
    """--speed-channel reaches reproduce, which simulates the default set with the channel
    (the fresh set inherits it from simulation.json); with --data it is refused."""
    import brakedist.experiments.reproduce as rp
    from brakedist.errors import InputError

    seen = {}

    def simulate(data, cfg, **kw):
        seen["cfg"] = cfg
        raise _Stop

    monkeypatch.setattr(rp, "simulate_dataset", simulate)
    with pytest.raises(_Stop):
        rp.reproduce(None, tmp_path / "r", "quick", progress=False, speed_channel=True)
    assert seen["cfg"].speed_channel is True
    with pytest.raises(_Stop):
        rp.reproduce(None, tmp_path / "r2", "quick", progress=False)
    assert seen["cfg"].speed_channel is False
    with pytest.raises(InputError, match="brings its own"):
        rp.reproduce(tmp_path, tmp_path / "r3", "quick", progress=False, speed_channel=True)

    got = {}

    def fake(data, out, profile, **kw):
        got.update(kw)
        return SimpleNamespace(headline={})

    monkeypatch.setattr(rp, "reproduce", fake)
    args = ["reproduce", "--profile", "quick", "--quiet", "--out", str(tmp_path / "c")]
    assert runner.invoke(app, [*args, "--speed-channel"]).exit_code == 0
    assert got["speed_channel"] is True


@pytest.mark.parametrize(
    "env",
    [
        {"TORCHELASTIC_RUN_ID": "x", "RANK": "0", "LOCAL_RANK": "0", "WORLD_SIZE": "2"},
        {"SLURM_NTASKS": "2", "SLURM_PROCID": "1", "SLURM_JOB_NAME": "job"},
    ],
)
def test_reproduce_refuses_a_distributed_launcher(tmp_path, monkeypatch, env):
    """Under torchrun or srun every rank would run the whole reproduction: one line, exit 2,
    before anything is written."""
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    res = runner.invoke(
        app, ["reproduce", "--profile", "quick", "--devices", "2", "--out", str(tmp_path / "r")]
    )
    assert res.exit_code == 2 and "start it once" in res.output, res.output
    assert "Traceback" not in res.output and not (tmp_path / "r").exists()
