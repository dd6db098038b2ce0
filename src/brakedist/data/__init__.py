"""The data layer: the contract's layout, the session cache, windows and splits."""

from brakedist.data.layout import (
    CHANNELS,
    SURFACES,
    Dataset,
    SessionEntry,
    TruthRow,
    load_dataset,
    read_data_entry,
    read_session_csv,
    read_truth,
    speed_class,
    write_dataset,
    write_session_csv,
)
from brakedist.data.splits import Split, make_split, session_folds
from brakedist.data.validate import validate_dataset
from brakedist.data.windows import (
    Normalizer,
    WindowTable,
    build_windows,
    gather,
    labels_for,
    sweep_lengths,
    to_2d,
    window_count,
    window_starts,
)

__all__ = [
    "CHANNELS",
    "SURFACES",
    "Dataset",
    "Normalizer",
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
