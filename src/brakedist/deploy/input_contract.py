"""A loaded model's input contract: the windows it reads and what it is (:class:`InputContract`).

Every :class:`~brakedist.deploy.runtime.Predictor` holds one, built at load and never changed
after: the consumers (``predict``, ``stream``, ``calibrate``, ``export``) read its fields, and
the sidecar of an exported model holds its :meth:`InputContract.to_dict`.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

from brakedist import __version__
from brakedist.data.layout import CHANNELS
from brakedist.errors import InputError

__all__ = ["AXES", "InputContract"]

#: Axes of a window, in the order the models read them (the data contract's, as a JSON list).
AXES = list(CHANNELS)


@dataclass(frozen=True)
class InputContract:
    """What a model's input must be, and which model it is.

    Attributes:
        sample_rate: samples per second the windows are at.
        window_length: samples per window.
        model: the model's name (``ordertrack+speed`` once a tracker fuses a measured speed).
        axes: the window's axes, in the order the model reads them.
        units: the samples' unit.
        label_unit: the distance's unit.
        data_sha256: the training data's hash (an exported model's; None where unknown).
        version: the brakedist version that wrote the model (or loaded it, for a run).
        context_samples: samples before each window the model reads too (a tracker with
            context; NaN where the signal began later); 0 for every other model.
    """

    sample_rate: float
    window_length: int
    model: str
    axes: tuple[str, ...] = tuple(AXES)
    units: str = "g"
    label_unit: str = "ft"
    data_sha256: str | None = None
    version: str = __version__
    context_samples: int = 0

    def __post_init__(self) -> None:
        # The numbers as the readers use them (a rate given as an int, axes as a list): the
        # same contract compares and prints the same however it was built.
        object.__setattr__(self, "sample_rate", float(self.sample_rate))
        object.__setattr__(self, "window_length", int(self.window_length))
        object.__setattr__(self, "context_samples", int(self.context_samples))
        object.__setattr__(self, "axes", tuple(self.axes))

    @property
    def input_samples(self) -> int:
        """Samples one input holds: the context, then the window."""
        return self.context_samples + self.window_length

    def to_dict(self) -> dict[str, Any]:
        """The contract as JSON (a sidecar's ``"contract"``); ``context_samples`` only where
        there is a context."""
        d: dict[str, Any] = {
            "sample_rate": self.sample_rate,
            "window_length": self.window_length,
            "axes": list(self.axes),
            "units": self.units,
            "label_unit": self.label_unit,
            "model": self.model,
            "data_sha256": self.data_sha256,
            "version": self.version,
        }
        if self.context_samples:
            d["context_samples"] = self.context_samples
        return d

    @classmethod
    def from_sidecar(cls, c: Any, path: str | os.PathLike) -> InputContract:
        """A sidecar's ``"contract"``, checked for what the readers assume.

        The descriptive fields are not checked: a sidecar without ``model`` or ``version``
        loads (they read ``"unknown"``), one without ``data_sha256`` reads None.

        Raises:
            InputError: no contract, or a rate, window, axes or unit brakedist does not read.
        """
        ok = (
            isinstance(c, dict)
            and isinstance(c.get("sample_rate"), int | float)
            and math.isfinite(c["sample_rate"])
            and c["sample_rate"] > 0
            and isinstance(c.get("window_length"), int)
            and c["window_length"] > 0
            and c.get("axes") == AXES
            and c.get("units") == "g"
            and c.get("label_unit") == "ft"
        )
        if not ok:
            raise InputError(
                "sidecar's input contract is missing or not one brakedist reads", file=path
            )

        def text(key: str, missing: str | None) -> str | None:
            v = c.get(key)
            return v if isinstance(v, str) else missing

        return cls(
            sample_rate=c["sample_rate"],
            window_length=c["window_length"],
            model=text("model", "unknown") or "unknown",
            data_sha256=text("data_sha256", None),
            version=text("version", "unknown") or "unknown",
        )
