"""The one model contract: what every model, network or tracker, fits on and answers.

Every path that fits or serves a model (``brakedist train``, ``evaluate``, ``predict``,
``stream``, ``calibrate``, the estimator, the reproduction, the benchmarks) goes through the
registry (:mod:`brakedist.models.registry`) and this contract:

- **input**: windows ``X`` of shape ``(n, 3, L)``, acceleration in g on the axes
  :data:`~brakedist.data.layout.CHANNELS` (ax, ay, az), at the model's sample rate;
- **labels**: ``y`` of shape ``(n,)``, each window's session braking distance in ft;
- **metadata** (:class:`WindowMeta`): per window, its session (``groups``), its surface, the
  session's nominal speed (data_entry.csv's ``speed_mph``) and, where the data set has a
  speed channel, the measured speed (``measured_speed_mph``). A network needs none of it
  (``groups`` only keeps its validation sessions whole); a tracker fits on it;
- **answers**: ``predict(X)`` the distances in ft; a tracker's ``predict_details(X)`` also the
  speed read off each window, the surface and its flags;
- **file**: ``save(path)`` writes one self-describing file that ``load(path)`` reads
  without unpickling (a network's checkpoint through the weights-only unpickler, a
  tracker's ``model.npz`` with ``allow_pickle=False``), the input contract inside.

This module is NumPy only (no torch), like the trackers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from brakedist.errors import InputError

if TYPE_CHECKING:
    from brakedist.data.dataset import Dataset
    from brakedist.data.windows import WindowTable

#: The metadata fields a model may fit on, as :class:`WindowMeta` and the estimator name them.
META_FIELDS = ("groups", "surface", "speed_mph", "measured_speed_mph")


@dataclass(frozen=True)
class WindowMeta:
    """Per-window metadata, each an ``(n,)`` array or None where the data have none.

    Attributes:
        groups: the session of each window (windows of one session share a label and are
            near copies, so splits and fits keep sessions whole).
        surface: the road surface of each window's session (``asphalt``, ``concrete``, ...).
        speed_mph: the session's nominal (target) speed, mph: a weak label (+-2 mph).
        measured_speed_mph: the session's measured speed (a CAN channel), mph.
    """

    groups: np.ndarray | None = None
    surface: np.ndarray | None = None
    speed_mph: np.ndarray | None = None
    measured_speed_mph: np.ndarray | None = None

    @classmethod
    def of(cls, n: int, **fields: Any) -> WindowMeta:
        """Check and convert metadata given as arrays (or None) for ``n`` windows.

        Args:
            n: the number of windows.
            **fields: any of :data:`META_FIELDS`.

        Raises:
            InputError: an unknown field, a length other than ``n``, a speed that is not
                finite and positive, or an empty or missing (None, NaN) surface name.
        """
        unknown = sorted(set(fields) - set(META_FIELDS))
        if unknown:
            raise InputError(f"unknown window metadata {unknown}; known: {list(META_FIELDS)}")
        out: dict[str, np.ndarray | None] = {}
        for name, value in fields.items():
            if value is None:
                out[name] = None
                continue
            a = np.asarray(value)
            if a.shape != (n,):
                raise InputError(f"{name} must have shape ({n},), one per window; got {a.shape}")
            if name == "surface":
                if a.dtype.kind == "f" or a.dtype == object:
                    missing = [i for i, v in enumerate(a.tolist()) if v is None or v != v]
                    if missing:  # None or NaN: a session whose surface was not recorded
                        raise InputError(f"surface is missing (None or NaN) at window {missing[0]}")
                a = a.astype(str)
                if (np.char.str_len(a) == 0).any():
                    raise InputError("surface holds an empty name")
            elif name.endswith("_mph"):
                try:
                    a = a.astype(np.float64)
                except (TypeError, ValueError):
                    raise InputError(f"{name} must hold numbers (mph)") from None
                if not (np.isfinite(a) & (a > 0)).all():
                    raise InputError(f"{name} must hold finite, positive speeds in mph")
            out[name] = a
        return cls(**out)

    def require(self, fields: tuple[str, ...], model: str) -> None:
        """Raise InputError unless every field in ``fields`` is given.

        Args:
            fields: what the model fits on.
            model: its name, for the message.
        """
        for name in fields:
            if getattr(self, name) is None:
                hint = (
                    "a data set with a speed channel (data_entry.csv's measured_speed_mph)"
                    if name == "measured_speed_mph"
                    else f"pass {name}= (per window)"
                )
                raise InputError(f"model {model!r} fits on {name}: {hint}")


def window_meta(ds: Dataset, table: WindowTable) -> WindowMeta:
    """The metadata of a data set's windows, from data_entry.csv only (never truth.csv).

    ``measured_speed_mph`` is given only where every window's session has one.

    Args:
        ds: the data set.
        table: its windows.
    """
    s = table.session
    vm = ds.measured_speeds_mph[s]
    return WindowMeta(
        groups=np.asarray(s),
        surface=np.asarray(ds.surfaces[s]).astype(str),
        speed_mph=np.asarray(ds.speeds_mph[s], np.float64),
        measured_speed_mph=vm if len(vm) and np.isfinite(vm).all() else None,
    )


def fit_windows(name: str, ds: Dataset, table: WindowTable, **kw: Any) -> Any:
    """Fit a registered tracker on a data set's windows and their metadata.

    The one way a tracker is fitted from a data set (``train``, the reproduction, the
    robustness table, the benchmarks): ``create_model(name).fit(X, y, window_meta(...))``.
    A network trains through :func:`brakedist.train.fit.fit` instead (epochs, a validation
    set, checkpoints).

    Args:
        name: a tracker's registry name (``ordertrack``, ``ordertrack+speed``).
        ds: the data set.
        table: the training windows.
        **kw: passed to the factory (e.g. ``config``).

    Raises:
        InputError: a network's name, metadata the model needs but the data set lacks, or
            the tracker's own refusals (one surface, one session of a surface).
    """
    # The registry's modules fill it; the data layer's readers gather the windows.
    from brakedist.data.windows import gather, labels_for
    from brakedist.models.registry import create_model, model_kind, model_needs

    if model_kind(name) != "tracker":
        raise InputError(f"model {name!r} is a network: train it with brakedist train")
    meta = window_meta(ds, table)
    meta.require(model_needs(name), name)
    model = create_model(name, table.length, ds.sample_rate, **kw)
    return model.fit(gather(ds, table, model.context_samples), labels_for(ds, table), meta)
