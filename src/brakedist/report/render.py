"""Rendering the report: figures to PNG, the page through its Jinja2 template, the file.

:func:`render` turns what :func:`brakedist.report.collect.collect` read, and the rendered
figures, into HTML text; :func:`write_report` does everything and writes the page
atomically.
"""

from __future__ import annotations

import base64
import math
import time
from pathlib import Path

import jinja2
import numpy as np
from markupsafe import Markup

from brakedist.data.layout import PAPER_LENGTH
from brakedist.io import write_text_atomic
from brakedist.report import figures as F
from brakedist.report.collect import RAW_WINDOW, RunData, collect, error_models, is_number
from brakedist.report.tables import (
    dataset_table,
    fresh_table,
    intervals_table,
    json_details,
    kv_table,
    paper_comparison,
    results_table,
    robustness_table,
)
from brakedist.report.templates import CSS, PAGE
from brakedist.runfolder import ReproductionFolder


def _environment() -> jinja2.Environment:
    env = jinja2.Environment(
        autoescape=True,
        undefined=jinja2.StrictUndefined,  # a misspelt name fails the test, not the page
        keep_trailing_newline=True,
    )
    env.filters["b64"] = lambda png: base64.b64encode(png).decode("ascii")
    env.tests["number_ok"] = is_number
    return env


_PAGE = _environment().from_string(PAGE)


def render(data: RunData, figures: dict[str, bytes | None], seconds: float = 0.0) -> str:
    """The whole page as HTML text.

    Args:
        data: what :func:`~brakedist.report.collect.collect` read.
        figures: PNG bytes per figure name (None: left out).
        seconds: how long the report took (shown in the footer).
    """
    res = data.results
    profile = res.get("profile", "?")
    timings = res.get("timings") or {}
    total = timings.get("total_s")
    run_pairs = [
        ("profile", profile),
        ("seed", res.get("seed", "?")),
        ("data", res.get("data", "?")),
        ("time taken", f"{total:.1f} s" if is_number(total) else "?"),
    ]
    timing_pairs = [
        (k.removesuffix("_s"), f"{v:.1f} s") for k, v in timings.items() if is_number(v)
    ]
    tables = {
        "paper": paper_comparison(res),
        "results": results_table(res),
        "fresh": fresh_table(res),
        "robustness": robustness_table(res),
        "intervals": intervals_table(res),
        "dataset": dataset_table(res.get("dataset") or {}),
        "dataset_json": json_details("full data set summary (JSON)", res.get("dataset") or {}),
        "run": kv_table(run_pairs, "run-summary"),
        "config_json": json_details("profile and config (JSON)", res.get("config") or {}),
        "versions": kv_table(list((res.get("versions") or {}).items()), "versions"),
        "timings": kv_table(timing_pairs, "timings"),
    }
    return _PAGE.render(
        css=Markup(CSS),
        res=res,
        profile=profile,
        head=res.get("headline") or {},
        sweep=res.get("sweep") or {},
        run_dir=str(data.run_dir),
        data=data,
        figures=figures,
        tables={k: Markup(v) for k, v in tables.items()},
        paper_length=PAPER_LENGTH,
        raw_window=RAW_WINDOW,
        nan=math.nan,
        seconds=seconds,
        written=time.strftime("%Y-%m-%d %H:%M:%S"),
    )


def render_figures(data: RunData) -> dict[str, bytes | None]:
    """Render every figure of the page to PNG bytes.

    Args:
        data: what :func:`~brakedist.report.collect.collect` read.

    Returns:
        PNG bytes per figure name; None where the run has nothing to show.
    """
    png = F.to_png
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
    # The intervals stage's fresh sessions; else the first model whose session folds carry
    # calibrated intervals (`evaluate` wrote them).
    ivl = [d["session"] for d in data.predictions.values() if "hi90_ft" in d.get("session", {})]
    d, what = (
        (data.intervals, "fresh session")
        if data.intervals
        else ((ivl[0], "test session") if ivl else (None, ""))
    )
    if d is not None and np.isfinite(d["hi90_ft"]).any():  # all withheld: nothing to draw
        out["intervals"] = png(
            F.intervals_figure(
                d["label_ft"],
                d["prediction_ft"],
                d["lo90_ft"],
                d["hi90_ft"],
                d["file"],
                d["surface"],
                what=what,
            )
        )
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
    path = Path(out) if out is not None else ReproductionFolder(run_dir).report_html
    write_text_atomic(path, render(data, figs, seconds=time.time() - t0))
    return path
