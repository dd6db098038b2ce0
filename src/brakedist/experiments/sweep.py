"""The paper's length sweep: the linear baseline at 21 window lengths, both protocols."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from brakedist.data.dataset import Dataset
from brakedist.data.layout import PAPER_LENGTH, sweep_lengths
from brakedist.errors import InputError
from brakedist.experiments.runs import train_run
from brakedist.io import atomic_write, write_json, write_text_atomic
from brakedist.runfolder import RunSpec, sweep_run


def _sweep_row(spec: RunSpec, path: Path, ds: Dataset, resume: bool) -> tuple[dict, dict]:
    """One length's linear run: its row of the sweep, and the run's metrics."""
    row = {"protocol": spec.protocol, "length": int(spec.length)}
    try:
        m = train_run(spec, path, ds=ds, progress=False, reuse=resume)
    except InputError:  # a length with too few windows: keep going
        return {**row, "val_mae_ft": float("nan"), "test_mae_ft": float("nan"), "n_windows": 0}, {}
    row.update(val_mae_ft=m["best_val_mae_ft"], test_mae_ft=m["mae_ft"], n_windows=m["n_windows"])
    return row, m


def run_sweep(
    ds: Dataset,
    dataset_path: str,
    out: str | Path,
    *,
    lengths: Sequence[int] | None = None,
    protocols: Sequence[str] = ("paper", "session"),
    preset: str = "default",
    overrides: dict | None = None,
    seed: int = 0,
    progress: bool = True,
    resume: bool = False,
) -> dict:
    """Train the linear baseline at each length and pick the length of lowest validation MAE.

    The paper picks the length on its (leaky) shuffled split; we report the pick of both
    protocols and use the paper protocol's pick as "the chosen length", as the paper did.

    Args:
        ds: the loaded data set.
        dataset_path: its path (recorded in each run).
        out: sweep folder (runs, sweep.csv, sweep.json, sweep.png).
        lengths: window lengths (default: the paper's 21).
        protocols: protocols to sweep.
        preset: training preset of each linear run.
        overrides: TrainConfig overrides (e.g. fewer epochs).
        seed: seed of splits and training.
        progress: a progress bar over the runs.
        resume: reuse the runs already in ``out`` with the same spec, settings and data,
            and continue interrupted ones (``train_run(reuse=True)``).

    Returns:
        The sweep's rows, chosen lengths, and ``train_s`` (the training seconds of its
        runs, as each run measured them, reused ones included) and ``reused`` (how many
        runs were reused).
    """
    from rich.progress import Progress  # rich's progress loads only when a sweep runs

    out = Path(out)
    lengths = list(lengths or sweep_lengths())
    rows = []
    train_s, reused = 0.0, 0
    with Progress(disable=not progress, transient=True) as bar:
        task = bar.add_task("length sweep (linear)", total=len(lengths) * len(protocols))
        for protocol in protocols:
            for L in lengths:
                spec = RunSpec(
                    dataset=dataset_path,
                    model="linear",
                    protocol=protocol,
                    fold=0,
                    length=int(L),
                    preset=preset,
                    seed=seed,
                    overrides=dict(overrides or {}),
                )
                row, m = _sweep_row(spec, sweep_run(out, protocol, L).path, ds, resume)
                train_s += float(m.get("train_seconds", 0.0))
                reused += bool(m.get("reused"))
                rows.append(row)
                bar.advance(task)
    chosen = {}
    for protocol in protocols:
        r = [x for x in rows if x["protocol"] == protocol and np.isfinite(x["val_mae_ft"])]
        chosen[protocol] = int(min(r, key=lambda x: x["val_mae_ft"])["length"]) if r else None
    result = {
        "lengths": lengths,
        "rows": rows,
        "chosen_length": chosen.get("paper"),
        "chosen_by_protocol": chosen,
        "paper_chosen_length": PAPER_LENGTH,
        "train_s": train_s,
        "reused": reused,
    }
    _write_sweep(out, result)
    return result


def _write_sweep(out: Path, result: dict) -> None:
    """sweep.csv, sweep.json and sweep.png."""
    lines = ["protocol,length,val_mae_ft,test_mae_ft,n_windows"]
    lines += [
        f"{r['protocol']},{r['length']},{r['val_mae_ft']:.4f},{r['test_mae_ft']:.4f},"
        f"{r['n_windows']}"
        for r in result["rows"]
    ]
    write_text_atomic(out / "sweep.csv", "\n".join(lines) + "\n")
    write_json(out / "sweep.json", result)
    plot_sweep(result, out / "sweep.png")


def plot_sweep(result: dict, path: Path) -> None:
    """The analog of the paper's Fig. 2a (the report's sweep figure), as a PNG.

    Args:
        result: what :func:`run_sweep` returns.
        path: PNG to write (atomically).
    """
    # matplotlib loads only when the figure is drawn, not with the sweep's module.
    from brakedist.report.figures import sweep_figure, to_png

    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, to_png(sweep_figure(result)))
