"""Two out-of-session forms of the context tracker's floor by the signal held, tried and not
taken: each group's factor from fold refits of the context tracker instead of its finished
templates.

``ordertrack+context`` lowers the ``ood`` floor of a window that holds little signal by what
training windows that hold as little score, read by the finished templates on their own
sessions (``models.ordertrack.context.context_floor``). On car 0's 12-session sets at 5 kHz
that cost (1.15x -> 1.23x the oracle: ``context_floor_robust_5000.json``): there the flags
were right. The guess was that in-sample scores flatter on few sessions. This study refits the
context tracker without each of 5 folds of training sessions (dealt per surface, as
``oos_folds`` deals them) and reads the fold's training windows (those the context tracker
reads) with it, then forms the floor table two ways:

- ``oos median``: ``context_floor`` of those out-of-session scores (the form as it is, its
  scores out of session);
- ``by error``: each group (one window length of signal held a step, as ``context_floor``'s)
  takes the factor on its floor, from a grid of 0.6-2.0 (it may raise it), under which the
  out-of-session distance error of its windows is least (the fold refit's distance, the
  coarse one where flagged; a group of under 10 windows keeps 1).

Each is read on the fresh set beside the table as fitted and the one floor (the reads of
``check_context_floor.py``, whose scores these are). The fold refits cost 1.5-3.5 fits.

Run: ``.venv/bin/python benchmarks/studies/check_floor_out_of_session.py [--robust 5000 ...]
[--cars 0] [--rates 25000] [--data DIR]`` (about 1 min a robustness set, 3 min a 50-session
car at 25 kHz, on 2 quiet cores, sets cached). Writes
benchmarks/studies/results/floor_out_of_session.json.
"""

from __future__ import annotations

import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _provenance
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _cars import cars_parser  # noqa: E402
from _provenance import write_result  # noqa: E402
from check_context_floor import _scores, labelled_sets  # noqa: E402

#: The factors ``by error`` chooses among (1: the floor as learned on 0.5 s or more).
GRID = (0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.35, 1.5, 1.75, 2.0)
FOLDS = 5
FORMS = ("by context held", "one floor", "oos median", "by error")


def _fold_of(sessions: np.ndarray, surfaces: np.ndarray) -> np.ndarray:
    """Each window's fold: its session's, sessions dealt per surface in a shuffled order."""
    fold_of, rng = {}, np.random.default_rng(0)
    for s in np.unique(surfaces):
        for i, m in enumerate(rng.permutation(np.unique(sessions[surfaces == s]))):
            fold_of[m] = i % FOLDS
    return np.array([fold_of[s] for s in sessions])


def fold_reads(model, ds, table) -> dict:
    """The training windows the context tracker reads, each read by a refit without its
    fold: score over the full fit's floor, and the distance error at each factor of GRID."""
    from brakedist.data.windows import gather, labels_for
    from brakedist.models.contract import window_meta
    from brakedist.models.ordertrack import OrderTracker
    from brakedist.models.ordertrack.context import (
        FLOOR_CONTEXT_BINS,
        context_config,
        held_samples,
    )
    from brakedist.units import MPH

    cfg, fs, n = model.config, model.sample_rate, model.window_length
    X = gather(ds, table, model.context_samples)
    y, meta = labels_for(ds, table), window_meta(ds, table)
    held = held_samples(X)
    fit_rows = held >= n + cfg.context_min_s * fs
    read = held >= n + cfg.context_read_s * fs
    sessions, surfaces = np.asarray(meta.groups), np.asarray(meta.surface)
    fold = _fold_of(sessions, surfaces)
    edges = (n / fs) * np.arange(2, FLOOR_CONTEXT_BINS + 2)
    ratio = np.full(len(X), np.nan)
    err = np.full((len(GRID), len(X)), np.nan)
    floor = model.context.state.score_floor
    for f in range(FOLDS):
        tr = (fold != f) & fit_rows
        sub = OrderTracker(fs, context_config(cfg))
        sub._fit_tracker(X[tr], y[tr], sessions[tr], surfaces[tr], meta.speed_mph[tr] * MPH)
        sub.window_length = int(X.shape[-1])
        rows = np.flatnonzero(read & (fold == f))
        ratio[rows] = np.concatenate([r[1] / floor[r[0]] for r in sub._reads(X, rows)])
        for g, factor in enumerate(GRID):
            table_g = np.stack([edges, np.full(FLOOR_CONTEXT_BINS, factor)])
            sub.state = replace(sub.state, floor_context=table_g)
            d = sub._details(X[rows])["distance_ft"]
            err[g, rows] = np.abs(d - y[rows])
    return {"ratio": ratio[read], "err": err[:, read], "held_s": held[read] / fs, "edges": edges}


