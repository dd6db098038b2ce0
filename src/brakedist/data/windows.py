"""Windows over the valid spans of sessions, and the per-channel normaliser.

A window is ``length`` consecutive samples of one session, all three channels; windows
overlap by 50 % (hop = length // 2) as in the paper, and each carries its session's label.
Windows are stored as (session, absolute start) index tables, never as copies, and cut
out of the memory-mapped sessions only when a batch needs them (:func:`gather`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from brakedist.data.dataset import Dataset
from brakedist.data.layout import window_starts
from brakedist.errors import InputError


@dataclass(frozen=True)
class WindowTable:
    """Windows as indices: row j is ``session[j]``'s samples ``[start[j], start[j] + length)``.

    Attributes:
        session: int64 session ids (indices into ``Dataset.entries``).
        start: int64 absolute start rows into the session's CSV.
        length: window length in samples.
    """

    session: np.ndarray
    start: np.ndarray
    length: int

    def __len__(self) -> int:
        return int(self.session.shape[0])

    def subset(self, mask_or_idx: np.ndarray | Sequence[int]) -> WindowTable:
        """The windows selected by a boolean mask or an index array.

        Args:
            mask_or_idx: boolean mask of len(self), or integer indices.

        Returns:
            A new table (copies of the index arrays).
        """
        sel = np.asarray(mask_or_idx)
        if sel.dtype != np.bool_:
            sel = sel.astype(np.int64)  # an empty list arrives as float64
        return WindowTable(self.session[sel].copy(), self.start[sel].copy(), self.length)


def build_windows(
    dataset: Dataset, sessions: Sequence[int], L: int, hop: int | None = None
) -> WindowTable:
    """All windows of length ``L`` inside the valid spans of the given sessions.

    Args:
        dataset: the loaded data set.
        sessions: session ids to cut.
        L: window length in samples.
        hop: step between starts; None means ``L // 2``.

    Returns:
        The windows, ordered by the given sessions and then by start.
    """
    ses, sts = [], []
    for s in sessions:
        e = dataset.entries[int(s)]
        rel = window_starts(e.valid_stop - e.valid_start, L, hop)
        ses.append(np.full(rel.shape, int(s), dtype=np.int64))
        sts.append(rel + e.valid_start)
    if not ses:
        empty = np.zeros(0, dtype=np.int64)
        return WindowTable(empty, empty.copy(), int(L))
    return WindowTable(np.concatenate(ses), np.concatenate(sts), int(L))


def union_tables(a: WindowTable, b: WindowTable) -> WindowTable:
    """Two window tables of one length as one (training plus validation windows).

    Args:
        a: the first table.
        b: the second, of the same window length.
    """
    if a.length != b.length:
        raise ValueError(f"window lengths differ: {a.length} and {b.length}")
    return WindowTable(
        np.concatenate([a.session, b.session]), np.concatenate([a.start, b.start]), a.length
    )


def gather(dataset: Dataset, table: WindowTable, context: int = 0) -> np.ndarray:
    """Cut the windows out of the sessions, channels first, with their context if asked.

    Args:
        dataset: the loaded data set.
        table: the windows to cut.
        context: samples before each window to include (a model's context): only from the
            session's valid span, never after the window's end; NaN where the span began
            later.

    Returns:
        float32 array (N, 3, context + L).
    """
    if context:
        return _gather_context(dataset, table, int(context))
    L = table.length
    out = np.empty((len(table), 3, L), dtype=np.float32)
    if len(table) == 0:
        return out
    for s in np.unique(table.session):
        rows = np.flatnonzero(table.session == s)
        sig = dataset.signal(int(s))  # (n, 3) memmap
        # (n - L + 1, 3, L) strided view: one fancy-index copies all windows at once.
        view = np.lib.stride_tricks.sliding_window_view(sig, L, axis=0)
        out[rows] = view[table.start[rows]]
    return out


def _gather_context(dataset: Dataset, table: WindowTable, context: int) -> np.ndarray:
    """:func:`gather` with ``context`` samples before each window, NaN before the valid span."""
    L = table.length
    out = np.full((len(table), 3, context + L), np.nan, dtype=np.float32)
    for s in np.unique(table.session):
        rows = np.flatnonzero(table.session == s)
        sig = dataset.signal(int(s))
        first = dataset.entries[int(s)].valid_start
        for j in rows:
            end = int(table.start[j]) + L
            lo = max(first, end - context - L)
            out[j, :, context + L - (end - lo) :] = sig[lo:end].T
    return out


def labels_for(dataset: Dataset, table: WindowTable) -> np.ndarray:
    """Each window's label (its session's braking distance in ft).

    Args:
        dataset: the loaded data set.
        table: the windows.

    Returns:
        float32 array (N,).
    """
    return dataset.labels[table.session].astype(np.float32)


def to_2d(x: np.ndarray) -> np.ndarray:
    """Reshape 10,000-sample windows to 100 x 100 images, row by row (the paper's 2D input).

    Args:
        x: array (..., 3, 10000).

    Returns:
        A view (..., 3, 100, 100).
    """
    if x.shape[-1] != 10000:
        raise InputError(f"the 2D input needs windows of 10000 samples, got {x.shape[-1]}")
    return x.reshape(*x.shape[:-1], 100, 100)


@dataclass(frozen=True)
class Normalizer:
    """Per-channel standardisation fitted on training sessions only.

    Attributes:
        mean: per-channel mean (ax, ay, az) in g.
        std: per-channel standard deviation in g.
    """

    mean: tuple[float, float, float]
    std: tuple[float, float, float]

    @classmethod
    def fit(cls, dataset: Dataset, sessions: Sequence[int]) -> Normalizer:
        """Fit over the valid spans of ``sessions`` (float64 accumulation).

        Args:
            dataset: the loaded data set.
            sessions: the session ids to fit on (the training sessions).

        Returns:
            The fitted normaliser.
        """
        # Chan et al.'s pairwise merge of (count, mean, M2) per chunk: exact in float64
        # and never materialises more than one chunk of float64 at a time.
        n_tot, mean_tot, m2_tot = 0, np.zeros(3), np.zeros(3)
        chunk = 1 << 20
        for s in sessions:
            v = dataset.valid(int(s))
            for a in range(0, v.shape[0], chunk):
                x = np.asarray(v[a : a + chunk], dtype=np.float64)
                n = x.shape[0]
                m = x.mean(axis=0)
                m2 = ((x - m) ** 2).sum(axis=0)
                delta = m - mean_tot
                tot = n_tot + n
                mean_tot = mean_tot + delta * (n / tot)
                m2_tot = m2_tot + m2 + delta**2 * (n_tot * n / tot)
                n_tot = tot
        if n_tot == 0:
            raise InputError("cannot fit the normaliser: no samples in the given sessions")
        std = np.sqrt(m2_tot / n_tot)
        # A dead channel (std 0) is left unscaled rather than divided by zero.
        std = np.where(std > 0, std, 1.0)
        return cls(
            tuple(float(v) for v in mean_tot),  # type: ignore[arg-type]
            tuple(float(v) for v in std),  # type: ignore[arg-type]
        )

    @classmethod
    def from_windows(cls, x: np.ndarray) -> Normalizer:
        """Fit over every sample of a stack of windows (the estimator's training cases).

        Overlapping windows count a sample once per window that holds it, which is what
        the model sees; a session-span fit (:meth:`fit`) needs the sessions themselves.

        Args:
            x: array (N, 3, L) in g, N >= 1.

        Returns:
            The fitted normaliser.

        Raises:
            InputError: no window, or not 3 channels on axis 1.
        """
        if x.ndim != 3 or x.shape[1] != 3 or x.shape[0] == 0 or x.shape[2] == 0:
            raise InputError(f"cannot fit the normaliser on windows of shape {x.shape}")
        # Chunks of windows in float64: exact enough, and never a float64 copy of all of X.
        n_tot, s1, s2 = 0, np.zeros(3), np.zeros(3)
        step = max(1, (1 << 22) // (3 * x.shape[2]))
        for a in range(0, x.shape[0], step):
            c = np.asarray(x[a : a + step], dtype=np.float64)
            s1 += c.sum(axis=(0, 2))
            n_tot += c.shape[0] * c.shape[2]
        mean = s1 / n_tot
        for a in range(0, x.shape[0], step):
            c = np.asarray(x[a : a + step], dtype=np.float64) - mean[None, :, None]
            s2 += (c**2).sum(axis=(0, 2))
        std = np.sqrt(s2 / n_tot)
        std = np.where(std > 0, std, 1.0)  # a dead channel is left unscaled, as in fit()
        return cls(
            tuple(float(v) for v in mean),  # type: ignore[arg-type]
            tuple(float(v) for v in std),  # type: ignore[arg-type]
        )

    def apply(self, x: np.ndarray) -> np.ndarray:
        """Standardise windows.

        Args:
            x: array (..., 3, L), channels on the second-to-last axis.

        Returns:
            float32 array of the same shape.
        """
        mean = np.asarray(self.mean, dtype=np.float32)[:, None]
        std = np.asarray(self.std, dtype=np.float32)[:, None]
        return ((x - mean) / std).astype(np.float32, copy=False)

    def to_dict(self) -> dict[str, list[float]]:
        """JSON-ready form, stored in checkpoints.

        Returns:
            ``{"mean": [...], "std": [...]}``.
        """
        return {"mean": list(self.mean), "std": list(self.std)}

    @classmethod
    def from_dict(cls, d: dict) -> Normalizer:
        """Inverse of :meth:`to_dict`.

        Args:
            d: a dict with three-element ``mean`` and ``std`` lists.

        Returns:
            The normaliser.
        """
        try:
            mean = tuple(float(v) for v in d["mean"])
            std = tuple(float(v) for v in d["std"])
        except (KeyError, TypeError, ValueError) as err:
            raise InputError(f"bad normaliser record: {err}") from None
        if len(mean) != 3 or len(std) != 3 or not all(s > 0 for s in std):
            raise InputError("bad normaliser record: need 3 means and 3 positive stds")
        return cls(mean, std)  # type: ignore[arg-type]
