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

from brakedist.models.ordertrack.config import OrderTrackConfig
from brakedist.models.ordertrack.tracker import OrderTracker
from brakedist.units import MPH

__all__ = ["MPH", "OrderTrackConfig", "OrderTracker"]
