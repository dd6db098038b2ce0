"""Deployment commands: export, check-vehicle."""

from __future__ import annotations

from pathlib import Path

import typer

from brakedist.cli.app import command
from brakedist.errors import InputError
from brakedist.io import json_text


@command("export")
def export_cmd(
    run: Path = typer.Argument(
        ..., help="Run folder or checkpoint file (a tracker's run: already torch-free)."
    ),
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
    from brakedist.runfolder import RunFolder  # the run folder: which model file it holds

    tracker = run if run.suffix == ".npz" else RunFolder(run).model_file() if run.is_dir() else None
    if tracker is not None and tracker.suffix == ".npz":
        # A tracker's model file is what the torch-free runtime serves: nothing to convert.
        if int8:
            raise InputError("--int8 quantises a network; a tracker has nothing to quantise")
        typer.echo(
            f"{tracker} is already served torch-free (NumPy and SciPy): brakedist predict "
            f"and stream take it as it is; nothing to export"
        )
        return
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


@command("check-vehicle")
def check_vehicle_cmd(
    model: Path = typer.Argument(..., help="An ordertrack model.npz (or its folder)."),
    data: Path = typer.Argument(
        ...,
        help="Sessions of the vehicle as it is now, in the paper's layout (data_entry.csv "
        "and brake_data_csv/; its distances are not read; `brakedist import` converts "
        "recordings).",
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the verdict as JSON."),
) -> None:
    """Does an ordertrack model still fit this vehicle (after a tyre change, say)?

    The share of the sessions' windows whose rolling tones are unlike the learned ones
    (ood): at or above the model's threshold (25 %) over at least 100 windows, the model
    no longer fits and should be refitted; in an evaluation its windows then all fall
    back to the coarse speed. Drive both surfaces: a tyre change shows on concrete, rarely
    on asphalt alone.
    """
    # SciPy and the data layer load only for this command (the CLI starts in a blink).
    from brakedist.data.dataset import load_dataset
    from brakedist.models.ordertrack import OrderTracker
    from brakedist.models.ordertrack.vehicle_check import check_dataset
    from brakedist.runfolder import RunFolder

    path = RunFolder(model).ordertrack_npz if model.is_dir() else model
    if path.suffix != ".npz":
        raise InputError("check-vehicle needs an ordertrack model.npz", file=model)
    verdict = check_dataset(OrderTracker.load(path), load_dataset(data))
    if as_json:
        typer.echo(json_text(verdict))
        return
    by = ", ".join(f"{s} {v:.0%}" for s, v in verdict["by_surface"].items())
    head = (
        f"{verdict['ood_share']:.0%} of {verdict['windows']} windows "
        f"({verdict['sessions']} sessions; {by}) ood, threshold {verdict['threshold']:.0%}: "
    )
    if verdict["refit"] is None:
        typer.echo(head + f"too few windows to judge (need {verdict['min_windows']})")
    elif verdict["refit"]:
        typer.echo(head + "the model no longer fits this vehicle (another tyre?): refit it")
    else:
        typer.echo(head + "the model fits this vehicle")


__all__ = ["check_vehicle_cmd", "export_cmd"]
