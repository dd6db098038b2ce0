"""The on-disk layout of a training run and of a reproduction: one owner for every path.

A **run folder** holds one trained model::

    RUN/run.json           the spec, the window length and the training settings
    RUN/best.ckpt          a network's best validation checkpoint (weights-only loadable)
    RUN/model.npz          a tracker's fitted model (no pickle), in place of the checkpoints
    RUN/last.ckpt          the last epoch's (resume)
    RUN/curves.csv         per-epoch train/validation L1
    RUN/metrics.json       test metrics
    RUN/predictions.csv    per test window: label, prediction, surface, speed (+ intervals)
    RUN/calibration.json   conformal half-widths and the OOD reference (``calibrate``)
    RUN/external/NAME/     ``evaluate RUN --data NAME``: metrics and predictions there
    RUN/train_seed<S>/     a member trained with another seed (an ensemble's)

A **reproduction folder** holds everything ``reproduce`` writes::

    OUT/results.json, OUT/results.md, OUT/report.html
    OUT/data/              the simulated data set (when none was given)
    OUT/fresh_data/        the fresh sessions of the same car
    OUT/sweep/             sweep.csv, sweep.json, sweep.png, runs/<protocol>_L<length>/
    OUT/runs/<model>/<protocol>/fold<k>/   a run folder per model, protocol and fold
    OUT/runs/ordertrack/<protocol>/fold<k>/model.npz

This module owns the layout and what a run *is* (:class:`RunSpec`, the split it names,
:func:`load_run`); the owners of each other file read and write its content.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from brakedist.errors import InputError, excerpt

if TYPE_CHECKING:
    from brakedist.data.dataset import Dataset
    from brakedist.data.splits import Split
    from brakedist.data.windows import WindowTable


@dataclass(frozen=True)
class RunSpec:
    """Everything that defines one training run (saved as run.json).

    Args:
        dataset: data set path.
        model: registry name.
        protocol: ``paper`` (window shuffle; leaks) or ``session`` (grouped K-fold).
        fold: fold index, from 0.
        length: window length in samples (None: the model's default).
        preset: training preset (``paper``, ``default``, ``quick``).
        seed: seed of the split and the training.
        k: number of folds of the session protocol.
        max_train_windows: train on a seeded random subset of at most this many windows
            (the default profile uses it to keep the big CNNs within a CPU budget).
        overrides: TrainConfig fields overriding the preset (e.g. epochs).
        model_kwargs: extra model-factory arguments.
    """

    dataset: str
    model: str
    protocol: str = "session"
    fold: int = 0
    length: int | None = None
    preset: str = "default"
    seed: int = 0
    k: int = 5
    max_train_windows: int | None = None
    overrides: dict[str, Any] = field(default_factory=dict)
    model_kwargs: dict[str, Any] = field(default_factory=dict)

    def resolved_length(self) -> int:
        """The window length, from the spec or the model's default."""
        # The registry fills itself with the networks (torch): only when asked.
        from brakedist.models.registry import default_length

        return int(default_length(self.model) if self.length is None else self.length)


def subsample(table: WindowTable, n: int | None, seed: int) -> WindowTable:
    """At most ``n`` of a table's windows, a seeded random subset in their order (all of them
    where ``n`` is None).

    Args:
        table: the windows.
        n: the most to keep.
        seed: the subset's seed.
    """
    if n is None or len(table) <= n:
        return table
    rng = np.random.default_rng([seed, 7])
    return table.subset(np.sort(rng.choice(len(table), size=n, replace=False)))


def split_for(ds: Dataset, spec: RunSpec) -> Split:
    """The split a spec names (deterministic: evaluation rebuilds it from run.json).

    Args:
        ds: the data set.
        spec: the run spec.
    """
    from brakedist.data.splits import make_split  # the data layer (pyarrow): when splitting

    return make_split(
        ds, spec.protocol, spec.resolved_length(), fold=spec.fold, k=spec.k, seed=spec.seed
    )


def load_run(run: str | Path) -> tuple[RunSpec, Path]:
    """The spec and model file of a run folder (or of a model file inside one).

    Args:
        run: run folder, or its model file (``best.ckpt`` of a network, ``model.npz`` of a
            tracker).

    Returns:
        The spec and the model file.

    Raises:
        InputError: no run.json, an unreadable one, or no model file yet.
    """
    run = Path(run)
    folder = RunFolder.of(run).path
    meta = RunFolder(folder).run_json
    if not meta.is_file():
        raise InputError("not a run folder (no run.json)", file=folder)
    try:
        spec = RunSpec(**json.loads(meta.read_text())["spec"])
        if not isinstance(spec.dataset, str) or not isinstance(spec.model, str):
            raise TypeError("dataset and model must be strings")
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise InputError(f"unreadable run.json ({excerpt(str(err), 100)})", file=meta) from None
    if run.is_file():
        return spec, run
    model = RunFolder(folder).model_file()
    if model is None:
        raise InputError("no model file (best.ckpt or model.npz): train the run first", file=folder)
    return spec, model


def same_run(out: str | Path, meta: dict) -> str | None:
    """Whether ``out`` already holds the run ``meta`` describes, and how far it got.

    Args:
        out: a run folder.
        meta: the run.json the run would write.

    Returns:
        ``"done"`` (run.json equal to ``meta``, with best.ckpt, metrics.json and
        predictions.csv), ``"interrupted"`` (equal run.json and a last.ckpt, no metrics),
        or None (anything else: absent, another spec, settings or data, unreadable).
    """
    f = RunFolder(out)
    try:
        if json.loads(f.run_json.read_text()) != json.loads(json.dumps(meta)):
            return None
    except (OSError, ValueError):
        return None
    if f.model_file() is not None and f.metrics_json.is_file() and f.predictions_csv.is_file():
        return "done"
    return "interrupted" if f.last_ckpt.is_file() else None


@dataclass(frozen=True)
class RunFolder:
    """One trained model's folder.

    Attributes:
        path: the folder.
    """

    path: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "path", Path(self.path))

    @classmethod
    def of(cls, run: str | Path) -> RunFolder:
        """The run folder of ``run``: the folder itself, or the one holding a model file."""
        run = Path(run)
        return cls(run.parent if run.is_file() else run)

    @property
    def run_json(self) -> Path:
        """The spec, length and training settings."""
        return self.path / "run.json"

    @property
    def best_ckpt(self) -> Path:
        """The best validation checkpoint."""
        return self.path / "best.ckpt"

    @property
    def last_ckpt(self) -> Path:
        """The last epoch's checkpoint."""
        return self.path / "last.ckpt"

    @property
    def curves_csv(self) -> Path:
        """Per-epoch losses."""
        return self.path / "curves.csv"

    @property
    def metrics_json(self) -> Path:
        """Test metrics."""
        return self.path / "metrics.json"

    @property
    def predictions_csv(self) -> Path:
        """Per test window predictions."""
        return self.path / "predictions.csv"

    @property
    def calibration_json(self) -> Path:
        """Conformal calibration of the run."""
        return self.path / "calibration.json"

    @property
    def ordertrack_npz(self) -> Path:
        """A tracker's fitted model (no checkpoints beside it)."""
        return self.path / "model.npz"

    def model_file(self) -> Path | None:
        """The trained model's file: a network's ``best.ckpt`` or a tracker's ``model.npz``;
        None before training ends."""
        for p in (self.best_ckpt, self.ordertrack_npz):
            if p.is_file():
                return p
        return None

    def is_run(self) -> bool:
        """Whether the folder holds a trained run (its run.json)."""
        return self.run_json.is_file()

    def seed_member(self, seed: int) -> RunFolder:
        """The same split trained with another seed (a member of an ensemble)."""
        return RunFolder(self.path / f"train_seed{int(seed)}")

    def external(self, name: str) -> RunFolder:
        """Where ``evaluate`` writes the scores on another data set."""
        return RunFolder(self.path / "external" / name)

    def scores_folder(self, data: str | Path | None = None, out: str | Path | None = None) -> Path:
        """Where ``evaluate`` writes metrics.json and predictions.csv: ``out`` where given;
        else the run itself for its own test sessions, and :meth:`external` (named after the
        data set) for another data set, never over the run's own results."""
        if out:
            return Path(out)
        if data is None:
            return self.path
        return self.external(Path(data).name.removesuffix(".zip")).path


