"""The order tracker's file: ``numpy.savez`` arrays and its settings as JSON, never a pickle.

The JSON (member ``meta``) names the file's format and its version (``FORMAT``,
``VERSION``). A file of an older version is migrated on load (:func:`migrate`): each step
fills in what that version did not record, with the value that version's tracker
predicted with, so an old file predicts as it did when it was written. A file of a newer
version than this release reads is refused in one line.
"""

from __future__ import annotations

import json
import math
import zipfile
import zlib
from dataclasses import asdict, fields
from pathlib import Path

import numpy as np

from brakedist.data.layout import CHANNELS, PAPER_LENGTH
from brakedist.errors import InputError
from brakedist.io import atomic_write
from brakedist.models.ordertrack.config import OrderTrackConfig
from brakedist.models.ordertrack.logspec import N_BANDS

FORMAT = "brakedist-ordertrack"
#: The version ``save_tracker`` writes; :func:`migrate` reads every one from 2 up.
VERSION = 3

#: Version 2 (``format: brakedist-ordertrack-2``, brakedist 0.1.0 before the model contract)
#: wrote every setting its tracker had, but files from earlier 0.1.0 builds lacked some;
#: those predicted with these values (the features did not exist yet).
_V2_DEFAULTS = {
    "research_nsig": 0.0,  # no second search
    "shared_lag": False,  # a brake lag per surface
    "read_fit": False,  # the distance fit on the template speeds
    "agree_tol": 0.0,  # no check that the surfaces' templates agree
    "coarse_k": 0,  # the coarse speed by ridge regression, not nearest neighbours
}


def save_tracker(tracker, path: str | Path) -> None:
    """Write a fitted tracker's state as ``.npz`` with its settings as JSON inside.

    Args:
        tracker: a fitted ``OrderTracker``.
        path: destination file (written atomically).
    """
    meta = {
        "format": FORMAT,
        "version": VERSION,
        "model": tracker.name,
        # the input contract: windows of this many samples at this rate, in g on these axes
        "sample_rate": tracker.sample_rate,
        "window_length": tracker.window_length,
        "axes": list(CHANNELS),
        "units": "g",
        "config": asdict(tracker.config),
        "surfaces": tracker.surfaces,
    }
    fusion = getattr(tracker, "speed_fusion", None)
    if fusion is not None:  # ordertrack+speed: the blend with a measured speed, as JSON
        meta["speed_fusion"] = fusion.to_dict()
    arrays = dict(tracker.state)
    if tracker.context is not None:  # ordertrack+context: its context's tracker, beside it
        sub = tracker.context
        meta["context"] = {
            "config": asdict(sub.config),
            "window_length": sub.window_length,
            "surfaces": sub.surfaces,
        }
        arrays.update({CONTEXT_PREFIX + k: v for k, v in sub.state.items()})
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    atomic_write(path, lambda fh: np.savez(fh, meta=blob, **arrays))


def read_tracker(path: str | Path) -> tuple[dict, OrderTrackConfig, dict[str, np.ndarray]]:
    """Read what :func:`save_tracker` wrote (never unpickles).

    Returns:
        The metadata, the settings and the state arrays.

    Raises:
        InputError: not a readable ordertrack file.
    """
    if not Path(path).is_file():
        raise InputError("no such model file", file=path)
    try:
        with np.load(path, allow_pickle=False) as z:
            # what the members inflate to, before any is read (a compressed bomb)
            size = sum(i.file_size for i in z.zip.infolist())
            if size > MAX_BYTES:
                raise InputError(
                    f"ordertrack model inflates to {size / 2**20:.0f} MiB "
                    f"(at most {MAX_BYTES >> 20} MiB)",
                    file=path,
                )
            meta = json.loads(bytes(z["meta"]).decode())
            arrays = {k: z[k] for k in z.files if k != "meta"}
        meta = migrate(meta, path)
        cfg = _config(meta["config"])
        state = {k: v for k, v in arrays.items() if not k.startswith(CONTEXT_PREFIX)}
        if "context" in meta:  # ordertrack+context: the context's tracker, checked alike
            sub = meta["context"]
            n = len(CONTEXT_PREFIX)
            sub_state = {k[n:]: v for k, v in arrays.items() if k.startswith(CONTEXT_PREFIX)}
            sub_meta = {**meta, **sub, "config": sub["config"]}
            sub_cfg = _config(sub["config"])
            meta["context"] = {**sub, "state": sub_state, "settings": sub_cfg}
    except _UNREADABLE as err:
        raise InputError(f"not an ordertrack model ({type(err).__name__})", file=path) from None
    _check_all(meta, cfg, state, path)
    if ("context" in meta) != (cfg.context_s > 0):
        raise InputError(
            "ordertrack model: context_s and its context's tracker do not go together", file=path
        )
    if "context" in meta:
        _check_all(sub_meta, sub_cfg, sub_state, path)
        want = int(round(cfg.context_s * meta["sample_rate"])) + meta["window_length"]
        if sub_meta["window_length"] != want:
            raise InputError(
                f"ordertrack model: its context's tracker reads {sub_meta['window_length']} "
                f"samples, not context and window's {want}",
                file=path,
            )
    return meta, cfg, state


