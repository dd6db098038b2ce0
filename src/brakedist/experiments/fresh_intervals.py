"""Calibrated intervals in the reproduction: calibrated out of fold, measured on fresh sessions.

**Calibration.** Under the session protocol every session of the data set is predicted by
the one fold model that neither trained, selected nor (``ordertrack``) fitted on it. The
absolute errors of these out-of-fold predictions, pooled over the folds, calibrate one
half-width per surface and level (:func:`brakedist.stats.conformal.fit_calibration`: each
session weighted once, split conformal's ``(n + 1) / n`` correction with sessions as the
unit). With the default profile's 5 folds that is every session: 25 a surface.

**Measurement** on the fresh sessions of the same car (``experiments.fresh``), which no
training, choice or calibration saw, of two intervals at 80/90/95 %:

- *deployed*: one fold model's prediction +- the pooled half-width, what a single run
  with this calibration gives in ``predict`` and ``stream``; measured for every fold model
  (mean, min, max). Its half-width pools the errors of five models, so it carries no
  finite-sample guarantee of its own: it rests on the fold models erring alike (one
  architecture, the same amount of data), which is what the fresh sessions test.
- *CV+* (Barber, Candes, Ramdas & Tibshirani, "Predictive inference with the jackknife+",
  Ann. Statist. 2021): the upper bound is the level quantile of ``mu_k(i)(x) + R_i`` over
  the calibration windows ``i`` (``mu_k(i)`` the fold model that did not see ``i``, ``R_i``
  its error), the lower bound the mirror. It needs every fold model at prediction time.
  Their Theorem 4 guarantees coverage >= ``1 - 2a - min(2(1 - 1/K)/(n/K + 1),
  (1 - K/n)/(K + 1))`` for ``n`` exchangeable units in ``K`` folds (with 25 sessions and 5
  folds: ``1 - 2a - 0.13``, a weak floor; near ``1 - a`` in their experiments). Here the
  units are sessions and their windows' CDFs are pooled, so even that holds only
  asymptotically (as for :mod:`brakedist.stats.conformal`).

**Sampling.** With ``n`` calibration sessions the realised coverage of split conformal,
one outcome per session, is ``Beta(k, n + 1 - k)`` with ``k = ceil(level (n + 1))``
(Vovk 2012); ``m`` test sessions add binomial noise. :func:`expected_spread` gives the
mean and standard deviation of that: at 25 and 50 sessions, 80 % comes out at 80.8 +- 9.4
points. Windows of a session mostly share their outcome (a session's label scatter is
common to its windows), so that is about the spread to expect.

The planner uses the **upper** bound: braking distance is a one-sided risk.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from brakedist.io import write_text_atomic
from brakedist.stats.conformal import LEVELS, fit_calibration, interval_columns, level_key

#: The per-window file of the figure's model (under the reproduction folder).
CSV_NAME = "intervals_fresh.csv"
#: Reference rows calibrated too (``oracle`` reads truth.csv, ``mean`` ignores the signal).
REFERENCES = ("nominal_speed", "measured_speed")
NOTE = (
    "half-widths calibrated per surface on the session protocol's out-of-fold predictions "
    "(each session of the data set predicted by the fold model that never saw it; each "
    "session weighted once), applied to each fold model's predictions of the fresh "
    "sessions (deployed), and CV+ (Barber et al. 2021) over all fold models; coverage is "
    "the mean over fresh sessions of each session's share of covered windows. A planner "
    "uses the upper bound"
)


def expected_spread(n_cal: int, n_test: int, level: float) -> tuple[float, float] | None:
    """Mean and standard deviation of realised coverage, one outcome per session.

    Calibration-conditional coverage of split conformal with ``n_cal`` exchangeable units is
    ``Beta(k, n_cal + 1 - k)``, ``k = ceil(level (n_cal + 1))``; ``n_test`` test sessions add
    ``c (1 - c) / n_test``.

    Args:
        n_cal: calibration sessions.
        n_test: test sessions.
        level: nominal coverage.

    Returns:
        ``(mean, sd)``, or None where the level is withheld (``k > n_cal``).
    """
    n = int(n_cal)
    k = math.ceil(level * (n + 1) - 1e-9)
    if n < 1 or k > n:
        return None
    a, b = k, n + 1 - k
    mu = a / (a + b)
    var = a * b / ((a + b) ** 2 * (a + b + 1))
    test = (mu - (var + mu * mu)) / max(int(n_test), 1)  # E[c (1 - c)] / m
    return mu, math.sqrt(var + test)


def _upper_quantile(values: np.ndarray, w: np.ndarray, target: float) -> np.ndarray:
    """Per row of ``values``, the smallest value whose cumulative weight reaches ``target``."""
    order = np.argsort(values, axis=1, kind="stable")
    cw = np.cumsum(w[order], axis=1)
    idx = np.argmax(cw >= target - 1e-12, axis=1)
    return np.take_along_axis(values, order, axis=1)[np.arange(len(values)), idx]


def cv_plus(
    fresh_pred: np.ndarray,
    fresh_surface: np.ndarray,
    err: np.ndarray,
    fold_index: np.ndarray,
    session: np.ndarray,
    surface: np.ndarray,
    level: float,
    chunk: int = 256,
) -> tuple[np.ndarray, np.ndarray]:
    """CV+ bounds of fresh windows, Mondrian by surface, each calibration session once.

    Args:
        fresh_pred: (F, N) each fold model's prediction of the N fresh windows.
        fresh_surface: (N,) surface of each fresh window.
        err: (M,) absolute out-of-fold errors of the calibration windows.
        fold_index: (M,) row of ``fresh_pred`` of the model that predicted each of them.
        session: (M,) their sessions.
        surface: (M,) their surfaces.
        level: nominal coverage.
        chunk: fresh windows per block (bounds memory at ``chunk x M``).

    Returns:
        ``(lo, hi)``, each (N,); NaN where the level is withheld or the surface was not
        calibrated.
    """
    fresh_pred = np.atleast_2d(np.asarray(fresh_pred, float))
    lo = np.full(fresh_pred.shape[1], np.nan)
    hi = lo.copy()
    for s in sorted(set(np.asarray(surface).tolist())):
        m = np.asarray(surface) == s
        ids, inv = np.unique(np.asarray(session)[m], return_inverse=True)
        n = ids.size
        target = level * (n + 1) / n
        if target > 1.0 + 1e-12:
            continue
        w = 1.0 / (n * np.bincount(inv)[inv])
        e, f = np.asarray(err, float)[m], np.asarray(fold_index)[m]
        js = np.flatnonzero(np.asarray(fresh_surface) == s)
        for b in range(0, js.size, chunk):
            j = js[b : b + chunk]
            p = fresh_pred[f][:, j].T  # (chunk, M): the model that did not see i, at x_j
            hi[j] = _upper_quantile(p + e, w, target)
            lo[j] = -_upper_quantile(-(p - e), w, target)
    return lo, hi


def _measure(lo, hi, label, session) -> dict:
    """Coverage (two-sided and of the upper bound alone), each session once, and width."""
    _, inv = np.unique(session, return_inverse=True)
    cnt = np.bincount(inv)

    def per(hit):
        return float((np.bincount(inv, weights=hit.astype(float)) / cnt).mean())

    return {
        "coverage": per((label >= lo) & (label <= hi)),
        "upper_coverage": per(label <= hi),
        "mean_width_ft": float(np.nanmean(hi - lo)),
    }


def read_oof(ds, csv_path: str | Path) -> tuple[np.ndarray, np.ndarray] | None:
    """A fold run's test predictions (predictions.csv) as (session ids, predictions)."""
    path = Path(csv_path)
    if not path.is_file():
        return None
    by_file = {e.file: i for i, e in enumerate(ds.entries)}
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    return (
        np.array([by_file[r["file"]] for r in rows], dtype=np.int64),
        np.array([float(r["prediction_ft"]) for r in rows]),
    )


