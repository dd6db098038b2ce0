"""The order tracker's fitted state: every array prediction reads, each with its checks.

:class:`TrackerState` is what :func:`~brakedist.models.ordertrack.fit.fit_state` learns and
what a model file holds (``numpy.savez`` arrays, one per field, under the field's name; the
JSON settings beside them are :mod:`brakedist.models.ordertrack.file`'s). Each field's
shape, the dtype a fit writes and its unit are written once, in its :func:`_array` spec;
the checks a file's arrays pass before a tracker predicts with them (:meth:`TrackerState.
from_arrays`) read those specs: shapes, finite numbers, magnitudes, and the ranges where
prediction would turn a value into a NaN, a negative distance or a giant allocation.

Shapes are named by what sizes them: ``S`` surfaces, ``F`` band-level features
(``3 * N_BANDS``), ``U`` the log grid's bins (:attr:`LogGrid.n_bins`), ``N`` the coarse
speed's training windows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from functools import cached_property
from typing import NamedTuple

import numpy as np

from brakedist.errors import InputError
from brakedist.models.ordertrack.config import OrderTrackConfig
from brakedist.models.ordertrack.context import FLOOR_CONTEXT_BINS
from brakedist.models.ordertrack.logspec import N_BANDS, log_axis


@dataclass(frozen=True)
class LogGrid:
    """The log-frequency grid the spectra are resampled onto.

    On disk it is the float64 array ``grid``, ``[lo_hz, hi_hz, v_lo_mps, v_hi_mps]``
    (:meth:`to_array`); ``du`` is the settings' (``OrderTrackConfig.du``).

    Attributes:
        lo_hz: lowest frequency, Hz: ``band_hz``'s bottom at the slowest trained speed.
        hi_hz: the end of the grid (not a bin), Hz: ``band_hz``'s top at the fastest
            trained speed, or below Nyquist where that is lower.
        v_lo_mps: the slowest speed the grid was spanned for, m/s (``speed_range[0]`` times
            the lowest nominal speed).
        v_hi_mps: the fastest, m/s.
        du: natural-log units a bin.
    """

    lo_hz: float
    hi_hz: float
    v_lo_mps: float
    v_hi_mps: float
    du: float

    @classmethod
    def from_array(cls, grid: np.ndarray, du: float) -> LogGrid:
        """The grid of a file's ``grid`` array (four numbers) and the settings' ``du``."""
        lo, hi, v_lo, v_hi = (float(x) for x in grid)
        return cls(lo, hi, v_lo, v_hi, du)

    def to_array(self) -> np.ndarray:
        """(4,) float64, the file's ``grid``: ``[lo_hz, hi_hz, v_lo_mps, v_hi_mps]``."""
        return np.array([self.lo_hz, self.hi_hz, self.v_lo_mps, self.v_hi_mps], float)

    @cached_property
    def u(self) -> np.ndarray:
        """(U,) the bins' natural-log frequencies (:func:`.logspec.log_axis`)."""
        return log_axis(self.lo_hz, self.hi_hz, self.du)

    @property
    def n_bins(self) -> int:
        """``U``, the grid's number of bins."""
        return self.u.size


class _Spec(NamedTuple):
    """One field's schema: its shape (symbols of the module docstring), the dtype a fit
    writes, its unit and meaning; which files hold it; its magnitude bounds."""

    shape: tuple
    dtype: str
    doc: str
    #: ``always``; ``knn`` / ``ridge``: needed where the coarse speed is the nearest
    #: neighbours' (``coarse_k > 0``) / the ridge's (else optional); ``newer``: absent in
    #: files from before it, checked as finite values >= 0 where there
    need: str = "always"
    #: (min, max) of ``|x|``, where a product would overflow into ``inf - inf = NaN``
    magnitude: tuple[float, float] | None = None
    #: its shape is checked by the shape table (others have a check of their own)
    table: bool = True
    #: what a ``newer`` field must be, as the refusal says it
    what: str = ""


