"""Learning commands: models, train, evaluate, sweep, predict, reproduce."""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import asdict, replace
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from brakedist.cli.app import choices, command
from brakedist.errors import InputError
from brakedist.io import check_out_path, json_text, write_json
from brakedist.ranks import current_launch, is_main_process

# Each command imports what it runs inside its body: the owners load torch, Lightning or
# the data layer, which `brakedist --help` and the other commands must not pay for.

#: The best model on the cabin family (README "Results", benchmarks/results/context_tracker.json):
#: what `train` fits unless --model names another.
DEFAULT_MODEL = "ordertrack+context"


def _model_names() -> list[str]:
    from brakedist.models.registry import model_names  # torch: only for a help page

    return model_names()


def _protocols() -> tuple[str, ...]:
    from brakedist.data.splits import PROTOCOLS  # the data layer: likewise

    return PROTOCOLS


def _presets() -> list[str]:
    from brakedist.train.config import presets  # the training package: likewise

    return sorted(presets())


def _profiles() -> list[str]:
    from brakedist.experiments.profiles import PROFILES  # the experiments: likewise

    return list(PROFILES)


def _loggers() -> tuple[str, ...]:
    from brakedist.train.loggers import LOGGERS  # Lightning: likewise

    return LOGGERS


#: The choices a help page names, written out: asking their owners (the registry, the
#: training package, the experiments) loads torch and Lightning, 4-8 s for `train --help` on
#: 2 cores. tests/test_structure.py holds each equal to what its owner above lists.
HELP_CHOICES = {
    "models": (
        "linear", "ordertrack", "ordertrack+context", "ordertrack+speed", "physnet",
        "resnet1d", "resnet1d_gap", "resnet2d", "specnet",
    ),
    "presets": ("default", "paper", "quick"),
    "profiles": ("quick", "default", "paper"),
    "loggers": ("csv", "tensorboard", "mlflow"),
}  # fmt: skip
#: Each list's owner (what the test compares with).
HELP_OWNERS = {
    "models": _model_names,
    "presets": _presets,
    "profiles": _profiles,
    "loggers": _loggers,
}

# Named in --help when it is drawn (brakedist.cli.app.choices).
_MODELS = choices("models", lambda: HELP_CHOICES["models"])
_PROTOCOLS = choices("protocols", _protocols)
_PRESETS = choices("presets", lambda: HELP_CHOICES["presets"])
_PROFILES = choices("profiles", lambda: HELP_CHOICES["profiles"])
_LOGGERS = choices("loggers", lambda: HELP_CHOICES["loggers"])


@command("models")
def models(
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
) -> None:
    """List every model, network or tracker: kind, whether the torch-free runtime serves it,
    parameters and multiply-adds, input form."""
    from brakedist.models.registry import list_models  # torch: only for this command

    infos = list_models()
    if as_json:
        typer.echo(json.dumps([asdict(i) for i in infos], indent=2))
        return
    table = Table(title="models")
    cols = ("name", "kind", "torch-free", "input", "length", "parameters", "mult-adds")
    for col in cols:
        left = col in ("name", "kind", "input")
        table.add_column(col, justify="left" if left else "right", no_wrap=True)
    for i in infos:
        table.add_row(
            i.name + (" (default)" if i.name == DEFAULT_MODEL else ""),
            i.kind,
            "yes" if i.torch_free else "after export",
            i.input_form,
            str(i.default_length) + ("+" if i.length_agnostic else ""),
            "per fit" if i.n_params is None else f"{i.n_params:,}",
            "per fit" if i.macs is None else _count(i.macs),
        )
    console = Console()
    console.print(table)
    for i in infos:
        console.print(f"[bold]{i.name}[/bold]: {i.description}")
    console.print(
        "length: the default window, samples ('+': the model takes other lengths too); "
        "a tracker's size and cost depend on its fit: a run's metrics.json has them."
    )


def _count(n: int) -> str:
    """Multiply-adds in a unit that keeps them readable (18.9 k, 69.6 M)."""
    return f"{n / 1e6:.1f} M" if n >= 1e6 else f"{n / 1e3:.1f} k"


def _print_metrics(m: dict) -> None:
    per = m["per_session"]
    typer.echo(
        f"{m['model']} ({m['protocol']}): MAE {m['mae_ft']:.2f} ft, RMSE {m['rmse_ft']:.2f} ft, "
        f"p95 {m['p95_abs_err_ft']:.2f} ft over {m['n_windows']} windows; "
        f"per session MAE {per['mae_ft']:.2f} ft over {m['n_sessions']} sessions"
    )
    refs = m.get("references") or {}
    if refs:
        typer.echo(
            "references (window MAE): "
            + ", ".join(f"{k} {r['mae_ft']:.2f} ft" for k, r in refs.items())
        )


