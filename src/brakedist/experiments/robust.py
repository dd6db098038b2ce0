"""Where it breaks: the order tracker trained and tested under changed physics."""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rich.console import Console

from brakedist.data.contract import PAPER_LENGTH
from brakedist.data.dataset import Dataset, load_dataset
from brakedist.data.windows import WindowTable, build_windows, gather, labels_for
from brakedist.experiments.scoring import references_on
from brakedist.experiments.speed import speed_rmse_mph
from brakedist.models.contract import fit_windows
from brakedist.models.ordertrack import OrderTracker
from brakedist.models.ordertrack.vehicle_check import apply_vehicle_check
from brakedist.sim import ProtocolConfig, load_params, simulate_dataset
from brakedist.sim.params import SimParams

LENGTH = PAPER_LENGTH


@dataclass(frozen=True)
class RobustRow:
    """One robustness row: physics changed through ``--params`` TOML text.

    Args:
        name: short label.
        toml: the parameter overrides.
        test_only: the change applies to the test sessions only (training sees the default).
        note: what it stands for.
    """

    name: str
    toml: str
    test_only: bool
    note: str


def _modes_toml(axes_scale: tuple[float, float, float]) -> str:
    rows = []
    for m in SimParams().vehicle.modes:
        ax = ", ".join(f"{a * s:g}" for a, s in zip(m.axes, axes_scale, strict=True))
        rows.append(
            f"{{freq_hz = {m.freq_hz}, zeta = {m.zeta}, mass_kg = {m.mass_kg}, axes = [{ax}]}}"
        )
    return "[vehicle]\nmodes = [" + ", ".join(rows) + "]\n"


ROBUSTNESS: tuple[RobustRow, ...] = (
    RobustRow("baseline", "", False, "default physics (the reference for the rows below)"),
    RobustRow(
        "asphalt tread x0.1",
        "[road.asphalt]\ntread_gain = 0.1\n",
        False,
        "asphalt tread tone weakened 10x",
    ),
    RobustRow(
        "asphalt tread absent",
        "[road.asphalt]\ntread_gain = 0.0\n",
        False,
        "no tread tone on asphalt",
    ),
    RobustRow("noise x3", "[sensor]\nnoise_g = 0.0015\n", False, "sensor noise x3"),
    RobustRow("noise x10", "[sensor]\nnoise_g = 0.005\n", False, "sensor noise x10"),
    RobustRow(
        "wind noise",
        "[vehicle]\naero_g_at_30mps = 0.05\n",
        False,
        "broadband aero buffeting of the glass growing as v^2: 0.05 g rms at 30 m/s, "
        "4.4 mg at 20 mph (9x the sensor's noise)",
    ),
    RobustRow(
        "asphalt texture n^-2",
        "[road.asphalt]\nmacro_slope = 2.0\nmacro_min_m = 0.0025\nmacro_max_m = 0.1\n",
        False,
        "asphalt macrotexture falling as n^-2 over 10-400 cycle/m (a laser profile's "
        "shape) instead of flat over 20-2000, same rms",
    ),
    RobustRow("tyre 60 pitches", "[tire]\npitches = 60\n", True, "another tyre at test time"),
    RobustRow("tyre 75 pitches", "[tire]\npitches = 75\n", True, "another tyre at test time"),
    RobustRow(
        "tyre radius 0.34 m",
        "[tire]\nrolling_radius_m = 0.34\n",
        True,
        "a larger tyre at test time",
    ),
    RobustRow(
        "sensor moved",
        _modes_toml((1.6, 0.5, 0.7)),
        True,
        "other modal participations at the mount, at test time",
    ),
)


@dataclass(frozen=True)
class _Trained:
    """A robustness training set, its windows, the tracker fitted on them, its folder."""

    ds: Dataset
    table: WindowTable
    tracker: OrderTracker
    folder: Path


def _train(folder: Path, cfg: ProtocolConfig, params) -> _Trained:
    ds = load_dataset(simulate_dataset(folder, cfg, params, progress=False))
    table = build_windows(ds, range(ds.n_sessions), LENGTH)
    return _Trained(ds, table, fit_windows("ordertrack", ds, table), folder)


