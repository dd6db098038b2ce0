"""The page's tables, as HTML text: results, fresh sessions, robustness, paper, data set.

Pure functions of ``results.json`` (a dict), each returning markup that
:mod:`brakedist.report.render` places in the page template unescaped; every value from the
run is escaped here.
"""

from __future__ import annotations

import html
import json
from typing import Any

from brakedist.report.collect import best_ours
from brakedist.report.collect import is_number as _finite
from brakedist.report.sentences import speed_sensor_sentence, vehicle_verdict


def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _pm(mean: Any, std: Any, n: int) -> str:
    if not _finite(mean):
        return "–"
    if n > 1 and _finite(std):
        return f'{mean:.2f} <span class="pm">± {std:.2f}</span>'
    return f"{mean:.2f}"


RESULT_COLUMNS = (
    ("l", "model"),
    ("l", "kind"),
    ("", "paper (ft)"),
    ("", "MAE (ft)"),
    ("", "RMSE (ft)"),
    ("", "p95 |err| (ft)"),
    ("", "MAE per session (ft)"),
    ("", "folds"),
    ("l", "note"),
)


def results_table(results: dict) -> str:
    """The results table: one ``<tr data-model data-protocol>`` per results.json row.

    Args:
        results: results.json.
    """
    best = best_ours(results)
    head = "".join(f'<th class="{c}">{_e(t)}</th>' for c, t in RESULT_COLUMNS)
    body = []
    for protocol in dict.fromkeys(r["protocol"] for r in results["rows"]):
        label = "paper protocol (leaky)" if protocol == "paper" else f"{protocol} protocol"
        if protocol == "session":
            label += " (honest: whole sessions held out)"
        body.append(f'<tr class="group"><td colspan="{len(RESULT_COLUMNS)}">{_e(label)}</td></tr>')
        for r in (r for r in results["rows"] if r["protocol"] == protocol):
            n = int(r.get("n_folds") or 0)
            if _finite(r.get("paper_ft")):
                paper = f"{r['paper_ft']:.2f}"
            else:
                paper = f'<span class="muted">{_e(r.get("paper_note") or "")}</span>'
            cls = [f"kind-{r.get('kind', '')}"]
            if protocol == "session" and r["model"] == best:
                cls.append("best")
            cells = [
                f'<td class="l model">{_e(r["model"])}</td>',
                f'<td class="l">{_e(r.get("kind", ""))}</td>',
                f'<td class="paper">{paper}</td>',
                f"<td>{_pm(r.get('mae_ft_mean'), r.get('mae_ft_std'), n)}</td>",
                f"<td>{_pm(r.get('rmse_ft_mean'), r.get('rmse_ft_std'), n)}</td>",
                f"<td>{_pm(r.get('p95_abs_err_ft_mean'), r.get('p95_abs_err_ft_std'), n)}</td>",
                f"<td>{_pm(r.get('session_mae_ft_mean'), r.get('session_mae_ft_std'), n)}</td>",
                f"<td>{n}</td>",
                f'<td class="note">{_e(r.get("note") or "")}</td>',
            ]
            body.append(
                f'<tr class="{" ".join(cls)}" data-model="{_e(r["model"])}" '
                f'data-protocol="{_e(protocol)}" data-kind="{_e(r.get("kind", ""))}">'
                + "".join(cells)
                + "</tr>"
            )
    return (
        '<div class="tablewrap"><table id="results-table">'
        f"<thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table></div>"
    )


def _macs(m: Any) -> str:
    if m is None:
        return ""
    return f"{m / 1e6:.1f} M" if m >= 1e5 else f"{m / 1e3:.1f} k"


def _ci_cell(v: Any, ci: Any) -> str:
    if not _finite(v):
        return "<td>–</td>"
    return f'<td>{v:.2f} <span class="muted">[{ci[0]:.2f}, {ci[1]:.2f}]</span></td>'


