"""BrakeDistanceRegressor: a scikit-learn estimator over the training code.

Arrays follow aeon's layout: ``X`` is ``(n_cases, 3, n_timepoints)`` acceleration in g
(channels ax, ay, az), ``y`` is ``(n_cases,)`` braking distance in ft. The estimator owns
the input contract (shape, finiteness, window length), the normalisation (fitted on the
training cases, carried inside the model) and the model file: ``save`` writes a checkpoint
that ``load`` (and ``brakedist predict``) reads with the weights-only unpickler, so a model
file cannot run code.

It follows scikit-learn's conventions: ``__init__`` stores its arguments unchanged, ``fit``
returns ``self`` and sets the fitted attributes (names ending in ``_``), so ``clone``,
``get_params``/``set_params``, ``GridSearchCV`` and ``cross_val_score`` work unchanged.

Every registered model fits through it (:mod:`brakedist.models.contract`): a network by
Lightning, a tracker (``ordertrack``, ``ordertrack+speed``, ``ordertrack+context``) on the
windows' metadata, which
``fit`` takes by name (``groups``, ``surface``, ``speed_mph``, ``measured_speed_mph``) and
requests through scikit-learn's metadata routing, so with
``sklearn.set_config(enable_metadata_routing=True)``::

    cross_val_score(BrakeDistanceRegressor(model="ordertrack"), X, y, cv=GroupKFold(5),
                    params={"groups": g, "surface": s, "speed_mph": v})

routes the sessions to the splitter and all three to ``fit``.

``ordertrack+context`` reads the seconds before each window (its ``context_samples``, 1.5 s
at the sample rate): each case of ``X`` is then those samples followed by the window,
``(n_cases, 3, context_samples + L)``, with NaN where the recording held none before the
window (``brakedist.data.gather(ds, table, context)`` cuts them so from a data set). A case
whose context is all NaN is read as ``ordertrack`` reads its window.
"""

from __future__ import annotations

import math
import os
import tempfile
import zipfile
from numbers import Integral, Real
from pathlib import Path
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.utils._param_validation import Interval
from sklearn.utils.validation import check_is_fitted

from brakedist.data import guards
from brakedist.data.layout import MAX_LABEL_FT, PAPER_SAMPLE_RATE
from brakedist.data.windows import Normalizer
from brakedist.errors import InputError
from brakedist.modelfile import META_KEY, read_model_file
from brakedist.models.contract import WindowMeta
from brakedist.models.ordertrack.tracker import model_flags
from brakedist.models.registry import check_length, create_model, model_kind, model_needs
from brakedist.train.checkpoint import AtomicCheckpointIO, load_checkpoint, predict
from brakedist.train.config import TrainConfig
from brakedist.train.fit import ModelSpec
from brakedist.train.fit import fit as fit_model

__all__ = ["BrakeDistanceRegressor"]

#: The key under the checkpoint's metadata that holds the estimator's parameters.
ESTIMATOR_KEY = "estimator"
#: Version of what ``save`` writes under ``ESTIMATOR_KEY``.
FILE_FORMAT = 1


def _check_x(X: Any, context: int = 0) -> np.ndarray:
    """``X`` as a float32 ``(n, 3, L)`` array, or an InputError naming what is wrong.

    ``context``: a tracker with context reads that many samples before each window, first
    in each case; NaN is allowed there only (before the recording or span began)."""
    try:
        x = np.asarray(X)
    except (TypeError, ValueError) as err:  # ragged nested lists
        raise InputError(f"X is not an array of numbers ({err})") from None
    if x.dtype.kind not in "fiu":
        raise InputError(f"X must hold real numbers in g, got dtype {x.dtype}")
    if x.ndim != 3 or x.shape[1] != 3:
        raise InputError(
            f"X must have shape (n_cases, 3, n_timepoints) (channels ax, ay, az), got {x.shape}"
        )
    if x.shape[0] == 0 or x.shape[2] == 0:
        raise InputError(f"X is empty: shape {x.shape}")
    x = np.asarray(x, dtype=np.float32)
    if x.shape[2] <= context:
        raise InputError(f"X holds {x.shape[2]} samples a case: no window after its {context} "
                         "context samples")  # fmt: skip
    bad = ~np.isfinite(x[..., context:]).all(axis=(1, 2))
    if context:
        bad |= np.isinf(x[..., :context]).any(axis=(1, 2))
    if bad.any():
        case = int(np.flatnonzero(bad)[0])
        raise InputError(f"X holds NaN or infinite values (case {case}; or beyond float32)")
    return x