def _score_row(row: RobustRow, tr: _Trained, dte: Dataset) -> dict:
    """The tracker and its references on a row's test set."""
    tte = build_windows(dte, range(dte.n_sessions), LENGTH)
    raw = tr.tracker.predict_details(gather(dte, tte))
    # The test set is one vehicle's windows: the vehicle check sees all of them.
    det, verdict = apply_vehicle_check(raw, tr.tracker.config)
    y = labels_for(dte, tte).astype(float)
    refs = references_on(tr.ds, tr.table, dte, tte)
    mae = {
        "ordertrack": float(np.mean(np.abs(det["distance_ft"] - y))),
        # Without the vehicle check: each window judged alone.
        "per_window": float(np.mean(np.abs(raw["distance_ft"] - y))),
        # What the fallback alone would give: every window on the coarse speed.
        "coarse_only": float(np.mean(np.abs(det["coarse_distance_ft"] - y))),
        "nominal_speed": float(np.mean(np.abs(refs["nominal_speed"] - y))),
        "oracle": float(np.mean(np.abs(refs["oracle"] - y))),
    }
    return {
        "name": row.name,
        "note": row.note,
        "test_only": row.test_only,
        "n_train_sessions": tr.ds.n_sessions,
        "n_test_sessions": dte.n_sessions,
        "mae_ft": mae,
        "ratio_to_oracle": mae["ordertrack"] / mae["oracle"],
        "ratio_to_nominal": mae["ordertrack"] / mae["nominal_speed"],
        "speed_rmse_mph": speed_rmse_mph(dte, tte, det["speed_mps"]),
        "surface_accuracy": float(np.mean(det["surface"] == dte.surfaces[tte.session])),
        "fallback_fraction": float(np.mean(det["fallback"])),
        "ood_fraction": float(np.mean(det["ood"])),
        "vehicle_check": verdict,
    }


def robustness(
    rows: tuple[RobustRow, ...],
    sim: dict,
    n_train_per_surface: int,
    n_test_per_surface: int,
    seed: int,
    progress: bool = False,
) -> list[dict]:
    """Train and test the order tracker under each perturbation, beside its references.

    Each row simulates a training set (``seed``, car ``seed``) and a test set of the same car
    (seed ``seed + 500``), under the row's physics (the test set only, for ``test_only``).

    Args:
        rows: the perturbations.
        sim: ProtocolConfig fields of the profile's data set.
        n_train_per_surface: training sessions per surface.
        n_test_per_surface: test sessions per surface.
        seed: seed of the training set and the car.
        progress: a log line per row.

    Returns:
        One dict per row: name, note, test_only, MAE of ordertrack (with the vehicle check
        over the row's test set, :mod:`brakedist.models.ordertrack.vehicle_check`) / per window
        (without it) / coarse only / nominal / oracle, the ratios, the speed RMSE, the
        surface accuracy, the fraction of windows on which the tracker fell back to its
        coarse speed, and the vehicle check's verdict.
    """

    console = Console(stderr=True, quiet=not progress)
    out = []
    base = {**sim, "sessions_per_surface": n_train_per_surface}
    train_cfg = ProtocolConfig(seed=seed, car_seed=seed, **base)
    test_cfg = ProtocolConfig(
        **{**base, "sessions_per_surface": n_test_per_surface}, seed=seed + 500, car_seed=seed
    )
    # Rows trained under the same physics (the baseline and every test-time-only row)
    # share one training set and one fitted tracker: same seed, same parameters, same fit.
    trained: dict[str, _Trained] = {}
    with tempfile.TemporaryDirectory(prefix="brakedist-robust-") as tmp:
        tmp = Path(tmp)
        for i, row in enumerate(rows):
            toml = tmp / f"row{i}.toml"
            toml.write_text(row.toml)
            changed = load_params(toml)
            train_key = "" if row.test_only else row.toml
            if train_key not in trained:
                train_params = load_params() if row.test_only else changed
                trained[train_key] = _train(tmp / f"tr{i}", train_cfg, train_params)
            dte = load_dataset(simulate_dataset(tmp / f"te{i}", test_cfg, changed, progress=False))
            rec = _score_row(row, trained[train_key], dte)
            out.append(rec)
            mae = rec["mae_ft"]
            console.log(
                f"robustness {row.name:22s} ordertrack {mae['ordertrack']:.2f} ft, "
                f"nominal {mae['nominal_speed']:.2f}, oracle {mae['oracle']:.2f}"
                + (" (vehicle check: refit)" if rec["vehicle_check"]["refit"] else "")
            )
            # Keep the disk use small: only the shared training set outlives its row.
            shutil.rmtree(tmp / f"te{i}", ignore_errors=True)
            if train_key:
                shutil.rmtree(trained.pop(train_key).folder, ignore_errors=True)
    return out
