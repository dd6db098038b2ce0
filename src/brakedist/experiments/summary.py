"""The results of a reproduction: rows, the headline, and results.md."""

from __future__ import annotations

import numpy as np

from brakedist.data.layout import PAPER_LENGTH
from brakedist.experiments.fresh_intervals import intervals_markdown
from brakedist.report.sentences import speed_sensor_sentence, vehicle_verdict
from brakedist.stats.metrics import summarize_folds

PAPER_FT = {"resnet1d": 3.79, "resnet2d": 3.19}
PAPER_NOTE = {"linear": "about 1 ft worse than the CNNs"}
LEAK_SENTENCE = (
    "The paper protocol shuffles overlapping windows before splitting, so windows of one "
    "session sit on both sides of the split and its test error is optimistic; the session "
    "protocol holds whole sessions out and is the honest figure."
)
ORDERTRACK_NOTE = (
    "speed by log-frequency order tracking, surface by band levels, d = a v + b v^2 per "
    "surface; fitted on training and validation sessions (no choice made on them)"
)
#: The trackers of every results table, side by side: the quarter-second tracker and the one
#: that reads the seconds before each window.
TRACKERS = ("ordertrack", "ordertrack+context")
CONTEXT_NOTE = (
    "ordertrack reading 1.5 s of the valid span before each window (never after its end): "
    "the wheel orders a quarter second cannot resolve; windows with under 0.25 s of it read "
    "as ordertrack does"
)
FUSION_NOTE = (
    "ordertrack's speed blended in log space with the recording's measured speed (weight "
    "per surface picked on the tracker's out-of-session training speeds), then "
    "d = a v + b v^2 per surface: a model with the speed channel as a second input"
)
FRESH_NOTE = (
    "every session-protocol fold model scored on fresh sessions of the same car (another "
    "seed, same car seed) that no training, selection or tuning touched, on windows "
    "that do not overlap (hop L: overlapping windows add cost, not sessions); 95 % "
    "intervals are a bootstrap over fresh sessions"
)
REFERENCE_NOTE = {
    "mean": "training mean label",
    "nominal_speed": "training mean per surface and nominal speed",
    "measured_speed": "per-surface a v + b v^2 on the recording's measured speed: what a speed "
    "sensor alone gives",
    "oracle": "expected distance at the exact speed and surface (truth.csv): the floor",
}


def model_row(name: str, kind: str, protocol: str, folds: list[dict], note: str = "") -> dict:
    def stat(key, per_session=False):
        vals = [(f["per_session"] if per_session else f)[key] for f in folds]
        return summarize_folds(vals)

    row = {
        "model": name,
        "kind": kind,
        "protocol": protocol,
        "note": note,
        "paper_ft": PAPER_FT.get(name) if protocol == "paper" else None,
        "paper_note": PAPER_NOTE.get(name) if protocol == "paper" else None,
        "folds": folds,
    }
    for key in ("mae_ft", "rmse_ft", "p95_abs_err_ft"):
        s = stat(key)
        row[f"{key}_mean"], row[f"{key}_std"] = s["mean"], s["std"]
    s = stat("mae_ft", per_session=True)
    row["session_mae_ft_mean"], row["session_mae_ft_std"] = s["mean"], s["std"]
    row["n_folds"] = len(folds)
    for group in ("by_surface", "by_speed_mph"):
        keys = sorted({k for f in folds for k in f[group]})
        row[group] = {
            k: float(np.mean([f[group][k] for f in folds if k in f[group]])) for k in keys
        }
    return row