#: Prefix of the context tracker's arrays in an ``ordertrack+context`` file.
CONTEXT_PREFIX = "context__"


def _config(table: dict) -> OrderTrackConfig:
    """The settings from the file's JSON (lists back to tuples)."""
    return OrderTrackConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in table.items()})


def _check_all(meta: dict, cfg: OrderTrackConfig, state: dict, path) -> None:
    """Every check of one tracker's settings and state."""
    _check_settings(meta, cfg, path)
    _check_state(state, cfg, path)
    _check_shapes(state, cfg, len(meta["surfaces"]), path)
    _check_fields(meta, cfg, state, path)


def migrate(meta: dict, path) -> dict:
    """An ordertrack file's metadata as the current version writes it.

    Args:
        meta: the file's JSON.
        path: the file, for messages.

    Returns:
        The metadata with ``format``, ``version`` (``VERSION``), ``model`` and every setting.

    Raises:
        InputError: not an ordertrack file, or one of a version newer than this release.
    """
    if not isinstance(meta, dict) or not isinstance(meta.get("config"), dict):
        raise InputError("not an ordertrack model (no settings)", file=path)
    if meta.get("format") == "brakedist-ordertrack-2":  # version 2 named it in the format
        meta = {**meta, "format": FORMAT, "version": 2}
    version = meta.get("version")
    if meta.get("format") != FORMAT or not isinstance(version, int) or isinstance(version, bool):
        raise InputError("not an ordertrack model (unknown format)", file=path)
    if version > VERSION:
        raise InputError(
            f"ordertrack model of format version {version}; this brakedist reads up to "
            f"{VERSION}: upgrade brakedist",
            file=path,
        )
    if version < 2:
        raise InputError(f"ordertrack model of unknown format version {version}", file=path)
    if version == 2:  # 2 -> 3: the settings an early file lacked; name and input contract
        meta = {
            **meta,
            "config": {**_V2_DEFAULTS, **meta["config"]},
            "model": "ordertrack",
            "window_length": PAPER_LENGTH,  # what every version-2 file was served at
            "axes": list(CHANNELS),
            "units": "g",
            "version": 3,
        }
    if meta.get("model") not in ("ordertrack", "ordertrack+speed", "ordertrack+context"):
        raise InputError(f"ordertrack model: model {meta.get('model')!r} is unknown", file=path)
    wl = meta.get("window_length")
    if not (isinstance(wl, int) and not isinstance(wl, bool) and 2**3 <= wl <= 2**22):
        raise InputError(f"ordertrack model: window_length {wl!r} is out of range", file=path)
    if meta.get("axes") != list(CHANNELS) or meta.get("units") != "g":
        raise InputError("ordertrack model: axes or units are not the contract's", file=path)
    return meta