@dataclass(frozen=True)
class _OutOfFold:
    """A model's out-of-fold windows over every fold: what it is calibrated on."""

    err: np.ndarray  # absolute error, ft
    session: np.ndarray
    surface: np.ndarray
    fold_of: np.ndarray  # index into the folds


def _out_of_fold(ds, by_fold: dict, folds: list[int]) -> _OutOfFold:
    sess = np.concatenate([by_fold[f][0] for f in folds])
    err = np.abs(np.concatenate([by_fold[f][1] for f in folds]) - ds.labels[sess])
    fold_of = np.concatenate([np.full(len(by_fold[f][0]), i) for i, f in enumerate(folds)])
    ok = np.isfinite(err)  # a window without a prediction calibrates nothing
    return _OutOfFold(err[ok], sess[ok], ds.surfaces[sess[ok]], fold_of[ok])


@dataclass(frozen=True)
class _FreshWindows:
    """The fresh windows' labels, sessions and surfaces, and sessions per surface."""

    label: np.ndarray
    session: np.ndarray
    surface: np.ndarray
    n_sessions: dict[str, int]

    @classmethod
    def of(cls, fresh: dict) -> _FreshWindows:
        fs, fsurf = fresh["session"], np.asarray(fresh["surface"])
        n = {s: int(np.unique(fs[fsurf == s]).size) for s in sorted(set(fsurf.tolist()))}
        return cls(fresh["label"], fs, fsurf, n)


