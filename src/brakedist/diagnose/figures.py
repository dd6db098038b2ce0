"""The figures of ``diagnose``: pure functions, data in, matplotlib Figure out."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from brakedist.diagnose import comb
from brakedist.report.figures import empty_panel, new_figure


def spectrum_figure(
    freq_hz: np.ndarray,
    psd_db: np.ndarray,
    wheel_hz: float | None,
    orders: np.ndarray,
    order_z: np.ndarray,
    title: str,
) -> Figure:
    """The spectrum with the wheel-rate comb marked where its harmonics stand out.

    Args:
        freq_hz: frequencies, Hz (each band at its own resolution).
        psd_db: power spectral density there, dB re 1 unit^2/Hz.
        wheel_hz: the wheel rate, Hz, or None (no comb found: nothing marked).
        orders: harmonic orders scored at the wheel rate.
        order_z: their whitened, standardised levels.
        title: the recording's name.
    """
    fig = new_figure(4.2)
    ax = fig.add_subplot(1, 1, 1)
    m = freq_hz > 0
    ax.semilogx(freq_hz[m], psd_db[m], lw=0.6, color="#4c72b0", label="PSD")
    if wheel_hz is not None and orders.size:
        hit = order_z >= comb.Z_BAND
        f = orders[hit] * wheel_hz
        y = np.interp(f, freq_hz, psd_db)
        ax.plot(
            f,
            y + 3,
            "v",
            ms=4,
            color="#c44e52",
            label=f"harmonics of {wheel_hz:.4g} Hz at z >= {comb.Z_BAND:g}",
        )
        a, b = comb.TREAD_ORDERS
        ax.axvspan(
            a * wheel_hz,
            b * wheel_hz,
            color="#dd8452",
            alpha=0.12,
            label=f"orders {a}-{b} (tread pitch)",
        )
        ax.legend(loc="upper right", fontsize=8)
    else:
        ax.text(0.02, 0.05, "no wheel-rate comb found", transform=ax.transAxes, color="grey")
    ax.set_xlabel("frequency, Hz")
    ax.set_ylabel("PSD, dB re 1 unit²/Hz")
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    return fig


def band_figure(bands: list[dict], title: str) -> Figure:
    """The comb's score per octave band at the wheel rate (0: as at a wrong rate).

    Args:
        bands: ``Diagnosis.bands`` rows (``lo_hz``, ``hi_hz``, ``score``).
        title: the recording's name.
    """
    fig = new_figure(3.4)
    ax = fig.add_subplot(1, 1, 1)
    rows = [r for r in bands if r["score"] is not None]
    if not rows:
        empty_panel(ax, "no band resolves the rate")
        return fig
    x = np.arange(len(rows))
    z = np.array([r["score"] for r in rows])
    ax.bar(x, z, color=np.where(z >= comb.Z_BAND, "#c44e52", "#8c8c8c"))
    ax.axhline(comb.Z_BAND, color="k", lw=0.8, ls="--", label=f"shows (z = {comb.Z_BAND:g})")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xticks(x, [f"{r['lo_hz']:g}-{r['hi_hz']:g}" for r in rows], rotation=35, fontsize=8)
    ax.set_xlabel("band, Hz")
    ax.set_ylabel("comb score, z vs wrong rates")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    return fig


def score_figure(f0: np.ndarray, score: np.ndarray, wheel_hz: float | None, title: str) -> Figure:
    """The overall comb score against every candidate wheel rate.

    Args:
        f0: candidate rates, Hz.
        score: their scores.
        wheel_hz: the picked rate, Hz, or None.
        title: the recording's name.
    """
    fig = new_figure(3.2)
    ax = fig.add_subplot(1, 1, 1)
    ax.semilogx(f0, score, lw=0.6, color="#4c72b0")
    ax.axhline(comb.Z_DETECT, color="k", lw=0.8, ls="--", label=f"detect (z = {comb.Z_DETECT:g})")
    if wheel_hz is not None:
        ax.axvline(wheel_hz, color="#c44e52", lw=0.8, label=f"wheel {wheel_hz:.4g} Hz")
    ax.set_xlabel("candidate wheel rate, Hz")
    ax.set_ylabel("comb score")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    return fig
