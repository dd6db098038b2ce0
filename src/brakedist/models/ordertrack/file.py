"""The order tracker's file: ``numpy.savez`` arrays and its settings as JSON, never a pickle.

The arrays are the fitted state's (:class:`~brakedist.models.ordertrack.state.TrackerState`,
which names, sizes and checks them), an ``ordertrack+context`` file's context tracker's beside
them under ``CONTEXT_PREFIX``; this module reads and checks the JSON.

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
from brakedist.models.ordertrack.state import TrackerState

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
    arrays = tracker.state.to_arrays()
    if tracker.context is not None:  # ordertrack+context: its context's tracker, beside it
        sub = tracker.context
        meta["context"] = {
            "config": asdict(sub.config),
            "window_length": sub.window_length,
            "surfaces": sub.surfaces,
        }
        arrays.update({CONTEXT_PREFIX + k: v for k, v in sub.state.to_arrays().items()})
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    atomic_write(path, lambda fh: np.savez(fh, meta=blob, **arrays))


def read_tracker(path: str | Path) -> tuple[dict, OrderTrackConfig, TrackerState]:
    """Read what :func:`save_tracker` wrote (never unpickles).

    Returns:
        The metadata, the settings and the state (an ``ordertrack+context`` file's context
        tracker's in ``meta["context"]``: ``settings`` and ``state``).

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
    except _UNREADABLE as err:
        raise InputError(f"not an ordertrack model ({type(err).__name__})", file=path) from None
    state = _check_all(meta, cfg, state, path)
    if ("context" in meta) != (cfg.context_s > 0):
        raise InputError(
            "ordertrack model: context_s and its context's tracker do not go together", file=path
        )
    if "context" in meta:
        sub_state = _check_all(sub_meta, sub_cfg, sub_state, path)
        meta["context"] = {**sub, "state": sub_state, "settings": sub_cfg}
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


def _check_all(meta: dict, cfg: OrderTrackConfig, arrays: dict, path) -> TrackerState:
    """Every check of one tracker's settings, then its state from its arrays
    (:meth:`TrackerState.from_arrays` checks those)."""
    _check_settings(meta, cfg, path)
    _check_fields(meta, cfg, path)
    return TrackerState.from_arrays(
        arrays, cfg, path, n_surfaces=len(meta["surfaces"]), sample_rate=meta["sample_rate"]
    )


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
    cfg = meta["config"]
    if "context_read_s" not in cfg:  # written before it: read with the context it was fitted on
        read = cfg.get("context_min_s", OrderTrackConfig.context_min_s)
        meta = {**meta, "config": {**cfg, "context_read_s": read}}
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
    "context_read_s": ("num", 0.0, 60.0),
    "band_span_min": ("num", 0.0, 1e3),
    "oos_folds": ("int", 0, 100),
}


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


def _check_fields(meta: dict, cfg: OrderTrackConfig, path) -> None:
    """Every setting's type and range, and the surfaces' names (one line, at load)."""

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
