"""The results figures: the length sweep, learning curves, predicted against measured,
error per group and the calibrated intervals. Pure functions: data in, Figure out."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from brakedist.data.contract import PAPER_LENGTH  # the paper's chosen window (Fig. 2a)
from brakedist.report.figures_base import (
    MODEL_COLORS,
    PROTOCOL_COLORS,
    WIDTH_IN,
    empty_panel,
    new_figure,
    surface_color,
)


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
