"""Where it breaks: the order tracker trained and tested under changed physics or rate."""

from __future__ import annotations

import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rich.console import Console

from brakedist.data.convert import import_dataset
from brakedist.data.dataset import Dataset, load_dataset
from brakedist.data.layout import PAPER_LENGTH, PAPER_SAMPLE_RATE
from brakedist.data.windows import WindowTable, build_windows, gather, labels_for
from brakedist.errors import InputError
from brakedist.experiments.scoring import references_on
from brakedist.experiments.speed import speed_rmse_mph
from brakedist.experiments.summary import TRACKERS
from brakedist.models.contract import fit_windows
from brakedist.models.ordertrack import OrderTracker
from brakedist.models.ordertrack.vehicle_check import apply_vehicle_check
from brakedist.pool import default_workers, imap_ordered
from brakedist.sim import ProtocolConfig, load_params, simulate_dataset
from brakedist.sim.params import SimParams
from brakedist.sim.profiles import profile_text

LENGTH = PAPER_LENGTH


@dataclass(frozen=True)
class RobustRow:
    """One robustness row: physics changed through ``--params`` TOML text.

    Args:
        name: short label.
        toml: the parameter overrides.
        test_only: the change applies to the test sessions only (training sees the default).
        note: what it stands for.
        sample_rate: the rate, Hz, the training and test sessions are resampled to (the
            simulator's 25 kHz sessions, through ``brakedist import``'s resampler), with
            windows of the same duration, ``PAPER_LENGTH * sample_rate / 25 kHz`` samples;
            None: as simulated.
    """

    @property
    def length(self) -> int:
        """Window length in samples at the row's rate (the paper's 0.25 s)."""
        if self.sample_rate is None:
            return LENGTH
        return int(round(LENGTH * self.sample_rate / PAPER_SAMPLE_RATE))

    name: str
    toml: str
    test_only: bool
    note: str
    sample_rate: float | None = None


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
    RobustRow(
        "real-cabin profile",
        profile_text("real_cabin"),
        False,
        "tyre tones as strong per band as in a real in-cabin recording at 40 km/h "
        "(docs/evidence.md): tread comb weakened (tread_gain 0.083 on both surfaces), "
        "wheel orders 2-14 strengthened (radial force variation harmonics)",
    ),
    RobustRow(
        "Volvo-like cabin",
        "[cabin]\ntread_factor = [0.017, 0.017]\nlow_order_factor = [1.0, 1.0]\n"
        "imbalance_kg_m = [0.012, 0.012]\n",
        False,
        "the cabin family's faintest tread comb (the Volvo 340's tracker band, 0.017 of the "
        "bright car's), the real cars' low orders, the imbalance the Volvo's first order asks for",
    ),
    RobustRow(
        "bright profile",
        profile_text("bright"),
        False,
        "the first default car, before the cabin family: tyre tones 4-18 dB over their "
        "background where real cabins show 0.1-2.7 dB (docs/evidence.md)",
    ),
    *(
        RobustRow(
            f"sample rate {label}",
            "",
            False,
            f"the sessions resampled to {label} ({note}), windows of the same 0.25 s",
            sample_rate=rate,
        )
        for rate, label, note in (
            (5_000.0, "5 kHz", "a MEMS logger"),
            (1_000.0, "1 kHz", "a low-cost MEMS logger"),
            (500.0, "500 Hz", "a phone"),
        )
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
    """A robustness training set's windows and the tracker fitted on them (or why none)."""

    ds: Dataset
    table: WindowTable
    tracker: OrderTracker | InputError


def _train(folder: Path, length: int, model: str) -> _Trained:
    ds = load_dataset(folder)
    table = build_windows(ds, range(ds.n_sessions), length)
    try:
        return _Trained(ds, table, fit_windows(model, ds, table))
    except InputError as err:
        # The tracker refuses these windows (at 500 Hz its band is gone): the row has no
        # tracker figures to set beside its references, and says why.
        return _Trained(ds, table, err)


def _tracker_figures(tr: _Trained, dte: Dataset, tte: WindowTable, y: np.ndarray) -> dict:
    """One fitted tracker's figures on a row's test windows (``not_fitted``: why none)."""
    if isinstance(tr.tracker, InputError):
        return {"not_fitted": str(tr.tracker)}
    raw = tr.tracker.predict_details(gather(dte, tte, tr.tracker.context_samples))
    # The test set is one vehicle's windows: the vehicle check sees all of them.
    det, verdict = apply_vehicle_check(raw, tr.tracker.config)
    src = det.get("speed_source")
    return {
        "mae_ft": float(np.mean(np.abs(det["distance_ft"] - y))),
        # Without the vehicle check: each window judged alone.
        "per_window": float(np.mean(np.abs(raw["distance_ft"] - y))),
        # What the fallback alone would give: every window on the coarse speed.
        "coarse_only": float(np.mean(np.abs(det["coarse_distance_ft"] - y))),
        "speed_rmse_mph": speed_rmse_mph(dte, tte, det["speed_mps"]),
        "surface_accuracy": float(np.mean(det["surface"] == dte.surfaces[tte.session])),
        "fallback_fraction": float(np.mean(det["fallback"])),
        "ood_fraction": float(np.mean(det["ood"])),
        "context_fraction": None if src is None else float(np.mean(src == "context")),
        "vehicle_check": verdict,
    }


def _score_row(row: RobustRow, trained: dict[str, _Trained], dte: Dataset) -> dict:
    """Each tracker and the references on a row's test set: the quarter-second tracker's
    figures at the top level (``not_fitted`` where it could not be fitted, its figures None),
    the tracker with context's under ``context``."""
    first = next(iter(trained.values()))
    tte = build_windows(dte, range(dte.n_sessions), row.length)
    y = labels_for(dte, tte).astype(float)
    refs = references_on(first.ds, first.table, dte, tte)
    ref = {
        "nominal_speed": float(np.mean(np.abs(refs["nominal_speed"] - y))),
        "oracle": float(np.mean(np.abs(refs["oracle"] - y))),
    }
    figs = {m: _tracker_figures(tr, dte, tte, y) for m, tr in trained.items()}
    for f in figs.values():
        if "mae_ft" in f:
            f["ratio_to_oracle"] = f["mae_ft"] / ref["oracle"]
            f["ratio_to_nominal"] = f["mae_ft"] / ref["nominal_speed"]
    plain = figs.get("ordertrack", {"not_fitted": "not run"})
    mae = {**ref}
    if "mae_ft" in plain:
        mae.update(
            ordertrack=plain["mae_ft"], per_window=plain["per_window"],
            coarse_only=plain["coarse_only"],
        )  # fmt: skip
    rec = {
        "name": row.name,
        "note": row.note,
        "test_only": row.test_only,
        "n_train_sessions": first.ds.n_sessions,
        "n_test_sessions": dte.n_sessions,
        "mae_ft": mae,
        **{k: plain.get(k) for k in _TOP_FIGURES},
        "not_fitted": plain.get("not_fitted"),
        "sample_rate_hz": dte.sample_rate,
        "window_samples": row.length,
    }
    if "ordertrack+context" in figs:
        rec["context"] = figs["ordertrack+context"]
    return rec


#: A tracker's figures that a row holds at its top level (the quarter-second tracker's).
_TOP_FIGURES = (
    "ratio_to_oracle", "ratio_to_nominal", "speed_rmse_mph", "surface_accuracy",
    "fallback_fraction", "ood_fraction", "vehicle_check",
)  # fmt: skip


def _keys(row: RobustRow) -> tuple[tuple, tuple, tuple]:
    """A row's training set, test set and fitted tracker, as keys they are shared under."""
    train_physics = "" if row.test_only else row.toml
    return ("tr", train_physics), ("te", row.toml), (train_physics, row.sample_rate)


class _Sets:
    """Simulated sets (by role and physics) and fitted trackers (by training physics and
    rate), each made once and dropped after the last row that needs it: the baseline, every
    test-time-only row and every sample-rate row share one training simulation."""

    def __init__(
        self,
        tmp: Path,
        rows: tuple[RobustRow, ...],
        cfgs: dict[str, ProtocolConfig],
        models: tuple[str, ...] = TRACKERS,
        sim_workers: int | None = None,
    ):
        self.tmp, self.cfgs, self.models, self.sim_workers = tmp, cfgs, models, sim_workers
        self.last_use = {key: i for i, row in enumerate(rows) for key in _keys(row)}
        self.simulated: dict[tuple, Path] = {}
        self.fitted: dict[tuple, _Trained] = {}
        self.made = 0

    def simulate(self, key: tuple) -> Path:
        if key not in self.simulated:
            self.made += 1
            toml = self.tmp / f"physics{self.made}.toml"
            toml.write_text(key[1])
            folder = self.tmp / f"{key[0]}{self.made}"
            params = load_params(toml)
            self.simulated[key] = simulate_dataset(
                folder, self.cfgs[key[0]], params, progress=False, workers=self.sim_workers
            )
        return self.simulated[key]

    def at_rate(self, key: tuple, rate: float | None) -> Path:
        """The simulated set, resampled as ``brakedist import`` does where a rate is given."""
        folder = self.simulate(key)
        if rate is None:
            return folder
        return import_dataset(folder, folder.with_name(f"{folder.name}@{rate:g}"), sample_rate=rate)

    def trained(self, row: RobustRow) -> dict[str, _Trained]:
        """Each tracker fitted on the row's training set (or why it could not be)."""
        tr_key, _, fit_key = _keys(row)
        if fit_key not in self.fitted:
            folder = self.at_rate(tr_key, row.sample_rate)
            self.fitted[fit_key] = {m: _train(folder, row.length, m) for m in self.models}
            if row.sample_rate is not None:
                shutil.rmtree(folder, ignore_errors=True)
        return self.fitted[fit_key]

    def test_set(self, row: RobustRow) -> Dataset:
        folder = self.at_rate(_keys(row)[1], row.sample_rate)
        dte = load_dataset(folder)
        if row.sample_rate is not None:
            shutil.rmtree(folder, ignore_errors=True)
        return dte

    def done(self, i: int, row: RobustRow) -> None:
        tr_key, te_key, fit_key = _keys(row)
        for key in (tr_key, te_key):
            if self.last_use[key] == i and key in self.simulated:
                shutil.rmtree(self.simulated.pop(key), ignore_errors=True)
        if self.last_use[fit_key] == i:
            self.fitted.pop(fit_key, None)


def _row_line(rec: dict) -> str:
    """A row's log line: each tracker's MAE (or why it was not fitted) and the references."""
    mae, parts = rec["mae_ft"], []
    for name, figs in (("ordertrack", rec), ("ordertrack+context", rec.get("context"))):
        if figs is None:
            continue
        got = figs.get("mae_ft")
        got = got.get("ordertrack") if isinstance(got, dict) else got
        parts.append(f"{name} " + ("not fitted" if got is None else f"{got:.2f} ft"))
    return (
        f"robustness {rec['name']:22s} {', '.join(parts)}, nominal {mae['nominal_speed']:.2f}, "
        f"oracle {mae['oracle']:.2f}"
    )


def robustness(
    rows: tuple[RobustRow, ...],
    sim: dict,
    n_train_per_surface: int,
    n_test_per_surface: int,
    seed: int,
    progress: bool = False,
    models: tuple[str, ...] = TRACKERS,
    workers: int | None = None,
) -> list[dict]:
    """Train and test the order tracker under each perturbation, beside its references.

    Each row simulates a training set (``seed``, car ``seed``) and a test set of the same car
    (seed ``seed + 500``), under the row's physics (the test set only, for ``test_only``),
    resampled to the row's ``sample_rate`` where it has one.

    Args:
        rows: the perturbations.
        sim: ProtocolConfig fields of the profile's data set.
        n_train_per_surface: training sessions per surface.
        n_test_per_surface: test sessions per surface.
        seed: seed of the training set and the car.
        progress: a log line per row (as its group of rows ends).
        models: the trackers fitted on each row (``ordertrack``, the quarter-second tracker,
            whose figures stand at the row's top level; ``ordertrack+context``, which reads
            the seconds before each window, under ``context``).
        workers: processes the rows run in, grouped by training set (default: the CPU
            count, at most 4); the figures do not depend on it.

    Returns:
        One dict per row, fitted or not (a rate too low for a tracker's band: ``not_fitted``
        says why, its figures None): name, note, test_only, MAE of ordertrack (with the
        vehicle check over the row's test set, :mod:`~brakedist.models.ordertrack.vehicle_check`)
        / per window (without it) / coarse only / nominal / oracle, the ratios, the speed RMSE,
        the surface accuracy, the fraction of windows on which the tracker fell back to its
        coarse speed, the vehicle check's verdict, the rate and window length, and the row's
        wall time (with the simulation and fit it is the first row to need).
    """

    console = Console(stderr=True, quiet=not progress)
    base = {**sim, "sessions_per_surface": n_train_per_surface}
    cfgs = {
        "tr": ProtocolConfig(seed=seed, car_seed=seed, **base),
        "te": ProtocolConfig(
            **{**base, "sessions_per_surface": n_test_per_surface}, seed=seed + 500, car_seed=seed
        ),
    }
    groups = _groups(rows)
    workers = min(workers or default_workers(), len(groups))
    # Side by side, each group simulates its sessions in its own process (a pool's
    # workers cannot hold pools); alone, the simulator's pool has the cores.
    sim_workers = 1 if workers > 1 else None
    jobs = [(tuple(rows[i] for i in g), cfgs, models, sim_workers) for g in groups]
    out: list[dict | None] = [None] * len(rows)
    for g, recs in zip(groups, imap_ordered(_run_group, jobs, workers), strict=True):
        for i, rec in zip(g, recs, strict=True):
            out[i] = rec
            console.log(_row_line(rec))
    return [rec for rec in out if rec is not None]


def _groups(rows: tuple[RobustRow, ...]) -> list[list[int]]:
    """The rows' indices by training set, the largest group first: a group shares its
    simulations and fitted trackers, and groups share nothing, so each is one job."""
    by_train: dict[tuple, list[int]] = {}
    for i, row in enumerate(rows):
        by_train.setdefault(_keys(row)[0], []).append(i)
    return sorted(by_train.values(), key=len, reverse=True)


def _run_group(job: tuple) -> list[dict]:
    """One group's rows (:func:`_groups`), in order, each with its wall time."""
    rows, cfgs, models, sim_workers = job
    out = []
    with tempfile.TemporaryDirectory(prefix="brakedist-robust-") as tmp:
        sets = _Sets(Path(tmp), rows, cfgs, models, sim_workers)
        for i, row in enumerate(rows):
            t0 = time.perf_counter()
            rec = _score_row(row, sets.trained(row), sets.test_set(row))
            rec["seconds"] = round(time.perf_counter() - t0, 1)
            out.append(rec)
            sets.done(i, row)
    return out