def headline_of(rows: list[dict], fresh: dict | None = None) -> dict:
    """Our best session-protocol model against the oracle, and on the fresh sessions."""
    sess = {r["model"]: r for r in rows if r["protocol"] == "session"}
    ours = [r for r in sess.values() if r["kind"] == "ours"]
    if not ours:
        return {}
    best = min(ours, key=lambda r: r["mae_ft_mean"])
    out = {"best_model": best["model"], "best_session_mae_ft": best["mae_ft_mean"]}
    if "oracle" in sess:
        out["oracle_session_mae_ft"] = sess["oracle"]["mae_ft_mean"]
        if sess["oracle"]["mae_ft_mean"] > 0:  # an exact truth.csv leaves no ratio to take
            out["ratio_to_oracle"] = best["mae_ft_mean"] / sess["oracle"]["mae_ft_mean"]
    if fresh:
        by = {r["model"]: r for r in fresh["rows"]}
        own = [r for r in fresh["rows"] if r["kind"] == "ours"]
        fb = min(own, key=lambda r: r["mae_ft"]) if own else None
        if fb is not None:
            out["fresh"] = {
                "best_model": fb["model"],
                "mae_ft": fb["mae_ft"],
                "mae_ci": fb["mae_ci"],
                "ratio_to_oracle": fb["ratio_to_oracle"],
                "ratio_ci": fb["ratio_ci"],
                "nominal_speed_mae_ft": by.get("nominal_speed", {}).get("mae_ft"),
                "oracle_mae_ft": by.get("oracle", {}).get("mae_ft"),
                "n_sessions": fresh["n_sessions"],
            }
    return out


def _fmt(mean: float, std: float, n: int) -> str:
    if not np.isfinite(mean):
        return "-"
    return f"{mean:.2f} ± {std:.2f}" if n > 1 else f"{mean:.2f}"