def _measured(cols: dict, deployed: list[int], k: str, m: np.ndarray, fw: _FreshWindows) -> dict:
    """The deployed fold models' coverage and width at level ``k`` on the windows ``m``."""
    y, fs = fw.label[m], fw.session[m]
    got = [_measure(cols[f][f"lo{k}_ft"][m], cols[f][f"hi{k}_ft"][m], y, fs) for f in deployed]
    cov = [g["coverage"] for g in got]
    return {
        "coverage": float(np.mean(cov)),
        "coverage_min": min(cov),
        "coverage_max": max(cov),
        "upper_coverage": float(np.mean([g["upper_coverage"] for g in got])),
        "mean_width_ft": float(np.mean([g["mean_width_ft"] for g in got])),
    }


def _model_rows(
    head: dict, cal, cols: dict, cvplus: dict, fw: _FreshWindows, deployed: list[int]
) -> list[dict]:
    """One model's rows: a row per level and surface (``head``: its model and kind)."""
    rows = []
    for lv in LEVELS:
        k = level_key(lv)
        cvp = cvplus.get(k)
        for s in sorted(cal.half_width_ft):
            q = cal.half_width_ft[s][k]
            m = fw.surface == s
            row = {
                **head,
                "surface": s,
                "level": k,
                "n_calibration_sessions": cal.n_sessions[s],
                "n_fresh_sessions": fw.n_sessions.get(s, 0),
                "n_fold_models": len(deployed),
                "half_width_ft": float(q) if np.isfinite(q) else None,
            }
            exp = expected_spread(cal.n_sessions[s], fw.n_sessions.get(s, 0), lv)
            row["expected_coverage"], row["expected_sd"] = exp if exp else (None, None)
            if np.isfinite(q) and m.any():
                row.update(_measured(cols, deployed, k, m, fw))
                if cvp is not None:
                    c = _measure(cvp[0][m], cvp[1][m], fw.label[m], fw.session[m])
                    row["cvplus_coverage"] = c["coverage"]
                    row["cvplus_upper_coverage"] = c["upper_coverage"]
                    row["cvplus_mean_width_ft"] = c["mean_width_ft"]
            rows.append(row)
    return rows


def interval_stage(
    ds, oof: dict, fresh: dict, kinds: dict, folds, out: str | Path, figure_model: str | None
) -> dict | None:
    """Calibrate every model with out-of-fold predictions; measure it on the fresh sessions.

    Args:
        ds: the data set.
        oof: ``{model: {fold: (session ids, predictions)}}`` of the session protocol.
        fresh: the fresh windows' ``label``, ``session``, ``surface``, ``file`` and every
            model's predictions ``pred[name][fold]``
            (:meth:`brakedist.experiments.fresh.FreshPredictions.as_dict`).
        kinds: model -> kind.
        folds: the session folds run.
        out: the reproduction folder (:data:`CSV_NAME` is written there).
        figure_model: the model whose per-window intervals are written for the figure
            (None or uncalibrated: the first calibrated one of ours).

    Returns:
        The ``intervals`` section of results.json, or None when no model qualifies.
    """
    if not fresh or "pred" not in fresh:
        return None
    folds = list(folds)
    fw = _FreshWindows.of(fresh)
    labels = (float(ds.labels.min()), float(ds.labels.max()))
    rows, per_window = [], {}
    for name, by_fold in oof.items():
        kind = kinds.get(name, "")
        fp = fresh["pred"].get(name, {})
        if (kind == "reference" and name not in REFERENCES) or set(by_fold) != set(folds):
            continue
        deployed = [f for f in folds if f in fp]
        if not deployed:
            continue
        o = _out_of_fold(ds, by_fold, folds)
        cal = fit_calibration(o.err, o.session, o.surface, labels)
        # A fresh window without a prediction counts as not covered (NaN compares False).
        cols = {f: interval_columns(fp[f], fw.surface, cal) for f in deployed}
        cvplus = {}
        if len(deployed) == len(folds):  # CV+ needs every fold's model
            stack = np.stack([fp[f] for f in folds])
            for lv in LEVELS:
                cvplus[level_key(lv)] = cv_plus(
                    stack, fw.surface, o.err, o.fold_of, o.session, o.surface, lv
                )
        head = {"model": name, "kind": kind}
        rows += _model_rows(head, cal, cols, cvplus, fw, deployed)
        per_window[name] = (deployed, cols)
    if not rows:
        return None
    pick = figure_model if figure_model in per_window else None
    if pick is None:
        pick = next((n for n in per_window if kinds.get(n) == "ours"), next(iter(per_window)))
    _write_csv(Path(out) / CSV_NAME, pick, fresh, *per_window[pick])
    return {
        "note": NOTE,
        "levels": [level_key(lv) for lv in LEVELS],
        "folds": folds,
        "n_fresh_sessions": int(np.unique(fw.session).size),
        "figure_model": pick,
        "csv": CSV_NAME,
        "rows": rows,
    }