def fresh_table(results: dict) -> str:
    """Fresh sessions of the same car: every fold model on data no choice was made on.

    Args:
        results: results.json.
    """
    fresh = results.get("fresh")
    if not fresh:
        return '<p class="muted" id="fresh-missing">No fresh-set evaluation in this run.</p>'
    sensor = speed_sensor_sentence(fresh)
    body = []
    for r in sorted(fresh["rows"], key=lambda r: r["mae_ft"]):
        m = r.get("macs_per_window")
        sp = r.get("speed_rmse_mph")
        body.append(
            f'<tr class="kind-{_e(r["kind"])}" data-model="{_e(r["model"])}" '
            'data-protocol="fresh">'
            f'<td class="l model">{_e(r["model"])}</td><td class="l">{_e(r["kind"])}</td>'
            + _ci_cell(r["mae_ft"], r["mae_ci"])
            + _ci_cell(r.get("ratio_to_oracle"), r.get("ratio_ci"))
            + f"<td>{'' if sp is None else f'{sp:.2f}'}</td>"
            + f"<td>{_macs(m)}</td></tr>"
        )
    return (
        f"<p>{_e(fresh['n_sessions'])} fresh sessions ({_e(fresh['n_windows'])} windows; seed "
        f"{_e(fresh['seed'])}, car seed {_e(fresh['car_seed'])}): {_e(fresh['note'])}. The "
        "training data set is where choices were made; this one only reports.</p>"
        '<div class="tablewrap"><table id="fresh-table"><thead><tr>'
        '<th class="l">model</th><th class="l">kind</th><th>MAE (ft) [95 % CI]</th>'
        "<th>ratio to oracle [95 % CI]</th><th>speed RMSE (mph)</th>"
        "<th>mult-adds a window</th></tr></thead>"
        f"<tbody>{''.join(body)}</tbody></table></div>"
        + (f'<p id="speed-sensor">{_e(sensor)}</p>' if sensor else "")
    )


def _f2(x) -> str:
    return "–" if x is None else f"{x:.2f}"


def _robust_tr(r: dict) -> str:
    """One robustness row: the quarter-second tracker, the references, the one with context."""
    m, c = r["mae_ft"], r.get("context") or {}
    nf = '<td colspan="3">not fitted</td>'
    plain = (
        f"<td>{_f2(m.get('ordertrack'))}</td><td>{_f2(m.get('per_window'))}</td>"
        f"<td>{_f2(m.get('coarse_only'))}</td>"
        if r.get("not_fitted") is None
        else nf
    )
    ctx = (
        f"<td>{_f2(c.get('mae_ft'))}</td><td>{_f2(c.get('ratio_to_oracle'))}</td>"
        f"<td>{_f2(c.get('speed_rmse_mph'))}</td>"
        if c.get("not_fitted") is None
        else nf
    )
    pct = lambda x: "–" if x is None else format(x, ".0%")  # noqa: E731
    return (
        f'<tr data-row="{_e(r["name"])}"><td class="l">{_e(r["name"])}</td>'
        f"<td>{'yes' if r['test_only'] else ''}</td>{plain}"
        f"<td>{m['nominal_speed']:.2f}</td><td>{m['oracle']:.2f}</td>"
        f"<td>{_f2(r.get('ratio_to_oracle'))}</td><td>{_f2(r.get('ratio_to_nominal'))}</td>"
        f"<td>{_f2(r.get('speed_rmse_mph'))}</td><td>{pct(r.get('fallback_fraction'))}</td>"
        f"<td>{pct(r.get('ood_fraction'))}</td><td>{vehicle_verdict(r.get('vehicle_check'))}</td>"
        f"{ctx}</tr>"
    )


