"""RUN/report.html: one self-contained page (images inline, no scripts, no URLs).

:func:`collect` reads a run folder into plain data, :func:`render` turns that data and
the rendered figures into HTML text, and :func:`write_report` does both and writes the
page atomically.
"""

from __future__ import annotations

import base64
import csv
import html
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from brakedist.errors import InputError
from brakedist.io import write_text_atomic

RAW_WINDOW = 6288  # samples per raw window shown (the paper's length, 0.25 s at 25 kHz)
MPH = 0.44704  # m/s per mph

CSS = """
:root { --fg:#1d232a; --muted:#5b6570; --line:#dfe3e8; --accent:#2f5d8a; --bg:#ffffff;
        --warn:#fff4d6; --good:#e8f3ea; }
* { box-sizing: border-box; }
body { margin:0; background:#f4f6f8; color:var(--fg);
       font:15px/1.5 system-ui, -apple-system, "Segoe UI", Roboto, Helvetica, Arial, sans-serif; }
main { max-width:1100px; margin:0 auto; padding:24px 28px 60px; background:var(--bg); }
h1 { font-size:1.7em; margin:0.2em 0 0.1em; }
h2 { font-size:1.3em; margin:1.8em 0 0.4em; padding-top:0.4em; border-top:1px solid var(--line); }
h3 { font-size:1.05em; margin:1.2em 0 0.3em; }
p, li { max-width:75ch; }
.muted { color:var(--muted); }
nav { font-size:0.92em; margin:0.6em 0 1em; }
nav a { margin-right:1em; color:var(--accent); text-decoration:none; }
.banner { background:var(--warn); border-left:4px solid #e0a800; padding:8px 12px; margin:12px 0; }
.leak { background:#fdecec; border-left:4px solid #c44e52; padding:8px 12px; margin:10px 0; }
.headline { background:var(--good); border-left:4px solid #55a868; padding:8px 12px;
            margin:12px 0; }
figure { margin:14px 0 22px; }
figure img { display:block; max-width:100%; height:auto; margin:0 auto; }
figcaption { font-size:0.9em; color:var(--muted); margin-top:6px; max-width:90ch; }
.tablewrap { overflow-x:auto; }
table { border-collapse:collapse; font-size:0.86em; margin:8px 0; }
table#results-table { width:100%; }
th, td { padding:4px 8px; border-bottom:1px solid var(--line); text-align:right;
         white-space:nowrap; vertical-align:top; }
th { background:#eef1f4; position:sticky; top:0; }
td.l, th.l { text-align:left; }
td.note { white-space:normal; min-width:14ch; color:var(--muted); font-size:0.9em;
          text-align:left; }
td.paper { white-space:normal; max-width:16ch; }
tr.group td { background:#f7f8fa; font-weight:600; text-align:left; }
tr.kind-reference td { color:#44505c; font-style:italic; }
tr.kind-ours td.model { font-weight:600; }
tr.best td { background:var(--good); }
.pm { color:var(--muted); font-size:0.9em; }
details { margin:8px 0; }
summary { cursor:pointer; color:var(--accent); }
pre { background:#f6f8fa; padding:10px; overflow-x:auto; font-size:0.82em; max-height:420px; }
code { font-size:0.92em; }
"""


@dataclass
class RunData:
    """Everything the page shows, read from one run folder.

    Attributes:
        run_dir: the run folder.
        results: results.json.
        curves: ``{model: {protocol: {"epoch", "train_l1", "val_l1"}}}`` (first fold).
        predictions: ``{model: {protocol: {column: array}}}`` over all folds.
        windows: raw windows for the data section (see ``figures.raw_windows_figure``).
        oracle: ``{"label_ft", "expected_ft", "surface"}`` when truth.csv exists.
        data_note: why the data section is missing, if it is.
    """

    run_dir: Path
    results: dict
    curves: dict = field(default_factory=dict)
    predictions: dict = field(default_factory=dict)
    windows: list = field(default_factory=list)
    oracle: dict | None = None
    data_note: str = ""


