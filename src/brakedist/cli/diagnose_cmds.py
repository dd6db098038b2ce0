"""``brakedist diagnose``: does a recording carry the tyre tones the order tracker reads?"""

from __future__ import annotations

from pathlib import Path

import typer

from brakedist.cli.app import command
from brakedist.errors import InputError
from brakedist.units import MPH


@command("diagnose")
def diagnose_cmd(
    recording: Path = typer.Argument(
        ..., help="A session CSV, or a recording import reads (WAV, MDF4, TDMS)."
    ),
    channel: str | None = typer.Option(
        None,
        "--channel",
        help="One channel: a name (az_g, ch0), an axis (x, y, z) or a "
        "0-based index. Default: all, their power summed.",
    ),
    speed_kmh: float | None = typer.Option(None, "--speed-kmh", help="Stated speed, km/h."),
    speed_mph: float | None = typer.Option(None, "--speed-mph", help="Stated speed, mph."),
    tyre: str | None = typer.Option(None, "--tyre", help="ISO metric tyre size, e.g. 175/70R13."),
    json_out: bool = typer.Option(False, "--json", help="Print the report as JSON."),
    out: Path | None = typer.Option(None, "--out", help="Folder for the figures (PNG)."),
) -> None:
    """Find the wheel-rate comb without training: rate, band scores, tyre speed, readiness."""
    # Per command: SciPy and matplotlib load only for a diagnosis.
    from brakedist.diagnose import diagnose, parse_tyre
    from brakedist.diagnose.render import check_out, text_report, write_figures
    from brakedist.io import json_text

    if speed_kmh is not None and speed_mph is not None:
        raise InputError("give --speed-kmh or --speed-mph, not both")
    speed = speed_kmh / 3.6 if speed_kmh is not None else None
    speed = speed_mph * MPH if speed_mph is not None else speed
    if speed is not None and not speed > 0:
        raise InputError("a stated speed must be above 0")
    t = parse_tyre(tyre) if tyre is not None else None
    if out is not None:
        check_out(out)  # before the analysis: a folder with our figures' names is refused
    d = diagnose(recording, channel=channel, speed_mps=speed, tyre=t)
    written = write_figures(d, out) if out is not None else []
    if json_out:
        rep = d.to_dict()
        rep["figures"] = [str(p) for p in written]
        typer.echo(json_text(rep))
    else:
        for line in text_report(d):
            typer.echo(line)
        for p in written:
            typer.echo(f"figure: {p}")
