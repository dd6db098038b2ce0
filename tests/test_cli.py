"""The CLI as people expect it: --version, choices in --help, --json, a clean stdout."""

from __future__ import annotations

import importlib
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

import brakedist
from brakedist.cli import app
from brakedist.experiments.profiles import PROFILES
from brakedist.models.registry import model_names
from brakedist.train.config import presets

runner = CliRunner()
# The module, not the function brakedist.train re-exports under the same name.
fit_mod = importlib.import_module("brakedist.train.fit")


def test_version():
    r = runner.invoke(app, ["--version"])
    assert r.exit_code == 0 and r.stdout.strip() == f"brakedist {brakedist.__version__}"


def test_help_names_the_choices_their_owners_list():
    """The CLI keeps no list of its own: --help names what the registry, the presets, the
    profiles, the splits and the loggers hold when it is drawn."""
    from brakedist.data.splits import PROTOCOLS
    from brakedist.train.loggers import LOGGERS

    helps = {c: runner.invoke(app, [c, "--help"]).stdout for c in ("train", "sweep", "reproduce")}
    flat = {c: " ".join(h.replace("│", " ").split()) for c, h in helps.items()}
    assert "Model (" + " | ".join(model_names()) + ")" in flat["train"]
    assert "(" + " | ".join(PROTOCOLS) + ")" in flat["train"]
    assert "(" + " | ".join(LOGGERS) + ")" in flat["train"]
    assert "(" + " | ".join(sorted(presets())) + ")" in flat["train"]
    assert "(" + " | ".join(sorted(presets())) in flat["sweep"]
    assert "(" + " | ".join(PROFILES) + ")" in flat["reproduce"]
    for name in ("models", "protocols", "presets", "profiles", "loggers"):  # all filled
        assert all("{" + name + "}" not in h for h in flat.values()), name


def test_train_and_evaluate_json_keep_stdout_clean(
    tiny_dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    # Progress on and "a terminal" on stderr: the bar is drawn, and must not reach stdout.
    monkeypatch.setattr(fit_mod, "stderr_is_terminal", lambda: True)
    run = tmp_path / "run"
    args = ["train", str(tiny_dataset), "--model", "linear", "--preset", "quick"]
    r = runner.invoke(app, [*args, "--length", "2000", "--out", str(run), "--json"])
    assert r.exit_code == 0, r.output
    m = json.loads(r.stdout)  # nothing but the JSON: no bar frame, no model summary
    assert m["model"] == "linear" and m["mae_ft"] > 0
    assert "Epoch 1" in r.stderr  # the bar drew, on stderr (the summary is logged, to stderr)
    r = runner.invoke(app, ["evaluate", str(run), "--json", "--quiet"])
    assert r.exit_code == 0, r.output
    got = json.loads(r.stdout)
    assert got["mae_ft"] == pytest.approx(m["mae_ft"], rel=1e-6)
    # The reference rows beside the model, fitted on the run's own training windows.
    from brakedist.data.dataset import load_dataset
    from brakedist.data.windows import build_windows, labels_for
    from brakedist.runfolder import load_run, split_for

    spec, _ = load_run(run)
    ds = load_dataset(spec.dataset, progress=False)
    split = split_for(ds, spec)
    y_tr = labels_for(ds, split.train).astype(float)
    y_te = labels_for(ds, split.test).astype(float)
    refs = got["references"]
    assert {"mean", "nominal_speed"} <= set(refs) and "measured_speed" not in refs
    assert refs["mean"]["mae_ft"] == pytest.approx(abs(y_te - y_tr.mean()).mean(), rel=1e-9)
    r = runner.invoke(app, ["evaluate", str(run), "--quiet"])
    assert r.exit_code == 0 and "references (window MAE): mean " in r.stdout, r.output
    # Another data set: the references are still fitted on the run's training windows.
    r = runner.invoke(
        app,
        [
            "evaluate",
            str(run),
            "--data",
            str(tiny_dataset),
            "--json",
            "--quiet",
            "--out",
            str(tmp_path / "ext"),
        ],
    )
    assert r.exit_code == 0, r.output
    ext = json.loads(r.stdout)["references"]
    every = build_windows(ds, range(ds.n_sessions), 2000)
    y_all = labels_for(ds, every).astype(float)
    assert ext["mean"]["mae_ft"] == pytest.approx(abs(y_all - y_tr.mean()).mean(), rel=1e-9)
    assert "nominal_speed" in ext


def test_reproduce_changes_a_copy_of_the_profile_not_the_module(monkeypatch: pytest.MonkeyPatch):
    """--fresh-sessions reaches reproduce() as a changed Profile; PROFILES stays as it was."""
    from brakedist.experiments import reproduce as reproduce_mod

    before = dict(PROFILES)
    seen = {}
    monkeypatch.setattr(reproduce_mod, "reproduce", lambda *a, **k: seen.update(args=a))
    r = runner.invoke(app, ["reproduce", "--profile", "quick", "--fresh-sessions", "3"])
    assert r.exit_code == 0, r.output
    assert seen["args"][2].fresh_sessions_per_surface == 3
    assert PROFILES == before


def test_evaluate_writes_where_the_run_folder_says(tmp_path: Path):
    from brakedist.runfolder import RunFolder

    run = RunFolder(tmp_path / "run")
    assert RunFolder.of(run.path) == run
    assert run.scores_folder() == run.path
    assert run.scores_folder(tmp_path / "other.zip") == run.path / "external" / "other"
    assert run.scores_folder(tmp_path / "other", tmp_path / "out") == tmp_path / "out"
