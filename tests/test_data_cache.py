"""The session cache: served on reload, byte-identical, invalidated by a change."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from brakedist.data import cache as cache_mod
from brakedist.data import session
from brakedist.data.cache import SessionCache
from brakedist.data.dataset import load_dataset
from brakedist.data.writer import write_session_csv
from conftest import write_tiny_dataset


@pytest.fixture
def parse_calls(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Count calls to the CSV parser (every cache miss goes through it)."""
    calls: list[str] = []
    real = session.read_session_csv

    def counting(source, name):
        calls.append(name)
        return real(source, name)

    monkeypatch.setattr(session, "read_session_csv", counting)
    return calls


def test_second_load_is_served_from_cache(tiny_dataset: Path, parse_calls: list[str]):
    first = load_dataset(tiny_dataset)
    assert len(parse_calls) == 12
    copies = [np.array(first.signal(i)) for i in range(12)]
    second = load_dataset(tiny_dataset)
    assert len(parse_calls) == 12  # nothing parsed again
    for i in range(12):
        assert second.signal(i).tobytes() == copies[i].tobytes()
        assert second.sample_rate == first.sample_rate
    assert len(SessionCache().entries()) == 12


def test_changed_file_is_read_again(tiny_dataset: Path, parse_calls: list[str]):
    load_dataset(tiny_dataset)
    target = tiny_dataset / "brake_data_csv" / "session_05.csv"
    new = np.full((37500, 3), 0.25, np.float32)
    write_session_csv(target, new, 25000.0)
    ds = load_dataset(tiny_dataset)
    assert parse_calls[12:] == [str(target)]
    assert np.array_equal(ds.signal(5), new)


def test_same_size_same_mtime_change_is_caught(tiny_dataset: Path, parse_calls: list[str]):
    # A rewrite that keeps size and mtime (the racy case) must not be trusted blindly.
    target = tiny_dataset / "brake_data_csv" / "session_05.csv"
    # The racy case is a file written just before it was hashed: copytree keeps the
    # session template's mtime, which is seconds old when other tests ran first.
    os.utime(target)
    load_dataset(tiny_dataset)
    st = target.stat()
    data = bytearray(target.read_bytes())
    i = data.index(b"\n", 100) - 1
    data[i] = ord("7") if data[i] != ord("7") else ord("8")
    target.write_bytes(bytes(data))
    os.utime(target, ns=(st.st_atime_ns, st.st_mtime_ns))
    ds = load_dataset(tiny_dataset)
    assert len(parse_calls) == 13
    x, _ = session.read_session_csv(target, "t")
    assert np.array_equal(ds.signal(5), x)


def test_stat_index_skips_hashing(
    tiny_dataset: Path, monkeypatch: pytest.MonkeyPatch, parse_calls: list[str]
):
    monkeypatch.setattr(cache_mod, "RACY_NS", 0)  # files are fresh; trust them at once
    load_dataset(tiny_dataset)
    hashed: list[int] = []
    real = cache_mod.key_for_bytes
    monkeypatch.setattr(cache_mod, "key_for_bytes", lambda d: hashed.append(1) or real(d))
    load_dataset(tiny_dataset)
    assert hashed == [] and len(parse_calls) == 12


def test_copied_dataset_hits_by_content(tiny_dataset: Path, tmp_path: Path, parse_calls):
    import shutil

    load_dataset(tiny_dataset)
    copy = Path(shutil.copytree(tiny_dataset, tmp_path / "copy"))
    load_dataset(copy)
    assert len(parse_calls) == 12


def test_broken_entry_is_rebuilt(tiny_dataset: Path, parse_calls: list[str]):
    load_dataset(tiny_dataset)
    store = SessionCache()
    key = store.entries()[0]
    npy, _ = store.paths(key)
    npy.write_bytes(npy.read_bytes()[:100])  # truncated array file
    ds = load_dataset(tiny_dataset)
    assert len(parse_calls) == 13
    assert all(ds.signal(i).shape == (37500, 3) for i in range(12))


def test_zip_members_are_cached(tmp_path: Path, parse_calls: list[str]):
    root = write_tiny_dataset(tmp_path / "z", zip=True)
    a = load_dataset(root)
    b = load_dataset(root)
    assert len(parse_calls) == 12
    assert np.array_equal(a.signal(3), b.signal(3))


def test_cache_dir_argument_overrides_env(tiny_dataset: Path, tmp_path: Path):
    mine = tmp_path / "mine"
    load_dataset(tiny_dataset, cache_dir=mine)
    assert len(SessionCache(mine).entries()) == 12
    assert SessionCache().entries() == []


def test_default_dir_follows_env(monkeypatch: pytest.MonkeyPatch, tmp_path: Path):
    monkeypatch.setenv("BRAKEDIST_CACHE", str(tmp_path / "c"))
    assert cache_mod.default_cache_dir() == tmp_path / "c"
    monkeypatch.delenv("BRAKEDIST_CACHE")
    assert cache_mod.default_cache_dir() == Path.home() / ".cache" / "brakedist"


def test_npy_headers_are_read_under_one_lock(tmp_path, monkeypatch):
    """Sessions load on a thread pool, and ``np.load`` parses each ``.npy`` header with
    ``ast.literal_eval``: on CPython 3.11 two threads parsing at once can raise
    "AST constructor recursion depth mismatch" (gh-106905), so every cache read holds the
    cache's header lock while it opens the file."""
    from brakedist.data import cache

    held = []
    real = np.load

    def spy(*args, **kwargs):
        held.append(cache._NPY_HEADER_LOCK.locked())
        return real(*args, **kwargs)

    store = cache.SessionCache(tmp_path)
    key = "0" * 40
    monkeypatch.setattr(cache.np, "load", spy)
    a = np.arange(12, dtype=np.float32).reshape(4, 3)
    np.testing.assert_array_equal(store.put(key, a, 25_000.0), a)
    got, fs = store.get(key)
    np.testing.assert_array_equal(got, a)
    assert fs == 25_000.0
    assert held == [True, True]
