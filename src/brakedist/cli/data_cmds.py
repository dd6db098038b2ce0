"""Data commands: ``validate`` (and, from the lead, ``simulate``)."""

from __future__ import annotations

from pathlib import Path

import typer

from brakedist.cli.app import command
from brakedist.data.layout import PAPER_LENGTH
from brakedist.errors import InputError
from brakedist.io import json_text

# ---- validate -----------------------------------------------------------------------


def _print_summary(s: dict) -> None:
    """The summary as rich tables on stdout."""
    # rich's console and tables load only when a summary is printed as tables.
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
        PAPER_LENGTH,
        "--window-length",
        min=1,
        help="Shortest acceptable valid span in samples (one window of the model).",
    ),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
) -> None:
    """Check a data set against the data contract and print its summary.

    Exit 0 when it is valid; exit 2 with one line per problem on stderr otherwise.
    """
    # Per command: `brakedist --help` must not load the data layer (pyarrow).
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
        typer.echo(json_text(summary))  # strict JSON: never NaN or Infinity
    else:
        _print_summary(summary)


# ---- simulate -----------------------------------------------------------------------


def _float_list(text: str, what: str) -> tuple[float, ...]:

    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise InputError(f"{what}: expected comma-separated numbers, got {text!r}") from None
    if not values:
        raise InputError(f"{what}: empty list")
    return values


@command("simulate")
def simulate(  # noqa: PLR0913 - Typer: one parameter per command-line option
    out: Path = typer.Argument(..., help="Data set folder to write (must be new or empty)."),
    seed: int = typer.Option(0, help="Seed; the same seed writes the same bytes."),
    car_seed: int | None = typer.Option(
        None,
        help="Seed of the car (its tyre, its cabin's draws from the family); default --seed. "
        "'--seed 7 --car-seed 0' gives fresh sessions of the default set's car.",
    ),
    sessions_per_surface: int = typer.Option(
        25, help="Sessions per surface (paper: 25, split 10/10/5 over 15/20/25 mph)."
    ),
    speeds_mph: str = typer.Option(
        "15,20,25",
        help="Nominal speeds, mph. The paper's list keeps its 2:2:1 counts; "
        "any other list gets equal counts.",
    ),
    speed_tolerance_mph: float = typer.Option(
        2.0, help="Exact speed uniform within +- this of the nominal speed, mph."
    ),
    surfaces: str = typer.Option(
        "asphalt,concrete", help="Surfaces in recording order (those in the parameters)."
    ),
    sample_rate: float = typer.Option(25_000.0, help="Sample rate, Hz."),
    params: Path | None = typer.Option(
        None,
        help="TOML file overriding physics parameters (tables vehicle, tire, powertrain, "
        "brakes, sensor, speedometer, cabin, road.<surface>; see docs/simulator.md).",
    ),
    profile: str | None = typer.Option(
        None,
        help="A shipped parameter file instead of --params: 'bright' (the first default car, "
        "tones brighter than real cabins carry) or 'real_cabin' (a real cabin's bands).",
    ),
    speed_channel: bool = typer.Option(
        False,
        "--speed-channel",
        help="Also record a CAN wheel-based vehicle speed (ECU rolling-radius error per car "
        "and session, 1/256 km/h steps, 50 Hz; table speedometer in --params): its median over "
        "the valid span becomes data_entry.csv's measured_speed_mph. Off: the same bytes "
        "as without it; on: the session CSVs and truth.csv are unchanged.",
    ),
    zip_: bool = typer.Option(False, "--zip", help="Store sessions in brake_data_csv.zip."),
    force: bool = typer.Option(False, "--force", help="Replace an existing data set."),
    shard: str | None = typer.Option(
        None,
        "--shard",
        help="I/N (0 <= I < N): write only shard I of N into OUT. Shards run in any order or "
        "at once (e.g. a job array: --shard $SLURM_ARRAY_TASK_ID/N); the last one assembles "
        "the index, giving the same bytes as one run. No --zip or --force.",
    ),
    merge: bool = typer.Option(
        False, "--merge", help="Only assemble OUT's index from its shards (all must be in)."
    ),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar or summary."),
) -> None:
    """Simulate braking sessions from physics, in the paper's file layout."""
    # The simulator (SciPy) loads only when this command runs: --help stays fast.
    from brakedist.sim import ProtocolConfig, load_params, simulate_dataset
    from brakedist.sim.shard import parse_shard

    if merge:
        return _merge_only(out, quiet)
    shard_ = None if shard is None else parse_shard(shard)
    cfg = ProtocolConfig(
        sessions_per_surface=sessions_per_surface,
        surfaces=tuple(s.strip() for s in surfaces.split(",") if s.strip()),
        speeds_mph=_float_list(speeds_mph, "--speeds-mph"),
        speed_tolerance_mph=speed_tolerance_mph,
        sample_rate=sample_rate,
        seed=seed,
        car_seed=car_seed,
        speed_channel=speed_channel,
    )
    physics = load_params(_params_file(params, profile))
    opts = {"zip": zip_, "force": force, "progress": not quiet, "shard": shard_}
    path = simulate_dataset(out, cfg, physics, **opts)
    if not quiet:
        _report_written(path, shard)


