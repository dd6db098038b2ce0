"""Data commands: ``validate`` (and, from the lead, ``simulate``)."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from brakedist.cli.app import command

# ---- validate -----------------------------------------------------------------------


def _print_summary(s: dict) -> None:
    """The summary as rich tables on stdout."""
    from rich.console import Console
    from rich.table import Table

    console = Console()
    head = Table(title=f"data set {s['root']}", show_header=False)
    head.add_row("sessions", str(s["n_sessions"]))
    head.add_row("sample rate", f"{s['sample_rate_hz']:g} Hz")
    d, v = s["duration_s"], s["valid_span_s"]
    head.add_row("duration", f"{d['min']:.2f} / {d['mean']:.2f} / {d['max']:.2f} s (min/mean/max)")
    head.add_row(
        "valid span", f"{v['min']:.2f} / {v['mean']:.2f} / {v['max']:.2f} s (min/mean/max)"
    )
    head.add_row("truth.csv", "yes" if s["has_truth"] else "no")
    for L, n in s["windows_per_length"].items():
        head.add_row(f"windows of {L}", str(n))
    console.print(head)

    cells = Table(title="sessions per surface and speed")
    speeds = list(s["sessions_per_speed_mph"])
    cells.add_column("surface")
    for c in speeds:
        cells.add_column(f"{c} mph", justify="right")
    cells.add_column("all", justify="right")
    for surf, n in s["sessions_per_surface"].items():
        per = [str(s["sessions_per_surface_speed"].get(f"{surf}/{c}", 0)) for c in speeds]
        cells.add_row(surf, *per, str(n))
    console.print(cells)

    lab = Table(title="label (ft)")
    for col in ("speed", "min", "mean", "max", "std"):
        lab.add_column(col, justify="right")
    rows = [(f"{c} mph", st) for c, st in s["label_ft_per_speed_mph"].items()]
    for name, st in [*rows, ("all", s["label_ft"])]:
        lab.add_row(name, *(f"{st[k]:.2f}" for k in ("min", "mean", "max", "std")))
    console.print(lab)


@command("validate")
def validate(
    dataset: Path = typer.Argument(
        ..., help="Data set folder (data_entry.csv + brake_data_csv/ or .zip), or a zip of one."
    ),
    as_json: bool = typer.Option(
        False, "--json", help="Print the summary as JSON on stdout instead of tables."
    ),
    window_length: int = typer.Option(
        6288,
        "--window-length",
        min=1,
        help="Shortest acceptable valid span in samples (one window of the model).",
    ),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
) -> None:
    """Check a data set against the data contract and print its summary.

    Exit 0 when it is valid; exit 2 with one line per problem on stderr otherwise.
    """
    from brakedist.data.validate import validate_dataset

    summary, problems = validate_dataset(
        dataset, min_window=window_length, progress=not quiet and not as_json
    )
    if problems:
        for p in problems:
            typer.echo(f"error: {p}", err=True)
        raise typer.Exit(2)
    assert summary is not None
    if as_json:
        typer.echo(json.dumps(summary, indent=2))
    else:
        _print_summary(summary)
