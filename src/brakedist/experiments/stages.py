"""The reproduction's stages: their typed results, the context they read, and the runner.

The stages themselves, and their order, are :mod:`brakedist.experiments.reproduce`'s. A
finished stage writes its result to ``RUN/stages/NAME.json`` (arrays beside it, in
``NAME.npz``) with the settings it ran under; under ``--resume`` a stage whose file is there
with the same settings is read back, not run. ``--stages`` runs a named subset; every other
stage a named one needs must be finished already.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console

from brakedist.data.dataset import Dataset, load_dataset
from brakedist.data.layout import PAPER_LENGTH
from brakedist.data.splits import Split
from brakedist.errors import InputError
from brakedist.experiments.fresh import FreshPredictions
from brakedist.experiments.peer import fit_peer
from brakedist.experiments.profiles import ModelPlan, Profile
from brakedist.io import atomic_write, write_text_atomic
from brakedist.models.ordertrack import OrderTracker
from brakedist.results import Fresh, Intervals, ModelRow, RobustResult, from_plain, plain
from brakedist.runfolder import ReproductionFolder, RunSpec, split_for

PROTOCOLS = ("paper", "session")

#: ``{model: {fold: (session ids, predictions)}}``: a protocol's out-of-fold predictions.
Oof = dict[str, dict[int, tuple[np.ndarray, np.ndarray]]]


@dataclass
class DataResult:
    """The data set the reproduction runs on."""

    data: str
    dataset: dict[str, Any]
    timings: dict[str, float]


@dataclass
class SweepResult:
    """The length sweep (``sweep.run_sweep``'s record)."""

    sweep: dict[str, Any]
    seconds: float


@dataclass
class RowsResult:
    """Model rows of one protocol, with the session protocol's out-of-fold predictions."""

    rows: list[ModelRow]
    seconds: float
    train_s: float = 0.0
    reused: int = 0
    oof: Oof = field(default_factory=dict)  # in NAME.npz, not the JSON


@dataclass
class FoldResult:
    """One model's training run(s) on one fold: its test metrics, and (session protocol)
    its out-of-fold predictions."""

    metrics: dict[str, Any]
    seconds: float
    train_s: float = 0.0
    reused: int = 0
    oof: Oof = field(default_factory=dict)  # in NAME.npz, not the JSON


@dataclass
class FreshResult:
    """The fresh-sessions rows, and the predictions they were scored from."""

    fresh: Fresh | None
    seconds: float
    predictions: FreshPredictions | None = None  # in NAME.npz, not the JSON


@dataclass
class IntervalsResult:
    """Intervals calibrated out of fold and measured on the fresh sessions."""

    intervals: Intervals | None
    seconds: float


@dataclass
class RobustnessResult:
    """The robustness rows."""

    robustness: list[RobustResult]
    seconds: float


@dataclass
class ReportResult:
    """results.json, results.md and (where the report module loads) report.html."""

    seconds: float


@dataclass
class Context:
    """What every stage reads: the request, the data set once loaded, and the fold models
    fitted in this process (a resumed run fits the MiniRocket peers again, and reads the
    trackers back from their files).
    """

    out: Path
    prof: Profile
    seed: int = 0
    fresh_seed: int | None = None
    data: Path | None = None  # a given data set (None: simulated into RUN/data)
    speed_channel: bool = False
    scale: dict[str, int] = field(default_factory=dict)  # training overrides (--devices)
    resume: bool = False
    progress: bool = True
    report: bool = True
    console: Console = field(default_factory=lambda: Console(stderr=True))
    peers: dict[int, Any] = field(default_factory=dict)
    t0: float = field(default_factory=time.time)
    results: Any = None  # the Results the report stage wrote in this process
    _ds: Dataset | None = None

    @property
    def folder(self) -> ReproductionFolder:
        """The reproduction folder."""
        return ReproductionFolder(self.out)

    def key(self) -> dict[str, Any]:
        """The settings a stage's result holds for (another key: the stage runs again)."""
        return plain(
            {
                "profile": dataclasses.asdict(self.prof),
                "seed": self.seed,
                "fresh_seed": self.fresh_seed,
                "data": None if self.data is None else str(self.data),
                "speed_channel": self.speed_channel,
            }
        )

    def dataset(self, data: DataResult) -> Dataset:
        """The data set, loaded once per process."""
        if self._ds is None:
            self._ds = load_dataset(data.data, progress=self.progress)
        return self._ds

    def folds(self, protocol: str) -> tuple[int, ...]:
        """The folds a protocol runs."""
        return self.prof.paper_folds if protocol == "paper" else self.prof.session_folds

    def spec(self, data: str, protocol: str, fold: int, plan: ModelPlan | None = None) -> RunSpec:
        """A fold's run spec: ``plan``'s training run, or (None) the split alone."""
        if plan is None:
            return RunSpec(
                dataset=data,
                model="linear",
                protocol=protocol,
                fold=fold,
                length=PAPER_LENGTH,
                seed=self.seed,
                k=self.prof.k,
            )
        return RunSpec(
            dataset=data,
            model=plan.name,
            protocol=protocol,
            fold=fold,
            preset=plan.preset,
            seed=self.seed,
            k=self.prof.k,
            max_train_windows=plan.max_train_windows,
            overrides={**plan.overrides, **self.scale},
        )

    def split(self, data: DataResult, protocol: str, fold: int) -> Split:
        """A fold's split (training, validation and test windows)."""
        return split_for(self.dataset(data), self.spec(data.data, protocol, fold))

    def tracker(self, protocol: str, fold: int, name: str = "ordertrack") -> OrderTracker:
        """A fold's tracker ``name``, read from the file its references stage wrote."""
        return OrderTracker.load(self.folder.run(name, protocol, fold).ordertrack_npz)

    def peer(self, data: DataResult, fold: int) -> Any:
        """A session fold's MiniRocket (fitted again where this process has none)."""
        if fold not in self.peers:
            self.peers[fold] = fit_peer(
                self.dataset(data), self.split(data, "session", fold), self.seed
            )
        return self.peers[fold]


@dataclass(frozen=True)
class Stage:
    """One stage: its name, the stages whose results it takes, and its function."""

    name: str
    needs: tuple[str, ...]
    run: Callable[[Context, dict[str, Any]], Any]
    result: type


def _jsonable(v: Any) -> Any:
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: _jsonable(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_jsonable(x) for x in v]
    return v


def _npz(ctx: Context, name: str) -> Path:
    return ctx.folder.stage(name).with_suffix(".npz")


def save_stage(ctx: Context, stage: Stage, result: Any) -> None:
    """Write a finished stage's result (its arrays first: the JSON says it finished)."""
    body = {f.name: getattr(result, f.name) for f in dataclasses.fields(result)}
    oof, preds = body.pop("oof", None), body.pop("predictions", None)
    path = ctx.folder.stage(stage.name)
    path.parent.mkdir(parents=True, exist_ok=True)
    if oof:
        arrays = {
            f"{m}/{f}/{part}": a[i]
            for m, by in oof.items()
            for f, a in by.items()
            for i, part in enumerate(("session", "pred"))
        }
        atomic_write(_npz(ctx, stage.name), lambda fh: np.savez(fh, **arrays))
    if preds is not None:
        preds.save(_npz(ctx, stage.name))
    # Plain JSON with NaN kept, so a row reads back exactly as it was computed.
    text = json.dumps({"stage": stage.name, "key": ctx.key(), "result": plain(_jsonable(body))})
    write_text_atomic(path, text + "\n")


def _read_oof(path: Path) -> Oof:
    oof: Oof = {}
    with np.load(path, allow_pickle=False) as z:
        for key in z.files:
            model, fold, part = key.rsplit("/", 2)
            if part == "session":
                oof.setdefault(model, {})[int(fold)] = (z[key], z[f"{model}/{fold}/pred"])
    return oof


def read_stage(ctx: Context, stage: Stage) -> Any | None:
    """A finished stage's result under these settings, or None (absent, other settings)."""
    path = ctx.folder.stage(stage.name)
    try:
        saved = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(saved, dict) or saved.get("key") != ctx.key():
        return None
    result = from_plain(stage.result, saved.get("result"), str(path))
    npz = _npz(ctx, stage.name)
    if isinstance(result, (RowsResult, FoldResult)) and npz.is_file():
        result.oof = _read_oof(npz)
    if isinstance(result, FreshResult) and npz.is_file():
        result.predictions = FreshPredictions.load(npz)
    return result


def check_selection(stages: Sequence[Stage], only: Sequence[str] | None, ctx: Context) -> set[str]:
    """The stages to run; InputError (one line) for an unknown name or a missing input."""
    names = [s.name for s in stages]
    if only is None:
        return set(names)
    if not only:  # "--stages ," or "": a selection of nothing is not "everything"
        raise InputError("--stages names no stage: give stage names, comma-separated")
    unknown = [n for n in only if n not in names]
    if unknown:
        rows = [n for n in names if "/fold" not in n]
        raise InputError(
            f"unknown stage {unknown[0]!r}; the stages: {', '.join(rows)} "
            "(and MODEL/PROTOCOL/foldK, one training fold of a model's row)"
        )
    # A model's row names its fold stages too: ``resnet1d/paper`` runs ``resnet1d/paper/fold0``...
    chosen = set(only) | {n for n in names if any(n.startswith(f"{o}/") for o in only)}
    ready = {s.name for s in stages if s.name not in chosen and read_stage(ctx, s) is not None}
    for s in stages:
        if s.name in chosen:
            missing = [n for n in s.needs if n not in ready and n not in chosen]
            if missing:
                raise InputError(
                    f"stage {s.name} needs {', '.join(missing)}, not finished in {ctx.out}: "
                    "run those stages first"
                )
    return chosen


def run_stages(
    ctx: Context, stages: Sequence[Stage], only: Sequence[str] | None = None
) -> dict[str, Any]:
    """Run (or, under ``resume``, read back) each chosen stage in order.

    Returns:
        Stage name -> result, for every stage run, read back, or finished before (the
        inputs of the chosen ones).
    """
    chosen = check_selection(stages, only, ctx)
    done: dict[str, Any] = {}
    for stage in stages:
        got = read_stage(ctx, stage) if (ctx.resume or stage.name not in chosen) else None
        if got is None and stage.name in chosen:
            got = stage.run(ctx, {n: done[n] for n in stage.needs})
            save_stage(ctx, stage, got)
        if got is not None:
            done[stage.name] = got
    return done