def _array(shape, dtype, doc, **kw):
    return field(metadata={"spec": _Spec(shape, dtype, doc, **kw)})


def _optional(shape, dtype, doc, **kw):
    return field(default=None, metadata={"spec": _Spec(shape, dtype, doc, **kw)})


def spec(name: str) -> _Spec:
    """The schema of the field ``name``."""
    return _SPECS[name]


#: Speeds a tracker may read, m/s: a file whose shifts or neighbours reach outside
#: (a negative reference speed, a shift range of e**1000) is refused.
SPEED_BOUNDS_MPS = (0.05, 200.0)
#: The largest |band level| a window can have (log power of 500 g over a long window),
#: and the largest |log speed| the ridge may read from it (beyond e**300 m/s a distance
#: overflows to inf).
MAX_BAND_LEVEL, MAX_COARSE_LOG_SPEED = 40.0, 300.0
#: dist_coef's bounds: ``a`` (ft per m/s: the lag, 1 s is 3.3) and ``b`` (ft per (m/s)^2:
#: 1 / (2 mu g) is 0.2 at mu 0.8), each far above any car's.
MAX_LAG_S_FT, MAX_BRAKE_TERM = 1e3, 1e2
#: The most bins a grid may have (a fitted one has a few thousand): beyond, a crafted grid
#: would make prediction allocate without bound.
MAX_GRID_BINS = 200_000
#: The most shifts a search may span.
MAX_SHIFTS = 100_000