def results_markdown(results: dict) -> str:
    """The results table as Markdown: the paper's figures beside ours, both protocols.

    Args:
        results: what :func:`reproduce` returns.
    """
    lines = [
        f"# brakedist reproduction ({results['profile']} profile)",
        "",
        f"Data: `{results['data']}` ({results['dataset']['n_sessions']} sessions). "
        f"{results['profile_note']}.",
        "",
        results["leak"],
        "",
        "Test error in ft over folds (mean ± standard deviation); per window unless noted; "
        "the paper reports test L1 per window under its protocol.",
        "",
        "| protocol | model | kind | paper (ft) | MAE (ft) | RMSE (ft) | p95 (ft) | "
        "MAE per session (ft) | folds | note |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results["rows"]:
        paper = f"{r['paper_ft']:.2f}" if r["paper_ft"] else (r["paper_note"] or "")
        n = r["n_folds"]
        lines.append(
            f"| {r['protocol']} | {r['model']} | {r['kind']} | {paper} | "
            f"{_fmt(r['mae_ft_mean'], r['mae_ft_std'], n)} | "
            f"{_fmt(r['rmse_ft_mean'], r['rmse_ft_std'], n)} | "
            f"{_fmt(r['p95_abs_err_ft_mean'], r['p95_abs_err_ft_std'], n)} | "
            f"{_fmt(r['session_mae_ft_mean'], r['session_mae_ft_std'], n)} | {n} | "
            f"{r['note']} |"
        )
    sw = results["sweep"]
    lines += [
        "",
        f"Length sweep (linear baseline): chosen length {sw['chosen_length']} on the "
        f"paper protocol, {sw['chosen_by_protocol'].get('session')} on the session "
        f"protocol (paper: {PAPER_LENGTH}).",
        "",
    ]
    h = results.get("headline") or {}
    if "ratio_to_oracle" in h:
        lines.append(
            f"Best of ours on the session protocol: {h['best_model']} at "
            f"{h['best_session_mae_ft']:.2f} ft, {h['ratio_to_oracle']:.2f}x the oracle's "
            f"{h['oracle_session_mae_ft']:.2f} ft.{_in_sample_note(h)}"
        )
    lines += _fresh_markdown(results.get("fresh"), results["rows"])
    lines += intervals_markdown(results.get("intervals"))
    lines += _robust_markdown(results.get("robustness") or [])
    t = results["timings"]
    lines += ["", f"Total time {t['total_s'] / 60:.1f} min.", ""]
    return "\n".join(lines)


def _in_sample_note(h: dict) -> str:
    """What a session-protocol figure below the oracle is: this set's own draw, not a model
    beating the floor; the fresh-session row carries the claim."""
    if h["ratio_to_oracle"] >= 1:
        return ""
    fresh = h.get("fresh") or {}
    where = (
        f" On the fresh sessions below, which carry the claim: {fresh['mae_ft']:.2f} ft, "
        f"{fresh['ratio_to_oracle']:.2f}x the oracle."
        if fresh.get("ratio_to_oracle") is not None
        else " Only fresh sessions of the car can carry a claim."
    )
    return (
        " Below the oracle, which no model beats on average: this is the set's own draw "
        f"(one data set's session folds), not a better model.{where}"
    )


def _ci(v, ci) -> str:
    if v is None:
        return "-"
    return f"{v:.2f} [{ci[0]:.2f}, {ci[1]:.2f}]"


def _fresh_markdown(fresh: dict | None, rows: list[dict]) -> list[str]:
    """The fresh-sessions table and the speed estimate's error."""
    lines = ["", "## Fresh sessions of the same car", ""]
    if not fresh:
        return lines + ["Not run: the data set was not simulated here (no simulation.json).", ""]
    lines += [
        f"Data: `{fresh['data']}` ({fresh['n_sessions']} sessions, {fresh['n_windows']} "
        f"windows of {fresh['length']} samples; seed {fresh['seed']}, car seed "
        f"{fresh['car_seed']}). {fresh['note'][0].upper() + fresh['note'][1:]}. The training "
        "data set is where choices were made; this one only reports.",
        "",
        "| model | kind | MAE (ft) [95 % CI] | ratio to oracle [95 % CI] | speed RMSE (mph) | "
        "mult-adds a window | fold models |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in sorted(fresh["rows"], key=lambda r: r["mae_ft"]):
        sp = f"{r['speed_rmse_mph']:.2f}" if r.get("speed_rmse_mph") is not None else ""
        m = r.get("macs_per_window")
        lines.append(
            f"| {r['model']} | {r['kind']} | {_ci(r['mae_ft'], r['mae_ci'])} | "
            f"{_ci(r['ratio_to_oracle'], r['ratio_ci'])} | {sp} | "
            f"{'' if m is None else (f'{m / 1e6:.1f} M' if m >= 1e5 else f'{m / 1e3:.1f} k')} | "
            f"{r.get('n_fold_models', '')} |"
        )
    sensor = speed_sensor_sentence(fresh)
    if sensor:
        lines += ["", sensor]
    lines += [
        "",
        "Speed estimate of `ordertrack` against truth.csv (RMSE over windows, mean over folds):",
        "",
    ]
    for r in rows:
        if r["model"] == "ordertrack" and r.get("speed_rmse_mph") is not None:
            lines.append(f"- {r['protocol']} protocol test windows: {r['speed_rmse_mph']:.2f} mph")
    for r in fresh["rows"]:
        if r.get("speed_rmse_mph") is not None:
            lines.append(f"- fresh sessions: {r['speed_rmse_mph']:.2f} mph")
        if r.get("speed_scale_error_pct") is not None:
            se = r.get("speed_scale_se_pct")
            stated = "" if se is None else f" (the tracker's own standard error: {se:.1f} %)"
            lines.append(
                f"  - of which a common scale error of {r['speed_scale_error_pct']:+.1f} % "
                "(over the windows on the fine speed)"
                f"{stated}; with that factor divided out, "
                f"{r['speed_rmse_rescaled_mph']:.2f} mph. The scale is pinned by the training "
                "sessions' nominal speeds (the location of their errors, whose shape is "
                "fitted: `models.ordertrack.scale`), so it carries that location's error; "
                "the distance fit is made on the same scale and absorbs it"
            )
        if r.get("vehicle_ood_share") is not None:
            refits = r.get("vehicle_refits") or 0
            lines.append(
                f"  - vehicle check: {r['vehicle_ood_share']:.0%} of the fresh windows ood "
                f"(mean over folds); {refits} of the {r.get('n_fold_models', '')} fold trackers "
                "judged out of fit for this vehicle (its windows then all on the coarse speed)"
            )
    lines.append(
        "- the nominal speed itself is uniform within +-2 mph of the truth (RMSE 1.15 mph)"
    )
    n_folds = len(fresh["folds"])
    if any(r.get("n_fold_models", n_folds) < n_folds for r in fresh["rows"]):
        lines.append(
            f"- a row scored by fewer than the {n_folds} fold models is the mean of the first "
            "ones (MiniRocket's transform is the costliest step of the fresh evaluation)"
        )
    lines.append(
        "- mult-adds: products as the registry counts them for the CNNs (no FFT); "
        "`ordertrack`'s figure includes its FFTs (n log2 n per axis)"
    )
    return lines + [""]


def _ft(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{x:.0%}"


def _robust_line(r: dict) -> str:
    """One robustness row in markdown: the quarter-second tracker, the references, and the
    tracker with context ("not fitted" where one could not be)."""
    m = r["mae_ft"]
    plain = (
        f"{_ft(m.get('ordertrack'))} | {_ft(m.get('per_window'))} | {_ft(m.get('coarse_only'))}"
        if r.get("not_fitted") is None
        else "not fitted | - | -"
    )
    c = r.get("context") or {}
    ctx = (
        f"{_ft(c.get('mae_ft'))} | {_ft(c.get('ratio_to_oracle'))} | {_ft(c.get('speed_rmse_mph'))}"
        if c.get("not_fitted") is None
        else "not fitted | - | -"
    )
    return (
        f"| {r['name']} | {'yes' if r['test_only'] else ''} | {plain} | "
        f"{m['nominal_speed']:.2f} | {m['oracle']:.2f} | {_ft(r.get('ratio_to_oracle'))} | "
        f"{_ft(r.get('ratio_to_nominal'))} | {_ft(r.get('speed_rmse_mph'))} | "
        f"{_ft(r.get('surface_accuracy'))} | {_pct(r.get('fallback_fraction'))} | "
        f"{_pct(r.get('ood_fraction'))} | {vehicle_verdict(r.get('vehicle_check'))} | {ctx} |"
    )


def _robust_markdown(robust: list[dict]) -> list[str]:
    """The robustness table: the order tracker under changed physics."""
    lines = ["## Where it breaks", ""]
    if not robust:
        return lines + ["Not run in this profile.", ""]
    n = robust[0]
    vc = n.get("vehicle_check") or {}
    threshold = "a threshold" if vc.get("threshold") is None else f"{vc['threshold']:.0%}"
    lines += [
        f"`ordertrack` trained on {n['n_train_sessions']} and tested on "
        f"{n['n_test_sessions']} simulated sessions per row (small sets: read the ratios, not "
        "the second decimal). A row marked test-only trains on the default physics. "
        "'fell back': the share of windows on the coarse band-level speed, flagged: their "
        "surface's fine speed lost to it on the training sessions, or the window is 'ood' "
        "(its template match is weaker than 95 % of the training windows' out of session, "
        "or its fine speed sits at its search's edge: tones unlike the learned ones). "
        "'coarse only': every window on the coarse speed, the best the fallback can do. "
        "'vehicle check': the test set is one vehicle's windows; where at least "
        f"{threshold} of them are ood, the tracker no longer fits the vehicle "
        "('refit': another tyre) and every window falls back to the coarse speed; "
        "'ordertrack' is with it, 'per window' without it.",
        "",
        "'with context': `ordertrack+context`, reading 1.5 s before each window (the "
        "quarter-second tracker where a window has under 0.25 s). A tracker that cannot be "
        "fitted at a row's rate says so in its cells.",
        "",
        "| perturbation | test only | ordertrack (ft) | per window (ft) | coarse only (ft) | "
        "nominal table (ft) | oracle (ft) | ratio to oracle | ratio to table | "
        "speed RMSE (mph) | surface accuracy | fell back | ood | vehicle check | "
        "with context (ft) | ratio to oracle, context | speed RMSE, context (mph) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in robust:
        lines.append(_robust_line(r))
    return lines + [""]
