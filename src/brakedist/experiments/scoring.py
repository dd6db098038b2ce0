"""Scoring a run's test windows: the metrics, predictions.csv, and the reference rows
(mean, nominal-speed table, measured-speed fit, oracle) every model is compared with."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from brakedist.data.dataset import Dataset, load_dataset
from brakedist.data.layout import speed_class
from brakedist.data.splits import Split
from brakedist.data.windows import WindowTable, labels_for
from brakedist.errors import InputError
from brakedist.io import write_text_atomic
from brakedist.runfolder import RunSpec, split_for
from brakedist.stats.metrics import metrics
from brakedist.units import MPH


def write_predictions(
    path: Path,
    ds: Dataset,
    table: WindowTable,
    pred: np.ndarray,
    speed_mps: np.ndarray | None = None,
) -> None:
    """predictions.csv: file, window start, label, prediction, surface, nominal speed and,
    for a model that reads one (a tracker), the speed read off each window.

    Args:
        path: destination.
        ds: the data set the windows come from.
        table: the windows.
        pred: predictions, ft.
        speed_mps: (N,) the speed the model read off each window, m/s (column
            ``speed_read_mph``), or None.
    """
    head = "file,window_start,label_ft,prediction_ft,surface,speed_mph"
    lines = [head + ("" if speed_mps is None else ",speed_read_mph")]
    speeds = [None] * len(table) if speed_mps is None else (np.asarray(speed_mps) / MPH).tolist()
    rows = zip(table.session.tolist(), table.start.tolist(), pred.tolist(), speeds, strict=True)
    for s, st, p, v in rows:
        e = ds.entries[s]
        line = f"{e.file},{st},{e.label_ft:g},{p:.4f},{e.surface},{e.speed_mph:g}"
        lines.append(line if v is None else f"{line},{v:.3f}")
    write_text_atomic(path, "\n".join(lines) + "\n")


def score(ds: Dataset, table: WindowTable, pred: np.ndarray) -> dict:
    """Metrics of predictions on a window table.

    Args:
        ds: the data set.
        table: the windows.
        pred: predictions, ft.
    """
    return metrics(
        pred,
        labels_for(ds, table),
        table.session,
        ds.surfaces[table.session],
        [speed_class(s) for s in ds.speeds_mph[table.session]],
    )


def run_metrics(
    ds: Dataset, table: WindowTable, pred: np.ndarray, spec: RunSpec, length: int, **extra
) -> dict:
    """A trained run's metrics.json body: its test windows' metrics and what the run is.

    Args:
        ds: the data set.
        table: the run's test windows.
        pred: predictions on them, ft.
        spec: the run's spec.
        length: the window length, samples.
        **extra: what the model's kind adds (training time, epochs, fitted size, ...).
    """
    m = score(ds, table, pred)
    m.update(
        model=spec.model,
        protocol=spec.protocol,
        fold=spec.fold,
        length=length,
        data=str(spec.dataset),
        **extra,
    )
    return m


def reference_predictions(ds: Dataset, split: Split) -> dict[str, np.ndarray]:
    """The reference rows' predictions on the split's test windows.

    - ``mean``: the training windows' mean label;
    - ``nominal_speed``, ``measured_speed`` and ``oracle``: see :func:`references_on`.

    Args:
        ds: the data set.
        split: the split.
    """
    return references_with_mean(ds, split.train, ds, split.test)


def references_with_mean(
    train_ds: Dataset, train: WindowTable, test_ds: Dataset, test: WindowTable
) -> dict[str, np.ndarray]:
    """``mean`` (the training windows' mean label) and :func:`references_on`, on any set.

    Args:
        train_ds: the data set of the training windows.
        train: training windows.
        test_ds: the data set scored.
        test: its windows.
    """
    y = labels_for(train_ds, train).astype(float)
    return {"mean": np.full(len(test), y.mean()), **references_on(train_ds, train, test_ds, test)}


def references_on(
    train_ds: Dataset, train: WindowTable, test_ds: Dataset, test: WindowTable
) -> dict[str, np.ndarray]:
    """The nominal-speed table and the measured-speed fit (both fitted on ``train``) and the
    oracle, on any set's windows.

    - ``nominal_speed``: the training mean per (surface, nominal speed class), which is what
      a look-up table keyed by the driver's target speed can do;
    - ``measured_speed`` (only where every training and test session has a
      ``measured_speed_mph``, a recording's speed channel): per surface, least squares
      ``d = a v + b v^2`` on the training sessions' measured speeds (m/s), applied to the
      test sessions' measured speeds; what a speed sensor alone gives;
    - ``oracle``: truth.csv's expected distance at the exact speed and surface (only for
      simulated data): no model that sees only acceleration beats it on average.

    Args:
        train_ds: the data set of the training windows.
        train: training windows.
        test_ds: the data set scored.
        test: its windows.
    """
    y = labels_for(train_ds, train).astype(float)

    def keys(ds, table):
        return np.array(
            [f"{ds.surfaces[s]}/{speed_class(ds.speeds_mph[s])}" for s in table.session]
        )

    k_tr = keys(train_ds, train)
    lut = {k: y[k_tr == k].mean() for k in set(k_tr.tolist())}
    out = {"nominal_speed": np.array([lut.get(k, y.mean()) for k in keys(test_ds, test)])}
    measured = _measured_speed_fit(train_ds, train, test_ds, test)
    if measured is not None:
        out["measured_speed"] = measured
    if test_ds.truth:
        out["oracle"] = np.array(
            [test_ds.truth[test_ds.entries[s].file].expected_distance_ft for s in test.session]
        )
    return out


def _measured_speed_fit(
    train_ds: Dataset, train: WindowTable, test_ds: Dataset, test: WindowTable
) -> np.ndarray | None:
    """Per-surface least squares ``d = a v + b v^2`` on measured speeds; None if any is missing.

    One equation per training session (its label at its measured speed); a surface with
    fewer than two training sessions uses the fit over all of them.
    """
    tr = np.unique(train.session)
    v_tr = train_ds.measured_speeds_mph[tr] * MPH
    v_te = test_ds.measured_speeds_mph[test.session] * MPH
    if tr.size < 2 or not (np.isfinite(v_tr).all() and np.isfinite(v_te).all()):
        return None
    d_tr = train_ds.labels[tr]
    s_tr, s_te = train_ds.surfaces[tr], test_ds.surfaces[test.session]

    def fit(mask: np.ndarray) -> np.ndarray:
        a = np.stack([v_tr[mask], v_tr[mask] ** 2], axis=1)
        return np.linalg.lstsq(a, d_tr[mask], rcond=None)[0]

    pooled = fit(np.ones(tr.size, dtype=bool))
    out = np.empty(len(test), dtype=np.float64)
    for surface in set(s_te.tolist()):
        on = s_tr == surface
        a, b = fit(on) if on.sum() >= 2 else pooled
        sel = s_te == surface
        out[sel] = a * v_te[sel] + b * v_te[sel] ** 2
    return out


def run_references(spec: RunSpec, ds: Dataset, table: WindowTable, data, progress: bool) -> dict:
    """The reference rows on the scored windows, fitted on the run's own training windows:
    the training mean, the nominal-speed table, the measured-speed fit (with a speed
    channel) and the oracle (with truth.csv). Empty where the run's data set is gone.

    Args:
        spec: the run's spec.
        ds: the data set of the scored windows.
        table: the scored windows.
        data: the other data set scored (None: the run's own test windows).
        progress: progress bars while loading the run's data set.
    """
    if data is None:
        return reference_predictions(ds, split_for(ds, spec))
    try:
        train_ds = load_dataset(spec.dataset, progress=progress)
    except (InputError, OSError):
        return {}  # the run's own data set moved: no training labels to fit them on
    return references_with_mean(train_ds, split_for(train_ds, spec).train, ds, table)