#: What reading a damaged file raises: a truncated or bit-flipped zip (BadZipFile, a zlib
#: error, a CRC mismatch), an empty file (EOFError, which Click would turn into "Aborted!"),
#: JSON nested past the recursion limit, or values of the wrong type in the settings.
_UNREADABLE = (
    OSError, ValueError, KeyError, TypeError, AttributeError, EOFError, RecursionError,
    zipfile.BadZipFile, zlib.error,
)  # fmt: skip


# A fitted tracker's file is about 1 MB; these bounds are far above any real one and far
# below what a crafted value would make prediction allocate (an n_fft of 2**40, a grid
# of a billion bins).
MAX_BYTES = 256 << 20


def _check_settings(meta: dict, cfg: OrderTrackConfig, path) -> None:
    """Refuse settings that would make prediction allocate without bound or divide by 0."""
    sr, surfaces = meta.get("sample_rate"), meta.get("surfaces")
    checks = (
        (isinstance(sr, int | float) and 100 <= sr <= 1e6, f"sample_rate {sr!r}"),
        (
            isinstance(surfaces, list) and 1 <= len(surfaces) <= 16
            and all(isinstance(s, str) for s in surfaces),
            "surfaces",
        ),
        (isinstance(cfg.n_fft, int) and 2**8 <= cfg.n_fft <= 2**20, f"n_fft {cfg.n_fft!r}"),
        (_num(cfg.du) and 1e-4 <= cfg.du <= 0.05, f"du {cfg.du!r}"),
        (_num(cfg.smooth) and 0 < cfg.smooth <= 1, f"smooth {cfg.smooth!r}"),
        (_num(cfg.coarse_k) and 0 <= cfg.coarse_k <= 1000, f"coarse_k {cfg.coarse_k!r}"),
        (
            _num(cfg.vehicle_ood_share) and 0 < cfg.vehicle_ood_share <= 1,
            f"vehicle_ood_share {cfg.vehicle_ood_share!r}",
        ),
        (
            isinstance(cfg.vehicle_min_windows, int) and 1 <= cfg.vehicle_min_windows <= 10**9,
            f"vehicle_min_windows {cfg.vehicle_min_windows!r}",
        ),
    )  # fmt: skip
    for ok, what in checks:
        if not ok:
            raise InputError(f"ordertrack model: {what} is out of range", file=path)


def _num(x) -> bool:
    """A real number (a string or a list in a crafted file would make a comparison raise)."""
    return isinstance(x, int | float) and not isinstance(x, bool)


# What prediction reads from the state; the coarse speed's arrays depend on its estimator.
_STATE_KEYS = (
    "grid", "band_bins", "shift_range", "templates", "fixed", "feat_mean", "feat_scale",
    "surf_coef", "surf_intercept", "speed_sigma", "dist_coef", "surface_offset",
    "use_coarse", "score_floor",
)  # fmt: skip


def _check_state(state: dict, cfg: OrderTrackConfig, path) -> None:
    """One line, not a KeyError at the first prediction, for a file missing what it needs."""
    need = _STATE_KEYS + (
        ("coarse_feats", "coarse_logv") if cfg.coarse_k > 0 else ("speed_coef", "speed_intercept")
    )
    missing = [k for k in need if k not in state]
    if missing:
        raise InputError(f"ordertrack model lacks {', '.join(missing)}", file=path)
    if cfg.coarse_k > 0:
        Z, lv, mean = state["coarse_feats"], state["coarse_logv"], state["feat_mean"]
        if Z.ndim != 2 or Z.shape != (lv.size, mean.size) or lv.size == 0:
            raise InputError(
                f"ordertrack model: coarse_feats {Z.shape} does not match "
                f"{lv.size} coarse_logv and {mean.size} features",
                file=path,
            )


def _check_shapes(state: dict, cfg: OrderTrackConfig, n_surf: int, path) -> None:
    """Shapes that fit one another and finite values: one line, not an IndexError (or a
    giant allocation) at the first prediction."""

    def bad(what: str):
        return InputError(f"ordertrack model: {what}", file=path)

    _check_numbers(state, bad)
    n_u = _grid_bins(state["grid"], cfg, bad)
    _check_array_shapes(state, n_surf, n_u, bad)
    rf = state.get("rolling_floor_g")  # absent in a file from before the stream's check
    if rf is not None and not (
        rf.shape == (1,) and rf.dtype.kind == "f" and np.isfinite(rf).all() and rf[0] >= 0
    ):
        raise bad(f"rolling_floor_g (shape {rf.shape}) is not one finite level >= 0")