@dataclass(frozen=True, kw_only=True, eq=False)
class TrackerState:
    """What a fitted order tracker predicts with: the arrays of its model file, typed.

    A fitted tracker and a loaded one hold the same state (``fit_state``'s other outputs,
    the scale pin's details and the out-of-session speeds, are the fit's, not the state's:
    :class:`~brakedist.models.ordertrack.fit.TrackerFit`). Fields that older files lack are
    None there. The arrays are NumPy's, as the fit made them or the file held them
    (:meth:`to_arrays` writes each back as it is); the fields are not to be changed in place
    (``dataclasses.replace`` makes a changed copy). Compared by identity: compare
    :meth:`to_arrays` for equal values.
    """

    grid: LogGrid = field(metadata={"spec": _Spec((4,), "float64", "the log grid", table=False)})
    band_bins: np.ndarray = _array((2,), "int64", "grid bins [b0, b1) the match is scored on")
    shift_range: np.ndarray = _array(
        (2,), "int64", "lowest, highest searched shift, bins from v_ref (log speed / du)"
    )
    templates: np.ndarray = _array(
        ("S", 3, "U"), "float32", "per surface, the speed-scaled template at v_ref "
        "(whitened log power)", table=False,
    )  # fmt: skip
    fixed: np.ndarray = _array(
        ("S", 3, "U"), "float32", "per surface, the part that does not move with speed "
        "(whitened log power, absolute frequency)",
    )  # fmt: skip
    feat_mean: np.ndarray = _array(
        ("F",), "float64", "band levels' mean (log power)", magnitude=(0.0, 1e3), table=False
    )
    feat_scale: np.ndarray = _array(
        ("F",), "float64", "band levels' standard deviation (log power)", magnitude=(1e-3, 1e3)
    )
    surf_coef: np.ndarray = _array(
        ("S", "F"), "float64", "surface classifier on raw band levels (logit per level)",
        magnitude=(0.0, 1e6),
    )  # fmt: skip
    surf_intercept: np.ndarray = _array(
        ("S",), "float64", "its intercepts (logit)", magnitude=(0.0, 1e6)
    )
    speed_coef: np.ndarray | None = _optional(
        ("F",), "float64", "ridge coarse speed (log m/s per band level)", need="ridge"
    )
    speed_intercept: np.ndarray | None = _optional(
        (1,), "float64", "its intercept (log m/s)", need="ridge"
    )
    coarse_feats: np.ndarray | None = _optional(
        ("N", "F"), "float32", "nearest-neighbour coarse speed: the training windows' "
        "standardised band levels", need="knn", magnitude=(0.0, 1e6), table=False,
    )  # fmt: skip
    coarse_logv: np.ndarray | None = _optional(
        ("N",), "float64", "their sessions' log speeds (log m/s)", need="knn", table=False
    )
    speed_sigma: np.ndarray = _array(
        (1,), "float64", "the coarse speed's out-of-session RMS error (log units)"
    )
    dist_coef: np.ndarray = _array(
        ("S", 2), "float64", "per surface, d = a v + b v^2: a (ft per m/s), b (ft per (m/s)^2)"
    )
    surface_offset: np.ndarray = _array(
        ("S",), "float64", "each surface's template from the common speed scale (log units)"
    )
    use_coarse: np.ndarray = _array(
        ("S",), "bool", "per surface, the coarse speed won at fit (the surface falls back)"
    )
    train_speed_range: np.ndarray | None = _optional(
        (2,), "float64", "the training sessions' lowest, highest speed (m/s)", need="newer",
        table=False, what="2 finite value(s) >= 0",
    )  # fmt: skip
    scale_se: np.ndarray | None = _optional(
        (1,), "float64", "standard error of the pinned speed scale (log units)", need="newer",
        table=False, what="1 finite value(s) >= 0",
    )  # fmt: skip
    rolling_floor_g: np.ndarray | None = _optional(
        (1,), "float32", "the vehicle check's standing test (g; the windows' float type)",
        need="newer", table=False, what="one finite level >= 0",
    )  # fmt: skip
    score_floor: np.ndarray = _array(
        ("S",), "float64", "per surface, the match score under which a window is ood"
    )
    floor_context: np.ndarray | None = _optional(
        (2, FLOOR_CONTEXT_BINS), "float64", "a context tracker's floor by the signal a window "
        "holds: each group's least (s), the factor on score_floor there (context.context_floor)",
        need="newer", table=False, what=f"2 x {FLOOR_CONTEXT_BINS} finite values >= 0",
    )  # fmt: skip

    # -- the file's arrays ----------------------------------------------------------------

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The file's arrays, in field order: each field under its name, None ones left
        out, ``grid`` as its four numbers."""
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if value is not None:
                out[f.name] = value.to_array() if f.name == "grid" else value
        return out

    @classmethod
    def from_arrays(
        cls,
        arrays: dict[str, np.ndarray],
        cfg: OrderTrackConfig,
        path,
        *,
        n_surfaces: int,
        sample_rate: float,
    ) -> TrackerState:
        """A file's state, checked: one line, not a KeyError, an IndexError, a NaN or a
        giant allocation at the first prediction. Arrays of other names are not read.

        Args:
            arrays: the file's arrays by name (a context tracker's without their prefix).
            cfg: the tracker's settings (already checked).
            path: the file, for messages.
            n_surfaces: the file's number of surfaces (``S``).
            sample_rate: the file's sample rate, Hz (the grid stays below Nyquist).

        Raises:
            InputError: an array missing, of another shape or dtype, or out of range.
        """

        def bad(what: str):
            return InputError(f"ordertrack model: {what}", file=path)

        _check_present(arrays, cfg, path)
        _check_numbers(arrays, bad)
        grid = _check_grid(arrays["grid"], cfg.du, bad)
        names = [f.name for f in fields(cls) if f.name != "grid"]
        state = cls(grid=grid, **{k: arrays[k] for k in names if k in arrays})
        state._check_shapes(n_surfaces, bad)
        state._check_layout(n_surfaces, sample_rate, bad)
        state._check_regressions(cfg, bad)
        state._check_speeds(cfg, bad)
        state._check_distances(bad)
        return state

    # -- the checks, in the order of their errors -----------------------------------------

    def _check_shapes(self, n_surf: int, bad) -> None:
        """Each array's shape, from the surfaces, the features and the grid's bins."""
        sizes = {"S": n_surf, "F": self.feat_mean.size, "U": self.grid.n_bins}
        for k, s in _SPECS.items():
            a = getattr(self, k)
            want = tuple(sizes.get(d, d) for d in s.shape)
            if s.table and a is not None and a.shape != want:
                raise bad(f"{k} has shape {a.shape}, not {want}")
        tpl, (b0, b1), (k0, k1) = self.templates, self.band_bins, self.shift_range
        if tpl.ndim != 3 or tpl.shape[:2] != (n_surf, 3) or not 0 <= b0 < b1 <= sizes["U"]:
            raise bad(
                f"templates {tpl.shape} or band_bins {[int(b0), int(b1)]} do not fit the grid"
            )
        if not (k0 <= k1 and k1 - k0 <= MAX_SHIFTS):
            raise bad(f"shift_range {[int(k0), int(k1)]}")

    def _check_layout(self, n_surf: int, sample_rate: float, bad) -> None:
        """The grid below Nyquist, and the arrays the shape table cannot size by themselves."""
        n_feat, n_u = 3 * N_BANDS, self.fixed.shape[-1]
        if not self.grid.hi_hz <= 0.5 * sample_rate:
            raise bad(f"grid top {self.grid.hi_hz:.6g} Hz is above the Nyquist frequency")
        if self.use_coarse.dtype.kind != "b":
            raise bad(f"use_coarse holds {self.use_coarse.dtype} values, not booleans")
        if self.feat_mean.shape != (n_feat,):
            raise bad(f"feat_mean has shape {self.feat_mean.shape}, not ({n_feat},)")
        if self.templates.shape != (n_surf, 3, n_u):
            raise bad(f"templates have shape {self.templates.shape}, not {(n_surf, 3, n_u)}")

    def _check_regressions(self, cfg: OrderTrackConfig, bad) -> None:
        """The regressions' magnitudes, where a product would overflow into NaN."""
        for k, s in _SPECS.items():
            a = getattr(self, k)
            if s.magnitude is None or a is None or not a.size:
                continue
            lo, hi = s.magnitude
            if not (lo <= np.abs(a).min() and np.abs(a).max() <= hi):
                raise bad(f"{k} holds values outside {lo:g}-{hi:g} in magnitude")
        if not (self.feat_scale > 0).all():
            raise bad("feat_scale is not positive")
        if cfg.coarse_k == 0:  # the ridge's coarse log speed, over any band level a window has
            worst = MAX_BAND_LEVEL * np.abs(self.speed_coef).sum() + abs(self.speed_intercept[0])
            if not worst <= MAX_COARSE_LOG_SPEED:
                raise bad(
                    f"speed_coef can read a log speed of {worst:.3g} "
                    f"(at most {MAX_COARSE_LOG_SPEED:g})"
                )

    def _check_speeds(self, cfg: OrderTrackConfig, bad) -> None:
        """The shifts, the coarse spread and the surfaces' offsets: speeds within bounds."""
        k0, k1 = int(self.shift_range[0]), int(self.shift_range[1])
        if k1 - k0 < 2:
            raise bad(f"shift_range {[k0, k1]} spans fewer than 3 shifts")
        sigma = float(self.speed_sigma[0])
        if not 0 < sigma <= 1:
            raise bad(f"speed_sigma {sigma:.6g} is not in (0, 1] (log units)")
        off = self.surface_offset
        if not (np.abs(off) <= 1).all():
            raise bad("surface_offset is not within +-1 (log units)")
        lo, hi = (math.log(v) for v in SPEED_BOUNDS_MPS)
        u_lo = math.log(cfg.v_ref_mps) + k0 * cfg.du + float(off.min())
        u_hi = math.log(cfg.v_ref_mps) + k1 * cfg.du + float(off.max())
        lv = self.coarse_logv if cfg.coarse_k > 0 else None
        if not lo <= u_lo <= u_hi <= hi or (lv is not None and not ((lv >= lo) & (lv <= hi)).all()):
            raise bad(f"its speeds leave {SPEED_BOUNDS_MPS[0]}-{SPEED_BOUNDS_MPS[1]} m/s")

    def _check_distances(self, bad) -> None:
        """The distance fit's coefficients, and the newer fields' values where a file has
        them."""
        a, b = self.dist_coef.T
        if not ((a >= 0) & (b > 0)).all():
            raise bad(
                "dist_coef is not a lag >= 0 and a braking term > 0 (distances would be <= 0)"
            )
        if not ((a <= MAX_LAG_S_FT) & (b <= MAX_BRAKE_TERM)).all():
            raise bad(f"dist_coef is above {MAX_LAG_S_FT:g} (lag) or {MAX_BRAKE_TERM:g} (braking)")
        for k, s in _SPECS.items():
            x = getattr(self, k)
            if s.need == "newer" and x is not None and not (
                x.shape == s.shape and x.dtype.kind == "f" and np.isfinite(x).all()
                and (x >= 0).all()
            ):  # fmt: skip
                raise bad(f"{k} (shape {x.shape}) is not {s.what}")