def robustness_table(results: dict) -> str:
    """The order tracker under changed physics, beside its nominal table and oracle.

    Args:
        results: results.json.
    """
    rows = results.get("robustness") or []
    if not rows:
        return '<p class="muted" id="robustness-missing">Not run in this profile.</p>'
    body = [_robust_tr(r) for r in rows]
    n = rows[0]
    return (
        f"<p>Each row simulates {_e(n['n_train_sessions'])} training and "
        f"{_e(n['n_test_sessions'])} test sessions under changed physics (test-only rows train "
        "on the default). Where a cue is gone the tracker must not fall below the nominal-speed "
        "table: a ratio to the table above 1 is a failure, shown as it is. ‘fell back’: the "
        "share of windows on the coarse band-level speed, flagged; ‘ood’: those flagged because "
        "their tones are unlike the learned ones (another tyre, say); ‘coarse only’: every "
        "window on the coarse speed, the best the fallback can do; ‘vehicle check’: where "
        "enough of the vehicle's windows are ood, the tracker no longer fits it (‘refit’: "
        "another tyre) and every window falls back; ‘ordertrack’ is with the check, ‘per "
        "window’ without it; ‘with context’: ordertrack+context, reading 1.5 s before each "
        "window.</p>"
        '<div class="tablewrap"><table id="robustness-table"><thead><tr>'
        '<th class="l">perturbation</th><th>test only</th><th>ordertrack (ft)</th>'
        "<th>per window (ft)</th><th>coarse only (ft)</th>"
        "<th>nominal table (ft)</th><th>oracle (ft)</th><th>ratio to oracle</th>"
        "<th>ratio to table</th><th>speed RMSE (mph)</th><th>fell back</th><th>ood</th>"
        "<th>vehicle check</th><th>with context (ft)</th><th>ratio to oracle, context</th>"
        "<th>speed RMSE, context (mph)</th></tr></thead>"
        f"<tbody>{''.join(body)}</tbody></table></div>"
    )


def paper_comparison(results: dict) -> str:
    """The paper's figures beside ours, model by model.

    Args:
        results: results.json.
    """
    paper = results.get("paper") or {}
    by = {(r["model"], r["protocol"]): r for r in results["rows"]}
    lines = []
    for model, fig in (
        ("resnet1d", paper.get("resnet1d_ft")),
        ("resnet2d", paper.get("resnet2d_ft")),
        ("linear", paper.get("linear")),
    ):
        if not any(m == model for m, _ in by):
            continue
        theirs = f"{fig:.2f}" if _finite(fig) else _e(fig or "–")
        cells = [f'<td class="l">{_e(model)}</td>', f"<td>{theirs}</td>"]
        for protocol in ("paper", "session"):
            r = by.get((model, protocol))
            cells.append(
                f"<td>{_pm(r['mae_ft_mean'], r['mae_ft_std'], int(r.get('n_folds') or 0))}</td>"
                if r
                else "<td>–</td>"
            )
        lines.append(f"<tr>{''.join(cells)}</tr>")
    if not lines:
        return ""
    return (
        '<div class="tablewrap"><table id="paper-comparison"><thead><tr><th class="l">model</th>'
        "<th>paper, test L1 (ft)</th><th>ours, paper protocol (ft)</th>"
        "<th>ours, session protocol (ft)</th></tr></thead>"
        f"<tbody>{''.join(lines)}</tbody></table></div>"
    )


def kv_table(pairs: list[tuple[str, Any]], table_id: str) -> str:
    rows = "".join(
        f'<tr><td class="l">{_e(k)}</td><td class="l">{_e(v)}</td></tr>' for k, v in pairs
    )
    return f'<div class="tablewrap"><table id="{table_id}"><tbody>{rows}</tbody></table></div>'


def _fmt_range(d: Any, unit: str = "") -> str:
    if isinstance(d, dict) and {"min", "mean", "max"} <= set(d):
        return f"{d['min']:.3g} / {d['mean']:.3g} / {d['max']:.3g}{unit} (min / mean / max)"
    return str(d)