def _check_numbers(state: dict, bad) -> None:
    """Every array finite numbers; the shifts' indices and bounds whole numbers."""
    coarse = ("coarse_feats", "coarse_logv", "speed_coef", "speed_intercept")
    for k in _STATE_KEYS + tuple(c for c in coarse if c in state):
        a = state[k]
        if a.dtype.kind not in "biuf" or (a.dtype.kind == "f" and not np.isfinite(a).all()):
            raise bad(f"{k} is not finite numbers")
    for k in ("band_bins", "shift_range"):  # indices and bounds of shifts: whole numbers
        if state[k].dtype.kind not in "iu":
            raise bad(f"{k} holds {state[k].dtype} values, not whole numbers")


def _grid_bins(grid: np.ndarray, cfg: OrderTrackConfig, bad) -> int:
    """The log grid's number of bins, as spectra() makes it; refused before it is made
    where the grid is no span or a giant one."""
    if grid.shape != (4,) or not 0 < grid[0] < grid[1]:
        raise bad(f"grid {grid.tolist()} is not 0 < lo < hi")
    n_u = (np.log(grid[1]) - np.log(grid[0])) / cfg.du
    if not n_u <= 200_000:
        raise bad(f"a grid of {n_u:.3g} bins (lo {grid[0]:.3g}, hi {grid[1]:.3g} Hz)")
    return np.arange(np.log(grid[0]), np.log(grid[1]), cfg.du).size


def _check_array_shapes(state: dict, n_surf: int, n_u: int, bad) -> None:
    """Each array's shape, from the surfaces, the features and the grid's bins."""
    f = state["feat_mean"].size
    want = {
        "band_bins": (2,), "shift_range": (2,), "fixed": (n_surf, 3, n_u),
        "feat_scale": (f,), "surf_coef": (n_surf, f), "surf_intercept": (n_surf,),
        "dist_coef": (n_surf, 2), "surface_offset": (n_surf,), "use_coarse": (n_surf,),
        "score_floor": (n_surf,), "speed_sigma": (1,),
    }  # fmt: skip
    for k, shape in want.items():
        if state[k].shape != shape:
            raise bad(f"{k} has shape {state[k].shape}, not {shape}")
    tpl, (b0, b1), (k0, k1) = state["templates"], state["band_bins"], state["shift_range"]
    if tpl.ndim != 3 or tpl.shape[:2] != (n_surf, 3) or not 0 <= b0 < b1 <= n_u:
        raise bad(f"templates {tpl.shape} or band_bins {[int(b0), int(b1)]} do not fit the grid")
    if not (k0 <= k1 and k1 - k0 <= 100_000):
        raise bad(f"shift_range {[int(k0), int(k1)]}")


