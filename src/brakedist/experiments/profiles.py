"""Profiles of a reproduction: how much data, which folds, which model rows, how long."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from brakedist.data.layout import PAPER_LENGTH
from brakedist.errors import InputError
from brakedist.experiments.robust import ROBUSTNESS
from brakedist.ranks import current_launch


@dataclass(frozen=True)
class ModelPlan:
    """One model row of a profile."""

    name: str
    kind: str  # baseline | paper | ours
    preset: str
    overrides: dict[str, Any] = field(default_factory=dict)
    max_train_windows: int | None = None
    # Extra training seeds (same split) whose runs join ``ours_ensemble`` only; the
    # model's own row is always the single run with the profile's seed.
    ensemble_seeds: tuple[int, ...] = ()
    # The protocols this profile trains it under (its rows; the fresh set scores the
    # session protocol's fold models).
    protocols: tuple[str, ...] = ("paper", "session")


@dataclass(frozen=True)
class Profile:
    """How much work a reproduction does.

    Args:
        name: profile name.
        sim: ProtocolConfig fields for the simulated data set (when no data is given).
        k: folds of the session protocol.
        session_folds: which session folds to run.
        paper_folds: which shuffles of the paper protocol to run.
        sweep_lengths: sweep lengths (None: the paper's 21).
        sweep_preset: preset of the sweep's linear runs.
        sweep_overrides: its TrainConfig overrides.
        models: the model rows.
        note: what the profile is for.
        fresh_sessions_per_surface: sessions per surface of the fresh set of the same car
            (0: no fresh-set evaluation).
        robust_rows: names of the robustness rows (``fresh.ROBUSTNESS``) to run.
        robust_sessions: training and test sessions per surface of each robustness row.
        fresh_peer_folds: how many session folds' MiniRocket models are scored on the fresh
            set (None: every fold); its transform costs ~50 ms a window on one core.
    """

    name: str
    sim: dict[str, Any]
    k: int
    session_folds: tuple[int, ...]
    paper_folds: tuple[int, ...]
    sweep_lengths: tuple[int, ...] | None
    sweep_preset: str
    sweep_overrides: dict[str, Any]
    models: tuple[ModelPlan, ...]
    note: str
    fresh_sessions_per_surface: int = 50
    robust_rows: tuple[str, ...] = tuple(r.name for r in ROBUSTNESS)
    robust_sessions: tuple[int, int] = (12, 12)
    fresh_peer_folds: int | None = None


def _profiles() -> dict[str, Profile]:
    # The default profile's time goes to the paper's CNNs, the fresh set and the
    # robustness table; its ensemble is one seed of each of ours (three seeds tripled
    # their training: 628 s of the last three-seed default run's session rows).
    ours_one = (
        ModelPlan("specnet", "ours", "default"),
        ModelPlan("physnet", "ours", "default"),
    )
    ours = (
        ModelPlan("specnet", "ours", "default", ensemble_seeds=(1, 2)),
        ModelPlan("physnet", "ours", "default", ensemble_seeds=(1, 2)),
    )
    return {
        "quick": Profile(
            name="quick",
            sim={"sessions_per_surface": 5},
            k=5,
            session_folds=(0, 1),
            paper_folds=(0,),
            sweep_lengths=(1000, PAPER_LENGTH),
            sweep_preset="quick",
            sweep_overrides={"epochs": 1},
            models=(
                ModelPlan("linear", "baseline", "quick", {"epochs": 1}),
                ModelPlan("resnet1d", "paper", "quick", {"epochs": 1}, 32),
                ModelPlan("resnet2d", "paper", "quick", {"epochs": 1}, 16),
                ModelPlan("specnet", "ours", "quick", {"epochs": 1}),
                ModelPlan("physnet", "ours", "quick", {"epochs": 1}),
            ),
            note="smoke test: tiny data, one epoch; the numbers mean nothing",
            fresh_sessions_per_surface=3,
            robust_rows=("baseline", "asphalt tread absent"),
            robust_sessions=(3, 3),
        ),
        "default": Profile(
            name="default",
            sim={},
            k=5,
            session_folds=(0, 1, 2, 3, 4),
            paper_folds=(0,),
            sweep_lengths=None,
            sweep_preset="default",
            sweep_overrides={"epochs": 8, "patience": 3, "batch_size": 128},
            models=(
                ModelPlan("linear", "baseline", "default", {"epochs": 20}),
                ModelPlan("resnet1d", "paper", "default", {"epochs": 8}, 400),
                # The paper protocol only: its five session folds were 28 of the 53 min
                # an AVX2-only CPU took (fp32); the paper profile trains them.
                ModelPlan("resnet2d", "paper", "default", {"epochs": 8}, protocols=("paper",)),
                *ours_one,
            ),
            note="CPU budget (goal 25 min on 2 cores): resnet1d gets 8 epochs on at most 400 "
            "training windows, resnet2d 8 epochs on all windows under the paper protocol only "
            "(its session folds are the paper profile's), precision as --precision auto "
            "chooses for this CPU; ours train fully",
            fresh_peer_folds=2,
        ),
        "paper": Profile(
            name="paper",
            sim={},
            k=5,
            session_folds=(0, 1, 2, 3, 4),
            paper_folds=(0, 1, 2, 3, 4),
            sweep_lengths=None,
            sweep_preset="paper",
            sweep_overrides={},
            models=(
                ModelPlan("linear", "baseline", "paper"),
                ModelPlan("resnet1d", "paper", "paper"),
                ModelPlan("resnet2d", "paper", "paper"),
                ModelPlan("resnet1d_gap", "ours", "default"),
                *ours,
            ),
            note="the paper's full settings (SGD lr 5e-6, 100 epochs, all windows); "
            "meant for a GPU",
        ),
    }


PROFILES = _profiles()


def get_profile(name: str) -> Profile:
    """A profile by name (InputError for an unknown one).

    Args:
        name: quick, default or paper.
    """
    if name not in PROFILES:
        raise InputError(f"unknown profile {name!r}; choose one of {', '.join(PROFILES)}")
    return PROFILES[name]


def training_scale(devices: int) -> dict[str, Any]:
    """The TrainConfig overrides that run each of a reproduction's trainings on ``devices``
    processes ({} for one, so a run.json is as before).

    A reproduction is one process: its stages read what earlier stages wrote (predictions,
    simulated sets, the sweep), and it trains many runs in turn. So each training spawns its
    ranks from that process (``ddp_spawn``) and the rest runs once; Lightning's ``ddp``
    launcher, torchrun or SLURM would instead run the whole command in every rank.

    Args:
        devices: processes per training, as ``train --devices``.

    Raises:
        InputError: ``devices`` below 1, or this process started by a distributed
            launcher (torchrun, srun: every rank would run the reproduction).
    """
    if devices < 1:
        raise InputError(f"--devices must be >= 1, got {devices}")
    launch = current_launch()
    if launch.external:
        raise InputError(
            f"reproduce runs as one process and spawns --devices processes for each "
            f"training; start it once, not under {launch.launcher or 'a launcher'}"
        )
    return {} if devices == 1 else {"devices": int(devices), "strategy": "ddp_spawn"}