def _check_y(y: Any, n: int) -> np.ndarray:
    """``y`` as a float32 ``(n,)`` array of positive finite distances in ft."""
    try:
        t = np.asarray(y, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError("y must hold numbers (braking distances in ft)") from None
    if t.shape != (n,):
        raise InputError(f"y must have shape ({n},), one label per case of X; got {t.shape}")
    if not (np.isfinite(t).all() and (t > 0).all()):
        raise InputError("y must hold positive, finite braking distances in ft")
    if not (t <= MAX_LABEL_FT).all():  # the data contract's limit, as the CLI's
        case = int(np.flatnonzero(t > MAX_LABEL_FT)[0])
        raise InputError(
            f"y holds {t[case]:g} ft (case {case}): labels are at most {MAX_LABEL_FT:g} ft"
        )
    return t.astype(np.float32)


def _validation_split(
    n: int, groups: Any, fraction: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Training and validation case indices: whole groups (sessions) when given.

    Overlapping windows of one session are near copies, so a case-level split would
    select the model on windows it has half seen; ``groups`` keeps sessions whole.
    """
    if not 0 < fraction < 1:
        raise InputError(f"val_fraction must be between 0 and 1, got {fraction}")
    rng = np.random.default_rng([int(seed), 11])
    if groups is None:
        if n < 2:
            raise InputError("fit needs at least 2 cases: one is held out for validation")
        n_val = min(n - 1, max(1, round(fraction * n)))
        perm = rng.permutation(n)
        return np.sort(perm[n_val:]), np.sort(perm[:n_val])
    g = np.asarray(groups)
    if g.shape != (n,):
        raise InputError(f"groups must have shape ({n},), one per case of X; got {g.shape}")
    uniq = np.unique(g)
    if len(uniq) < 2:
        raise InputError("groups names one session: fit needs 2 to hold one out for validation")
    n_val = min(len(uniq) - 1, max(1, round(fraction * len(uniq))))
    val = np.isin(g, rng.choice(uniq, size=n_val, replace=False))
    return np.flatnonzero(~val), np.flatnonzero(val)


class BrakeDistanceRegressor(RegressorMixin, BaseEstimator):
    """Braking distance (ft) from windows of windshield acceleration (g).

    Args:
        model: registered model name (``brakedist models`` lists them).
        preset: training preset: ``default``, ``quick`` or ``paper``.
        sample_rate: samples per second of ``X`` (spectral models place their bins in Hz);
            it is saved as the model's input contract.
        length: window length in samples; None takes ``X``'s ``n_timepoints`` at fit.
        seed: seed of the validation split and of the training.
        max_epochs: override the preset's number of epochs (None: the preset's).
        val_fraction: share of sessions (``groups``) or of cases held out for early
            stopping and model selection.
        batch_size: override the preset's batch size (None: the preset's).
        model_kwargs: extra model-factory arguments (e.g. ``{"dropout": 0.2}``).
        progress: show Lightning's progress bar and info lines while fitting.

    Attributes:
        length_: window length the model was trained on.
        normalizer_: per-channel mean and std of the training cases (g); a network's.
        best_val_mae_: validation MAE of the kept model, ft; a network's.
        best_epoch_: 0-based epoch of the kept model; a network's.
        n_epochs_: epochs run; a network's.
        module_: the trained ``BrakeRegressor`` (torch module, eval mode, on CPU); a
            network's.
        tracker_: the fitted tracker (``OrderTracker``); a tracker's.
        surfaces_: the surfaces a tracker was fitted on.
        fitted_: the fitted model behind one interface (a tracker's or a network's:
            ``context_samples``, ``predict``, ``save``), which ``predict`` and ``save``
            delegate to without asking which kind it is.
    """

    # Metadata routing: fit asks for the windows' metadata by name (a network uses only
    # ``groups``, to keep its validation sessions whole); predict for the measured speed.
    __metadata_request__fit = {
        "groups": True,
        "surface": True,
        "speed_mph": True,
        "measured_speed_mph": True,
    }
    __metadata_request__predict = {"measured_speed_mph": True}

    # scikit-learn's contract: each parameter's type and range, checked at the start of fit
    # (``_validate_params``); which model and preset exist, the registry's and the presets'.
    _parameter_constraints: dict = {
        "model": [str],
        "preset": [str],
        "sample_rate": [Interval(Real, 0, None, closed="neither")],
        "length": [Interval(Integral, 1, None, closed="left"), None],
        "seed": [Interval(Integral, 0, None, closed="left")],
        "max_epochs": [Interval(Integral, 1, None, closed="left"), None],
        "val_fraction": [Interval(Real, 0, 1, closed="neither")],
        "batch_size": [Interval(Integral, 1, None, closed="left"), None],
        "model_kwargs": [dict, None],
        "progress": ["boolean"],
    }

    def __init__(
        self,
        model: str = "specnet",
        preset: str = "default",
        sample_rate: float = PAPER_SAMPLE_RATE,
        length: int | None = None,
        seed: int = 0,
        max_epochs: int | None = None,
        val_fraction: float = 0.15,
        batch_size: int | None = None,
        model_kwargs: dict[str, Any] | None = None,
        progress: bool = False,
    ):
        # scikit-learn's contract: store the arguments as given, validate them in fit.
        self.model = model
        self.preset = preset
        self.sample_rate = sample_rate
        self.length = length
        self.seed = seed
        self.max_epochs = max_epochs
        self.val_fraction = val_fraction
        self.batch_size = batch_size
        self.model_kwargs = model_kwargs
        self.progress = progress

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.input_tags.three_d_array = True
        tags.input_tags.two_d_array = False
        return tags

    # -- fitting -------------------------------------------------------------------------

    def _config(self) -> TrainConfig:
        over: dict[str, Any] = {"seed": int(self.seed)}
        if self.max_epochs is not None:
            over["epochs"] = int(self.max_epochs)
        if self.batch_size is not None:
            over["batch_size"] = int(self.batch_size)
        return TrainConfig.from_preset(self.preset, **over)

    def fit(
        self,
        X: Any,
        y: Any,
        groups: Any = None,
        surface: Any = None,
        speed_mph: Any = None,
        measured_speed_mph: Any = None,
    ) -> BrakeDistanceRegressor:
        """Fit on windows ``X`` with labels ``y`` and, for a tracker, their metadata.

        A network trains keeping the best epoch on validation; a tracker fits in one pass.

        Args:
            X: ``(n_cases, 3, n_timepoints)`` acceleration in g (ax, ay, az).
            y: ``(n_cases,)`` braking distances in ft.
            groups: ``(n_cases,)`` session of each case: a network's validation set is then
                whole sessions (None: a random share of cases); a tracker needs it.
            surface: ``(n_cases,)`` road surface of each case (a tracker needs it).
            speed_mph: ``(n_cases,)`` the session's nominal speed, mph (a tracker needs it).
            measured_speed_mph: ``(n_cases,)`` a measured (CAN) speed, mph
                (``ordertrack+speed`` needs it; ``ordertrack`` then fits the blend too).

        Returns:
            self.

        Raises:
            InputError: bad arrays, an unknown model or preset, a window length the model
                cannot take, a sample rate that is not positive, or metadata a tracker
                needs and did not get.
        """
        try:
            self._validate_params()
        except (TypeError, ValueError) as err:  # sklearn's InvalidParameterError: one line
            raise InputError(str(err)) from None
        fs = float(self.sample_rate)  # positive and finite: _validate_params
        context = self._context_samples(fs)
        x = _check_x(X, context)
        t = _check_y(y, x.shape[0])
        length = x.shape[2] - context if self.length is None else int(self.length)
        if x.shape[2] != context + length:
            raise InputError(f"length={length} but X holds windows of {x.shape[2]} samples")
        if model_kind(self.model) == "tracker":
            meta = WindowMeta.of(
                x.shape[0],
                groups=groups,
                surface=surface,
                speed_mph=speed_mph,
                measured_speed_mph=measured_speed_mph,
            )
            return self._fit_tracker(x, t, meta, length, fs)
        for name, v in (("surface", surface), ("speed_mph", speed_mph)):
            if v is not None:  # a network reads the window only
                raise InputError(f"model {self.model!r} is a network: it takes no {name}")
        kw = dict(self.model_kwargs or {})
        cfg = self._config()  # unknown preset: one line before any work
        check_length(self.model, length, fs, **kw)
        tr, va = _validation_split(x.shape[0], groups, float(self.val_fraction), int(self.seed))
        x_tr = x[tr]
        norm = Normalizer.from_windows(x_tr)
        # fit() works in a run folder (checkpoints, curves); the estimator keeps only the
        # best model, in memory, so the folder is temporary.
        with tempfile.TemporaryDirectory(prefix="brakedist-fit-") as tmp:
            model = ModelSpec(self.model, length, fs, norm.mean, norm.std, model_kwargs=kw)
            res = fit_model(
                model, (x_tr, t[tr]), (x[va], t[va]), cfg, tmp, progress=bool(self.progress)
            )
            ckpt = read_model_file(res.best_checkpoint)
            self._set_fitted(ckpt, res.best_checkpoint)
        self.best_val_mae_ = float(res.best_val_mae)
        self.best_epoch_ = int(res.best_epoch)
        self.n_epochs_ = int(res.epochs_run)
        return self

    def _context_samples(self, fs: float) -> int:
        """Samples of context before each window the model reads (``ordertrack+context``:
        ``X`` holds them first in each case, NaN where there were none); 0 for the others."""
        if model_kind(self.model) != "tracker":
            return 0
        kw = dict(self.model_kwargs or {})
        return int(create_model(self.model, None, fs, **kw).context_samples)

    def _fit_tracker(
        self, x: np.ndarray, t: np.ndarray, meta: WindowMeta, length: int, fs: float
    ) -> BrakeDistanceRegressor:
        check_length(self.model, length, fs)
        meta.require(model_needs(self.model), self.model)
        for name in ("preset", "max_epochs", "batch_size"):
            default = {"preset": "default"}.get(name)
            if getattr(self, name) != default:
                raise InputError(f"{self.model} is a tracker: {name} applies to networks only")
        tracker = create_model(self.model, length, fs, **dict(self.model_kwargs or {}))
        self.tracker_ = tracker.fit(x, t, meta)
        self.fitted_ = _FittedTracker(self.tracker_)
        self.surfaces_ = list(tracker.surfaces)
        self.length_ = length
        for name in ("module_", "checkpoint_", "normalizer_"):  # a refit of another kind
            self.__dict__.pop(name, None)
        return self

    @classmethod
    def _load_tracker(cls, path: str | os.PathLike) -> BrakeDistanceRegressor:
        from brakedist.models.ordertrack import OrderTracker  # a tracker's file: its reader

        tracker = OrderTracker.load(path)
        self = cls(model=tracker.name, sample_rate=tracker.sample_rate)
        self.tracker_ = tracker
        self.fitted_ = _FittedTracker(tracker)
        self.surfaces_ = list(tracker.surfaces)
        self.length_ = int(tracker.window_length)
        return self

    def _set_fitted(self, ckpt: dict[str, Any], path: str | os.PathLike) -> None:
        # Only what predicting needs: Lightning's loop and optimiser state would triple
        # the file and mean nothing once training is over.
        slim = {k: ckpt[k] for k in ("state_dict", "hyper_parameters", META_KEY) if k in ckpt}
        self.module_, meta = load_checkpoint(path, slim)
        self.checkpoint_ = slim
        self.fitted_ = _FittedNetwork(self.module_, slim)
        self.length_ = int(meta["length"])
        for name in ("tracker_", "surfaces_"):  # a refit of another kind
            self.__dict__.pop(name, None)
        c = meta["contract"]
        self.normalizer_ = Normalizer.from_dict({"mean": c["norm_mean"], "std": c["norm_std"]})

    # -- predicting ----------------------------------------------------------------------

    def predict(self, X: Any, measured_speed_mph: Any = None) -> np.ndarray:
        """Braking distance for each case.

        Args:
            X: ``(n_cases, 3, n_timepoints)`` acceleration in g, at the fitted sample rate;
                ``n_timepoints`` must be the trained length unless the model takes any.
            measured_speed_mph: the sessions' measured speed, mph (one, or one per case):
                ``ordertrack+speed`` needs it, an ``ordertrack`` fitted with a speed
                channel then blends it in; a network takes none.

        Returns:
            ``(n_cases,)`` float64 distances in ft.

        Raises:
            NotFittedError: before ``fit`` or ``load``.
            InputError: bad shape, values or window length.
        """
        check_is_fitted(self, "fitted_", msg=NOT_FITTED)
        x = _check_x(X, self.fitted_.context_samples)
        return self.fitted_.predict(x, measured_speed_mph, self)

    def predict_details(self, X: Any, measured_speed_mph: Any = None) -> dict[str, Any]:
        """Distances with the flags ``brakedist predict`` gives each window.

        The signal's guards (:func:`brakedist.data.guards.signal_flags`: ``clipped``,
        ``flat``, on the window, not its context), the model's own flags (a tracker's
        ``fallback``, ``ood_tones``, ``short_context``:
        :func:`~brakedist.models.ordertrack.tracker.model_flags`; a network has none) and
        ``nonfinite_prediction``. The spectral guard (``ood_spectrum``) needs a run's
        calibration and is ``brakedist calibrate``'s, not the estimator's.

        Args:
            X: as :meth:`predict`.
            measured_speed_mph: as :meth:`predict`.

        Returns:
            ``{"distance_ft": (n,) float64, "flags": [[str, ...], ...]}``, one list a case.

        Raises:
            NotFittedError: before ``fit`` or ``load``.
            InputError: as :meth:`predict`.
        """
        check_is_fitted(self, "fitted_", msg=NOT_FITTED)
        c = self.fitted_.context_samples
        x = _check_x(X, c)
        d, own = self.fitted_.predict_flagged(x, measured_speed_mph, self)
        flags = guards.signal_flags(x[..., c:])
        out = []
        for f, o, v in zip(flags, own, d.tolist(), strict=True):
            extra = [] if np.isfinite(v) else ["nonfinite_prediction"]
            out.append(sorted(set(f) | set(o) | set(extra)))
        return {"distance_ft": d, "flags": out}

    def _check_length(self, length: int) -> None:
        """Refuse windows too short for the model to use (its output would be NaN)."""
        kw = dict(self.model_kwargs or {})
        check_length(self.model, length, float(self.sample_rate), **kw)

    # -- the model file ------------------------------------------------------------------

    def save(self, path: str | os.PathLike) -> Path:
        """Write the fitted model to one file (atomically), readable by ``load``.

        A network's is a brakedist checkpoint, a tracker's its ``model.npz`` (no pickle);
        ``brakedist predict FILE SESSION`` reads either.

        Args:
            path: destination, conventionally ``*.ckpt`` (a network) or ``*.npz`` (a
                tracker).

        Returns:
            The path written.

        Raises:
            NotFittedError: before ``fit`` or ``load``.
            InputError: ``path`` is a folder.
        """
        if Path(path).is_dir():
            raise InputError("is a folder: save() writes one model file", path)
        check_is_fitted(self, "fitted_", msg=NOT_FITTED)
        return self.fitted_.save(Path(path), self)

    @classmethod
    def load(cls, path: str | os.PathLike) -> BrakeDistanceRegressor:
        """Read a model written by ``save``, or a run's ``best.ckpt`` from ``brakedist train``.

        Args:
            path: the model file.

        Returns:
            A fitted estimator.

        Raises:
            InputError: not a brakedist model file, a damaged one, or one that holds code
                (refused before anything in it runs).
        """
        if _is_npz(path):  # a tracker's model.npz; anything else is read as a checkpoint
            return cls._load_tracker(path)
        ckpt = read_model_file(path)
        meta = ckpt[META_KEY]
        est = meta.get(ESTIMATOR_KEY)
        if est is None:  # a checkpoint written by `brakedist train`: rebuild the parameters
            cfg = meta.get("train_config")
            cfg = cfg if isinstance(cfg, dict) else {}
            kw = meta.get("model_kwargs")
            params: dict[str, Any] = {
                "model": meta["model"],
                "preset": cfg.get("preset", "default"),
                "sample_rate": float(meta["contract"]["sample_rate"]),
                "length": int(meta["length"]),
                "seed": cfg.get("seed", 0),
                "model_kwargs": dict(kw) if isinstance(kw, dict) and kw else None,
            }
        else:
            params = est.get("params") if isinstance(est, dict) else None
            known = set(cls._get_param_names())
            if not isinstance(params, dict) or not set(params) <= known:
                raise InputError("damaged brakedist model file: bad estimator parameters", path)
        self = cls(**params)
        self._set_fitted(ckpt, path)
        # The curves up to the kept epoch travel in the file; a damaged row is skipped.
        hist = meta.get("curves", [])
        rows = [r for r in hist if isinstance(r, dict) and _is_num(r.get("val_l1"))]
        if rows:
            best = min(rows, key=lambda r: (math.isnan(r["val_l1"]), r["val_l1"]))
            self.best_val_mae_ = float(best["val_l1"])
            self.best_epoch_ = int(best["epoch"]) if _is_num(best.get("epoch")) else -1
        self.n_epochs_ = len(hist) if isinstance(hist, list) else 0
        return self


#: What ``predict`` and ``save`` say before ``fit`` or ``load``.
NOT_FITTED = "this BrakeDistanceRegressor is not fitted: call fit or load"


class _FittedTracker:
    """A fitted tracker as the estimator uses it (``fitted_``)."""

    def __init__(self, tracker: Any):
        self.tracker = tracker
        self.context_samples = int(tracker.context_samples)

    def predict(self, x: np.ndarray, measured_speed_mph: Any, est: Any) -> np.ndarray:
        if x.shape[2] < self.tracker.window_length // 2:
            raise InputError(
                f"X holds windows of {x.shape[2]} samples; the tracker was fitted on "
                f"{self.tracker.window_length}"
            )
        return np.asarray(self.tracker.predict(x, measured_speed_mph), np.float64)

    def predict_flagged(self, x: np.ndarray, measured_speed_mph: Any, est: Any):
        d = self.predict(x, measured_speed_mph, est)
        return d, model_flags(self.tracker.predict_details(x))

    def save(self, path: Path, est: Any) -> Path:
        self.tracker.save(path)  # a tracker's own file (numpy.savez and JSON)
        return path


class _FittedNetwork:
    """A trained network as the estimator uses it (``fitted_``): the module and the slim
    checkpoint it was read from."""

    context_samples = 0

    def __init__(self, module: Any, checkpoint: dict[str, Any]):
        self.module = module
        self.checkpoint = checkpoint

    def predict(self, x: np.ndarray, measured_speed_mph: Any, est: Any) -> np.ndarray:
        if measured_speed_mph is not None:
            raise InputError(f"model {est.model!r} is a network: it takes no measured speed")
        if x.shape[2] != est.length_:  # a model that takes any length, on windows of another
            est._check_length(x.shape[2])
        return predict(self.module, x).astype(np.float64)

    def predict_flagged(self, x: np.ndarray, measured_speed_mph: Any, est: Any):
        d = self.predict(x, measured_speed_mph, est)
        return d, [[] for _ in range(len(x))]  # a network has no flags of its own

    def save(self, path: Path, est: Any) -> Path:
        meta = dict(self.checkpoint[META_KEY])
        meta[ESTIMATOR_KEY] = {"format": FILE_FORMAT, "params": est.get_params(deep=False)}
        AtomicCheckpointIO().save_checkpoint({**self.checkpoint, META_KEY: meta}, path)
        return path


#: The first bytes of every zip (its first local file header): an .npz and a torch
#: checkpoint alike.
_ZIP_MAGIC = b"PK\x03\x04"


def _is_npz(path: str | os.PathLike) -> bool:
    """Whether ``path`` holds a tracker's ``.npz``, by its bytes, whatever its name: a zip
    whose members are all ``.npy`` arrays (a torch checkpoint is a zip of pickles and
    storages). A file that cannot be read as one is left to the checkpoint reader, whose
    error names it."""
    try:
        with open(path, "rb") as fh:
            if fh.read(len(_ZIP_MAGIC)) != _ZIP_MAGIC:
                return False
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
    except (OSError, zipfile.BadZipFile):
        return False
    return bool(names) and all(n.endswith(".npy") for n in names)


def _is_num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)
