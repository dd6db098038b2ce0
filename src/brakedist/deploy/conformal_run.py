"""Calibrating a trained run: its intervals and input guards, on sessions it never saw.

The data-set and run side of :mod:`brakedist.stats.conformal` (the statistics, numpy only):
this module reads data sets and run folders, calibrates, and writes the intervals into an
evaluated run's predictions.csv.
"""

from __future__ import annotations

import csv
import hashlib
from pathlib import Path

import numpy as np

from brakedist.data import guards
from brakedist.data.dataset import load_dataset
from brakedist.data.windows import build_windows, gather, labels_for
from brakedist.deploy.intervals import WIDEN, WITHHOLD
from brakedist.deploy.runtime import load_predictor
from brakedist.errors import InputError
from brakedist.io import write_text_atomic
from brakedist.runfolder import load_run, split_for
from brakedist.stats.conformal import (
    LEVELS,
    Calibration,
    coverage,
    fit_calibration,
    interval_columns,
    level_key,
)

#: The largest sensor range accepted, g (an IEPE shock accelerometer reaches 100,000 g).
MAX_FULL_SCALE_G = 1e6


def _fingerprints(ds, sessions) -> dict[bytes, int]:
    """A digest of each session's first samples: the same recording under two names."""
    return {
        hashlib.sha256(np.ascontiguousarray(ds.signal(int(s))[:4096]).tobytes()).digest(): int(s)
        for s in sessions
    }


def calibrate_run(
    run, data, *, full_scale_g: float | None = None, progress: bool = False
) -> Calibration:
    """Calibrate a trained run's intervals and input guards on sessions it never saw.

    ``data`` is a data set of the same car whose sessions the run neither trained nor
    selected on: a fresh simulated set (``brakedist simulate --seed S --car-seed C`` with the
    training set's car seed), or more recordings of the vehicle. If it is the run's own data
    set, only the run's test sessions are used (they were neither trained nor selected on,
    but then ``evaluate``'s coverage on them is no test). A session of ``data`` whose
    samples equal a training session's is refused.

    Args:
        run: run folder (``brakedist train``'s).
        data: the calibration data set.
        full_scale_g: the sensor's range (default: the simulator's 500 g).
        progress: progress bars while loading.

    Returns:
        The calibration (the caller writes ``to_dict()`` to ``RUN/calibration.json``).

    Raises:
        InputError: not a run; a data set that breaks the contract, has another sample
            rate, or holds training sessions; a full scale that is not a positive finite
            number of g.
    """
    _check_full_scale(full_scale_g)
    spec, _ = load_run(run)
    pred = load_predictor(run)
    L = pred.contract.window_length
    fs = pred.contract.sample_rate
    ds_tr = load_dataset(spec.dataset, progress=progress, min_window=L)
    split = split_for(ds_tr, spec)
    train_ids = split.sessions("train")
    same = Path(data).resolve() == Path(spec.dataset).resolve()
    ds_cal = ds_tr if same else load_dataset(data, progress=progress, min_window=L)
    cal_ids = _calibration_sessions(data, ds_tr, ds_cal, split, same, fs)
    # A window shorter than one Welch segment has no spectrum to compare: no OOD reference.
    spectral = L >= guards.WELCH_SEGMENT
    errs, sess, surf, cal_spec = _scores(pred, ds_cal, cal_ids, L, fs, spectral)
    if not errs:
        raise InputError("no calibration session is long enough for one window", file=data)
    ood = _ood_reference(ds_tr, train_ids, cal_spec, L, fs) if spectral else {}
    labels = ds_tr.labels[train_ids]
    meta = {
        "model": pred.contract.model,
        "run": str(Path(run).resolve()),
        "train_data": spec.dataset,
        "calibration_data": str(Path(data).resolve()),
        "calibration_sessions": "the run's test sessions" if same else "every session",
        "n_windows": int(sum(e.size for e in errs)),
        "score": "|prediction - label| per window; each session weighted once (pooled CDF)",
        "withhold_flags": sorted(WITHHOLD),
        "widen_flags": WIDEN,
        "unknown_surface": "the widest of the calibrated surfaces",
    }
    return fit_calibration(
        np.concatenate(errs),
        np.concatenate(sess),
        np.concatenate(surf),
        (float(labels.min()), float(labels.max())),
        ood=ood,
        full_scale_g=guards.FULL_SCALE_G if full_scale_g is None else float(full_scale_g),
        meta=meta,
    )


def _check_full_scale(full_scale_g: float | None) -> None:
    """A sensor range to write into calibration.json: a positive number of g, or None."""
    if full_scale_g is not None and not (
        isinstance(full_scale_g, int | float) and 0 < full_scale_g <= MAX_FULL_SCALE_G
    ):
        # NaN fails the comparison too: it would be written into calibration.json
        raise InputError(
            f"--full-scale-g must be a positive number of g up to {MAX_FULL_SCALE_G:g}, "
            f"got {full_scale_g!r}"
        )


