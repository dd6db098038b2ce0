"""The report page of one trained run (``brakedist report RUN`` on a ``train`` folder).

Any model's run, network or tracker: the run's settings, its test metrics beside the
reference rows on the same windows, every ``evaluate --data`` scored since (``external/``),
the predicted-against-measured scatter and, for a tracker, the speed it read off each
window against the session's nominal speed. One self-contained HTML file.
"""

from __future__ import annotations

import base64
import csv
import json
import math
import time
from pathlib import Path
from typing import Any

import jinja2
import numpy as np
from markupsafe import Markup, escape

from brakedist.errors import InputError
from brakedist.io import write_text_atomic
from brakedist.report.figures import (
    empty_panel,
    new_figure,
    predicted_vs_measured_figure,
    surface_color,
    to_png,
)
from brakedist.report.tables import kv_table
from brakedist.report.templates import CSS
from brakedist.runfolder import RunFolder

_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>brakedist run: {{ title }}</title>
<style>{{ css }}</style></head><body><main>
<h1>{{ title }}</h1>
<p class="muted">One run of <code>brakedist train</code>: {{ folder }}</p>
<h2 id="run">The run</h2>
{{ run_table }}
{% for block in scores %}
<h2 id="{{ block.id }}">{{ block.title }}</h2>
{{ block.table }}
{% endfor %}
<h2 id="figures">Predictions</h2>
{% for fig in figures %}
<figure><img alt="{{ fig.alt }}" src="data:image/png;base64,{{ fig.png }}">
<figcaption>{{ fig.caption }}</figcaption></figure>
{% endfor %}
<p class="muted">Written in {{ "%.1f"|format(seconds) }} s. Every figure rests on the data
the run was scored on; a simulated set's truth.csv gives the oracle row.</p>
</main></body></html>
"""

_ENV = jinja2.Environment(autoescape=True, undefined=jinja2.StrictUndefined)


def _cell(v: Any) -> str:
    return f"{v:.2f}" if isinstance(v, int | float) and math.isfinite(v) else "-"


def scores_table(metrics: dict) -> str:
    """The model's and the reference rows' metrics on the same windows, as HTML.

    Args:
        metrics: a run's metrics.json.
    """
    rows = [(metrics.get("model", "model"), metrics)]
    rows += list((metrics.get("references") or {}).items())
    head = "<tr><th>model</th><th>MAE ft</th><th>RMSE ft</th><th>p95 ft</th><th>windows</th></tr>"
    body = "".join(
        f"<tr><td class='l'>{escape(name)}</td><td>{_cell(m.get('mae_ft'))}</td>"
        f"<td>{_cell(m.get('rmse_ft'))}</td><td>{_cell(m.get('p95_abs_err_ft'))}</td>"
        f"<td>{m.get('n_windows', '-')}</td></tr>"
        for name, m in rows
    )
    return f'<div class="tablewrap"><table><thead>{head}</thead><tbody>{body}</tbody></table></div>'


def read_predictions(path: Path) -> dict[str, np.ndarray]:
    """predictions.csv as arrays by column (numbers where the column holds numbers).

    Args:
        path: the file.
    """
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    out: dict[str, np.ndarray] = {}
    for col in rows[0].keys() if rows else ():
        vals = [r[col] for r in rows]
        try:
            out[col] = np.array([float(v) for v in vals])
        except ValueError:
            out[col] = np.array(vals)
    return out


def speed_figure(pred: dict[str, np.ndarray]):
    """The speed a tracker read off each window against the session's nominal speed.

    Args:
        pred: predictions.csv's columns (``speed_read_mph`` where the model reads one).
    """
    fig = new_figure(3.4, width_in=5.2)
    ax = fig.subplots()
    if "speed_read_mph" not in pred:
        empty_panel(ax, "this model reads no speed")
        return fig
    for s in sorted(set(pred["surface"].tolist())):
        k = pred["surface"] == s
        ax.scatter(
            pred["speed_mph"][k], pred["speed_read_mph"][k], s=9, alpha=0.45,
            color=surface_color(s), label=s, edgecolors="none",
        )  # fmt: skip
    ax.set_xlabel("nominal speed, data_entry.csv (mph)")
    ax.set_ylabel("speed read off the window (mph)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    return fig


def write_run_report(run: str | Path, out: str | Path | None = None) -> Path:
    """Write the report page of one ``brakedist train`` run.

    Args:
        run: the run folder (run.json, metrics.json, predictions.csv).
        out: the HTML file (default ``RUN/report.html``).

    Returns:
        The path written.

    Raises:
        InputError: not a finished run folder.
    """
    t0 = time.time()
    folder = RunFolder(run)
    try:
        meta = json.loads(folder.run_json.read_text())
        metrics = json.loads(folder.metrics_json.read_text())
        pred = read_predictions(folder.predictions_csv)
    except (OSError, ValueError, KeyError) as err:
        raise InputError(f"not a finished run folder ({type(err).__name__})", file=run) from None
    if not isinstance(meta, dict) or not isinstance(metrics, dict) or "label_ft" not in pred:
        raise InputError("not a finished run folder (run.json, metrics.json)", file=run)
    spec = meta.get("spec") or {}
    model = str(spec.get("model", "?"))
    scores = [{"id": "test", "title": "Test sessions", "table": scores_table(metrics)}]
    ext = folder.path / "external"
    for i, m_file in enumerate(sorted(ext.glob("*/metrics.json")) if ext.is_dir() else []):
        try:
            m = json.loads(m_file.read_text())
        except (OSError, ValueError):
            continue
        title = f"Scored on {m_file.parent.name} (evaluate --data)"
        scores.append({"id": f"external{i}", "title": title, "table": scores_table(m)})
    panels = {model: {str(spec.get("protocol", "session")): pred}}
    figs = [
        (predicted_vs_measured_figure(panels), "predicted against measured distance",
         "Each test window's prediction against its session's measured distance."),
        (speed_figure(pred), "speed read off each window",
         "The speed the tracker read off each test window against its session's nominal speed "
         "(the driver's target, +-2 mph off the exact one)."),
    ]  # fmt: skip
    run_pairs = [
        ("model", model),
        ("protocol", spec.get("protocol")),
        ("fold", spec.get("fold")),
        ("window length", meta.get("length")),
        ("data", spec.get("dataset")),
        ("train seconds", _cell(metrics.get("train_seconds"))),
    ]
    html = _ENV.from_string(_PAGE).render(
        title=f"{model}, {spec.get('protocol', '?')} protocol, fold {spec.get('fold', '?')}",
        folder=str(folder.path),
        css=CSS,
        run_table=Markup(kv_table(run_pairs, "run-summary")),
        scores=[{**b, "table": Markup(b["table"])} for b in scores],
        figures=[
            {"png": base64.b64encode(to_png(f)).decode("ascii"), "alt": alt, "caption": cap}
            for f, alt, cap in figs
        ],
        seconds=time.time() - t0,
    )
    path = Path(out) if out is not None else folder.path / "report.html"
    write_text_atomic(path, html)
    return path
