"""Reading a run folder into plain data for the report (no HTML here).

:func:`collect` reads ``results.json``, every trained model's learning curves and
predictions, and a few raw windows of the data set; :func:`best_ours` and
:func:`error_models` choose what the page plots. :mod:`brakedist.report.render` turns the
result into the page.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from brakedist.data.dataset import load_dataset
from brakedist.data.layout import PAPER_LENGTH, speed_class
from brakedist.errors import InputError
from brakedist.results import Results
from brakedist.runfolder import ReproductionFolder
from brakedist.sim.params import SimParams
from brakedist.units import MPH

#: Samples per raw window shown (the paper's length, 0.25 s at 25 kHz).
RAW_WINDOW = PAPER_LENGTH


@dataclass
class RunData:
    """Everything the page shows, read from one run folder.

    Attributes:
        run_dir: the run folder.
        results: results.json.
        curves: ``{model: {protocol: {"epoch", "train_l1", "val_l1"}}}`` (first fold).
        predictions: ``{model: {protocol: {column: array}}}`` over all folds.
        windows: raw windows for the data section (see ``figures.raw_windows_figure``).
        oracle: ``{"label_ft", "expected_ft", "surface"}`` when truth.csv exists.
        data_note: why the data section is missing, if it is.
        intervals: the fresh windows of the intervals stage's figure model, one fold
            model's (see :func:`read_intervals`); empty without that stage.
    """

    run_dir: Path
    results: dict
    curves: dict = field(default_factory=dict)
    predictions: dict = field(default_factory=dict)
    windows: list = field(default_factory=list)
    oracle: dict | None = None
    data_note: str = ""
    intervals: dict = field(default_factory=dict)


# ---- reading a run ------------------------------------------------------------------


def read_results(run_dir: str | Path) -> dict:
    """RUN/results.json, or an InputError that says what is wrong.

    Args:
        run_dir: the run folder.
    """
    path = ReproductionFolder(run_dir).results_json
    if not Path(run_dir).is_dir():
        raise InputError("not a run folder (no such directory)", run_dir)
    if not path.is_file():
        raise InputError(
            "not a run folder: no results.json (run `brakedist reproduce` first)", run_dir
        )
    # Read through the one schema (every field checked), then used in its plain form.
    return Results.load(path).to_dict()


def _read_csv(path: Path) -> dict[str, list[str]]:
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        cols: dict[str, list[str]] = {k: [] for k in reader.fieldnames or []}
        for row in reader:
            for k in cols:
                cols[k].append(row[k])
    return cols


def _speed_class(mph: str) -> str:
    """The speed class of a CSV cell, or the cell itself when it is not a number."""
    try:
        return speed_class(float(mph))
    except ValueError:
        return mph


def read_runs(run_dir: Path) -> tuple[dict, dict]:
    """Learning curves (first fold) and predictions (all folds) of every trained model.

    Args:
        run_dir: the run folder (reads ``runs/<model>/<protocol>/fold<k>/``).

    Returns:
        ``(curves, predictions)`` as described in :class:`RunData`.
    """
    curves: dict[str, dict] = {}
    preds: dict[str, dict] = {}
    rf = ReproductionFolder(run_dir)
    for model in rf.models():
        for protocol in rf.protocols(model):
            folds = rf.folds(model, protocol)
            if not folds:
                continue
            c = folds[0].curves_csv
            if c.is_file():
                t = _read_csv(c)
                if t.get("epoch"):
                    curves.setdefault(model, {})[protocol] = {
                        "epoch": [int(float(x)) for x in t["epoch"]],
                        "train_l1": [float(x) for x in t["train_l1"]],
                        "val_l1": [float(x) for x in t["val_l1"]],
                    }
            parts = [_read_csv(f.predictions_csv) for f in folds if f.predictions_csv.is_file()]
            parts = [p for p in parts if p.get("label_ft")]
            if parts:
                preds.setdefault(model, {})[protocol] = {
                    "label_ft": np.array([float(x) for p in parts for x in p["label_ft"]]),
                    "prediction_ft": np.array(
                        [float(x) for p in parts for x in p["prediction_ft"]]
                    ),
                    "surface": np.array([x for p in parts for x in p["surface"]]),
                    "speed_class": np.array(
                        [_speed_class(x) for p in parts for x in p["speed_mph"]]
                    ),
                    "file": np.array([x for p in parts for x in p["file"]]),
                }
                if all("hi90_ft" in p for p in parts):  # `evaluate` with a calibration
                    for c in ("lo90_ft", "hi90_ft"):
                        preds[model][protocol][c] = np.array(
                            [float(x) if x else np.nan for p in parts for x in p[c]]
                        )
    return curves, preds


def read_intervals(results: dict, run_dir: Path) -> dict:
    """The intervals stage's per-window file, first fold model only (for the figure).

    Args:
        results: results.json (its ``intervals`` section names the file).
        run_dir: the run folder.

    Returns:
        ``{"model", "fold", "label_ft", "prediction_ft", "lo90_ft", "hi90_ft", "file",
        "surface"}`` (arrays), or ``{}`` when the section or its file is missing.
    """
    sec = results.get("intervals") or {}
    path = Path(run_dir) / str(sec.get("csv") or "")
    if not sec.get("csv") or not path.is_file():
        return {}
    t = _read_csv(path)
    if not t.get("fold") or "hi90_ft" not in t:
        return {}
    first = t["fold"][0]
    k = [i for i, f in enumerate(t["fold"]) if f == first]
    out: dict = {"model": t["model"][0], "fold": int(first)}
    for c in ("label_ft", "prediction_ft", "lo90_ft", "hi90_ft"):
        out[c] = np.array([float(t[c][i]) if t[c][i] else np.nan for i in k])
    for c in ("file", "surface"):
        out[c] = np.array([t[c][i] for i in k])
    return out


def tones_hz(speed_mps: float, surface: str) -> dict[str, float]:
    """The speed-dependent tones of the simulator's physics, for marking spectra.

    Args:
        speed_mps: the session's exact (or nominal) speed, m/s.
        surface: its surface (tining only on concrete).

    Returns:
        ``{label: Hz}``: wheel rate, tread-pitch tone and, on concrete, the tining tone.
    """
    p = SimParams()
    wheel = speed_mps / (2 * math.pi * p.tire.rolling_radius_m)
    out = {"wheel": wheel, "tread pitch": p.tire.pitches * wheel}
    road = getattr(p, "road", {}) or {}
    conc = road.get("concrete") if isinstance(road, dict) else None
    if surface == "concrete" and conc is not None and conc.tining_spacing_m > 0:
        out["tining"] = speed_mps / conc.tining_spacing_m
    return out


def _resolve_data(results: dict, run_dir: Path) -> Path | None:
    data = results.get("data")
    if not data:
        return None
    p = Path(data)
    for cand in (p, run_dir / p, run_dir / "data"):
        if (cand / "data_entry.csv").is_file() or (cand.is_file() and cand.suffix == ".zip"):
            return cand
    return None


def read_data(results: dict, run_dir: Path) -> tuple[list, dict | None, str]:
    """Raw windows (one per surface and speed class) and label-vs-oracle data.

    Args:
        results: results.json.
        run_dir: the run folder (a relative data path is tried from here too).

    Returns:
        ``(windows, oracle, note)``; ``note`` says why nothing was read, if so.
    """
    path = _resolve_data(results, run_dir)
    if path is None:
        return [], None, f"data set not found at {results.get('data')!r}; data figures left out"
    try:
        ds = load_dataset(path)
    except InputError as err:
        return [], None, f"data set could not be read ({err}); data figures left out"
    windows = []
    seen: set[tuple[str, str]] = set()
    for i, e in enumerate(ds.entries):
        key = (e.surface, _speed_class(str(e.speed_mph)))
        if key in seen:
            continue
        seen.add(key)
        valid = ds.valid(i)
        n = min(RAW_WINDOW, len(valid))
        start = (len(valid) - n) // 2  # the middle of the constant-speed span
        truth = (ds.truth or {}).get(e.file)
        v = truth.speed_mps if truth is not None else e.speed_mph * MPH
        windows.append(
            {
                "surface": e.surface,
                "speed_class": key[1],
                "file": e.file,
                "signal": np.asarray(valid[start : start + n], dtype=np.float32),
                "fs": float(ds.sample_rate),
                "speed_mps": float(v),
                "exact_speed": truth is not None,
                "tones": tones_hz(float(v), e.surface),
            }
        )
    oracle = None
    if ds.truth:
        rows = [(e, ds.truth[e.file]) for e in ds.entries if e.file in ds.truth]
        oracle = {
            "label_ft": [e.label_ft for e, _ in rows],
            "expected_ft": [t.expected_distance_ft for _, t in rows],
            "surface": [e.surface for e, _ in rows],
        }
    return windows, oracle, ""


def collect(run_dir: str | Path) -> RunData:
    """Read everything the page shows from a run folder.

    Args:
        run_dir: the run folder written by ``brakedist reproduce``.

    Raises:
        InputError: no results.json, or an unreadable one.
    """
    run_dir = Path(run_dir)
    results = read_results(run_dir)
    curves, preds = read_runs(run_dir)
    windows, oracle, note = read_data(results, run_dir)
    return RunData(
        run_dir, results, curves, preds, windows, oracle, note, read_intervals(results, run_dir)
    )


# ---- choosing what to plot ----------------------------------------------------------


def best_ours(results: dict, with_runs: dict | None = None) -> str | None:
    """Our best model under the session protocol (one with predictions, if given).

    Args:
        results: results.json.
        with_runs: only consider models that are keys of this dict.
    """
    rows = [
        r
        for r in results["rows"]
        if r.get("protocol") == "session"
        and r.get("kind") == "ours"
        and is_number(r.get("mae_ft_mean"))
        and (with_runs is None or r["model"] in with_runs)
    ]
    if not rows:
        return None
    return min(rows, key=lambda r: r["mae_ft_mean"])["model"]


def error_models(results: dict, predictions: dict) -> list[str]:
    """Models for the error-per-group figure: our best and the paper's models.

    Args:
        results: results.json.
        predictions: what :func:`read_runs` returns.
    """
    names = []
    best = best_ours(results, predictions)
    if best:
        names.append(best)
    for r in results["rows"]:
        if r.get("kind") == "paper" and r["model"] in predictions and r["model"] not in names:
            names.append(r["model"])
    return names or list(predictions)[:3]


def is_number(x: Any) -> bool:
    """Whether ``x`` is a finite int or float (a figure the page can show).

    Args:
        x: any value read from results.json.
    """
    return isinstance(x, int | float) and math.isfinite(x)