# ---- reading a run ------------------------------------------------------------------


def read_results(run_dir: str | Path) -> dict:
    """RUN/results.json, or an InputError that says what is wrong.

    Args:
        run_dir: the run folder.
    """
    path = Path(run_dir) / "results.json"
    if not Path(run_dir).is_dir():
        raise InputError("not a run folder (no such directory)", run_dir)
    if not path.is_file():
        raise InputError(
            "not a run folder: no results.json (run `brakedist reproduce` first)", run_dir
        )
    try:
        results = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise InputError(f"unreadable results.json ({err})", path) from None
    if not isinstance(results, dict) or not isinstance(results.get("rows"), list):
        raise InputError("results.json has no 'rows' list", path)
    return results


def _read_csv(path: Path) -> dict[str, list[str]]:
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        cols: dict[str, list[str]] = {k: [] for k in reader.fieldnames or []}
        for row in reader:
            for k in cols:
                cols[k].append(row[k])
    return cols


def _folds(protocol_dir: Path) -> list[Path]:
    folds = [p for p in protocol_dir.glob("fold*") if p.is_dir() and p.name[4:].isdigit()]
    return sorted(folds, key=lambda p: int(p.name[4:]))


def _speed_class(mph: str) -> str:
    try:
        return str(int(round(float(mph))))
    except ValueError:
        return mph


def read_runs(run_dir: Path) -> tuple[dict, dict]:
    """Learning curves (first fold) and predictions (all folds) of every trained model.

    Args:
        run_dir: the run folder (reads ``runs/<model>/<protocol>/fold<k>/``).

    Returns:
        ``(curves, predictions)`` as described in :class:`RunData`.
    """
    curves: dict[str, dict] = {}
    preds: dict[str, dict] = {}
    runs = run_dir / "runs"
    if not runs.is_dir():
        return curves, preds
    for model_dir in sorted(p for p in runs.iterdir() if p.is_dir()):
        for proto_dir in sorted(p for p in model_dir.iterdir() if p.is_dir()):
            folds = _folds(proto_dir)
            if not folds:
                continue
            c = folds[0] / "curves.csv"
            if c.is_file():
                t = _read_csv(c)
                if t.get("epoch"):
                    curves.setdefault(model_dir.name, {})[proto_dir.name] = {
                        "epoch": [int(float(x)) for x in t["epoch"]],
                        "train_l1": [float(x) for x in t["train_l1"]],
                        "val_l1": [float(x) for x in t["val_l1"]],
                    }
            parts = [
                _read_csv(f / "predictions.csv") for f in folds if (f / "predictions.csv").is_file()
            ]
            parts = [p for p in parts if p.get("label_ft")]
            if parts:
                preds.setdefault(model_dir.name, {})[proto_dir.name] = {
                    "label_ft": np.array([float(x) for p in parts for x in p["label_ft"]]),
                    "prediction_ft": np.array(
                        [float(x) for p in parts for x in p["prediction_ft"]]
                    ),
                    "surface": np.array([x for p in parts for x in p["surface"]]),
                    "speed_class": np.array(
                        [_speed_class(x) for p in parts for x in p["speed_mph"]]
                    ),
                    "file": np.array([x for p in parts for x in p["file"]]),
                }
    return curves, preds


def tones_hz(speed_mps: float, surface: str) -> dict[str, float]:
    """The speed-dependent tones of the simulator's physics, for marking spectra.

    Args:
        speed_mps: the session's exact (or nominal) speed, m/s.
        surface: its surface (tining only on concrete).

    Returns:
        ``{label: Hz}``: wheel rate, tread-pitch tone and, on concrete, the tining tone.
    """
    from brakedist.sim.params import SimParams

    p = SimParams()
    wheel = speed_mps / (2 * math.pi * p.tire.rolling_radius_m)
    out = {"wheel": wheel, "tread pitch": p.tire.pitches * wheel}
    road = getattr(p, "road", {}) or {}
    conc = road.get("concrete") if isinstance(road, dict) else None
    if surface == "concrete" and conc is not None and conc.tining_spacing_m > 0:
        out["tining"] = speed_mps / conc.tining_spacing_m
    return out


