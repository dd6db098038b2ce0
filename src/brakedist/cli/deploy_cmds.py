"""Deployment commands: export."""

from __future__ import annotations

from pathlib import Path

import typer

from brakedist.cli.app import command
from brakedist.errors import InputError
from brakedist.io import json_text


@command("export")
def export_cmd(
    run: Path = typer.Argument(..., help="Run folder or checkpoint file."),
    fmt: str = typer.Option("onnx", "--format", help="(onnx) the only format so far."),
    int8: bool = typer.Option(
        False,
        "--int8",
        help="Static int8 quantisation calibrated on the run's training windows; its MAE "
        "against the float model's on the test windows and its speed-up go in the sidecar.",
    ),
    out: Path | None = typer.Option(
        None, "--out", help="The .onnx to write (default RUN/model.onnx, RUN/model.int8.onnx)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the sidecar as JSON."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress output."),
) -> None:
    """Export a trained run to one self-contained ONNX file and a JSON sidecar (same stem).

    The graph takes raw windows (batch, 3, L) in g (normalisation inside) and returns
    distances in ft; `brakedist predict MODEL.onnx INPUT` runs it without torch.
    """
    if fmt != "onnx":
        raise InputError(f"--format {fmt!r}: only onnx is supported")
    # torch and onnx load only for this command (the runtime extra has neither).
    from brakedist.deploy.export import export_run

    side = export_run(run, out, int8=int8, progress=not quiet)
    if as_json:
        typer.echo(json_text(side))
        return
    typer.echo(side["model_file"])
    q = side["quantization"]
    msg = f"# parity with torch: max |diff| {side['parity']['max_abs_diff_ft']:.2g} ft"
    if q:
        msg += (
            f"; int8 MAE {q['mae_ft_int8']:.3f} ft vs float {q['mae_ft_float']:.3f} ft "
            f"on {q['test_windows']} test windows, {q['speedup']:.2f}x on one thread"
        )
    typer.echo(msg, err=True)


__all__ = ["export_cmd"]
