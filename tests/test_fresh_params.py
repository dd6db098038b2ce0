"""A fresh set of the same car has the data set's physics, not the defaults: a set simulated
with ``--params`` gets fresh sessions from the same parameters."""

from __future__ import annotations

import json
from dataclasses import asdict, replace
from pathlib import Path

import pytest

from brakedist.errors import InputError
from brakedist.experiments.fresh import fresh_params, simulated_with
from brakedist.sim import ProtocolConfig
from brakedist.sim.params import SimParams


def _recipe(folder: Path, cfg: ProtocolConfig, params: dict | None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "data_entry.csv").write_text("label_ft,file,valid_start,valid_stop,speed_mph\n")
    recipe = {"protocol": json.loads(json.dumps(asdict(cfg), default=list))}
    if params is not None:
        recipe["params"] = params
    (folder / "simulation.json").write_text(json.dumps(recipe))
    return folder


def _other_tyre() -> SimParams:
    p = SimParams()
    return replace(p, tire=replace(p.tire, pitches=60))


def test_fresh_params_are_the_data_sets(tmp_path):
    cfg = ProtocolConfig(sessions_per_surface=2, seed=5)
    other = _other_tyre()
    data = _recipe(tmp_path / "d", cfg, json.loads(json.dumps(other.to_dict())))
    assert fresh_params(data) == other and fresh_params(data).tire.pitches == 60
    assert simulated_with(data, cfg, other)
    assert not simulated_with(data, cfg)  # the defaults are other physics
    # A recipe without params (older) is the defaults; one without a field, its default.
    old = _recipe(tmp_path / "old", cfg, None)
    assert fresh_params(old) == SimParams() and simulated_with(old, cfg)
    partial = json.loads(json.dumps(SimParams().to_dict()))
    del partial["speedometer"]
    assert simulated_with(_recipe(tmp_path / "p", cfg, partial), cfg)


def test_a_bad_params_table_is_one_error_naming_the_recipe(tmp_path):
    cfg = ProtocolConfig(sessions_per_surface=2, seed=5)
    data = _recipe(tmp_path / "d", cfg, {"tire": {"pitches": "many"}})
    with pytest.raises(InputError, match="pitches") as err:
        fresh_params(data)
    assert "simulation.json" in str(err.value)
    assert not simulated_with(data, cfg)


def test_fresh_evaluation_simulates_with_the_data_sets_params(tmp_path, monkeypatch):
    import brakedist.experiments.fresh as fresh
    from brakedist.experiments.profiles import get_profile

    class _Stop(Exception):
        pass

    seen = {}

    def capture(out, cfg, params=None, **kw):
        seen["cfg"], seen["params"] = cfg, params
        raise _Stop

    monkeypatch.setattr(fresh, "simulate_dataset", capture)
    cfg = ProtocolConfig(sessions_per_surface=2, seed=5)
    other = _other_tyre()
    data = _recipe(tmp_path / "d", cfg, json.loads(json.dumps(other.to_dict())))

    class _Console:
        def log(self, *a):
            pass

    req = fresh.FreshRequest(None, str(data), tmp_path / "out", get_profile("quick"), 5)
    with pytest.raises(_Stop):
        fresh.fresh_evaluation(req, fresh.FoldModels({}, {}), _Console())
    assert seen["params"] == other
    assert seen["cfg"].car_seed == 5 and seen["cfg"].seed == 1005