#: The range of every setting, as ``(kind, lo, hi)``: ``"int"``, ``"num"`` (int or float,
#: finite), ``"bool"``, or ``"pair"`` (two finite numbers lo <= a < b <= hi). Far wider than
#: any fit chooses; a setting not listed must have its default's type.
_CONFIG_RANGES: dict[str, tuple[str, float, float]] = {
    "band_hz": ("pair", 1.0, 1e6),
    "n_iter": ("int", 1, 1000),
    "nsig": ("num", 1e-3, 1e3),
    "v_ref_mps": ("num", 0.1, 200.0),
    "speed_range": ("pair", 1e-3, 1e3),
    "logistic_c": ("num", 1e-12, 1e12),
    "train_search_mph": ("num", 1e-3, 1e3),
    "pool_search": ("num", 0.0, 1.0),
    "ood_quantile": ("num", 0.0, 1.0),
    "fallback_z": ("num", 0.0, 1e3),
    "research_nsig": ("num", 0.0, 1e4),
    "research_accept": ("num", 0.0, 1e3),
    "shared_lag": ("bool", 0, 1),
    "read_fit": ("bool", 0, 1),
    "agree_tol": ("num", 0.0, 1.0),
    "agree_min": ("num", 0.0, 1e3),
    "coarse_k": ("int", 0, 1000),
    "context_s": ("num", 0.0, 60.0),
    "context_band_hz": ("pair", 0.1, 1e6),
    "context_min_s": ("num", 0.0, 60.0),
    "oos_folds": ("int", 0, 100),
}
#: Speeds a tracker may read, m/s: a file whose shifts or neighbours reach outside
#: (a negative reference speed, a shift range of e**1000) is refused.
SPEED_BOUNDS_MPS = (0.05, 200.0)
#: Magnitudes of the regressions' arrays (min, max of |x|): the features are log band
#: levels (about -33 to 35), standardised to a few units; beyond these bounds a product
#: overflows into inf - inf = NaN. ``feat_scale`` is bounded away from 0 as well.
_MAGNITUDES = {
    "feat_mean": (0.0, 1e3),
    "feat_scale": (1e-3, 1e3),
    "coarse_feats": (0.0, 1e6),
    "surf_coef": (0.0, 1e6),
    "surf_intercept": (0.0, 1e6),
}
#: The largest |band level| a window can have (log power of 500 g over a long window),
#: and the largest |log speed| the ridge may read from it (beyond e**300 m/s a distance
#: overflows to inf).
MAX_BAND_LEVEL, MAX_COARSE_LOG_SPEED = 40.0, 300.0
#: dist_coef's bounds: ``a`` (ft per m/s: the lag, 1 s is 3.3) and ``b`` (ft per (m/s)^2:
#: 1 / (2 mu g) is 0.2 at mu 0.8), each far above any car's.
MAX_LAG_S_FT, MAX_BRAKE_TERM = 1e3, 1e2


def _setting_ok(value, kind: str, lo: float, hi: float) -> bool:
    if kind == "bool":
        return isinstance(value, bool)
    if kind == "int":
        return isinstance(value, int) and not isinstance(value, bool) and lo <= value <= hi
    if kind == "num":
        return _num(value) and math.isfinite(value) and lo <= value <= hi
    return (
        isinstance(value, tuple)
        and len(value) == 2
        and all(_num(v) and math.isfinite(v) for v in value)
        and lo <= value[0] < value[1] <= hi
    )


def _default_kind(default) -> str:
    if isinstance(default, bool):
        return "bool"
    return "int" if isinstance(default, int) else "pair" if isinstance(default, tuple) else "num"


def _check_fields(meta: dict, cfg: OrderTrackConfig, state: dict, path) -> None:
    """Every setting's type and range, and the state's values where prediction would turn
    them into NaN, negative or infinite distances, or a crash (one line, at load)."""

    def bad(what: str):
        return InputError(f"ordertrack model: {what}", file=path)

    for f in fields(OrderTrackConfig):
        kind, lo, hi = _CONFIG_RANGES.get(f.name, (_default_kind(f.default), -1e12, 1e12))
        value = getattr(cfg, f.name)
        if not _setting_ok(value, kind, lo, hi):
            raise bad(f"setting {f.name} = {value!r:.60} is not {kind} in [{lo:g}, {hi:g}]")
    names = meta["surfaces"]
    if len(set(names)) != len(names) or not all(0 < len(n) <= 64 for n in names):
        raise bad("surfaces are not distinct names of 1-64 characters")
    _check_state_values(meta, cfg, state, bad)


def _check_state_values(meta: dict, cfg: OrderTrackConfig, st: dict, bad) -> None:
    """The state's values, one kind of check at a time (in the order of their errors)."""
    _check_layout(meta, st, bad)
    _check_regressions(cfg, st, bad)
    _check_speeds(cfg, st, bad)
    _check_distances(st, bad)