def _show_metrics(m: dict, as_json: bool) -> None:
    """The metrics on stdout: one line, or strict JSON (never NaN) with ``--json``."""
    if as_json:
        typer.echo(json_text(m))
    else:
        _print_metrics(m)


@command("train")
def train(  # noqa: PLR0913 - Typer: one parameter per command-line option
    dataset: Path = typer.Argument(..., help="Data set folder or zip."),
    model: str = typer.Option(
        DEFAULT_MODEL,
        "--model",
        help=f"Model {_MODELS}; default {DEFAULT_MODEL}, the best "
        "(details: `brakedist models`). A tracker fits in seconds and takes no training "
        "options (--epochs, --preset, --precision, --devices, --logger).",
    ),
    protocol: str = typer.Option(
        "session",
        help=f"{_PROTOCOLS} session: grouped K-fold by session (honest); "
        "paper: windows shuffled, then split (the paper's; leaks).",
    ),
    fold: int = typer.Option(0, help="Fold, from 0 (session: 0..K-1; paper: shuffle index)."),
    folds: int = typer.Option(5, "--folds", help="K of the session protocol."),
    length: int | None = typer.Option(None, help="Window length in samples (default: model's)."),
    preset: str = typer.Option("default", help=f"Training preset {_PRESETS}."),
    epochs: int | None = typer.Option(None, help="Override the preset's epochs."),
    seed: int = typer.Option(0, help="Seed of the split and the training."),
    precision: str = typer.Option(
        "auto",
        help="(auto | 32 | bf16) 32: fp32; bf16: bf16 autocast (Lightning's "
        "bf16-mixed); auto: per model and device, as measured (docs/training.md).",
    ),
    devices: int = typer.Option(
        1, help="Data-parallel processes (GPUs, or CPU processes); the batch stays global."
    ),
    nodes: int = typer.Option(
        1, help="Machines, --devices processes each (torchrun or SLURM starts them)."
    ),
    strategy: str = typer.Option(
        "auto",
        help="(auto | ddp | ddp_spawn) with --devices > 1: ddp (Lightning launches, or "
        "torchrun/SLURM did), ddp_spawn (spawned from this process).",
    ),
    resume: bool = typer.Option(False, "--resume", help="Continue from RUN/last.ckpt."),
    logger: str | None = typer.Option(
        None,
        "--logger",
        help=f"{_LOGGERS} Lightning's logger, writing under the run folder: "
        "RUN/logs (csv), RUN/tensorboard, or an MLflow file store RUN/mlruns "
        "(default: none, curves.csv only). tensorboard and mlflow are optional packages.",
    ),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
    out: Path = typer.Option(..., "--out", help="Run folder to write."),
    as_json: bool = typer.Option(False, "--json", help="Print the test metrics as JSON."),
) -> None:
    """Train one model on one fold; writes the model file (a network's best.ckpt, a tracker's
    model.npz), run.json, metrics.json (with the reference rows) and predictions.csv."""
    current_launch()  # a rank variable outside its launcher: one line before any import
    check_out_path(out)  # a wrong --out: one line before seconds of imports
    # The data layer and the runs (torch and Lightning load there, for a network only).
    from brakedist.data.splits import PROTOCOLS
    from brakedist.experiments.runs import train_run
    from brakedist.runfolder import RunSpec

    if protocol not in PROTOCOLS:
        raise InputError(f"--protocol must be {' or '.join(PROTOCOLS)}, got {protocol!r}")
    spec = RunSpec(
        dataset=str(dataset),
        model=model,
        protocol=protocol,
        fold=fold,
        length=length,
        preset=preset,
        seed=seed,
        k=folds,
        overrides=_overrides(epochs, precision, devices, nodes, strategy),
    )
    spec.resolved_length()  # unknown model -> exit 2 before any loading
    metrics = train_run(spec, out, resume=resume, progress=not quiet, logger=logger)
    # Under a distributed launch (ddp, torchrun, SLURM) every rank gets here: rank 0 prints.
    if is_main_process():
        _show_metrics(metrics, as_json)


def _overrides(epochs: int | None, precision: str, devices: int, nodes: int, strategy: str) -> dict:
    """The training options that change the preset's configuration, for the run's spec:
    only what differs from the defaults, so a run.json stays as before otherwise."""
    return {
        **({} if epochs is None else {"epochs": epochs}),
        **({} if precision == "auto" else {"precision": precision}),
        **({} if devices == 1 else {"devices": devices}),
        **({} if nodes == 1 else {"nodes": nodes}),
        **({} if strategy == "auto" else {"strategy": strategy}),
    }


