"""reproduce --resume: a finished run is reused, an interrupted one continued, anything else
trained anew; the data set's digest tells a re-simulated set from the one a run saw."""

from __future__ import annotations

import importlib
import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from brakedist.data.dataset import load_dataset
from brakedist.experiments.runs import train_run
from brakedist.runfolder import RunFolder, RunSpec, same_run
from test_train import _Interrupt  # a crash at the start of an epoch


def _spec(ds: Path, **over) -> RunSpec:
    return RunSpec(
        dataset=str(ds),
        model="linear",
        protocol="session",
        fold=0,
        preset="quick",
        overrides={"epochs": 2, **over},
    )


def _mtimes(out: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in out.iterdir() if p.is_file()}


def test_a_finished_run_is_reused_without_training(tiny_dataset, tmp_path, monkeypatch):
    ds = load_dataset(tiny_dataset, progress=False)
    out = tmp_path / "r"
    first = train_run(_spec(tiny_dataset), out, ds=ds, progress=False, reuse=True)
    assert "reused" not in first
    before = _mtimes(out)
    fit_mod = importlib.import_module("brakedist.train.fit")  # the package shadows it

    def no_training(*a, **k):
        raise AssertionError("a finished run was trained again")

    monkeypatch.setattr(fit_mod, "fit", no_training)
    again = train_run(_spec(tiny_dataset), out, ds=ds, progress=False, reuse=True)
    assert again.pop("reused") is True
    assert again == first
    assert _mtimes(out) == before  # nothing rewritten


def test_another_spec_or_another_data_set_is_trained_anew(tiny_dataset, tmp_path):
    ds = load_dataset(tiny_dataset, progress=False)
    out = tmp_path / "r"
    train_run(_spec(tiny_dataset), out, ds=ds, progress=False, reuse=True)
    other = train_run(_spec(tiny_dataset, epochs=1), out, ds=ds, progress=False, reuse=True)
    assert "reused" not in other and other["epochs_run"] == 1
    # The same path with other contents (one label changed): another digest.
    entry = tiny_dataset / "data_entry.csv"
    lines = entry.read_text().splitlines()
    head, first = lines[0].split(","), lines[1].split(",")
    col = head.index("label_ft") if "label_ft" in head else 0
    first[col] = str(float(first[col]) + 1.0)
    entry.write_text("\n".join([lines[0], ",".join(first), *lines[2:]]) + "\n")
    ds2 = load_dataset(tiny_dataset, progress=False)
    assert ds2.digest() != ds.digest()
    assert load_dataset(tiny_dataset, progress=False).digest() == ds2.digest()
    third = train_run(_spec(tiny_dataset, epochs=1), out, ds=ds2, progress=False, reuse=True)
    assert "reused" not in third
    # Without reuse a finished run is trained again, as before.
    fourth = train_run(_spec(tiny_dataset, epochs=1), out, ds=ds2, progress=False)
    assert "reused" not in fourth


def test_an_interrupted_run_continues_to_the_uninterrupted_result(
    tiny_dataset, tmp_path, monkeypatch
):
    ds = load_dataset(tiny_dataset, progress=False)
    straight = train_run(_spec(tiny_dataset), tmp_path / "a", ds=ds, progress=False)
    fit_mod = importlib.import_module("brakedist.train.fit")  # the package shadows it

    real_fit = fit_mod.fit
    out = tmp_path / "b"
    monkeypatch.setattr(
        fit_mod, "fit", lambda *a, **k: real_fit(*a, **{**k, "callbacks": [_Interrupt(1)]})
    )
    with pytest.raises(RuntimeError, match="simulated"):
        train_run(_spec(tiny_dataset), out, ds=ds, progress=False, reuse=True)
    monkeypatch.setattr(fit_mod, "fit", real_fit)
    assert RunFolder(out).last_ckpt.is_file()  # kept: reuse keeps what a failure wrote
    assert not RunFolder(out).metrics_json.is_file()
    calls = []

    def watched(*a, **k):
        calls.append(k["resume"])
        return real_fit(*a, **k)

    monkeypatch.setattr(fit_mod, "fit", watched)
    done = train_run(_spec(tiny_dataset), out, ds=ds, progress=False, reuse=True)
    assert calls == [True]  # continued from last.ckpt, not started again
    assert done["epochs_run"] == straight["epochs_run"] == 2
    assert done["mae_ft"] == pytest.approx(straight["mae_ft"], abs=1e-6)
    assert (tmp_path / "a" / "curves.csv").read_text() == (out / "curves.csv").read_text()


def test_same_run_reads_only_a_matching_run_json(tiny_dataset, tmp_path):
    ds = load_dataset(tiny_dataset, progress=False)
    out = tmp_path / "r"
    train_run(_spec(tiny_dataset), out, ds=ds, progress=False)
    meta = json.loads(RunFolder(out).run_json.read_text())
    assert same_run(out, meta) == "done"
    assert same_run(out, {**meta, "length": meta["length"] + 1}) is None
    RunFolder(out).metrics_json.unlink()  # killed between the checkpoint and the scores
    assert same_run(out, meta) == "interrupted"
    RunFolder(out).run_json.write_text("{not json")
    assert same_run(out, meta) is None
    assert same_run(tmp_path / "absent", meta) is None


@pytest.mark.slow  # 55 s of two quick reproductions: CI runs it in the slow pass
def test_reproduce_resume_reuses_every_training_run(tiny_dataset, tmp_path, monkeypatch):
    from brakedist.experiments.reproduce import reproduce

    monkeypatch.setenv("BRAKEDIST_CACHE", str(tmp_path / "cache"))
    import brakedist.experiments.profiles as profiles

    quick = profiles.get_profile("quick")
    small = replace(
        quick,
        models=quick.models[:1],  # the linear row: the stage under test is the reuse
        fresh_sessions_per_surface=0,
        robust_rows=(),
    )
    monkeypatch.setitem(profiles.PROFILES, "quick", small)
    out = tmp_path / "rq"
    a = reproduce(tiny_dataset, out, "quick", progress=False, report=False, resume=True)
    n_runs = 2 * len(small.sweep_lengths) + len(small.paper_folds) + len(small.session_folds)
    assert a.timings["reused_runs"] == 0
    # A stop inside a stage leaves its finished training runs but no record of the stage
    # (finished stages are read back whole: tests/test_reproduce_stages.py). Without the
    # records, a resumed run reuses every training run.
    shutil.rmtree(out / "stages")
    b = reproduce(tiny_dataset, out, "quick", progress=False, report=False, resume=True)
    assert b.timings["reused_runs"] == n_runs
    assert b.timings["train_s"] == pytest.approx(a.timings["train_s"])

    def rows(r):
        return [(x["model"], x["protocol"], x["mae_ft_mean"]) for x in r.to_dict()["rows"]]

    assert rows(a) == rows(b)
    assert np.isfinite(a.timings["train_s"]) and a.timings["train_s"] > 0
    # Without --resume everything is trained again.
    c = reproduce(tiny_dataset, out, "quick", progress=False, report=False)
    assert c.timings["reused_runs"] == 0
    shutil.rmtree(out)
