"""Model registry: every model, network or tracker, by name, under one contract.

Two kinds of model share it (:mod:`brakedist.models.contract`):

- **networks** (``kind="network"``): a factory ``factory(length, sample_rate, **kw)`` builds an
  ``nn.Module`` taking ``x`` of shape ``(B, 3, L)`` float32, already normalised (channels ax,
  ay, az), and returning ``(B,)`` float32 braking distances in ft; 2D models reshape
  internally (row by row), so one data pipeline, one export and one test serve every
  network. Lightning trains them (:mod:`brakedist.train`).
- **trackers** (``kind="tracker"``): a factory ``factory(sample_rate, **kw)`` builds an
  unfitted model that fits on raw windows in g with their metadata (session groups,
  surface, nominal speed, measured speed: ``contract.WindowMeta``), with no torch; the
  torch-free runtime serves its file.

The registry knows no model: each model module registers its factories when imported, and
the registry has the package import them (``brakedist.models.load_models``) the first time
a model is looked up, so it is full whenever it is used: a tracker's name loads only the
modules that import no torch (``LIGHT_MODULES``), any other name or a listing loads them
all. This module itself imports no torch: what measures a network (its parameters and
multiply-adds) loads torch when asked.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from typing import TYPE_CHECKING, Any

from brakedist.data.layout import PAPER_LENGTH_2D, PAPER_SAMPLE_RATE
from brakedist.errors import InputError

if TYPE_CHECKING:
    from torch import nn

Factory = Callable[..., Any]

#: The two kinds of model (``brakedist models`` shows which each is).
KINDS = ("network", "tracker")


@dataclass(frozen=True)
class _Entry:
    name: str
    factory: Factory
    input_form: str
    default_length: int
    description: str
    length_agnostic: bool
    kind: str = "network"
    needs: tuple[str, ...] = ()
    min_length: int = 1


@dataclass(frozen=True)
class ModelInfo:
    """What ``list_models`` reports for one registered model.

    Attributes:
        name: registry name.
        input_form: ``"1d"`` or ``"2d"`` (2D models reshape ``(B, 3, 10000)`` internally).
        default_length: window length (samples) the model is built for by default.
        description: one line for ``brakedist models``.
        n_params: trainable parameters at the default length.
        macs: multiply-adds for one window at the default length (batch 1), counted by
            ``torch.utils.flop_counter.FlopCounterMode`` as flops / 2 (convolutions and
            matrix products; BN, pooling, activations and FFTs are not counted).
        length_agnostic: whether the same weights serve any window length.
        kind: ``"network"`` (torch, trained by Lightning) or ``"tracker"`` (NumPy/SciPy).
        torch_free: whether the torch-free runtime serves the trained model as it is (a
            network does once exported to ONNX: ``brakedist export``).
        needs: the window metadata the model fits on beyond the labels (``groups``,
            ``surface``, ``speed_mph``, ``measured_speed_mph``).
        n_params, macs: None for a tracker, whose fitted state and cost depend on its
            training set; a trained run's metrics.json holds them
            (``n_fitted_values``, ``macs_per_window``).
    """

    name: str
    input_form: str
    default_length: int
    description: str
    n_params: int | None
    macs: int | None
    length_agnostic: bool
    kind: str = "network"
    torch_free: bool = False
    needs: tuple[str, ...] = ()


_REGISTRY: dict[str, _Entry] = {}


def register(
    name: str,
    *,
    input_form: str = "1d",
    default_length: int,
    description: str,
    length_agnostic: bool = False,
) -> Callable[[Factory], Factory]:
    """Register a model factory ``fn(length, sample_rate, **kw) -> nn.Module`` under ``name``.

    ``length`` is the window length in samples and ``sample_rate`` the windows' rate in Hz;
    a factory that needs neither still takes both, so no caller inspects signatures.

    Args:
        name: registry name (unique).
        input_form: ``"1d"`` or ``"2d"``.
        default_length: window length used when ``create_model`` gets none.
        description: one line describing the model.
        length_agnostic: whether the model's weights do not depend on the length.

    Returns:
        The decorator, which returns the factory unchanged.
    """
    if input_form not in ("1d", "2d"):
        raise ValueError(f"input_form must be '1d' or '2d', not {input_form!r}")

    def deco(fn: Factory) -> Factory:
        if name in _REGISTRY:
            raise ValueError(f"model {name!r} is already registered")
        _REGISTRY[name] = _Entry(name, fn, input_form, default_length, description, length_agnostic)
        return fn

    return deco


def register_tracker(
    name: str,
    *,
    description: str,
    needs: tuple[str, ...],
    default_length: int,
    min_length: int,
) -> Callable[[Factory], Factory]:
    """Register a tracker factory ``fn(sample_rate, **kw) -> model`` under ``name``.

    The model it builds follows the model contract (:mod:`brakedist.models.contract`): ``fit(X,
    y, meta)`` on raw windows in g with their metadata, ``predict``, ``predict_details``,
    ``save`` and ``load`` of one file that is never unpickled.

    Args:
        name: registry name (unique).
        description: one line describing the model.
        needs: the metadata fields ``fit`` requires (``contract.META_FIELDS``).
        default_length: window length, samples, when a run names none.
        min_length: the shortest window the model can read, samples at the paper's 25 kHz
            (a duration: :func:`min_length_at` scales it with the windows' rate).

    Returns:
        The decorator, which returns the factory unchanged.
    """

    def deco(fn: Factory) -> Factory:
        if name in _REGISTRY:
            raise ValueError(f"model {name!r} is already registered")
        _REGISTRY[name] = _Entry(
            name,
            fn,
            "1d",
            default_length,
            description,
            True,
            kind="tracker",
            needs=tuple(needs),
            min_length=int(min_length),
        )
        return fn

    return deco


def _fill(light_only: bool = False) -> None:
    # The package knows its model modules, the registry none: imported at first use, as a
    # static import here would be circular (each model module imports ``register``).
    from brakedist.models import load_models

    load_models(light_only)


def _entry(name: str) -> _Entry:
    _fill(light_only=True)  # a tracker's name needs no torch
    if name not in _REGISTRY:
        _fill()
    if name not in _REGISTRY:
        known = ", ".join(sorted(_REGISTRY))
        raise InputError(f"unknown model {name!r}; known models: {known}")
    return _REGISTRY[name]


def create_model(
    name: str, length: int | None = None, sample_rate: float = PAPER_SAMPLE_RATE, **kw
) -> Any:
    """Build a registered model.

    Args:
        name: registry name.
        length: window length in samples; the model's default length when None (a tracker
            reads any length from its ``min_length`` up: checked, not passed).
        sample_rate: the windows' sample rate in Hz (spectral models place bins by it).
        **kw: passed to the factory (e.g. ``init_bias``, ``dropout``; a tracker's
            ``config``).

    Returns:
        A network (``nn.Module``, train mode, CPU, float32) or an unfitted tracker.

    Raises:
        InputError: unknown name, a bad length, or a 2D model at a length other than 10,000.
    """
    e = _entry(name)
    if e.kind == "tracker":
        check_length(name, e.default_length if length is None else int(length), sample_rate)
        return e.factory(float(sample_rate), **kw)
    length = e.default_length if length is None else int(length)
    if length < 1:
        raise InputError(f"model {name!r}: window length must be positive, got {length}")
    if e.input_form == "2d" and length != PAPER_LENGTH_2D:
        raise InputError(
            f"model {name!r} is a 2D model and takes windows of exactly {PAPER_LENGTH_2D} samples "
            f"(3 x 100 x 100), got {length}"
        )
    return e.factory(length, float(sample_rate), **kw)


def model_names() -> list[str]:
    """Names of all registered models, sorted."""
    _fill()
    return sorted(_REGISTRY)


def model_kind(name: str) -> str:
    """``"network"`` or ``"tracker"``, without building the model.

    Args:
        name: registry name.

    Raises:
        InputError: an unknown name.
    """
    return _entry(name).kind


def model_needs(name: str) -> tuple[str, ...]:
    """The window metadata a model fits on (``contract.META_FIELDS``; empty for a network).

    Args:
        name: registry name.
    """
    return _entry(name).needs


def model_info(name: str) -> ModelInfo:
    """The ``ModelInfo`` of one model (a network's parameters and MACs at its default length).

    Args:
        name: registry name.

    Returns:
        Its ``ModelInfo``.
    """
    e = _entry(name)
    n_params, macs = _measure(name) if e.kind == "network" else (None, None)
    return ModelInfo(
        name=e.name,
        input_form=e.input_form,
        default_length=e.default_length,
        description=e.description,
        n_params=n_params,
        macs=macs,
        length_agnostic=e.length_agnostic,
        kind=e.kind,
        torch_free=e.kind == "tracker",
        needs=e.needs,
    )


def list_models() -> list[ModelInfo]:
    """``ModelInfo`` for every registered model, sorted by name."""
    return [model_info(n) for n in model_names()]


def count_params(model: nn.Module) -> int:
    """Number of trainable parameters.

    Args:
        model: any module.

    Returns:
        The count.
    """
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def count_macs(model: nn.Module, length: int) -> int:
    """Multiply-adds of one forward pass on a ``(1, 3, length)`` window.

    Args:
        model: a model following the registry contract.
        length: window length in samples.

    Returns:
        FlopCounterMode's total flops / 2 (convolutions and matmuls).
    """
    import torch  # torch: only to measure a network
    from torch.utils.flop_counter import FlopCounterMode  # likewise

    was_training = model.training
    model.eval()
    x = torch.zeros(1, 3, length)
    counter = FlopCounterMode(display=False)
    with torch.no_grad(), counter:
        model(x)
    model.train(was_training)
    return int(counter.get_total_flops()) // 2


@cache
def _measure(name: str) -> tuple[int, int]:
    import torch  # torch: only to measure a network

    e = _REGISTRY[name]
    torch_state = torch.random.get_rng_state()  # building must not disturb the caller's RNG
    try:
        model = create_model(name, e.default_length)
    finally:
        torch.random.set_rng_state(torch_state)
    return count_params(model), count_macs(model, e.default_length)


def default_length(name: str) -> int:
    """A model's default window length, without building it.

    Args:
        name: registry name.
    """
    return int(_entry(name).default_length)


def min_length_at(e: _Entry, sample_rate: float) -> int:
    """The shortest window, samples, model entry ``e`` reads at ``sample_rate``.

    A network's is a count of samples (its pooling); a tracker's is a duration, periods of its
    band's lowest frequency, given in samples at the paper's 25 kHz and scaled with the rate.
    """
    if e.kind != "tracker":
        return e.min_length
    return max(1, math.ceil(e.min_length * sample_rate / PAPER_SAMPLE_RATE - 1e-9))


def check_length(name: str, length: int, sample_rate: float = PAPER_SAMPLE_RATE, **kw) -> None:
    """Raise InputError unless the model builds and runs on windows of ``length`` samples.

    One forward pass of a zero window and of a noise window, so a length a model cannot
    take (too short for its pooling) or cannot use (a spectrum frame of two samples has a
    Hann window of zeros: its output is NaN) is one clear line before any data are loaded.

    Args:
        name: registry name.
        length: window length in samples.
        sample_rate: the windows' sample rate in Hz.
        **kw: model-factory arguments.
    """
    if length < 1:
        raise InputError(f"window length must be positive, got {length}")
    e = _entry(name)
    need = min_length_at(e, sample_rate)
    if length < need:
        raise InputError(
            f"model {name!r} cannot take windows of {length} samples (at least {need} at "
            f"{sample_rate:g} Hz)"
        )
    if e.kind == "tracker":
        return
    import torch  # torch: only to run a network

    try:
        model = create_model(name, length, sample_rate, **kw).eval()
        probe = torch.zeros(2, 3, length)
        probe[1].normal_(0.0, 0.01, generator=torch.Generator().manual_seed(0))
        with torch.no_grad():
            out = model(probe)
    except InputError:
        raise
    except (ValueError, RuntimeError, TypeError) as err:
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise InputError(
            f"model {name!r} cannot take windows of {length} samples ({first})"
        ) from None
    if not bool(torch.isfinite(out).all()):
        raise InputError(
            f"model {name!r} cannot use windows of {length} samples (its output is not "
            "finite): use longer windows"
        )