@command("evaluate")
def evaluate(
    run: Path = typer.Argument(..., help="Run folder written by `brakedist train`."),
    data: Path | None = typer.Option(
        None,
        "--data",
        help="Score every session of this data set instead of the run's own test sessions.",
    ),
    out: Path | None = typer.Option(
        None,
        "--out",
        help="Folder for metrics.json and predictions.csv (default: the run folder; "
        "with --data, RUN/external/<data set name>).",
    ),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
    as_json: bool = typer.Option(False, "--json", help="Print the metrics as JSON."),
) -> None:
    """Score a trained run: metrics.json and predictions.csv (with RUN/calibration.json:
    interval columns lo80_ft, hi80_ft, ... and their coverage per surface)."""
    # The data layer, then torch; the run folder's paths.
    from brakedist.experiments.runs import evaluate_run
    from brakedist.runfolder import RunFolder

    folder = RunFolder.of(run)
    cal = None
    if folder.calibration_json.is_file():
        # The intervals' owners load only for a run that has a calibration.
        from brakedist.deploy.runtime import read_calibration
        from brakedist.stats.conformal import Calibration

        # Read first: a damaged file is one line before anything is written.
        cal = Calibration.from_dict(read_calibration(folder.calibration_json))
    m = evaluate_run(run, data, out, progress=not quiet)
    if cal is not None:
        # Only with a calibration (the interval columns).
        from brakedist.deploy.conformal_run import add_intervals
        from brakedist.ownership import own_folder

        dest = folder.scores_folder(data, out)  # where evaluate_run wrote
        used = cal.meta.get("calibration_data")
        same = (data is None and cal.meta.get("calibration_sessions") != "every session") or (
            data is not None and used == str(Path(data).resolve())
        )
        with own_folder(dest) as dest:
            m["intervals"] = add_intervals(dest, cal, same_as_calibration=same)
            write_json(dest / "metrics.json", m)
    _show_metrics(m, as_json)


