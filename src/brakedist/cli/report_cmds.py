"""``brakedist report``: the self-contained HTML page of a run."""

from __future__ import annotations

from pathlib import Path

import typer

from brakedist.cli.app import command


@command("report")
def report(
    run: Path = typer.Argument(..., help="Run folder written by `brakedist reproduce`."),
    out: Path | None = typer.Option(
        None, "--out", help="HTML file to write (default RUN/report.html)."
    ),
) -> None:
    """Write RUN/report.html: results, sweep, curves, errors and data, every image embedded."""
    # Per command: matplotlib, Jinja2 and the data layer load only for a report.
    from brakedist.report import write_report

    path = write_report(run, out)
    typer.echo(str(path))