def _check_layout(meta: dict, st: dict, bad) -> None:
    """The grid below Nyquist, and the arrays the shape check cannot size by themselves."""
    n_feat, n_surf = 3 * N_BANDS, len(meta["surfaces"])
    grid = st["grid"]
    n_u = st["fixed"].shape[-1]
    if not grid[1] <= 0.5 * meta["sample_rate"]:
        raise bad(f"grid top {grid[1]:.6g} Hz is above the Nyquist frequency")
    if st["use_coarse"].dtype.kind != "b":
        raise bad(f"use_coarse holds {st['use_coarse'].dtype} values, not booleans")
    if st["feat_mean"].shape != (n_feat,):
        raise bad(f"feat_mean has shape {st['feat_mean'].shape}, not ({n_feat},)")
    if st["templates"].shape != (n_surf, 3, n_u):
        raise bad(f"templates have shape {st['templates'].shape}, not {(n_surf, 3, n_u)}")


def _check_regressions(cfg: OrderTrackConfig, st: dict, bad) -> None:
    """The regressions' magnitudes, where a product would overflow into NaN."""
    for k, (lo, hi) in _MAGNITUDES.items():
        a = st.get(k)
        if a is not None and a.size and not (lo <= np.abs(a).min() and np.abs(a).max() <= hi):
            raise bad(f"{k} holds values outside {lo:g}-{hi:g} in magnitude")
    if not (st["feat_scale"] > 0).all():
        raise bad("feat_scale is not positive")
    if cfg.coarse_k == 0:  # the ridge's coarse log speed, over any band level a window has
        worst = MAX_BAND_LEVEL * np.abs(st["speed_coef"]).sum() + abs(st["speed_intercept"][0])
        if not worst <= MAX_COARSE_LOG_SPEED:
            raise bad(
                f"speed_coef can read a log speed of {worst:.3g} (at most {MAX_COARSE_LOG_SPEED:g})"
            )


def _check_speeds(cfg: OrderTrackConfig, st: dict, bad) -> None:
    """The shifts, the coarse spread and the surfaces' offsets: speeds within bounds."""
    k0, k1 = int(st["shift_range"][0]), int(st["shift_range"][1])
    if k1 - k0 < 2:
        raise bad(f"shift_range {[k0, k1]} spans fewer than 3 shifts")
    sigma = float(st["speed_sigma"][0])
    if not 0 < sigma <= 1:
        raise bad(f"speed_sigma {sigma:.6g} is not in (0, 1] (log units)")
    off = st["surface_offset"]
    if not (np.abs(off) <= 1).all():
        raise bad("surface_offset is not within +-1 (log units)")
    lo, hi = (math.log(v) for v in SPEED_BOUNDS_MPS)
    u_lo = math.log(cfg.v_ref_mps) + k0 * cfg.du + float(off.min())
    u_hi = math.log(cfg.v_ref_mps) + k1 * cfg.du + float(off.max())
    lv = st.get("coarse_logv") if cfg.coarse_k > 0 else None
    if not lo <= u_lo <= u_hi <= hi or (lv is not None and not ((lv >= lo) & (lv <= hi)).all()):
        raise bad(f"its speeds leave {SPEED_BOUNDS_MPS[0]}-{SPEED_BOUNDS_MPS[1]} m/s")


def _check_distances(st: dict, bad) -> None:
    """The distance fit's coefficients, and the read-out's ranges of newer files."""
    a, b = st["dist_coef"].T
    if not ((a >= 0) & (b > 0)).all():
        raise bad("dist_coef is not a lag >= 0 and a braking term > 0 (distances would be <= 0)")
    if not ((a <= MAX_LAG_S_FT) & (b <= MAX_BRAKE_TERM)).all():
        raise bad(f"dist_coef is above {MAX_LAG_S_FT:g} (lag) or {MAX_BRAKE_TERM:g} (braking)")
    for k, shape in (("train_speed_range", (2,)), ("scale_se", (1,))):  # not in older files
        x = st.get(k)
        if x is not None and not (
            x.shape == shape and x.dtype.kind == "f" and np.isfinite(x).all() and (x >= 0).all()
        ):
            raise bad(f"{k} (shape {x.shape}) is not {shape[0]} finite value(s) >= 0")