def _write_csv(path: Path, model: str, fresh: dict, deployed: list, cols: dict) -> None:
    """The figure model's fresh windows: label, each fold model's prediction and bounds."""
    keys = [f"{b}{level_key(lv)}_ft" for lv in LEVELS for b in ("lo", "hi")]
    lines = ["model,fold,file,surface,label_ft,prediction_ft," + ",".join(keys)]
    for f in deployed:
        pred = fresh["pred"][model][f]
        c = [cols[f][k] for k in keys]
        for i in range(len(pred)):
            b = ",".join("" if not np.isfinite(v[i]) else f"{v[i]:.3f}" for v in c)
            lines.append(
                f"{model},{f},{fresh['file'][i]},{fresh['surface'][i]},"
                f"{fresh['label'][i]:g},{pred[i]:.4f},{b}"
            )
    write_text_atomic(path, "\n".join(lines) + "\n")


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.1f}"


def intervals_markdown(section: dict | None) -> list[str]:
    """The intervals section of results.md ("Not run" when the section is absent)."""
    lines = ["", "## Calibrated intervals on the fresh sessions", ""]
    if not section:
        return lines + ["Not run: no fresh-set evaluation in this run.", ""]
    lines += [
        section["note"][0].upper() + section["note"][1:] + ". Expected: the mean and "
        "standard deviation of realised coverage from sampling alone (calibration sessions "
        "Beta, fresh sessions binomial, one outcome per session); '-': withheld (too few "
        "calibration sessions for the level).",
        "",
        "| model | surface | level | calibration / fresh sessions | half-width (ft) | "
        "coverage % mean [min, max over fold models] | expected % | upper bound covers % | "
        "CV+ coverage % | CV+ upper % | mean width (ft) | CV+ width (ft) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in section["rows"]:
        exp = (
            "-"
            if r.get("expected_coverage") is None
            else f"{_pct(r['expected_coverage'])} ± {100 * r['expected_sd']:.1f}"
        )
        cov = (
            "-"
            if r.get("coverage") is None
            else f"{_pct(r['coverage'])} [{_pct(r['coverage_min'])}, {_pct(r['coverage_max'])}]"
        )
        w = r.get("mean_width_ft")
        cw = r.get("cvplus_mean_width_ft")
        q = r.get("half_width_ft")
        lines.append(
            f"| {r['model']} | {r['surface']} | {r['level']} % | "
            f"{r['n_calibration_sessions']} / {r['n_fresh_sessions']} | "
            f"{'-' if q is None else f'{q:.2f}'} | {cov} | {exp} | "
            f"{_pct(r.get('upper_coverage'))} | {_pct(r.get('cvplus_coverage'))} | "
            f"{_pct(r.get('cvplus_upper_coverage'))} | "
            f"{'-' if w is None else f'{w:.2f}'} | {'-' if cw is None else f'{cw:.2f}'} |"
        )
    return lines + _beyond_sampling(section["rows"]) + [""]


def _beyond_sampling(rows: list[dict], z: float = 3.0) -> list[str]:
    """A line naming the cells whose coverage lies over ``z`` standard deviations from what
    sampling alone gives: there the intervals do not hold for these sessions (they are not
    exchangeable with the calibration's), and no sample size explains it."""
    far = [
        f"{r['model']} {r['surface']} {r['level']} %: {_pct(r['coverage'])} against "
        f"{_pct(r['expected_coverage'])} ± {100 * r['expected_sd']:.1f}"
        for r in rows
        if r.get("coverage") is not None
        and r.get("expected_sd")
        and abs(r["coverage"] - r["expected_coverage"]) > z * r["expected_sd"]
    ]
    if not far:
        return []
    return [
        "",
        f"Outside what sampling explains (over {z:g} standard deviations from the expected "
        f"coverage): {'; '.join(far)}. These intervals do not hold on the fresh sessions: "
        "the calibration sessions are not exchangeable with them.",
    ]