def dataset_table(summary: dict) -> str:
    """The data set summary as a small two-column table.

    Args:
        summary: results.json ``dataset`` (``Dataset.summary()``).
    """
    pairs: list[tuple[str, Any]] = []
    for key, label in (
        ("root", "data set"),
        ("n_sessions", "sessions"),
        ("sample_rate_hz", "sample rate (Hz)"),
    ):
        if key in summary:
            pairs.append((label, summary[key]))
    for key, label in (
        ("sessions_per_surface", "sessions per surface"),
        ("sessions_per_speed_mph", "sessions per speed (mph)"),
        ("sessions_per_surface_speed", "sessions per surface / speed"),
    ):
        if isinstance(summary.get(key), dict):
            pairs.append((label, ", ".join(f"{k}: {v}" for k, v in summary[key].items())))
    for key, label, unit in (
        ("duration_s", "session duration", " s"),
        ("valid_span_s", "constant-speed span", " s"),
        ("label_ft", "label", " ft"),
    ):
        if key in summary:
            pairs.append((label, _fmt_range(summary[key], unit)))
    return kv_table(pairs, "dataset-summary")


def json_details(title: str, obj: Any) -> str:
    text = json.dumps(obj, indent=2, default=str)
    return f"<details><summary>{_e(title)}</summary><pre>{_e(text)}</pre></details>"


def _pct(v: Any) -> str:
    return "–" if not _finite(v) else f"{100 * v:.1f}"


def intervals_table(results: dict) -> str:
    """Calibrated intervals on the fresh sessions: coverage beside what sampling allows.

    Args:
        results: results.json.
    """
    sec = results.get("intervals")
    if not sec or not sec.get("rows"):
        return '<p class="muted" id="intervals-missing">No intervals stage in this run.</p>'
    body = []
    for r in sec["rows"]:
        nominal = int(r["level"]) / 100
        ok = _finite(r.get("coverage")) and abs(r["coverage"] - nominal) <= 0.05
        exp = r.get("expected_coverage")
        exp_cell = "–" if not _finite(exp) else f"{_pct(exp)} ± {100 * r['expected_sd']:.1f}"
        cov = (
            "–"
            if not _finite(r.get("coverage"))
            else f'{_pct(r["coverage"])} <span class="muted">[{_pct(r["coverage_min"])}, '
            f"{_pct(r['coverage_max'])}]</span>"
        )
        q, w = r.get("half_width_ft"), r.get("mean_width_ft")
        body.append(
            f'<tr class="kind-{_e(r["kind"])}{" best" if ok else ""}" '
            f'data-interval-model="{_e(r["model"])}" data-surface="{_e(r["surface"])}" '
            f'data-level="{_e(r["level"])}">'
            f'<td class="l model">{_e(r["model"])}</td><td class="l">{_e(r["surface"])}</td>'
            f"<td>{_e(r['level'])} %</td>"
            f"<td>{_e(r['n_calibration_sessions'])} / {_e(r['n_fresh_sessions'])}</td>"
            f"<td>{'–' if not _finite(q) else f'{q:.2f}'}</td><td>{cov}</td><td>{exp_cell}</td>"
            f"<td>{_pct(r.get('upper_coverage'))}</td><td>{_pct(r.get('cvplus_coverage'))}</td>"
            f"<td>{'–' if not _finite(w) else f'{w:.2f}'}</td></tr>"
        )
    return (
        f"<p>{_e(sec['note'][0].upper() + sec['note'][1:])}. Fresh sessions: "
        f"{_e(sec['n_fresh_sessions'])}; fold models: {_e(len(sec['folds']))}. ‘expected’: "
        "the mean and standard deviation of realised coverage from sampling alone "
        "(calibration sessions Beta, fresh sessions binomial, one outcome per session), so a "
        "coverage within about one such deviation of nominal is what a correct calibration "
        "gives; shaded: within ±5 points of nominal. ‘upper bound covers’: the share of "
        "windows whose measured distance is at most the upper bound, <b>the bound a planner "
        "uses</b>. ‘–’: withheld (too few calibration sessions for the level).</p>"
        '<div class="tablewrap"><table id="intervals-table"><thead><tr>'
        '<th class="l">model</th><th class="l">surface</th><th>level</th>'
        "<th>calibration / fresh sessions</th><th>half-width (ft)</th>"
        "<th>coverage % [min, max over fold models]</th><th>expected %</th>"
        "<th>upper bound covers %</th><th>CV+ coverage %</th><th>mean width (ft)</th>"
        f"</tr></thead><tbody>{''.join(body)}</tbody></table></div>"
    )