_SPECS: dict[str, _Spec] = {f.name: f.metadata["spec"] for f in fields(TrackerState)}


def _needed(cfg: OrderTrackConfig) -> list[str]:
    """The fields a file must hold under these settings."""
    coarse = "knn" if cfg.coarse_k > 0 else "ridge"
    return [k for k, s in _SPECS.items() if s.need in ("always", coarse)]


def _check_present(arrays: dict, cfg: OrderTrackConfig, path) -> None:
    """Every array prediction reads, and the neighbours sized by the features."""
    missing = [k for k in _needed(cfg) if k not in arrays]
    if missing:
        raise InputError(f"ordertrack model lacks {', '.join(missing)}", file=path)
    if cfg.coarse_k > 0:
        Z, lv, mean = arrays["coarse_feats"], arrays["coarse_logv"], arrays["feat_mean"]
        if Z.ndim != 2 or Z.shape != (lv.size, mean.size) or lv.size == 0:
            raise InputError(
                f"ordertrack model: coarse_feats {Z.shape} does not match "
                f"{lv.size} coarse_logv and {mean.size} features",
                file=path,
            )


def _check_numbers(arrays: dict, bad) -> None:
    """Every array prediction may read finite numbers; the shifts' indices and bounds whole
    numbers."""
    for k, s in _SPECS.items():
        a = arrays.get(k)
        if s.need == "newer" or a is None:
            continue
        if a.dtype.kind not in "biuf" or (a.dtype.kind == "f" and not np.isfinite(a).all()):
            raise bad(f"{k} is not finite numbers")
    for k in ("band_bins", "shift_range"):  # indices and bounds of shifts: whole numbers
        if arrays[k].dtype.kind not in "iu":
            raise bad(f"{k} holds {arrays[k].dtype} values, not whole numbers")


def _check_grid(grid: np.ndarray, du: float, bad) -> LogGrid:
    """The file's ``grid`` as a :class:`LogGrid`; refused before its bins are made where it
    is no span or a giant one."""
    if grid.shape != (4,) or not 0 < grid[0] < grid[1]:
        raise bad(f"grid {grid.tolist()} is not 0 < lo < hi")
    n_u = (np.log(grid[1]) - np.log(grid[0])) / du
    if not n_u <= MAX_GRID_BINS:
        raise bad(f"a grid of {n_u:.3g} bins (lo {grid[0]:.3g}, hi {grid[1]:.3g} Hz)")
    return LogGrid.from_array(grid, du)
