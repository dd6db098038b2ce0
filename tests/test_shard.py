"""simulate --shard i/n: shards written into one folder, in any order or at once, give the
same bytes as one run; a foreign shard and an early merge are refused."""

from __future__ import annotations

import random
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from brakedist.errors import InputError
from brakedist.sim import ProtocolConfig, simulate_dataset
from brakedist.sim.shard import SHARD_DIR, merge_shards, parse_shard

# Small and quick: 6 sessions at 5 kHz.
CFG = ProtocolConfig(sessions_per_surface=3, sample_rate=5000.0, seed=4)


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in root.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def one_run(tmp_path_factory) -> dict[str, bytes]:
    out = tmp_path_factory.mktemp("one") / "ds"
    simulate_dataset(out, CFG, progress=False, workers=1)
    return _tree(out)


def test_three_shards_in_shuffled_order_equal_one_run(tmp_path, one_run):
    out = tmp_path / "ds"
    order = [0, 1, 2]
    random.Random(1).shuffle(order)
    assert order == [1, 2, 0]  # the last shard to finish is not the last in number
    for k, i in enumerate(order):
        simulate_dataset(out, CFG, progress=False, workers=1, shard=(i, 3))
        # The index appears only with the last shard.
        assert (out / "data_entry.csv").exists() == (k == 2)
    assert not (out / SHARD_DIR).exists()
    tree = _tree(out)
    assert sorted(tree) == sorted(one_run)
    assert tree == one_run
    assert len([n for n in tree if n.startswith("brake_data_csv/")]) == 6


def test_shards_at_once_equal_one_run(tmp_path, one_run):
    out = tmp_path / "ds"
    with ThreadPoolExecutor(3) as pool:
        list(
            pool.map(
                lambda i: simulate_dataset(out, CFG, progress=False, workers=1, shard=(i, 3)),
                range(3),
            )
        )
    assert _tree(out) == one_run


def test_foreign_shard_and_early_merge_are_refused(tmp_path):
    out = tmp_path / "ds"
    simulate_dataset(out, CFG, progress=False, workers=1, shard=(1, 3))
    with pytest.raises(InputError, match="another simulation"):
        other = ProtocolConfig(sessions_per_surface=3, sample_rate=5000.0, seed=5)
        simulate_dataset(out, other, progress=False, workers=1, shard=(0, 3))
    with pytest.raises(InputError, match="another simulation"):
        simulate_dataset(out, CFG, progress=False, workers=1, shard=(0, 2))
    with pytest.raises(InputError, match="not written yet: 0/3, 2/3"):
        merge_shards(out)
    assert not (out / "data_entry.csv").exists()


@pytest.mark.parametrize("text", ["3/3", "1", "a/b", "-1/2", "0/0"])
def test_bad_shard_text(text):
    with pytest.raises(InputError):
        parse_shard(text)