def _resolve_data(results: dict, run_dir: Path) -> Path | None:
    data = results.get("data")
    if not data:
        return None
    p = Path(data)
    for cand in (p, run_dir / p, run_dir / "data"):
        if (cand / "data_entry.csv").is_file() or (cand.is_file() and cand.suffix == ".zip"):
            return cand
    return None


def read_data(results: dict, run_dir: Path) -> tuple[list, dict | None, str]:
    """Raw windows (one per surface and speed class) and label-vs-oracle data.

    Args:
        results: results.json.
        run_dir: the run folder (a relative data path is tried from here too).

    Returns:
        ``(windows, oracle, note)``; ``note`` says why nothing was read, if so.
    """
    path = _resolve_data(results, run_dir)
    if path is None:
        return [], None, f"data set not found at {results.get('data')!r}; data figures left out"
    from brakedist.data.layout import load_dataset

    try:
        ds = load_dataset(path)
    except InputError as err:
        return [], None, f"data set could not be read ({err}); data figures left out"
    windows = []
    seen: set[tuple[str, str]] = set()
    for i, e in enumerate(ds.entries):
        key = (e.surface, _speed_class(str(e.speed_mph)))
        if key in seen:
            continue
        seen.add(key)
        valid = ds.valid(i)
        n = min(RAW_WINDOW, len(valid))
        start = (len(valid) - n) // 2  # the middle of the constant-speed span
        truth = (ds.truth or {}).get(e.file)
        v = truth.speed_mps if truth is not None else e.speed_mph * MPH
        windows.append(
            {
                "surface": e.surface,
                "speed_class": key[1],
                "file": e.file,
                "signal": np.asarray(valid[start : start + n], dtype=np.float32),
                "fs": float(ds.sample_rate),
                "speed_mps": float(v),
                "exact_speed": truth is not None,
                "tones": tones_hz(float(v), e.surface),
            }
        )
    oracle = None
    if ds.truth:
        rows = [(e, ds.truth[e.file]) for e in ds.entries if e.file in ds.truth]
        oracle = {
            "label_ft": [e.label_ft for e, _ in rows],
            "expected_ft": [t.expected_distance_ft for _, t in rows],
            "surface": [e.surface for e, _ in rows],
        }
    return windows, oracle, ""


def collect(run_dir: str | Path) -> RunData:
    """Read everything the page shows from a run folder.

    Args:
        run_dir: the run folder written by ``brakedist reproduce``.

    Raises:
        InputError: no results.json, or an unreadable one.
    """
    run_dir = Path(run_dir)
    results = read_results(run_dir)
    curves, preds = read_runs(run_dir)
    windows, oracle, note = read_data(results, run_dir)
    return RunData(run_dir, results, curves, preds, windows, oracle, note)


# ---- choosing what to plot ----------------------------------------------------------


def best_ours(results: dict, with_runs: dict | None = None) -> str | None:
    """Our best model under the session protocol (one with predictions, if given).

    Args:
        results: results.json.
        with_runs: only consider models that are keys of this dict.
    """
    rows = [
        r
        for r in results["rows"]
        if r.get("protocol") == "session"
        and r.get("kind") == "ours"
        and _finite(r.get("mae_ft_mean"))
        and (with_runs is None or r["model"] in with_runs)
    ]
    if not rows:
        return None
    return min(rows, key=lambda r: r["mae_ft_mean"])["model"]


def error_models(results: dict, predictions: dict) -> list[str]:
    """Models for the error-per-group figure: our best and the paper's models.

    Args:
        results: results.json.
        predictions: what :func:`read_runs` returns.
    """
    names = []
    best = best_ours(results, predictions)
    if best:
        names.append(best)
    for r in results["rows"]:
        if r.get("kind") == "paper" and r["model"] in predictions and r["model"] not in names:
            names.append(r["model"])
    return names or list(predictions)[:3]


# ---- HTML pieces --------------------------------------------------------------------


