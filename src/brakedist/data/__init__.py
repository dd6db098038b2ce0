"""The data layer: the layout, session readers, the writer, Dataset, cache, windows, splits.

=================  ===================================================================
module             what it owns
=================  ===================================================================
``layout``         the data contract: column names, ``PAPER_LENGTH``, entry and truth
                   rows, the window arithmetic, the clock check, the limits on hostile
                   input and the bounded readers
``index_files``    ``data_entry.csv`` and ``truth.csv``: parsed and written
``speed_channel``  a recording's speed channel (MDF4): found, on the clock, its median
``session``        one session file (the CSV, or a recording via ``formats``)
``formats``        MDF4, TDMS, WAV and column-mapped CSV readers
``resample``       a session to another rate (``resample_poly``)
``writer``         session CSVs and whole data sets, all or nothing
``dataset``        :class:`Dataset` and :func:`load_dataset`
``cache``          parsed sessions on disk, keyed by content
``windows``        window tables, ``gather``, the normaliser
``splits``         the paper and session protocols
``validate``       every problem of a data set at once
``convert``        ``brakedist import``
=================  ===================================================================

Names are resolved on first access (PEP 562), so importing one module of the layer (the
layout's constants, say) loads neither pyarrow nor the rest.
"""

from __future__ import annotations

import importlib
from typing import Any

#: Public name -> the module that defines it.
_LAZY = {
    "CHANNELS": "layout",
    "PAPER_LENGTH": "layout",
    "SURFACES": "layout",
    "SessionEntry": "layout",
    "TruthRow": "layout",
    "speed_class": "layout",
    "sweep_lengths": "layout",
    "window_count": "layout",
    "window_starts": "layout",
    "read_data_entry": "index_files",
    "read_truth": "index_files",
    "read_session": "session",
    "read_session_csv": "session",
    "write_dataset": "writer",
    "write_session_csv": "writer",
    "Dataset": "dataset",
    "load_dataset": "dataset",
    "Split": "splits",
    "make_split": "splits",
    "session_folds": "splits",
    "validate_dataset": "validate",
    "Normalizer": "windows",
    "WindowTable": "windows",
    "build_windows": "windows",
    "gather": "windows",
    "labels_for": "windows",
    "to_2d": "windows",
}

__all__ = [
    "CHANNELS",
    "Dataset",
    "Normalizer",
    "PAPER_LENGTH",
    "SURFACES",
    "SessionEntry",
    "Split",
    "TruthRow",
    "WindowTable",
    "build_windows",
    "gather",
    "labels_for",
    "load_dataset",
    "make_split",
    "read_data_entry",
    "read_session",
    "read_session_csv",
    "read_truth",
    "session_folds",
    "speed_class",
    "sweep_lengths",
    "to_2d",
    "validate_dataset",
    "window_count",
    "window_starts",
    "write_dataset",
    "write_session_csv",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'brakedist.data' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"brakedist.data.{module}"), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