def _merge_only(out: Path, quiet: bool) -> None:
    """``simulate --merge``: assemble the index from the shards, then the summary."""
    from brakedist.sim.shard import merge_shards  # the simulator: only when it runs

    merge_shards(out)
    if not quiet:
        _validated_summary(out)


def _params_file(params: Path | None, profile: str | None) -> Path | None:
    """The parameter file: ``--params``, or the shipped ``--profile``'s (not both)."""
    if profile is None:
        return params
    if params is not None:
        raise InputError("--params and --profile: give one parameter file, not two")
    from brakedist.sim.profiles import profile_path  # the simulator's files: only when named

    return profile_path(profile)


def _report_written(path: Path, shard: str | None) -> None:
    """What a simulation says when done: the data set's summary, or that a shard is in."""
    if shard is not None and not (path / "data_entry.csv").exists():
        typer.echo(f"shard {shard}: written; the data set completes with its last shard", err=True)
        return
    _validated_summary(path)


def _validated_summary(path: Path) -> None:
    """Validate a data set we wrote and print its summary."""
    # The data layer (pyarrow) loads only when a data set is checked.
    from brakedist.data import validate_dataset

    summary, problems = validate_dataset(path)
    if problems:  # our own writer broke the contract: an internal fault
        raise RuntimeError("simulated data set fails validation: " + problems[0])
    _print_summary(summary)


# ---- import -------------------------------------------------------------------------


@command("import")
def import_cmd(
    dataset: Path = typer.Argument(
        ...,
        help="Data set folder whose data_entry.csv names recordings (.mf4, .mdf, .tdms, "
        ".wav) or CSV files.",
    ),
    out: Path = typer.Option(..., "--out", help="Data set folder to write, in the CSV layout."),
    columns: str | None = typer.Option(
        None,
        "--columns",
        help="Channel names t,x,y,z (t may be empty where the format holds the clock: "
        "',X,Y,Z'); default ax_g, ay_g, az_g. A WAV's three channels are taken in axis order.",
    ),
    units: str | None = typer.Option(
        None,
        "--units",
        help="g or m/s2, for channels that declare no unit (a WAV never does); default g. "
        "m/s2 is converted with g = 9.80665.",
    ),
    sample_rate: float = typer.Option(
        25_000.0, "--sample-rate", help="Rate to resample every session to (resample_poly), Hz."
    ),
    force: bool = typer.Option(False, "--force", help="Replace an existing data set."),
    quiet: bool = typer.Option(False, "--quiet", help="No per-session lines on stderr."),
    speed_channel: str | None = typer.Option(
        None,
        "--speed-channel",
        help="MDF4 speed channel (km/h, m/s or mph) whose median over the valid span becomes "
        "data_entry.csv's measured_speed_mph; default: the first channel named vehicle_speed, "
        "veh_speed, v_vehicle, speed, speed_kmh or wheel_speed (any case), if any.",
    ),
) -> None:
    """Convert recordings (MDF4, TDMS, WAV, CSV with a column map) to the paper's layout."""
    # Per command, as the others: `brakedist --help` must not load the data layer.
    from brakedist.data.convert import import_dataset

    def tell(name: str) -> None:
        typer.echo(f"converted {name}", err=True)

    path = import_dataset(
        dataset,
        out,
        columns=columns,
        units=units,
        sample_rate=sample_rate,
        force=force,
        progress=None if quiet else tell,
        speed_channel=speed_channel,
    )
    typer.echo(str(path))
