"""The recording schedule of the paper's protocol: which sessions, at which speeds, on
which surfaces (:class:`ProtocolConfig`, :func:`plan_sessions`). How one session is built
from physics is :mod:`brakedist.sim.protocol`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from brakedist.errors import InputError

PAPER_SPEEDS_MPH = (15.0, 20.0, 25.0)
PAPER_PROPORTIONS = (2, 2, 1)  # 10/10/5 sessions per surface

#: Bounds of the protocol's numbers. The rate: the sensor's band ends at 5 kHz, and a
#: 15 s session at 200 kHz is a ~135 MB CSV, within the reader's session cap (256 MiB);
#: faster, sessions would be written that validate refuses. The speeds: the protocol's
#: valid span and stop must fit in a session of at most 15 s.
MIN_SAMPLE_RATE, MAX_SAMPLE_RATE = 1000.0, 200_000.0
MAX_SPEED_MPH = 60.0
MAX_SESSIONS_PER_SURFACE = 100_000


@dataclass(frozen=True)
class ProtocolConfig:
    """What to record: how many sessions, at which speeds, on which surfaces.

    Args:
        sessions_per_surface: sessions on each surface (paper: 25).
        surfaces: surfaces in recording order (paper: asphalt first, then concrete).
        speeds_mph: nominal target speeds, mph (paper: 15, 20, 25).
        speed_tolerance_mph: the exact speed is uniform within +- this, mph (paper: 2).
        sample_rate: Hz (paper: 25 kHz).
        duration_s: session length range, s (paper: 8-15 s).
        valid_span_s: constant-speed span marked valid, s (paper: at least 1.5 s).
        valid_margin_s: gap between the end of the valid span and the brake light, s (L).
        standstill_s: planned time at rest after the stop, s (L).
        speed_wander: relative rms of the driver's speed wander at "constant" speed (L).
        seed: the data set's seed; same seed, same bytes.
        car_seed: the seed of what is drawn once per car (the tyre's pitch sequence, its
            tread wear); None means ``seed``. ``seed=7, car_seed=0`` gives fresh sessions of the
            default data set's car; another car seed is another car (docs/evaluation.md).
        speed_channel: record a CAN wheel-based vehicle speed per session, written as
            data_entry.csv's ``measured_speed_mph`` (:mod:`speedometer`); off by default,
            and every other byte is the same either way.
    """

    sessions_per_surface: int = 25
    surfaces: tuple[str, ...] = ("asphalt", "concrete")
    speeds_mph: tuple[float, ...] = PAPER_SPEEDS_MPH
    speed_tolerance_mph: float = 2.0
    sample_rate: float = 25_000.0
    duration_s: tuple[float, float] = (8.0, 15.0)
    valid_span_s: tuple[float, float] = (1.5, 5.0)
    valid_margin_s: tuple[float, float] = (0.2, 0.5)
    standstill_s: tuple[float, float] = (1.0, 2.5)
    speed_wander: float = 0.002
    seed: int = 0
    car_seed: int | None = None
    speed_channel: bool = False

    def check(self) -> None:
        """Raise InputError for a protocol that cannot be recorded.

        Every number is checked here, in the parent, with comparisons that NaN fails: a
        value a session cannot be built from would otherwise crash in a worker process.
        """
        if not 1 <= self.sessions_per_surface <= MAX_SESSIONS_PER_SURFACE:
            raise InputError(
                f"--sessions-per-surface must be 1 to {MAX_SESSIONS_PER_SURFACE}, "
                f"got {self.sessions_per_surface}"
            )
        for what, seed in (("--seed", self.seed), ("--car-seed", self.car_seed)):
            if seed is not None and seed < 0:
                raise InputError(f"{what} must not be negative, got {seed}")
        if not 0 <= self.speed_tolerance_mph <= MAX_SPEED_MPH:
            raise InputError(
                f"--speed-tolerance-mph must be 0 to {MAX_SPEED_MPH:g}, "
                f"got {self.speed_tolerance_mph:g}"
            )
        if not self.speeds_mph or not all(0 < v <= MAX_SPEED_MPH for v in self.speeds_mph):
            raise InputError(f"--speeds-mph: every speed must be in (0, {MAX_SPEED_MPH:g}] mph")
        if min(self.speeds_mph) <= self.speed_tolerance_mph:
            raise InputError("every speed must exceed the speed tolerance")
        if not MIN_SAMPLE_RATE <= self.sample_rate <= MAX_SAMPLE_RATE:
            raise InputError(
                f"--sample-rate must be {MIN_SAMPLE_RATE:g} to {MAX_SAMPLE_RATE:g} Hz, "
                f"got {self.sample_rate:g}"
            )
        if not self.surfaces:
            raise InputError("--surfaces needs at least one surface")


@dataclass(frozen=True)
class SessionPlan:
    """One row of the recording schedule."""

    index: int  # 0-based, recording order
    file: str
    surface: str
    speed_mph: float  # nominal


def session_counts(n_per_surface: int, speeds_mph: tuple[float, ...]) -> list[int]:
    """Sessions per speed on one surface: 2:2:1 for the paper's speeds, else equal.

    Largest-remainder rounding, so the counts sum to ``n_per_surface``.

    Args:
        n_per_surface: sessions on the surface.
        speeds_mph: nominal speeds.
    """
    if tuple(speeds_mph) == PAPER_SPEEDS_MPH:
        weights = np.asarray(PAPER_PROPORTIONS, dtype=float)
    else:
        weights = np.ones(len(speeds_mph))
    exact = n_per_surface * weights / weights.sum()
    counts = np.floor(exact).astype(int)
    order = np.argsort(-(exact - counts), kind="stable")
    counts[order[: n_per_surface - counts.sum()]] += 1
    return [int(c) for c in counts]


def plan_sessions(cfg: ProtocolConfig) -> list[SessionPlan]:
    """The recording schedule: surfaces in order, speeds shuffled within a surface.

    Args:
        cfg: the protocol.
    """
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 1]))
    plans: list[SessionPlan] = []
    width = max(3, len(str(cfg.sessions_per_surface * len(cfg.surfaces))))
    for surface in cfg.surfaces:
        counts = session_counts(cfg.sessions_per_surface, cfg.speeds_mph)
        speeds = np.repeat(np.asarray(cfg.speeds_mph, dtype=float), counts)
        rng.shuffle(speeds)
        for s in speeds:
            i = len(plans)
            plans.append(SessionPlan(i, f"session_{i + 1:0{width}d}.csv", surface, float(s)))
    return plans
