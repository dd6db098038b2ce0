"""Which process of a distributed training this one is, read from its launcher's environment.

One data-parallel training runs as several processes (ranks). They are started in one of
three ways, and every rank runs the same ``brakedist`` command line:

- ``torchrun`` sets ``RANK``, ``LOCAL_RANK``, ``WORLD_SIZE`` (and ``TORCHELASTIC_RUN_ID``);
- SLURM's ``srun`` sets ``SLURM_PROCID``, ``SLURM_NTASKS`` (Lightning reads them where
  ``SLURM_NTASKS`` is set and the job is not named ``bash`` or ``interactive``);
- Lightning's own ``ddp`` launcher, in the first process, re-runs the command line once per
  further device with ``LOCAL_RANK`` 1, 2, ... (and ``NODE_RANK``, ``WORLD_SIZE``); on the
  other machines of a hand-started multi-machine run, ``NODE_RANK`` names the machine.

The detection mirrors the order in which Lightning picks its cluster environment
(torchrun, then SLURM, then its own), so both agree on which process is rank 0: the one
that owns the run folder (takes its lock, writes its files, prints the results).

Here too are the steps a process must take if it is ended while blocked where Python
cannot interrupt it (a rendezvous waiting for a rank that died): :func:`undone_on_abort`
and :func:`abort`.
"""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass

from brakedist.errors import InputError

#: Seconds a rank waits for the others (the rendezvous, and each collective operation)
#: before it gives up with one line; ``BRAKEDIST_DDP_TIMEOUT_S`` overrides it. Generous
#: for the start, where each rank imports torch and loads the data set; a training step
#: never waits for more than one batch of another rank.
DEFAULT_TIMEOUT_S = 600.0
TIMEOUT_ENV = "BRAKEDIST_DDP_TIMEOUT_S"


@dataclass(frozen=True)
class Launch:
    """How this process was started.

    Attributes:
        launcher: ``"torchrun"``, ``"slurm"``, ``"lightning"`` (Lightning's ``ddp``
            launcher, or ``NODE_RANK`` set by hand) or ``""`` (a plain command).
        main: whether this is rank 0, the process that owns the run folder.
        world: processes in the training where the launcher says (1 where it does not:
            the first process of Lightning's launcher before it starts the others).
    """

    launcher: str
    main: bool
    world: int

    @property
    def external(self) -> bool:
        """Whether a launcher started this process and its peers (none to start here)."""
        return self.world > 1


def _int(env: Mapping[str, str], key: str, default: int = 0) -> int:
    raw = env.get(key, "").strip()
    if not raw:
        return default
    try:
        value = int(raw)
    except ValueError:
        value = -1
    if value < 0:
        raise InputError(f"the environment variable {key}={raw[:20]!r} is not a whole number >= 0")
    return value


def current_launch(env: Mapping[str, str] | None = None) -> Launch:
    """How this process was started (see the module's docstring).

    One rule for every rank variable: it names a process of a launched training only
    beside a world size above it (``RANK`` and ``LOCAL_RANK`` / ``NODE_RANK`` below
    ``WORLD_SIZE``, ``SLURM_PROCID`` below ``SLURM_NTASKS``). A rank at or above its world
    (``LOCAL_RANK=1`` left in a shell, outside any launcher) would make this process a
    follower that writes nothing: it is refused.

    Args:
        env: the environment (default ``os.environ``).

    Raises:
        InputError: a rank or size variable that is not a whole number >= 0, or a rank at
            or above its world size.
    """
    env = os.environ if env is None else env
    if "TORCHELASTIC_RUN_ID" in env:
        return _launch("torchrun", {"RANK": _int(env, "RANK")}, env, "WORLD_SIZE")
    if "SLURM_NTASKS" in env and env.get("SLURM_JOB_NAME") not in ("bash", "interactive"):
        return _launch("slurm", {"SLURM_PROCID": _int(env, "SLURM_PROCID")}, env, "SLURM_NTASKS")
    if "LOCAL_RANK" in env or "NODE_RANK" in env:
        ranks = {"LOCAL_RANK": _int(env, "LOCAL_RANK"), "NODE_RANK": _int(env, "NODE_RANK")}
        return _launch("lightning", ranks, env, "WORLD_SIZE")
    return Launch("", True, 1)


def _launch(launcher: str, ranks: dict[str, int], env: Mapping[str, str], size: str) -> Launch:
    """The launch, once every rank is below the world size the launcher sets beside it."""
    world = max(1, _int(env, size, 1))
    # Lightning's children carry its rendezvous address; where it is there and no size is,
    # the launcher's own process sets the size: only a rank with neither is stray.
    sized = size in env or "MASTER_ADDR" not in env
    for key, rank in ranks.items():
        if rank >= world and sized:
            raise InputError(
                f"{key}={rank} is set, but {size} is {env.get(size, 'not set')}: no launcher "
                f"started this process as a rank of {world}; unset {key}, or start the "
                "training with torchrun, srun or --devices"
            )
    return Launch(launcher, not any(ranks.values()), world)


def is_main_process() -> bool:
    """Whether this process is rank 0 (or the only one): the one that writes and prints."""
    return current_launch().main


def timeout_s() -> float:
    """How long a rank waits for the others, seconds (:data:`DEFAULT_TIMEOUT_S`).

    Raises:
        InputError: ``BRAKEDIST_DDP_TIMEOUT_S`` that is not a positive number.
    """
    raw = os.environ.get(TIMEOUT_ENV, "").strip()
    if not raw:
        return DEFAULT_TIMEOUT_S
    try:
        value = float(raw)
    except ValueError:
        value = float("nan")
    if not 0 < value < 1e7:  # nan fails too
        raise InputError(f"{TIMEOUT_ENV}={raw[:20]!r} must be a number of seconds above 0")
    return value


_ABORT_STEPS: list[Callable[[], None]] = []
_ABORT_LOCK = threading.Lock()


@contextmanager
def undone_on_abort(step: Callable[[], None]) -> Iterator[None]:
    """Run ``step`` if :func:`abort` ends this process while the block runs.

    Args:
        step: what undoes the block's writes (a failed run's folder removed).
    """
    with _ABORT_LOCK:
        _ABORT_STEPS.append(step)
    try:
        yield
    finally:
        with _ABORT_LOCK:
            _ABORT_STEPS.remove(step)


def abort(code: int, message: str = "") -> None:
    """End this process now, from any thread: the steps of :func:`undone_on_abort`, then
    ``message`` as one ``error:`` line (none when empty), then exit status ``code``.

    For a process whose main thread waits where Python cannot interrupt it (a rendezvous
    or collective operation of torch.distributed, for a rank that is gone).

    Args:
        code: exit status.
        message: the line to print, or "" where the failing rank printed its own.
    """
    with _ABORT_LOCK:
        steps = list(reversed(_ABORT_STEPS))
    for step in steps:
        try:
            step()
        except Exception:  # ending anyway: a failed undo must not hide the cause
            pass
    if message:
        print(f"error: {message}", file=sys.stderr)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
