"""The run report: one self-contained HTML page (``RUN/report.html``).

``write_report(run_dir)`` reads a run folder written by ``brakedist reproduce`` and
writes the page, every figure embedded as a PNG data URI, no scripts and no URLs.
``collect`` reads the run (:mod:`~brakedist.report.collect`), ``render`` fills the page's
template (:mod:`~brakedist.report.render`, :mod:`~brakedist.report.tables`,
:mod:`~brakedist.report.templates`); figures are pure functions
(:mod:`~brakedist.report.figures`).
"""

from __future__ import annotations

from brakedist.report.collect import collect
from brakedist.report.render import render, render_figures, write_report

__all__ = ["collect", "render", "render_figures", "write_report"]
