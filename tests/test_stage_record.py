"""benchmarks/stage_record.py: a reproduction folder's finished stages, each training fold
with its run's own measurements."""

from __future__ import annotations

import json
from pathlib import Path

from brakedist.experiments import reproduce as rep
from brakedist.experiments.profiles import get_profile
from brakedist.experiments.stages import Context, DataResult, FoldResult, save_stage
from conftest import load_module

ROOT = Path(__file__).resolve().parents[1]


def test_each_finished_fold_is_recorded_with_its_runs_figures(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    mod = load_module(ROOT / "benchmarks" / "stage_record.py")
    ctx = Context(out=tmp_path, prof=get_profile("paper"))
    stages = {s.name: s for s in rep.stage_list(ctx.prof)}
    save_stage(ctx, stages["data"], DataResult(str(tmp_path / "data"), {}, {}))
    save_stage(ctx, stages["resnet1d/paper/fold0"], FoldResult({"mae_ft": 3.1}, 1510.5, 1508.7))
    run = tmp_path / "runs" / "resnet1d" / "paper" / "fold0"
    run.mkdir(parents=True)
    metrics = {"mae_ft": 3.14, "best_epoch": 43, "epochs_run": 100, "train_seconds": 1508.7}
    (run / "metrics.json").write_text(json.dumps({**metrics, "precision": "32"}))
    (run / "curves.csv").write_text("epoch,train_l1\n" + "".join(f"{i},1\n" for i in range(100)))
    rec = mod.record(tmp_path)
    assert rec["profile"] == "paper"
    assert set(rec["stages"]) == {"data", "resnet1d/paper/fold0"}  # unfinished: absent
    fold = rec["stages"]["resnet1d/paper/fold0"]
    assert fold["seconds"] == 1510.5 and fold["mae_ft"] == 3.14 and fold["best_epoch"] == 43
    assert fold["epochs_in_curves"] == 100 and fold["precision"] == "32"