def _calibration_sessions(data, ds_tr, ds_cal, split, same: bool, fs: float) -> np.ndarray:
    """The sessions to calibrate on: the run's test sessions of its own data set, else every
    session of ``data``; refused: another rate, or a session the run trained or selected on."""
    if abs(ds_cal.sample_rate - fs) > 1e-6 * fs:
        raise InputError(
            f"calibration data sampled at {ds_cal.sample_rate:g} Hz; the model's rate is {fs:g}",
            file=data,
        )
    cal_ids = split.sessions("test") if same else np.arange(ds_cal.n_sessions)
    if not same:
        seen = _fingerprints(
            ds_tr, np.concatenate([split.sessions("train"), split.sessions("val")])
        )
        for fp, s in _fingerprints(ds_cal, cal_ids).items():
            if fp in seen:
                raise InputError(
                    f"session {ds_cal.entries[s].file} is also a training or validation "
                    "session of the run: calibrate on sessions it never saw",
                    file=data,
                )
    return cal_ids


def _scores(pred, ds_cal, cal_ids: np.ndarray, L: int, fs: float, spectral: bool):
    """Per calibration session with a window: ``(errors, sessions, surfaces, spectra)``, a
    list each (the spectra only where ``spectral``); one session at a time: bounded memory."""
    errs, sess, surf, cal_spec = [], [], [], []
    for s in cal_ids.tolist():
        t = build_windows(ds_cal, [s], L)
        if len(t) == 0:
            continue
        c = pred.contract.context_samples  # a tracker with context reads more
        x = gather(ds_cal, t)
        y = pred.predict(gather(ds_cal, t, c) if c else x)
        errs.append(np.abs(y - labels_for(ds_cal, t)))
        sess.append(np.full(len(t), s))
        surf.append(np.full(len(t), ds_cal.entries[s].surface))
        if spectral:
            cal_spec.append(guards.log_spectrum(x, fs))
    return errs, sess, surf, cal_spec


def _ood_reference(ds_tr, train_ids: np.ndarray, cal_spec: list, L: int, fs: float) -> dict:
    """The input guard's spectral reference: the training sessions' spectra, its threshold
    set on the calibration's."""
    tr_spec, tr_sess = [], []
    for s in train_ids.tolist():
        t = build_windows(ds_tr, [s], L)
        tr_spec.append(guards.log_spectrum(gather(ds_tr, t), fs))
        tr_sess.append(np.full(len(t), s))
    return guards.fit_reference(
        np.concatenate(tr_spec), np.concatenate(tr_sess), np.concatenate(cal_spec), fs, L
    )


def add_intervals(folder, cal, *, same_as_calibration: bool = False) -> dict:
    """Add the calibrated intervals to ``folder/predictions.csv`` and score their coverage.

    Columns ``lo80_ft, hi80_ft, lo90_ft, hi90_ft, lo95_ft, hi95_ft`` (empty where a level
    is withheld for too few calibration sessions) are appended, Mondrian by each window's
    known surface. The window guards of ``predict``/``stream`` are not applied here: the
    sessions of a data set passed its contract checks.

        Args:
        folder: the folder ``evaluate`` wrote (its predictions.csv).
        cal: the run's :class:`~brakedist.stats.conformal.Calibration`.
        same_as_calibration: the scored sessions are the calibration sessions (then the
            coverage is no test, and says so).

    Returns:
        ``{"by_surface": coverage, "surface_unknown": coverage with the widest interval,
        "note"}`` (see :func:`brakedist.stats.conformal.coverage`).
    """
    path = Path(folder) / "predictions.csv"
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    head, body = rows[0], rows[1:]
    col = {name: i for i, name in enumerate(head)}
    pred = np.array([float(r[col["prediction_ft"]]) for r in body])
    label = np.array([float(r[col["label_ft"]]) for r in body])
    surface = [r[col["surface"]] for r in body]
    session = np.array([r[col["file"]] for r in body])
    ivl = interval_columns(pred, surface, cal)
    names = [f"{side}{level_key(lv)}_ft" for lv in LEVELS for side in ("lo", "hi")]
    keep = [i for i, name in enumerate(head) if name not in names]  # a second evaluate
    lines = [",".join([head[i] for i in keep] + names)]
    for j, r in enumerate(body):
        vals = [f"{ivl[n][j]:.4f}" if np.isfinite(ivl[n][j]) else "" for n in names]
        lines.append(",".join([r[i] for i in keep] + vals))
    write_text_atomic(path, "\n".join(lines) + "\n")
    return {
        "by_surface": coverage(pred, label, session, surface, cal),
        "surface_unknown": coverage(pred, label, session, surface, cal, surface_known=False),
        "note": "on the calibration sessions: not a test of coverage"
        if same_as_calibration
        else "sessions no calibration saw",
    }
