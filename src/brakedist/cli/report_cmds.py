"""``brakedist report``: the self-contained HTML page of a run."""

from __future__ import annotations

from pathlib import Path

import typer

from brakedist.cli.app import command


@command("report")
def report(
    run: Path = typer.Argument(
        ..., help="A reproduction folder (`brakedist reproduce`) or a run (`brakedist train`)."
    ),
    out: Path | None = typer.Option(
        None, "--out", help="HTML file to write (default RUN/report.html)."
    ),
) -> None:
    """Write RUN/report.html, every image embedded: a reproduction's results, sweep, curves,
    errors and data, or one trained run's metrics beside the reference rows."""
    # Per command: matplotlib, Jinja2 and the data layer load only for a report.
    from brakedist.report import write_report
    from brakedist.report.run_page import write_run_report
    from brakedist.runfolder import RunFolder

    if RunFolder(run).is_run():
        path = write_run_report(run, out)
    else:
        path = write_report(run, out)
    typer.echo(str(path))
