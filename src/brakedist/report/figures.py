"""The report's figures: pure functions, data in, matplotlib Figure out.

Every function takes plain arrays, dicts and lists (what :mod:`brakedist.report.collect`
reads from a run folder) and returns a :class:`matplotlib.figure.Figure` built with the
object-oriented API (no pyplot state), so a test can render each one on its own.
:func:`to_png` turns a figure into PNG bytes for embedding. In order: what every figure
shares (colours, the page's size, the empty panel), the data figures (raw windows, their
spectra with the speed tones, labels against the oracle), the results figures (the length
sweep, learning curves, predicted against measured, error per group, the intervals).
"""

from __future__ import annotations

import io
import math
from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator
from scipy.signal import welch

from brakedist.data.layout import PAPER_LENGTH  # the paper's chosen window (Fig. 2a)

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


def sweep_figure(sweep: Mapping) -> Figure:
    """Validation (and test) MAE against window length, per protocol: the paper's Fig. 2a.

    Args:
        sweep: results.json ``sweep``: ``lengths``, ``rows`` of
            ``{protocol, length, val_mae_ft, test_mae_ft, n_windows}``, ``chosen_length``,
            ``chosen_by_protocol``.

    Returns:
        One panel; the length chosen per protocol is starred, the paper's 6288 dotted.
    """
    fig = new_figure(3.8)
    ax = fig.add_subplot()
    rows = list(sweep.get("rows", []))
    if not rows:
        empty_panel(ax, "no sweep in this run")
        return fig
    chosen = dict(sweep.get("chosen_by_protocol") or {})
    for protocol in ("paper", "session"):
        r = sorted((x for x in rows if x["protocol"] == protocol), key=lambda x: x["length"])
        if not r:
            continue
        c = PROTOCOL_COLORS[protocol]
        x = [p["length"] for p in r]
        ax.plot(
            x, [p["val_mae_ft"] for p in r], "o-", color=c, ms=5, label=f"{protocol}: validation"
        )
        ax.plot(
            x,
            [p["test_mae_ft"] for p in r],
            "o:",
            color=c,
            ms=3,
            alpha=0.55,
            label=f"{protocol}: test",
        )
        best = chosen.get(protocol)
        hit = [p for p in r if p["length"] == best]
        if hit:
            ax.plot([best], [hit[0]["val_mae_ft"]], "*", color=c, ms=18, mec="black", zorder=5)
            ax.annotate(
                f"chosen ({protocol}): {best}",
                (best, hit[0]["val_mae_ft"]),
                xytext=(10, 6 if protocol == "paper" else 10),
                textcoords="offset points",
                fontsize=9,
                color=c,
            )
    ax.axvline(PAPER_LENGTH, color="grey", lw=1, ls="--", label=f"paper's choice ({PAPER_LENGTH})")
    ax.set_xscale("log")
    ax.set_xlabel("window length (samples)")
    ax.set_ylabel("MAE (ft)")
    ax.set_title("Window-length sweep, linear baseline (analog of the paper's Fig. 2a)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, ncol=3, loc="best")
    return fig


def learning_curves_figure(
    curves: Mapping[str, Mapping[str, Mapping[str, Sequence[float]]]],
) -> Figure:
    """Train and validation L1 per epoch, one small panel per model.

    Args:
        curves: ``{model: {protocol: {"epoch": [...], "train_l1": [...], "val_l1": [...]}}}``
            (fold 0 of each protocol).

    Returns:
        A grid of panels, three per row; solid = train, dashed = validation.
    """
    models = list(curves)
    ncol = 3
    nrow = max(1, math.ceil(len(models) / ncol))
    fig = new_figure(2.7 * nrow)
    axes = fig.subplots(nrow, ncol, squeeze=False)
    for ax in axes.flat[len(models) :]:
        ax.set_visible(False)
    if not models:
        axes[0, 0].set_visible(True)
        empty_panel(axes[0, 0], "no training runs")
        return fig
    for ax, model in zip(axes.flat, models, strict=False):
        for protocol, c in curves[model].items():
            color = PROTOCOL_COLORS.get(protocol, "black")
            ep = np.asarray(c["epoch"], dtype=float) + 1  # epochs from 1
            ax.plot(ep, c["train_l1"], "o-", ms=3, color=color, label=f"{protocol} train")
            ax.plot(ep, c["val_l1"], "s--", ms=3, color=color, alpha=0.8, label=f"{protocol} val")
        ax.set_title(model, fontsize=10)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_xlabel("epoch")
        ax.set_ylabel("L1 (ft)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    return fig


def predicted_vs_measured_figure(
    predictions: Mapping[str, Mapping[str, Mapping[str, np.ndarray]]],
) -> Figure:
    """Predicted against measured distance: rows = models, columns = protocols.

    Args:
        predictions: ``{model: {protocol: {"label_ft", "prediction_ft", "surface"}}}``, each
            an array over all folds' test windows.

    Returns:
        Scatter panels coloured by surface, with the identity line.
    """
    models = list(predictions)
    protocols = sorted({p for m in models for p in predictions[m]}) or ["session"]
    nrow = max(1, len(models))
    fig = new_figure(2.9 * nrow, width_in=min(WIDTH_IN, 3.6 * len(protocols) + 1.0))
    axes = fig.subplots(nrow, len(protocols), squeeze=False)
    if not models:
        empty_panel(axes[0, 0], "no predictions")
        return fig
    everything = [
        np.concatenate([d["label_ft"], d["prediction_ft"]])
        for m in models
        for d in predictions[m].values()
        if len(d["label_ft"])
    ]
    allv = np.concatenate(everything) if everything else np.array([0.0, 1.0])
    lo, hi = float(np.nanmin(allv)), float(np.nanmax(allv))
    pad = 0.05 * (hi - lo or 1.0)
    lim = (lo - pad, hi + pad)
    for i, model in enumerate(models):
        for j, protocol in enumerate(protocols):
            ax = axes[i, j]
            d = predictions[model].get(protocol)
            if d is None or not len(d["label_ft"]):
                empty_panel(ax, f"{model}: no {protocol} predictions")
                continue
            surf = np.asarray(d["surface"])
            for s in sorted(set(surf.tolist())):
                k = surf == s
                ax.scatter(
                    d["label_ft"][k],
                    d["prediction_ft"][k],
                    s=9,
                    alpha=0.45,
                    color=surface_color(s),
                    label=s,
                    edgecolors="none",
                )
            ax.plot(lim, lim, color="black", lw=1, label="identity")
            mae = float(np.mean(np.abs(d["prediction_ft"] - d["label_ft"])))
            ax.set_title(f"{model}, {protocol} protocol (MAE {mae:.2f} ft)", fontsize=10)
            ax.set_xlim(lim)
            ax.set_ylim(lim)
            ax.set_aspect("equal")
            ax.set_xlabel("measured (ft)")
            ax.set_ylabel("predicted (ft)")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7, loc="upper left", markerscale=1.5)
    return fig


def error_by_group_figure(
    predictions: Mapping[str, Mapping[str, Mapping[str, np.ndarray]]],
) -> Figure:
    """Mean absolute error per surface and speed class, one panel per protocol.

    Args:
        predictions: ``{model: {protocol: {"label_ft", "prediction_ft", "surface",
            "speed_class"}}}``, all folds' test windows.

    Returns:
        Grouped bars: groups = surface x speed class, one bar per model.
    """
    models = list(predictions)
    protocols = sorted({p for m in models for p in predictions[m]}) or ["session"]
    fig = new_figure(3.4 * len(protocols))
    axes = fig.subplots(len(protocols), 1, squeeze=False)[:, 0]
    groups = sorted(
        {
            (s, c)
            for m in models
            for d in predictions[m].values()
            for s, c in zip(d["surface"], d["speed_class"], strict=True)
        },
        key=lambda g: (g[0], float(g[1]) if g[1].replace(".", "").isdigit() else 0.0),
    )
    for ax, protocol in zip(axes, protocols, strict=True):
        if not groups:
            empty_panel(ax, "no predictions")
            continue
        width = 0.8 / max(1, len(models))
        x = np.arange(len(groups))
        for i, model in enumerate(models):
            d = predictions[model].get(protocol)
            if d is None:
                continue
            err = np.abs(np.asarray(d["prediction_ft"]) - np.asarray(d["label_ft"]))
            surf, cls = np.asarray(d["surface"]), np.asarray(d["speed_class"])
            vals = [
                float(np.mean(err[(surf == s) & (cls == c)]))
                if np.any((surf == s) & (cls == c))
                else np.nan  # no test window in this group: no bar
                for s, c in groups
            ]
            ax.bar(
                x + (i - (len(models) - 1) / 2) * width,
                vals,
                width,
                label=model,
                color=MODEL_COLORS[i % len(MODEL_COLORS)],
            )
        present = {
            (s, c)
            for m in models
            if protocol in predictions[m]
            for s, c in zip(
                predictions[m][protocol]["surface"],
                predictions[m][protocol]["speed_class"],
                strict=True,
            )
        }
        for k, g in enumerate(groups):
            if g not in present:
                ax.text(
                    k, 0, "no test\nwindows", ha="center", va="bottom", fontsize=8, color="grey"
                )
        ax.set_xticks(x, [f"{s}\n{c} mph" for s, c in groups], fontsize=9)
        for k, (s, _) in enumerate(groups):  # tint the tick label by surface
            ax.get_xticklabels()[k].set_color(surface_color(s))
        ax.set_ylabel("mean |error| (ft)")
        ax.set_title(
            f"{protocol} protocol: absolute error per surface and speed class", fontsize=10
        )
        ax.grid(True, axis="y", alpha=0.3)
        ax.legend(fontsize=8, ncol=min(4, len(models)))
    return fig


def intervals_figure(
    label_ft: Sequence[float],
    prediction_ft: Sequence[float],
    lo_ft: Sequence[float],
    hi_ft: Sequence[float],
    session: Sequence[str],
    surfaces: Sequence[str],
    level: str = "90",
    what: str = "test session",
) -> Figure:
    """Calibrated intervals per session, sorted by label, one panel per surface.

    Each session shows its windows' median prediction with the median interval, and its
    measured distance; a planner reads the upper end (braking distance is a one-sided risk).

    Args:
        label_ft: label per window.
        prediction_ft: prediction per window.
        lo_ft: lower bound per window (NaN where withheld).
        hi_ft: upper bound per window.
        session: session (file) per window.
        surfaces: surface per window.
        level: the level shown, for the title.
        what: what a session is, for the x label ("test session", "fresh session").

    Returns:
        One panel per surface.
    """
    y, p = np.asarray(label_ft, float), np.asarray(prediction_ft, float)
    lo, hi = np.asarray(lo_ft, float), np.asarray(hi_ft, float)
    ses, surf = np.asarray(session), np.asarray(surfaces)
    names = sorted(set(surf.tolist()))
    fig = new_figure(3.4, width_in=WIDTH_IN)
    axes = fig.subplots(1, max(1, len(names)), squeeze=False)[0]
    if not names:
        empty_panel(axes[0], "no intervals")
        return fig
    for ax, name in zip(axes, names, strict=False):
        ids = sorted(set(ses[surf == name].tolist()))
        rows = []
        for s in ids:
            k = (ses == s) & (surf == name)
            rows.append(
                (
                    y[k][0],
                    np.median(p[k]),
                    np.median(lo[k]),
                    np.median(hi[k]),
                    float(np.mean((y[k] >= lo[k]) & (y[k] <= hi[k]))),
                )
            )
        rows.sort()
        lab, med, l_, h_, cov = (np.array(c) for c in zip(*rows, strict=True))
        x = np.arange(len(rows))
        c = surface_color(name)
        ax.vlines(x, l_, h_, color=c, alpha=0.5, lw=3, label=f"{level} % interval")
        ax.scatter(x, med, s=10, color=c, label="median prediction")
        ax.scatter(x, lab, s=14, color="black", marker="x", label="measured")
        ax.set_title(
            f"{name}: {level} % intervals cover {np.mean(cov):.0%} of windows "
            f"({len(rows)} sessions)",
            fontsize=10,
        )
        ax.set_xlabel(f"{what}, sorted by measured distance")
        ax.set_ylabel("braking distance (ft)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    return fig
