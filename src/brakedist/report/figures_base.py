"""What every report figure shares: colours, the page's size, the empty panel, PNG output.

The figures themselves are pure functions, data in, matplotlib Figure out, built with the
object-oriented API (no pyplot state): :mod:`~brakedist.report.figures_results` (the
results) and :mod:`~brakedist.report.figures_data` (the data set).
"""

from __future__ import annotations

import io

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

# One colour per surface and per protocol, the same in every figure.
SURFACE_COLORS = {"asphalt": "#4c72b0", "concrete": "#dd8452", "unknown": "#8c8c8c"}
PROTOCOL_COLORS = {"paper": "#c44e52", "session": "#4c72b0"}
AXIS_COLORS = ("#4c72b0", "#55a868", "#c44e52")  # x, y, z
MODEL_COLORS = ("#4c72b0", "#dd8452", "#55a868", "#c44e52", "#8172b3", "#937860", "#da8bc3")
WIDTH_IN = 10.5  # figure width; at DPI this fills the page's ~1100 px column
DPI = 100


def new_figure(height_in: float, width_in: float = WIDTH_IN) -> Figure:
    """A blank figure with its Agg canvas, constrained layout, at the page's DPI.

    Args:
        height_in: height, inches.
        width_in: width, inches (default: the page's column).
    """
    fig = Figure(figsize=(width_in, height_in), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def surface_color(surface: str) -> str:
    """The colour of a surface in every figure.

    Args:
        surface: surface name.
    """
    return SURFACE_COLORS.get(surface, SURFACE_COLORS["unknown"])


def to_png(fig: Figure) -> bytes:
    """Render a figure to PNG bytes.

    Args:
        fig: the figure.

    Returns:
        The PNG file's bytes.
    """
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, facecolor="white")
    return buf.getvalue()


def empty_panel(ax, text: str) -> None:
    """Say in grey why a panel is empty, without axes ticks.

    Args:
        ax: the axes.
        text: the reason.
    """
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="grey")
    ax.set_xticks([])
    ax.set_yticks([])