@command("sweep")
def sweep(
    dataset: Path = typer.Argument(..., help="Data set folder or zip."),
    out: Path = typer.Option(..., "--out", help="Sweep folder to write."),
    preset: str = typer.Option("default", help=f"Training preset of each linear run {_PRESETS}."),
    epochs: int = typer.Option(8, help="Epochs per length (0 is rejected)."),
    seed: int = typer.Option(0, help="Seed."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
) -> None:
    """The paper's length sweep: the linear baseline at 21 lengths, both protocols."""
    # The data layer (pyarrow) and the training side (torch).
    from brakedist.data.dataset import load_dataset
    from brakedist.experiments.sweep import run_sweep

    ds = load_dataset(dataset, progress=not quiet)
    res = run_sweep(
        ds,
        str(dataset),
        out,
        preset=preset,
        seed=seed,
        progress=not quiet,
        overrides={"epochs": epochs},
    )
    typer.echo(
        f"chosen length {res['chosen_length']} (paper protocol), "
        f"{res['chosen_by_protocol'].get('session')} (session protocol); "
        f"table {Path(out) / 'sweep.csv'}, figure {Path(out) / 'sweep.png'}"
    )


@command("predict")
def predict_cmd(
    run: Path = typer.Argument(
        ...,
        help="Run folder or checkpoint file (torch), MODEL.onnx from `brakedist export` "
        "(ONNX Runtime, no torch), or an ordertrack model.npz.",
    ),
    input_csv: Path = typer.Argument(
        ...,
        help="A session CSV (time_s,ax_g,ay_g,az_g) or a recording (.mf4, .mdf, .tdms, .wav).",
    ),
    start: int | None = typer.Option(None, "--start", help="First row of the span (0-based)."),
    stop: int | None = typer.Option(None, "--stop", help="One past the last row of the span."),
    surface: str | None = typer.Option(
        None,
        "--surface",
        help="The test surface, if known: its own calibrated interval (default: the wider "
        "of the surfaces' intervals).",
    ),
    speed_mph: float | None = typer.Option(
        None,
        "--speed-mph",
        help="The session's measured speed (CAN or wheel speed), mph: an ordertrack model.npz "
        "fitted on a data set with a speed channel then fuses it with the window's "
        "(ordertrack+speed).",
    ),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
) -> None:
    """Predict the braking distance for each window of a session CSV or recording."""
    from brakedist.predict import predict_session  # the runtime: torch or ONNX Runtime

    res = predict_session(
        run, input_csv, start=start, stop=stop, surface=surface, speed_mph=speed_mph
    )
    if as_json:
        typer.echo(json_text(res))  # strict: a NaN prediction is null
        return
    typer.echo("window_start,prediction_ft")
    for w in res["windows"]:  # no prediction (a NaN from the model): an empty field
        p = w["prediction_ft"]
        typer.echo(f"{w['start']}," + ("" if p is None else f"{p:.2f}"))
    counts = Counter(f for w in res["windows"] for f in w.get("flags") or [])
    flagged = "; flagged: " + ", ".join(f"{f} {n}" for f, n in sorted(counts.items()))
    med = "n/a (no finite prediction)" if res["median_ft"] is None else f"{res['median_ft']:.2f} ft"
    typer.echo(
        f"# median {med} over {len(res['windows'])} windows "
        f"of {res['window_length']} samples" + (flagged if counts else ""),
        err=True,
    )


@command("reproduce")
def reproduce_cmd(  # noqa: PLR0913 - Typer: one parameter per command-line option
    data: Path | None = typer.Option(
        None, "--data", help="Data set (default: simulate the default set into RUN/data)."
    ),
    out: Path = typer.Option(Path("runs/reproduce"), "--out", help="Run folder."),
    profile: str = typer.Option(
        "default",
        help=f"{_PROFILES} quick (tests, ~1 min), default (goal 25 min on "
        "2 cores), paper (the paper's full settings: hours on a CPU, in resumable stages).",
    ),
    seed: int = typer.Option(0, help="Seed of simulation, splits and training."),
    fresh_seed: int | None = typer.Option(
        None,
        help="Seed of the fresh sessions of the same car that every fold model is also "
        "scored on (default: --seed + 1000).",
    ),
    fresh_sessions: int | None = typer.Option(
        None,
        help="Fresh sessions per surface (default: the profile's; 50 in default); 0 skips.",
    ),
    devices: int = typer.Option(
        1,
        help="Data-parallel processes for every training (GPUs, or CPU processes), as "
        "`train --devices`; the batch stays global.",
    ),
    speed_channel: bool = typer.Option(
        False,
        "--speed-channel",
        help="Simulate the default set with a CAN speed channel: the tables and the report "
        "gain measured_speed (a speed sensor alone) and ordertrack+speed (fused with it).",
    ),
    resume: bool = typer.Option(
        False,
        "--resume",
        help="Read back every stage already finished in --out under the same settings, reuse "
        "its finished training runs and continue interrupted ones from their last checkpoint.",
    ),
    stages: str | None = typer.Option(
        None,
        "--stages",
        help="Run only these stages, comma-separated (e.g. resnet1d/paper,resnet2d/paper); "
        "the stages they need must be finished in --out. Names: data, sweep, "
        "references/PROTOCOL, MODEL/PROTOCOL/foldK (one training fold), MODEL/PROTOCOL "
        "(the row; naming it runs its folds), ensemble/PROTOCOL, fresh, intervals, "
        "robustness, report.",
    ),
    quiet: bool = typer.Option(False, "--quiet", help="No progress output."),
) -> None:
    """Reproduce the paper and beat it honestly: sweep, references, models, both protocols,
    fresh sessions of the same car (with intervals calibrated on the session folds'
    out-of-fold predictions and measured on them) and the robustness table."""
    # Everything the reproduction runs (data, torch, the peers).
    from brakedist.experiments.profiles import get_profile
    from brakedist.experiments.reproduce import reproduce

    prof = get_profile(profile)
    if fresh_sessions is not None:
        if fresh_sessions < 0:
            raise InputError("--fresh-sessions must not be negative")
        prof = replace(prof, fresh_sessions_per_surface=fresh_sessions)
    res = reproduce(
        data,
        out,
        prof,
        seed=seed,
        progress=not quiet,
        fresh_seed=fresh_seed,
        devices=devices,
        speed_channel=speed_channel,
        resume=resume,
        stages=None if stages is None else [n.strip() for n in stages.split(",") if n.strip()],
    )
    if res is None:  # a subset without the report stage
        return
    if not quiet:
        typer.echo((Path(out) / "results.md").read_text())
    _print_headline(res.headline)


def _print_headline(h: dict) -> None:
    """The reproduction's headline: the best of ours against the oracle, on the session
    protocol and on the fresh sessions (where each was run)."""
    if "ratio_to_oracle" in h:
        typer.echo(
            f"best of ours (session protocol): {h['best_model']} "
            f"{h['best_session_mae_ft']:.2f} ft = {h['ratio_to_oracle']:.2f}x oracle"
        )
    f = h.get("fresh")
    if f and f.get("ratio_to_oracle") is not None:
        typer.echo(
            f"best of ours (fresh sessions): {f['best_model']} {f['mae_ft']:.2f} ft = "
            f"{f['ratio_to_oracle']:.2f}x oracle [{f['ratio_ci'][0]:.2f}, {f['ratio_ci'][1]:.2f}]"
        )
