"""The data figures: raw windows, their spectra with the speed tones, labels against the
oracle. Pure functions: data in, Figure out."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure
from scipy.signal import welch

from brakedist.report.figures_base import AXIS_COLORS, empty_panel, new_figure, surface_color


def _grid(windows: Sequence[Mapping]) -> tuple[list[str], list[str]]:
    surfaces = sorted({w["surface"] for w in windows})
    speeds = sorted({w["speed_class"] for w in windows}, key=lambda c: float(c))
    return surfaces, speeds


def raw_windows_figure(windows: Sequence[Mapping]) -> Figure:
    """One raw window per surface and speed class, three axes.

    Args:
        windows: dicts with ``surface``, ``speed_class`` (text), ``file``, ``signal``
            ((n, 3) in g), ``fs`` (Hz).

    Returns:
        A grid, rows = surfaces, columns = speed classes.
    """
    surfaces, speeds = _grid(windows)
    fig = new_figure(2.4 * max(1, len(surfaces)))
    axes = fig.subplots(max(1, len(surfaces)), max(1, len(speeds)), squeeze=False, sharey=True)
    if not windows:
        empty_panel(axes[0, 0], "no data set")
        return fig
    for w in windows:
        ax = axes[surfaces.index(w["surface"]), speeds.index(w["speed_class"])]
        sig = np.asarray(w["signal"], dtype=np.float64)
        t_ms = np.arange(len(sig)) / w["fs"] * 1e3
        for k, name in enumerate("xyz"):
            ax.plot(t_ms, sig[:, k] * 1e3, lw=0.5, color=AXIS_COLORS[k], alpha=0.85, label=name)
        ax.set_title(f"{w['surface']}, {w['speed_class']} mph ({w['file']})", fontsize=9)
        ax.set_xlabel("time in window (ms)")
        ax.set_ylabel("acceleration (mg)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, ncol=3, loc="upper right")
    return fig


def spectrum(signal: np.ndarray, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """Welch power spectral density of each axis.

    Args:
        signal: (n, 3) in g.
        fs: sample rate, Hz.

    Returns:
        ``(freq_hz (m,), psd (m, 3) in g^2/Hz)``.
    """
    sig = np.asarray(signal, dtype=np.float64)
    nper = int(min(len(sig), 4096))
    f, p = welch(sig, fs=fs, nperseg=nper, axis=0)
    return f, p


def spectra_figure(windows: Sequence[Mapping]) -> Figure:
    """Spectra of the raw windows, with the speed-dependent tones marked.

    Args:
        windows: as for :func:`raw_windows_figure`, each also with ``tones``:
            ``{label: frequency_hz}`` (drawn as labelled vertical lines).

    Returns:
        A grid, rows = surfaces, columns = speed classes; PSD on log-log axes.
    """
    surfaces, speeds = _grid(windows)
    fig = new_figure(2.9 * max(1, len(surfaces)))
    axes = fig.subplots(max(1, len(surfaces)), max(1, len(speeds)), squeeze=False, sharey=True)
    if not windows:
        empty_panel(axes[0, 0], "no data set")
        return fig
    tone_styles = (("#2ca02c", "--"), ("#9467bd", "-."), ("#8c564b", ":"))
    for w in windows:
        ax = axes[surfaces.index(w["surface"]), speeds.index(w["speed_class"])]
        f, p = spectrum(w["signal"], w["fs"])
        keep = f > 0
        for k, name in enumerate("xyz"):
            ax.loglog(f[keep], p[keep, k], lw=0.7, color=AXIS_COLORS[k], alpha=0.85, label=name)
        for i, (label, hz) in enumerate(w.get("tones", {}).items()):
            color, ls = tone_styles[i % len(tone_styles)]
            ax.axvline(hz, color=color, ls=ls, lw=1.1)
            ax.text(
                hz,
                0.97,
                f" {label} {hz:.0f} Hz" if hz >= 10 else f" {label} {hz:.1f} Hz",
                transform=ax.get_xaxis_transform(),
                rotation=90,
                va="top",
                ha="right",
                fontsize=7,
                color=color,
                zorder=6,
                bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "none", "pad": 1},
            )
        ax.set_xlim(2.0, w["fs"] / 2)
        ax.set_title(f"{w['surface']}, {w['speed_class']} mph", fontsize=9)
        ax.set_xlabel("frequency (Hz)")
        ax.set_ylabel("PSD (g²/Hz)")
        ax.grid(True, which="major", alpha=0.3)
        ax.legend(fontsize=7, ncol=3, loc="lower left")
    return fig


def label_vs_oracle_figure(
    label_ft: Sequence[float], expected_ft: Sequence[float], surfaces: Sequence[str]
) -> Figure:
    """Each session's label against the oracle's expected distance (simulated data only).

    Args:
        label_ft: the labels from data_entry.csv.
        expected_ft: truth.csv ``expected_distance_ft`` of the same sessions.
        surfaces: the sessions' surfaces.

    Returns:
        One scatter panel coloured by surface, with the identity line.
    """
    fig = new_figure(4.2, width_in=5.6)
    ax = fig.add_subplot()
    y = np.asarray(label_ft, dtype=float)
    x = np.asarray(expected_ft, dtype=float)
    s = np.asarray(surfaces)
    if not len(y):
        empty_panel(ax, "no truth.csv")
        return fig
    for name in sorted(set(s.tolist())):
        k = s == name
        ax.scatter(x[k], y[k], s=22, alpha=0.75, color=surface_color(name), label=name)
    lo, hi = float(min(x.min(), y.min())), float(max(x.max(), y.max()))
    pad = 0.05 * (hi - lo or 1.0)
    ax.plot([lo - pad, hi + pad], [lo - pad, hi + pad], color="black", lw=1, label="identity")
    mae = float(np.mean(np.abs(y - x)))
    ax.set_title(f"label vs oracle (MAE {mae:.2f} ft: the floor)", fontsize=10)
    ax.set_xlabel("oracle: expected distance at exact speed (ft)")
    ax.set_ylabel("label (ft)")
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return fig