def _finite(x: Any) -> bool:
    return isinstance(x, int | float) and math.isfinite(x)


def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _pm(mean: Any, std: Any, n: int) -> str:
    if not _finite(mean):
        return "–"
    if n > 1 and _finite(std):
        return f'{mean:.2f} <span class="pm">± {std:.2f}</span>'
    return f"{mean:.2f}"


def _img(png: bytes, alt: str) -> str:
    b64 = base64.b64encode(png).decode("ascii")
    return f'<img src="data:image/png;base64,{b64}" alt="{_e(alt)}">'


def _figure(name: str, png: bytes | None, caption: str) -> str:
    if png is None:
        return f'<p class="muted" data-figure="{_e(name)}">{_e(caption)}</p>'
    return (
        f'<figure id="fig-{_e(name)}" data-figure="{_e(name)}">{_img(png, caption)}'
        f"<figcaption>{caption}</figcaption></figure>"
    )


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
    )


def robustness_table(results: dict) -> str:
    """The order tracker under changed physics, beside its nominal table and oracle.

    Args:
        results: results.json.
    """
    rows = results.get("robustness") or []
    if not rows:
        return '<p class="muted" id="robustness-missing">Not run in this profile.</p>'
    body = []
    for r in rows:
        m = r["mae_ft"]
        sp = r.get("speed_rmse_mph")
        body.append(
            f'<tr data-row="{_e(r["name"])}"><td class="l">{_e(r["name"])}</td>'
            f"<td>{'yes' if r['test_only'] else ''}</td><td>{m['ordertrack']:.2f}</td>"
            f"<td>{m['nominal_speed']:.2f}</td><td>{m['oracle']:.2f}</td>"
            f"<td>{r['ratio_to_oracle']:.2f}</td><td>{r['ratio_to_nominal']:.2f}</td>"
            f"<td>{'–' if sp is None else f'{sp:.2f}'}</td>"
            f"<td>{r.get('fallback_fraction', 0):.0%}</td></tr>"
        )
    n = rows[0]
    return (
        f"<p>Each row simulates {_e(n['n_train_sessions'])} training and "
        f"{_e(n['n_test_sessions'])} test sessions under changed physics (test-only rows train "
        "on the default). Where a cue is gone the tracker must not fall below the nominal-speed "
        "table: a ratio to the table above 1 is a failure, shown as it is. ‘fell back’: the "
        "share of windows on the coarse band-level speed, flagged.</p>"
        '<div class="tablewrap"><table id="robustness-table"><thead><tr>'
        '<th class="l">perturbation</th><th>test only</th><th>ordertrack (ft)</th>'
        "<th>nominal table (ft)</th><th>oracle (ft)</th><th>ratio to oracle</th>"
        "<th>ratio to table</th><th>speed RMSE (mph)</th><th>fell back</th></tr></thead>"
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


def _kv_table(pairs: list[tuple[str, Any]], table_id: str) -> str:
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
    return _kv_table(pairs, "dataset-summary")


def _json_details(title: str, obj: Any) -> str:
    text = json.dumps(obj, indent=2, default=str)
    return f"<details><summary>{_e(title)}</summary><pre>{_e(text)}</pre></details>"


def render(data: RunData, figures: dict[str, bytes | None], seconds: float = 0.0) -> str:
    """The whole page as HTML text.

    Args:
        data: what :func:`collect` read.
        figures: PNG bytes per figure name (None: left out).
        seconds: how long the report took (shown in the footer).
    """
    res = data.results
    profile = res.get("profile", "?")
    head = res.get("headline") or {}
    sweep = res.get("sweep") or {}
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        '<link rel="icon" href="data:,">',  # no favicon request (offline, no console error)
        f"<title>brakedist report: {_e(profile)} profile</title>",
        f"<style>{CSS}</style></head><body><main>",
        "<h1>Emergency-braking distance: reproduction report</h1>",
        f'<p class="muted">Profile <b>{_e(profile)}</b>, seed {_e(res.get("seed", "?"))}, '
        f"{_e(res.get('dataset', {}).get('n_sessions', '?'))} sessions, run folder "
        f"<code>{_e(data.run_dir)}</code>. Reproducing Zhang &amp; Pourkand, "
        "“Emergency-braking Distance Prediction using Deep Learning”.</p>",
        '<nav><a href="#results">Results</a><a href="#sweep">Length sweep</a>'
        '<a href="#curves">Learning curves</a><a href="#predictions">Predicted vs measured</a>'
        '<a href="#errors">Errors by group</a><a href="#data">Data</a>'
        '<a href="#provenance">Provenance</a></nav>',
    ]
    if res.get("profile_note"):
        parts.append(f'<div class="banner">{_e(res["profile_note"])}.</div>')
    if head.get("best_model"):
        line = (
            f"Our best model under the session protocol: <b>{_e(head['best_model'])}</b>, "
            f"MAE {head['best_session_mae_ft']:.2f} ft"
        )
        if _finite(head.get("oracle_session_mae_ft")):
            line += (
                "; the oracle (exact speed and surface) reaches"
                f" {head['oracle_session_mae_ft']:.2f} ft"
                f" (ratio {head.get('ratio_to_oracle', float('nan')):.1f})"
            )
        parts.append(f'<div class="headline">{line}.</div>')

    parts += [
        '<h2 id="results">Results</h2>',
        '<p class="leak" id="leak"><b>The paper’s protocol leaks.</b> '
        f"{_e(res.get('leak', ''))}</p>",
        paper_comparison(res),
        '<p class="muted">Test error in ft on the same test sessions, mean ± standard deviation'
        " over folds, per window unless noted. “paper (ft)” is the paper’s own test L1"
        " (its protocol).</p>",
        results_table(res),
        '<h2 id="fresh">Fresh sessions of the same car</h2>',
        fresh_table(res),
        '<h2 id="robustness">Where it breaks</h2>',
        robustness_table(res),
    ]

    chosen = sweep.get("chosen_length")
    parts += [
        '<h2 id="sweep">Window-length sweep</h2>',
        f"<p>The linear baseline trained at {len(sweep.get('lengths', []))} window lengths;"
        " the length with the lowest validation MAE on the paper protocol is"
        f" <b>{_e(chosen)}</b> samples"
        f" (the paper chose {_e((res.get('paper') or {}).get('chosen_length', 6288))})."
        " The model rows keep the paper's inputs (6288 samples in 1D, 10,000 in 2D) so"
        " they stay comparable with its figures.</p>",
        _figure(
            "sweep",
            figures.get("sweep"),
            "Validation (solid) and test (dotted) MAE against window length for both protocols;"
            " stars mark the chosen length, the dashed line the paper’s 6288.",
        ),
        '<h2 id="curves">Learning curves</h2>',
        _figure(
            "curves",
            figures.get("curves"),
            "Train (solid) and validation (dashed) L1 per epoch, first fold of each protocol,"
            " per model.",
        ),
        '<h2 id="predictions">Predicted against measured distance</h2>',
        _figure(
            "pred_vs_measured",
            figures.get("pred_vs_measured"),
            "Every test window of every fold, coloured by surface; on the black identity line a"
            " prediction is exact. Labels are whole feet, hence the columns.",
        ),
        '<h2 id="errors">Absolute error per speed class and surface</h2>',
        _figure(
            "error_by_group",
            figures.get("error_by_group"),
            "Mean absolute error of test windows per surface and nominal speed class, for our"
            " best model and the paper’s models, per protocol.",
        ),
        '<h2 id="data">The data</h2>',
    ]
    if data.data_note:
        parts.append(f'<p class="banner">{_e(data.data_note)}</p>')
    else:
        speeds = ", ".join(
            f"{w['surface']} {w['speed_class']} mph: {w['speed_mps']:.2f} m/s"
            + ("" if w["exact_speed"] else " (nominal)")
            for w in data.windows
        )
        parts += [
            f"<p>One window of {RAW_WINDOW} samples from the middle of the constant-speed span of"
            " the first session of each surface and speed class. Speeds used for the tones:"
            f" {_e(speeds)}.</p>",
            _figure(
                "raw_windows", figures.get("raw_windows"), "Raw acceleration, three axes, in mg."
            ),
            _figure(
                "spectra",
                figures.get("spectra"),
                "Welch spectra of the same windows. Marked: the wheel rate v/(2πr), the"
                " tread-pitch tone (pitches × wheel rate) and, on concrete, the tining tone"
                " v/12.7 mm, each from the session’s speed.",
            ),
        ]
        if data.oracle is not None:
            parts.append(
                _figure(
                    "label_vs_oracle",
                    figures.get("label_vs_oracle"),
                    "Simulated data: each session’s label against the braking distance expected"
                    " at its exact speed and surface. The scatter is what no model can remove.",
                )
            )

    timings = res.get("timings") or {}
    tpairs = [(k.removesuffix("_s"), f"{v:.1f} s") for k, v in timings.items() if _finite(v)]
    parts += [
        '<h2 id="provenance">Provenance</h2>',
        "<h3>Data set</h3>",
        dataset_table(res.get("dataset") or {}),
        _json_details("full data set summary (JSON)", res.get("dataset") or {}),
        "<h3>Run</h3>",
        _kv_table(
            [
                ("profile", profile),
                ("seed", res.get("seed", "?")),
                ("data", res.get("data", "?")),
                (
                    "time taken",
                    f"{timings['total_s']:.1f} s" if _finite(timings.get("total_s")) else "?",
                ),
            ],
            "run-summary",
        ),
        _json_details("profile and config (JSON)", res.get("config") or {}),
        "<h3>Versions</h3>",
        _kv_table(list((res.get("versions") or {}).items()), "versions"),
        "<h3>Timings</h3>",
        _kv_table(tpairs, "timings"),
        f'<p class="muted">Report written {time.strftime("%Y-%m-%d %H:%M:%S")} in {seconds:.1f} s'
        " by <code>brakedist</code>; the page is self-contained and opens offline.</p>",
        "</main></body></html>",
    ]
    return "\n".join(p for p in parts if p)


