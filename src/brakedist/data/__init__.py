"""The data layer: the contract, session readers, the writer, Dataset, cache, windows, splits.

=================  ===================================================================
module             what it owns
=================  ===================================================================
``contract``       column names, ``PAPER_LENGTH``, entry and truth rows, the window
                   arithmetic, the clock check, the limits on hostile input and the
                   bounded readers
``rows``           ``data_entry.csv`` and ``truth.csv``: parsed and written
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
contract's constants, say) loads neither pyarrow nor the rest.
"""

from __future__ import annotations

import importlib
from typing import Any

#: Public name -> the module that defines it.
_LAZY = {
    "CHANNELS": "contract",
    "PAPER_LENGTH": "contract",
    "SURFACES": "contract",
    "SessionEntry": "contract",
    "TruthRow": "contract",
    "speed_class": "contract",
    "sweep_lengths": "contract",
    "window_count": "contract",
    "window_starts": "contract",
    "read_data_entry": "rows",
    "read_truth": "rows",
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