def by_error(reads: dict) -> tuple[np.ndarray, list]:
    """Each group's factor of least mean out-of-session error, and each group's errors."""
    from brakedist.models.ordertrack.context import FLOOR_CONTEXT_BINS, FLOOR_MIN_WINDOWS, _group

    group = np.clip(_group(reads["edges"], reads["held_s"]), 0, FLOOR_CONTEXT_BINS - 1)
    factor, curves = np.ones(FLOOR_CONTEXT_BINS), []
    for k in range(FLOOR_CONTEXT_BINS):
        m = group == k
        curve = reads["err"][:, m].mean(1) if m.any() else np.full(len(GRID), np.nan)
        curves.append([round(float(c), 4) for c in curve])
        if m.sum() >= FLOOR_MIN_WINDOWS:
            factor[k] = GRID[int(np.nanargmin(curve))]
    return np.stack([reads["edges"], factor]), curves


def one(c: dict, label: dict) -> dict:
    """One fit; its fresh windows read with each form of the floor table."""
    from brakedist.models.contract import fit_windows
    from brakedist.models.ordertrack.context import context_floor

    t0 = time.perf_counter()
    model = fit_windows("ordertrack+context", c["train"], c["ttr"])
    t1 = time.perf_counter()
    reads = fold_reads(model, c["train"], c["ttr"])
    window_s = model.window_length / model.sample_rate
    min_s = window_s + model.config.context_min_s
    tables = {
        "oos median": context_floor(reads["ratio"], reads["held_s"], window_s, min_s),
        "by error": (err_table := by_error(reads))[0],
    }
    out = {
        **label,
        "fit_s": round(t1 - t0, 1),
        "fold_reads_s": round(time.perf_counter() - t1, 1),
        "floor_context": {
            "by context held": model.context.state.floor_context[1].tolist(),
            **{k: t[1].tolist() for k, t in tables.items()},
        },
        "by_error_mean_error_ft": err_table[1],
        "floors": {},
    }
    for form in FORMS[:2]:
        out["floors"][form] = _scores(model, c, form)
    kept = model.context.state
    for form, table in tables.items():
        model.context.state = replace(kept, floor_context=table)
        out["floors"][form] = _scores(model, c, "by context held")
    model.context.state = kept
    print(label, {f: round(v["ratio_to_oracle"], 4) for f, v in out["floors"].items()}, flush=True)
    return out


def main() -> None:
    ap = cars_parser(__doc__, cars="*")
    ap.set_defaults(cars=[], rates=[25000.0])
    ap.add_argument("--robust", type=float, nargs="*", default=[], help="car 0's 12-session sets")
    a = ap.parse_args()
    out = a.out or Path(__file__).resolve().parent / "results" / "floor_out_of_session.json"
    result = {
        "what": "ordertrack+context's fresh windows read with its floor table as fitted, one "
        "floor, and two tables from fold refits (oos median; each group's factor by the "
        "out-of-session distance error), one fit each",
        "tuned_on": "nothing chosen: a study of a form not taken (car 0's sets were those the "
        "floor table was chosen on)",
        "grid": list(GRID),
        "runs": [],
    }
    with tempfile.TemporaryDirectory(prefix="brakedist-floor-oos-") as tmp:
        for label, c in labelled_sets(a, a.data or Path(tmp)):
            result["runs"].append(one(c, label))
            write_result(out, result)


if __name__ == "__main__":
    main()