# ---- the figures and the file -------------------------------------------------------


def render_figures(data: RunData) -> dict[str, bytes | None]:
    """Render every figure of the page to PNG bytes.

    Args:
        data: what :func:`collect` read.

    Returns:
        PNG bytes per figure name; None where the run has nothing to show.
    """
    from brakedist.report import figures as F

    def png(fig) -> bytes:
        return F.to_png(fig)

    res = data.results
    out: dict[str, bytes | None] = {
        "sweep": png(F.sweep_figure(res["sweep"])) if res.get("sweep") else None,
        "curves": png(F.learning_curves_figure(data.curves)) if data.curves else None,
        "pred_vs_measured": png(F.predicted_vs_measured_figure(data.predictions))
        if data.predictions
        else None,
    }
    sel = {m: data.predictions[m] for m in error_models(res, data.predictions)}
    out["error_by_group"] = png(F.error_by_group_figure(sel)) if sel else None
    out["raw_windows"] = png(F.raw_windows_figure(data.windows)) if data.windows else None
    out["spectra"] = png(F.spectra_figure(data.windows)) if data.windows else None
    if data.oracle is not None:
        o = data.oracle
        out["label_vs_oracle"] = png(
            F.label_vs_oracle_figure(o["label_ft"], o["expected_ft"], o["surface"])
        )
    return out


def write_report(run_dir: str | Path, out: str | Path | None = None) -> Path:
    """Write the self-contained report page of a run.

    Args:
        run_dir: the run folder written by ``brakedist reproduce``.
        out: the HTML file; None means ``RUN/report.html``.

    Returns:
        The path written.

    Raises:
        InputError: ``run_dir`` has no readable results.json.
    """
    t0 = time.time()
    data = collect(run_dir)
    figs = render_figures(data)
    path = Path(out) if out is not None else Path(run_dir) / "report.html"
    write_text_atomic(path, render(data, figs, seconds=time.time() - t0))
    return path
