"""Streaming and calibration commands: ``brakedist stream`` and ``brakedist calibrate``."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import typer

from brakedist.cli.app import command


@command("calibrate")
def calibrate_cmd(
    run: Path = typer.Argument(..., help="Run folder written by `brakedist train`."),
    data: Path = typer.Option(
        ...,
        "--data",
        help="Sessions of the same car the run never trained or selected on (e.g. `brakedist "
        "simulate OUT --seed S --car-seed C` with the training set's car seed). The run's own "
        "data set: its test sessions only.",
    ),
    full_scale_g: float | None = typer.Option(
        None, "--full-scale-g", help="The sensor's range in g (default 500, the simulator's)."
    ),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
    as_json: bool = typer.Option(False, "--json", help="Print the calibration as JSON."),
) -> None:
    """Calibrate a run's intervals (split conformal by session, per surface) and input
    guards; writes RUN/calibration.json, which predict, stream, evaluate and export read."""
    # The run's model (torch) loads only when calibrating: --help stays fast.
    from brakedist.deploy.conformal_run import calibrate_run
    from brakedist.io import json_text, write_json
    from brakedist.ownership import own_folder
    from brakedist.runfolder import RunFolder

    with own_folder(RunFolder.of(run).path) as folder:
        cal = calibrate_run(run, data, full_scale_g=full_scale_g, progress=not quiet)
        d = cal.to_dict()
        write_json(RunFolder(folder).calibration_json, d)
    if as_json:
        typer.echo(json_text(d))
        return
    for s in cal.surfaces:
        hw = ", ".join(
            f"{k} %: +-{v:.2f} ft" if v is not None else f"{k} %: withheld (too few sessions)"
            for k, v in d["half_width_ft"][s].items()
        )
        typer.echo(f"{s} ({cal.n_sessions[s]} sessions): {hw}")
    typer.echo(f"wrote {folder / 'calibration.json'}", err=True)


@command("stream")
def stream_cmd(
    model: Path = typer.Argument(
        ...,
        help="MODEL.onnx (ONNX Runtime, no torch), an ordertrack model.npz (NumPy/SciPy), "
        "a run folder or .ckpt (torch).",
    ),
    follow: Path | None = typer.Option(
        None, "--follow", help="Read this file as it grows (like tail -f) instead of stdin."
    ),
    idle_timeout: float | None = typer.Option(
        None, "--idle-timeout", help="With --follow: stop after this many seconds without a row."
    ),
    surface: str | None = typer.Option(
        None,
        "--surface",
        help="The road surface if known (asphalt, concrete); otherwise the interval is the "
        "wider of the calibrated surfaces'.",
    ),
    vehicle_check: bool = typer.Option(
        True,
        "--vehicle-check/--no-vehicle-check",
        help="An ordertrack model.npz: judge over the stream's steady hops whether the tracker "
        "still fits the vehicle (another tyre); once it says refit, every estimate is the "
        "coarse one, flagged `vehicle`. Each line carries the verdict.",
    ),
    speed_mph: float | None = typer.Option(
        None,
        "--speed-mph",
        help="The measured (CAN or wheel) speed, mph: an ordertrack model fitted with a speed "
        "channel fuses it with each window's (ordertrack+speed, which needs it).",
    ),
) -> None:
    """Predict as rows come: session-CSV rows (header, then time_s,ax_g,ay_g,az_g) in, one
    JSON line per hop (half a window) out: time_s, estimate_ft, interval_ft, flags,
    latency_ms. Gaps, clock steps, NaN and malformed rows give flagged lines, never a stop."""
    # ONNX Runtime or torch loads only when a stream starts: --help stays fast.
    from brakedist.deploy.runtime import load_predictor
    from brakedist.deploy.stream import Streamer, run_stream
    from brakedist.errors import InputError
    from brakedist.io import check_timeout, follow_lines, read_lines

    check_timeout(idle_timeout)  # before the model loads: nan would never stop
    if idle_timeout is not None and follow is None:
        raise InputError("--idle-timeout needs --follow FILE (stdin ends when its writer does)")
    # One intra-op thread: a hop is one window (batch 1), and ONNX Runtime's thread pool
    # spinning on a shared core costs more than it gains (measured in bench_stream.py).
    pred = load_predictor(model, threads=1)
    if speed_mph is not None:
        from brakedist.predict import use_measured_speed  # the one rule predict follows too

        use_measured_speed(pred, speed_mph, model)
    name = str(follow) if follow is not None else "<stdin>"
    streamer = Streamer(pred, surface=surface, name=name, vehicle_check=vehicle_check)
    lines = (
        follow_lines(follow, idle_timeout_s=idle_timeout)
        if follow is not None
        else read_lines(sys.stdin.buffer)
    )
    try:
        run_stream(streamer, lines, sys.stdout)
    except BrokenPipeError:  # the reader went away (e.g. `| head`): a normal end
        # Point stdout at /dev/null so Python's flush at exit does not raise again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except KeyboardInterrupt:
        pass
