"""The on-disk layout of a training run and of a reproduction: one owner for every path.

A **run folder** holds one trained model::

    RUN/run.json           the spec, the window length and the training settings
    RUN/best.ckpt          best validation checkpoint (weights-only loadable)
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

Nothing here reads or writes a file's content; the owners of each file do.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class RunFolder:
    """One trained model's folder.

    Attributes:
        path: the folder.
    """

    path: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "path", Path(self.path))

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
        """An order tracker's fitted state (its run folders hold only this)."""
        return self.path / "model.npz"

    def is_run(self) -> bool:
        """Whether the folder holds a trained run (its run.json)."""
        return self.run_json.is_file()

    def seed_member(self, seed: int) -> RunFolder:
        """The same split trained with another seed (a member of an ensemble)."""
        return RunFolder(self.path / f"train_seed{int(seed)}")

    def external(self, name: str) -> RunFolder:
        """Where ``evaluate`` writes the scores on another data set."""
        return RunFolder(self.path / "external" / name)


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
