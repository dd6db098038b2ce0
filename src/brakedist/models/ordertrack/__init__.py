"""The order tracker (``ordertrack``): the speed read off a window's rolling tones, then physics.

One package, NumPy and SciPy only (scikit-learn at fit time), so the torch-free runtime serves
a fitted tracker's file:

- :mod:`.tracker`: :class:`OrderTracker`, fit and predict;
- :mod:`.config`: :class:`OrderTrackConfig`, its named settings;
- :mod:`.file`: the model file (``numpy.savez`` and JSON, never a pickle), its format version;
- :mod:`.logspec`, :mod:`.match`: log-frequency spectra and the template search;
- :mod:`.coarse`, :mod:`.scale`, :mod:`.speedsource`: the coarse speed, the speed scale pinned
  by the nominal column, the choice between fine and coarse speed per surface;
- :mod:`.fusion`: ``ordertrack+speed``, the blend with a measured (CAN) speed;
- :mod:`.vehicle_check`: whether the model still fits the vehicle (another tyre).
"""

from brakedist.data.layout import PAPER_LENGTH
from brakedist.errors import InputError
from brakedist.models.ordertrack.config import OrderTrackConfig
from brakedist.models.ordertrack.context import (
    CONTEXT_BAND_SPAN_MIN,
    CONTEXT_OOS_FOLDS,
    CONTEXT_READ_S,
    DEFAULT_CONTEXT_S,
)
from brakedist.models.ordertrack.tracker import MIN_LENGTH, OrderTracker
from brakedist.models.registry import register_tracker
from brakedist.units import MPH

__all__ = ["MIN_LENGTH", "MPH", "OrderTrackConfig", "OrderTracker"]

_NEEDS = ("groups", "surface", "speed_mph")


@register_tracker(
    "ordertrack",
    description="order tracker: the exact speed read off the tyre tones, then d = a v + b v^2 "
    "per surface (NumPy/SciPy; the best model)",
    needs=_NEEDS,
    default_length=PAPER_LENGTH,
    min_length=MIN_LENGTH,
)
def _ordertrack(sample_rate: float, config: OrderTrackConfig | None = None) -> OrderTracker:
    return OrderTracker(sample_rate, config)


@register_tracker(
    "ordertrack+speed",
    description="the order tracker's speed blended with a measured (CAN) speed per surface; "
    "needs a speed channel to fit and a measured speed to predict",
    needs=(*_NEEDS, "measured_speed_mph"),
    default_length=PAPER_LENGTH,
    min_length=MIN_LENGTH,
)
def _ordertrack_speed(sample_rate: float, config: OrderTrackConfig | None = None) -> OrderTracker:
    return OrderTracker(sample_rate, config, name="ordertrack+speed")


@register_tracker(
    "ordertrack+context",
    description=f"the order tracker reading {DEFAULT_CONTEXT_S:g} s of context before each "
    "window (never after its end): the low wheel orders a quarter second cannot resolve",
    needs=_NEEDS,
    default_length=PAPER_LENGTH,
    min_length=MIN_LENGTH,
)
def _ordertrack_context(sample_rate: float, config: OrderTrackConfig | None = None) -> OrderTracker:
    cfg = config or OrderTrackConfig(
        context_s=DEFAULT_CONTEXT_S,
        oos_folds=CONTEXT_OOS_FOLDS,
        context_read_s=CONTEXT_READ_S,
        band_span_min=CONTEXT_BAND_SPAN_MIN,
    )
    if cfg.context_s <= 0:
        raise InputError("ordertrack+context: its settings need context_s > 0 (seconds)")
    return OrderTracker(sample_rate, cfg, name="ordertrack+context")
