"""The report's figures: pure functions, data in, matplotlib Figure out.

Every function takes plain arrays, dicts and lists (what :mod:`brakedist.report.collect`
reads from a run folder) and returns a :class:`matplotlib.figure.Figure` built with the
object-oriented API (no pyplot state), so a test can render each one on its own.
:func:`to_png` turns a figure into PNG bytes for embedding.

This module is the one place to import them from; they live by subject in
:mod:`~brakedist.report.figures_results` (sweep, curves, predictions, errors, intervals)
and :mod:`~brakedist.report.figures_data` (windows, spectra, labels against the oracle),
on what :mod:`~brakedist.report.figures_base` holds in common.
"""

from __future__ import annotations

from brakedist.report.figures_base import (
    AXIS_COLORS,
    DPI,
    MODEL_COLORS,
    PROTOCOL_COLORS,
    SURFACE_COLORS,
    WIDTH_IN,
    surface_color,
    to_png,
)
from brakedist.report.figures_data import (
    label_vs_oracle_figure,
    raw_windows_figure,
    spectra_figure,
    spectrum,
)
from brakedist.report.figures_results import (
    error_by_group_figure,
    intervals_figure,
    learning_curves_figure,
    predicted_vs_measured_figure,
    sweep_figure,
)

__all__ = [
    "AXIS_COLORS",
    "DPI",
    "MODEL_COLORS",
    "PROTOCOL_COLORS",
    "SURFACE_COLORS",
    "WIDTH_IN",
    "error_by_group_figure",
    "intervals_figure",
    "label_vs_oracle_figure",
    "learning_curves_figure",
    "predicted_vs_measured_figure",
    "raw_windows_figure",
    "spectra_figure",
    "spectrum",
    "surface_color",
    "sweep_figure",
    "to_png",
]
