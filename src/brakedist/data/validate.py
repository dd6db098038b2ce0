"""Check a data set against the contract and report every problem at once."""

from __future__ import annotations

from pathlib import Path

from brakedist.data.dataset import load_checked
from brakedist.data.layout import PAPER_LENGTH
from brakedist.errors import InputError


def validate_dataset(
    path: str | Path,
    *,
    min_window: int = PAPER_LENGTH,
    cache_dir: str | Path | None = None,
    progress: bool = False,
) -> tuple[dict | None, list[str]]:
    """Check a data set, collecting all problems rather than stopping at the first.

    Sessions that parse are cached as a side effect (a later load is then instant);
    sessions that do not are never cached.

    Args:
        path: a data set folder or zip.
        min_window: the shortest acceptable valid span, in rows (one window).
        cache_dir: the session cache folder; None means the default.
        progress: show a progress bar over sessions (on stderr).

    Returns:
        (summary, problems): the data set's summary (None unless there are no problems)
        and one line per problem, each naming the file and row like :class:`InputError`.
    """
    problems: list[str] = []

    def collect(err: InputError) -> None:
        problems.append(str(err))

    ds = load_checked(path, cache_dir, progress, min_window, collect)
    if ds is None or problems:
        if not problems:
            problems.append(str(InputError("no sessions", path)))
        return None, problems
    return ds.summary(), []