@dataclass(frozen=True)
class ReproductionFolder:
    """What ``reproduce`` writes.

    Attributes:
        path: the output folder.
    """

    path: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "path", Path(self.path))

    @property
    def results_json(self) -> Path:
        """Every figure of the reproduction."""
        return self.path / "results.json"

    @property
    def results_md(self) -> Path:
        """The results as Markdown tables."""
        return self.path / "results.md"

    @property
    def report_html(self) -> Path:
        """The self-contained report."""
        return self.path / "report.html"

    @property
    def data(self) -> Path:
        """The data set simulated here when none was given."""
        return self.path / "data"

    @property
    def fresh_data(self) -> Path:
        """The fresh sessions of the same car."""
        return self.path / "fresh_data"

    @property
    def sweep(self) -> Path:
        """The length sweep's folder."""
        return self.path / "sweep"

    @property
    def runs(self) -> Path:
        """The trained runs, by model, protocol and fold."""
        return self.path / "runs"

    @property
    def stages(self) -> Path:
        """The finished stages' results."""
        return self.path / "stages"

    def stage(self, name: str) -> Path:
        """A stage's result file (``resnet1d/paper`` -> ``stages/resnet1d-paper.json``)."""
        return self.stages / (name.replace("/", "-") + ".json")

    def run(self, model: str, protocol: str, fold: int) -> RunFolder:
        """The run folder of one model, protocol and fold."""
        return RunFolder(self.runs / model / protocol / f"fold{int(fold)}")

    def models(self) -> list[str]:
        """Models with a folder under ``runs/``, sorted."""
        if not self.runs.is_dir():
            return []
        return sorted(p.name for p in self.runs.iterdir() if p.is_dir())

    def protocols(self, model: str) -> list[str]:
        """Protocols with a folder for ``model``, sorted."""
        d = self.runs / model
        return sorted(p.name for p in d.iterdir() if p.is_dir()) if d.is_dir() else []

    def folds(self, model: str, protocol: str) -> list[RunFolder]:
        """The fold folders of one model and protocol, by fold number."""
        d = self.runs / model / protocol
        if not d.is_dir():
            return []
        found = [p for p in d.glob("fold*") if p.is_dir() and p.name[4:].isdigit()]
        return [RunFolder(p) for p in sorted(found, key=lambda p: int(p.name[4:]))]


def sweep_run(sweep_dir: str | Path, protocol: str, length: int) -> RunFolder:
    """The run folder of one sweep point under a sweep folder.

    Args:
        sweep_dir: the sweep's folder (``ReproductionFolder.sweep``).
        protocol: paper or session.
        length: window length, samples.
    """
    return RunFolder(Path(sweep_dir) / "runs" / f"{protocol}_L{int(length)}")
