"""The run report: one self-contained HTML page (``RUN/report.html``).

``write_report(run_dir)`` reads a run folder written by ``brakedist reproduce`` and
writes the page, every figure embedded as a PNG data URI, no scripts and no URLs.
"""

from __future__ import annotations

from brakedist.report.html import collect, render, render_figures, write_report

__all__ = ["collect", "render", "render_figures", "write_report"]
