"""``brakedist diagnose``: find the wheel-rate comb in a recording, without training.

See :mod:`brakedist.diagnose.comb` for the search, :mod:`brakedist.diagnose.analysis` for the
report, :mod:`brakedist.diagnose.figures` for its figures.
"""

from __future__ import annotations

from brakedist.diagnose.analysis import Diagnosis, diagnose, diagnose_source
from brakedist.diagnose.source import Source, from_array, open_source, select_channels
from brakedist.diagnose.tyre import Tyre, parse_tyre

__all__ = [
    "Diagnosis",
    "Source",
    "Tyre",
    "diagnose",
    "diagnose_source",
    "from_array",
    "open_source",
    "parse_tyre",
    "select_channels",
]
