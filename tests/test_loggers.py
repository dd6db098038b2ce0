"""``brakedist train --logger``: Lightning's loggers, writing under the run folder."""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from brakedist.cli import app
from brakedist.errors import InputError
from brakedist.train.loggers import LOGGERS, check_logger

runner = CliRunner()
TRAIN = ["--model", "linear", "--preset", "quick", "--length", "2000", "--quiet"]


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_the_help_lists_the_loggers_there_are():
    flat = " ".join(runner.invoke(app, ["train", "--help"]).stdout.replace("│", " ").split())
    assert "(" + " | ".join(LOGGERS) + ") Lightning's logger" in flat


def test_csv_logger_writes_each_epochs_losses(tiny_dataset: Path, tmp_path: Path):
    run = tmp_path / "run"
    args = ["train", str(tiny_dataset), *TRAIN, "--epochs", "3", "--logger", "csv"]
    r = runner.invoke(app, [*args, "--out", str(run)])
    assert r.exit_code == 0, r.output
    metrics = run / "logs" / "version_0" / "metrics.csv"
    assert metrics.is_file() and (metrics.parent / "hparams.yaml").is_file()
    logged: dict[int, dict[str, float]] = {}
    lrs = []  # LearningRateMonitor's rows carry a step, not an epoch: one per epoch, in order
    for row in _rows(metrics):  # one row per logging call
        values = {k: float(v) for k, v in row.items() if v != "" and k not in ("epoch", "step")}
        if row["epoch"] == "":
            lrs += [v for k, v in values.items() if k.startswith("lr")]
        else:
            logged.setdefault(int(row["epoch"]), {}).update(values)
    curves = _rows(run / "curves.csv")
    assert sorted(logged) == [0, 1, 2] and len(curves) == 3
    for c in curves:
        got = logged[int(c["epoch"])]
        # The same numbers curves.csv holds (both come from the module's exact epoch MAE).
        assert got["train_l1"] == pytest.approx(float(c["train_l1"]), rel=1e-6)
        assert got["val_l1"] == pytest.approx(float(c["val_l1"]), rel=1e-6)
    assert lrs == pytest.approx([float(c["lr"]) for c in curves], rel=1e-6)
    assert logged[0]["train_l1"] != logged[2]["train_l1"]  # it trained


@pytest.mark.parametrize(
    ("kind", "packages"),
    [("tensorboard", ("tensorboard", "tensorboardX")), ("mlflow", ("mlflow",))],
)
def test_a_missing_logger_package_is_one_line_before_training(
    kind: str,
    packages: tuple[str, ...],
    tiny_dataset: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
):
    for p in packages:  # None in sys.modules: `import p` raises ImportError
        monkeypatch.setitem(sys.modules, p, None)
    run = tmp_path / "run"
    args = ["train", str(tiny_dataset), *TRAIN, "--logger", kind, "--out", str(run)]
    r = runner.invoke(app, args)
    assert r.exit_code == 2, r.output
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and f"pip install {packages[0]}" in lines[0], r.stderr
    assert r.stdout == "" and not run.exists()  # refused before the run folder was made


def test_an_unknown_logger_is_refused(tiny_dataset: Path, tmp_path: Path):
    with pytest.raises(InputError, match="csv, tensorboard, mlflow"):
        check_logger("wandb")
    r = runner.invoke(
        app, ["train", str(tiny_dataset), *TRAIN, "--logger", "wandb", "--out", str(tmp_path / "r")]
    )
    assert r.exit_code == 2 and "--logger must be one of" in r.stderr
