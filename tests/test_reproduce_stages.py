"""The reproduction as stages: a finished stage is read back under --resume, never rerun;
--stages runs a subset and says in one line what a stage lacks."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from brakedist.errors import InputError
from brakedist.experiments import reproduce as rep
from brakedist.experiments.profiles import get_profile
from brakedist.experiments.rows import _plan_note
from brakedist.experiments.stages import (
    Context,
    DataResult,
    RowsResult,
    check_selection,
    read_stage,
    save_stage,
)
from brakedist.results import ModelRow


class _Stop(Exception):
    pass


def _tracked(monkeypatch, ran: list[str], stop: list[str]) -> None:
    """Record each stage that runs; raise at the one named in ``stop``."""
    real = rep.stage_list

    def stages(prof):
        out = []
        for st in real(prof):

            def run(ctx, done, _st=st):
                ran.append(_st.name)
                if _st.name == stop[0]:
                    raise _Stop(_st.name)
                return _st.run(ctx, done)

            out.append(replace(st, run=run))
        return out

    monkeypatch.setattr(rep, "stage_list", stages)


@pytest.mark.slow  # a quick reproduction in three parts: the default suite's budget is 10 min
def test_resume_after_a_stop_repeats_no_finished_stage(tmp_path, monkeypatch):
    ran: list[str] = []
    stop = ["sweep"]
    _tracked(monkeypatch, ran, stop)
    out = tmp_path / "q"
    with pytest.raises(_Stop):
        rep.reproduce(None, out, "quick", progress=False, report=False)
    assert ran == ["data", "sweep"]
    assert (out / "stages" / "data.json").is_file()
    assert not (out / "stages" / "sweep.json").exists()

    ran.clear()
    stop[0] = "references/paper"
    with pytest.raises(_Stop):
        rep.reproduce(None, out, "quick", progress=False, report=False, resume=True)
    assert ran == ["sweep", "references/paper"]  # data was read back

    ran.clear()
    stop[0] = "linear/paper/fold0"
    with pytest.raises(_Stop):
        rep.reproduce(None, out, "quick", progress=False, report=False, resume=True)
    assert ran == ["references/paper", "linear/paper/fold0"]  # data and sweep read back

    # Stopped inside a model's row, after its first fold: the finished fold is not rerun.
    ran.clear()
    stop[0] = "linear/session/fold1"
    with pytest.raises(_Stop):
        rep.reproduce(None, out, "quick", progress=False, report=False, resume=True)
    assert ran[0] == "linear/paper/fold0" and ran[-2:] == ["linear/session/fold0", stop[0]]
    ran.clear()
    stop[0] = "physnet/session"
    with pytest.raises(_Stop):
        rep.reproduce(None, out, "quick", progress=False, report=False, resume=True)
    assert ran[:2] == ["linear/session/fold1", "linear/session"]
    assert "linear/session/fold0" not in ran and "resnet1d/paper/fold0" not in ran

    # Without --resume every stage runs again.
    ran.clear()
    stop[0] = "data"
    with pytest.raises(_Stop):
        rep.reproduce(None, out, "quick", progress=False, report=False)
    assert ran == ["data"]


def test_a_named_stage_whose_inputs_are_missing_says_so_before_any_work(tmp_path):
    with pytest.raises(InputError, match=r"stage fresh needs data, references/session"):
        rep.reproduce(None, tmp_path / "q", "quick", stages=["fresh"], progress=False)
    with pytest.raises(InputError, match=r"unknown stage 'resnet3d/paper'; the stages: data"):
        rep.reproduce(None, tmp_path / "q", "quick", stages=["resnet3d/paper"], progress=False)
    assert not (tmp_path / "q").exists()  # nothing was simulated or trained


def test_the_profile_names_a_stage_per_training_fold_and_one_per_row():
    names = [s.name for s in rep.stage_list(get_profile("quick"))]
    assert names[:3] == ["data", "sweep", "references/paper"]
    assert {"resnet1d/paper", "resnet2d/paper", "resnet1d/session", "ensemble/session"} <= set(
        names
    )
    assert names[-4:] == ["fresh", "intervals", "robustness", "report"]
    # The paper profile: each network's row is five folds, each a stage of its own (on 2
    # cores one fold of resnet1d at the paper's settings is ~10 min; the row ~1 h).
    paper = {s.name: s for s in rep.stage_list(get_profile("paper"))}
    folds = [f"resnet1d/session/fold{k}" for k in range(5)]
    assert paper["resnet1d/session"].needs == tuple(folds)
    assert all(paper[f].needs == ("data",) for f in folds)
    # Every stage needs only stages before it.
    seen: set[str] = set()
    for st in rep.stage_list(get_profile("default")):
        assert set(st.needs) <= seen, st.name
        seen.add(st.name)


def _row(model: str) -> ModelRow:
    figures = {k: 1.5 for k in ModelRow.__dataclass_fields__ if k.endswith(("_mean", "_std"))}
    return ModelRow(model, "ours", "session", "", 2, **figures, seconds=float("nan"))


def test_a_stage_reads_back_exactly_and_only_under_its_own_settings(tmp_path):
    ctx = Context(out=tmp_path, prof=get_profile("quick"), seed=3)
    stage = next(s for s in rep.stage_list(ctx.prof) if s.name == "linear/session")
    sessions, pred = np.array([4, 4, 9]), np.array([12.25, 13.0, 30.125])
    result = RowsResult([_row("linear")], 1.25, 0.5, 1, {"linear": {0: (sessions, pred)}})
    save_stage(ctx, stage, result)
    back = read_stage(ctx, stage)
    assert back.rows[0].model == "linear" and back.rows[0].mae_ft_mean == 1.5
    assert np.isnan(back.rows[0].seconds)  # NaN survives: the rows read back as computed
    got_sessions, got_pred = back.oof["linear"][0]
    assert got_sessions.tolist() == [4, 4, 9] and got_pred.tolist() == pred.tolist()
    assert read_stage(replace(ctx, seed=4), stage) is None  # another seed: run it again


def test_naming_a_row_runs_its_folds_and_a_fold_runs_alone(tmp_path):
    ctx = Context(out=tmp_path, prof=get_profile("paper"))
    stages = rep.stage_list(ctx.prof)
    with pytest.raises(InputError, match=r"stage resnet1d/paper/fold0 needs data, not finished"):
        check_selection(stages, ["resnet1d/paper"], ctx)
    data = next(s for s in stages if s.name == "data")
    save_stage(ctx, data, DataResult(str(tmp_path / "data"), {}, {}))
    chosen = check_selection(stages, ["resnet1d/paper"], ctx)
    assert chosen == {"resnet1d/paper", *(f"resnet1d/paper/fold{k}" for k in range(5))}
    # One fold (the paper's own single shuffle) runs on its own.
    assert check_selection(stages, ["resnet2d/paper/fold0"], ctx) == {"resnet2d/paper/fold0"}


def test_a_model_trained_under_one_protocol_has_no_stage_or_input_under_the_other():
    names = {s.name: s for s in rep.stage_list(get_profile("default"))}
    assert "resnet2d/paper" in names and "resnet2d/paper/fold0" in names
    assert not any(n.startswith("resnet2d/session") for n in names)
    assert "resnet2d/session" not in names["fresh"].needs
    assert "resnet1d/session" in names["fresh"].needs
    # The row's note says so in results.md.
    plan = next(p for p in get_profile("default").models if p.name == "resnet2d")
    assert "under the paper protocol only" in _plan_note(plan)
