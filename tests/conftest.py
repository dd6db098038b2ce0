"""Shared fixtures: a private session cache per test and a tiny valid data set."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

TINY_FS = 25000.0
TINY_ROWS = 37500  # 1.5 s per session
TINY_VALID = (5000, 30000)  # 1.0 s valid span


def load_module(path: Path):
    """A script of the repository (benchmarks/, docs/) imported as a module, by its path."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


#: Fixtures whose one-off cost moves every test that uses them to the slow pass: the quick
#: reproduction took 167 s of an 11:20 default suite on 2 shared AVX512-BF16 cores (a
#: quarter of it; `pytest --durations`), and the AVX2-only kind ran the suite in 11:34
#: against a 10-minute goal. CI's second pass (`make test-slow`) still runs them.
SLOW_FIXTURES = {"quick_reproduction"}


@pytest.hookimpl(tryfirst=True)  # before -m 'not slow' deselects
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark every test that uses a fixture of :data:`SLOW_FIXTURES` slow."""
    for item in items:
        if SLOW_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)


@pytest.fixture(autouse=True)
def _private_cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch):
    """Point the session cache (and matplotlib's) at temp folders: never touch ~/.cache."""
    cache = tmp_path_factory.mktemp("brakedist-cache")
    monkeypatch.setenv("BRAKEDIST_CACHE", str(cache))
    monkeypatch.setenv("MPLCONFIGDIR", str(tmp_path_factory.mktemp("mpl")))
    return cache


def write_tiny_dataset(root: Path, *, seed: int = 0, zip: bool = False) -> Path:
    """Write 12 sessions (2 surfaces x 15/20/25 mph x 2) of 1.5 s noise at 25 kHz.

    Args:
        root: the data set folder to create.
        seed: noise seed.
        zip: store the sessions in brake_data_csv.zip.

    Returns:
        ``root``.
    """
    from brakedist.data.layout import SURFACES, SessionEntry, TruthRow
    from brakedist.data.writer import write_dataset

    rng = np.random.default_rng(seed)
    entries, truth = [], []
    i = 0
    for surface in SURFACES:
        for mph in (15, 20, 25):
            for _ in range(2):
                name = f"session_{i:02d}.csv"
                label = float(round(mph**2 / 20 + rng.normal(0, 1.5)))
                entries.append(SessionEntry(label, name, *TINY_VALID, float(mph), surface))
                truth.append(TruthRow(name, surface, mph * 0.44704, 0.8, label, label))
                i += 1

    def signals():
        for e in entries:
            # Offsets per speed so per-session values differ visibly.
            x = rng.normal(0, 0.01, size=(TINY_ROWS, 3)) + e.speed_mph * 1e-3
            yield e.file, x.astype(np.float32)

    return write_dataset(root, entries, signals(), TINY_FS, truth=truth, zip=zip)


@pytest.fixture(scope="session")
def _tiny_template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_tiny_dataset(tmp_path_factory.mktemp("template") / "tiny")


@pytest.fixture
def tiny_dataset(tmp_path: Path, _tiny_template: Path) -> Path:
    """A small valid data set folder of one's own (see :func:`write_tiny_dataset`)."""
    # Copying the session-wide template is ~10x cheaper than writing it again.
    return Path(shutil.copytree(_tiny_template, tmp_path / "tiny"))


@pytest.fixture(scope="session")
def quick_reproduction(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int, str]:
    """One ``brakedist reproduce --profile quick`` for the whole test session (~2 min).

    The report tests and the end-to-end test read the same run, rather than each paying
    for a reproduction of its own. Returns ``(run folder, exit code, output)``.
    """
    from typer.testing import CliRunner

    from brakedist.cli import app

    mp = pytest.MonkeyPatch()
    mp.setenv("BRAKEDIST_CACHE", str(tmp_path_factory.mktemp("cache-quick")))
    mp.setenv("MPLCONFIGDIR", str(tmp_path_factory.mktemp("mpl-quick")))
    try:
        out = tmp_path_factory.mktemp("reproduce") / "rq"
        res = CliRunner().invoke(
            app, ["reproduce", "--profile", "quick", "--out", str(out), "--quiet"]
        )
    finally:
        mp.undo()
    return out, res.exit_code, res.output
