"""Train / validation / test splits (docs/evaluation.md).

Two protocols, both always reported:

- ``paper``: the paper's protocol. All windows are shuffled and then cut by fractions.
  Windows overlap by 50 % and all windows of a session share its label, so nearly every
  test window has overlapping neighbours from the same session in training: the test
  error it gives is optimistic (it leaks), and we say so wherever it is shown.
- ``session``: grouped K-fold by session, stratified by (surface, nominal speed class);
  validation sessions are also held out by session. No session is on two sides. This
  is the honest number.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from brakedist.data.dataset import Dataset
from brakedist.data.layout import speed_class
from brakedist.data.windows import WindowTable, build_windows
from brakedist.errors import InputError

PROTOCOLS = ("paper", "session")
PARTS = ("train", "val", "test")


@dataclass(frozen=True)
class Split:
    """One fold of one protocol: three window tables at one length.

    Attributes:
        protocol: ``paper`` or ``session``.
        fold: the fold index.
        train: training windows.
        val: validation windows (model selection).
        test: test windows.
    """

    protocol: str
    fold: int
    train: WindowTable
    val: WindowTable
    test: WindowTable

    def sessions(self, part: str) -> np.ndarray:
        """Session ids that have windows in one part.

        Args:
            part: ``train``, ``val`` or ``test``.

        Returns:
            Sorted unique int64 session ids.
        """
        if part not in PARTS:
            raise InputError(f"unknown split part {part!r}; choose one of {', '.join(PARTS)}")
        return np.unique(getattr(self, part).session).astype(np.int64)


def strata(dataset: Dataset) -> dict[tuple[str, str], list[int]]:
    """Session ids per (surface, nominal speed class), ids ascending.

    Args:
        dataset: the loaded data set.

    Returns:
        Mapping from (surface, speed class) to session ids, keys sorted.
    """
    out: dict[tuple[str, str], list[int]] = {}
    for i, e in enumerate(dataset.entries):
        out.setdefault((e.surface, speed_class(e.speed_mph)), []).append(i)
    return dict(sorted(out.items()))


def session_folds(dataset: Dataset, k: int = 5, seed: int = 0) -> list[list[int]]:
    """Deal sessions into ``k`` folds, stratified by (surface, speed class).

    Each stratum's sessions are shuffled with the seed and dealt round-robin; the
    dealing position carries over from one stratum to the next, so fold sizes differ by
    at most one overall and every stratum's share of a fold is floor or ceil of n/k.

    Args:
        dataset: the loaded data set.
        k: number of folds (>= 2).
        seed: shuffling seed.

    Returns:
        ``k`` sorted lists of session ids.
    """
    if k < 2:
        raise InputError(f"need at least 2 folds, got k={k}")
    if dataset.n_sessions < k:
        raise InputError(f"{dataset.n_sessions} sessions cannot fill {k} folds")
    rng = np.random.default_rng(seed)
    folds: list[list[int]] = [[] for _ in range(k)]
    pos = 0
    for ids in strata(dataset).values():
        for s in rng.permutation(ids):
            folds[pos % k].append(int(s))
            pos += 1
    return [sorted(f) for f in folds]


def make_split(
    dataset: Dataset,
    protocol: str,
    L: int,
    *,
    fold: int = 0,
    k: int = 5,
    seed: int = 0,
    val_fraction: float = 0.15,
    test_fraction: float = 0.15,
) -> Split:
    """Build one fold of a split at window length ``L``.

    ``paper`` shuffles all windows of all sessions (a different shuffle per fold, from
    ``seed`` and ``fold``) and cuts train / val / test by the fractions. It leaks:
    overlapping windows of one session land on both sides, so its test error is
    optimistic. ``session`` is grouped, stratified K-fold: test is fold ``fold`` of
    :func:`session_folds`; validation is about ``val_fraction`` of the remaining
    sessions, drawn per stratum (at least one from every stratum that still has two or
    more); train is the rest. ``test_fraction`` is used by ``paper`` only (``session``
    tests on 1/k of the sessions).

    Args:
        dataset: the loaded data set.
        protocol: ``paper`` or ``session``.
        L: window length in samples.
        fold: fold index, 0 <= fold < k.
        k: number of folds.
        seed: seed of every random choice (same seed, same split).
        val_fraction: share of windows (paper) or remaining sessions (session) for validation.
        test_fraction: share of windows for test (paper only).

    Returns:
        The split.
    """
    if protocol not in PROTOCOLS:
        raise InputError(
            f"unknown split protocol {protocol!r}; choose one of {', '.join(PROTOCOLS)}"
        )
    if not 0 <= fold < k:
        raise InputError(f"fold {fold} out of range for k={k} (0..{k - 1})")
    if not (0 <= val_fraction < 1 and 0 <= test_fraction < 1 and val_fraction + test_fraction < 1):
        raise InputError(
            f"val_fraction {val_fraction} and test_fraction {test_fraction} must be in [0, 1) "
            "and sum to less than 1"
        )
    if protocol == "paper":
        return _paper_split(dataset, L, fold, seed, (val_fraction, test_fraction))
    return _session_split(dataset, L, fold, k, seed, val_fraction)


def _paper_split(
    dataset: Dataset, L: int, fold: int, seed: int, fractions: tuple[float, float]
) -> Split:
    """All windows shuffled (per fold), then cut into train / val / test by the fractions."""
    table = build_windows(dataset, list(range(dataset.n_sessions)), L)
    n = len(table)
    if n < 3:
        raise InputError(f"only {n} windows of {L} samples: too few to split")
    perm = np.random.default_rng([seed, fold]).permutation(n)
    n_test = int(round(fractions[1] * n))
    n_val = int(round(fractions[0] * n))
    test_i = np.sort(perm[:n_test])
    val_i = np.sort(perm[n_test : n_test + n_val])
    train_i = np.sort(perm[n_test + n_val :])
    return Split("paper", fold, table.subset(train_i), table.subset(val_i), table.subset(test_i))


def _session_split(
    dataset: Dataset, L: int, fold: int, k: int, seed: int, val_fraction: float
) -> Split:
    """Test: one session fold; validation: a share of each stratum's other sessions."""
    folds = session_folds(dataset, k, seed)
    test = set(folds[fold])
    rng = np.random.default_rng([seed, fold, 1])
    val: set[int] = set()
    for ids in strata(dataset).values():
        rest = [s for s in ids if s not in test]
        if len(rest) >= 2:
            n_val = min(len(rest) - 1, max(1, int(round(val_fraction * len(rest)))))
            val.update(int(s) for s in rng.choice(rest, size=n_val, replace=False))
    train = [s for s in range(dataset.n_sessions) if s not in test and s not in val]
    if not train:
        raise InputError(f"no training sessions left in fold {fold} of {k}")
    return Split(
        "session",
        fold,
        build_windows(dataset, train, L),
        build_windows(dataset, sorted(val), L),
        build_windows(dataset, sorted(test), L),
    )
