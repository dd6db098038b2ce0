"""Windows, the normaliser and the two split protocols."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from brakedist.data.dataset import Dataset, load_dataset
from brakedist.data.layout import (
    SessionEntry,
    speed_class,
    sweep_lengths,
    window_count,
    window_starts,
)
from brakedist.data.splits import make_split, session_folds, strata
from brakedist.data.windows import Normalizer, build_windows, gather, labels_for, to_2d
from brakedist.errors import InputError


def paper_like(n_rows: int = 40000, valid: tuple[int, int] = (2000, 38000)) -> Dataset:
    """The paper's 50 sessions (per surface 10/10/5 at 15/20/25 mph), short, in memory."""
    rng = np.random.default_rng(0)
    entries, signals = [], []
    i = 0
    for surface in ("asphalt", "concrete"):
        for mph, count in ((15, 10), (20, 10), (25, 5)):
            for _ in range(count):
                entries.append(
                    SessionEntry(mph**2 / 20 + rng.normal(), f"s{i:02d}.csv", *valid, mph, surface)
                )
                signals.append(rng.normal(0, 0.01, (n_rows, 3)).astype(np.float32))
                i += 1
    return Dataset(Path("mem"), entries, 25000.0, signals)


@pytest.fixture(scope="module")
def paper_ds() -> Dataset:
    return paper_like()


# ---- windows ------------------------------------------------------------------------


@given(st.integers(0, 100000), st.integers(2, 30000))
def test_window_count_and_starts(n: int, L: int):
    c = window_count(n, L)
    assert c == (0 if n < L else (n - L) // (L // 2) + 1)
    s = window_starts(n, L)
    assert s.dtype == np.int64 and len(s) == c
    if c:
        assert s[0] == 0 and s[-1] + L <= n and np.all(np.diff(s) == L // 2)
        assert s[-1] + L // 2 + L > n  # no room for one more


def test_window_count_examples():
    assert window_count(25000, 6288) == (25000 - 6288) // 3144 + 1 == 6
    assert window_count(100, 101) == 0
    assert window_count(10, 4, hop=1) == 7
    with pytest.raises(InputError):
        window_count(10, 1)  # hop L // 2 would be 0


def test_sweep_lengths():
    lengths = sweep_lengths()
    assert len(lengths) == 21 and lengths[0] == 100 and lengths[-1] == 25000
    assert 6288 in lengths and lengths == sorted(lengths)
    assert all(isinstance(v, int) for v in lengths)


def test_build_and_gather(tiny_dataset: Path):
    ds = load_dataset(tiny_dataset)
    t = build_windows(ds, [3, 0], 6288)
    assert len(t) == 12 and t.length == 6288
    assert t.session.tolist() == [3] * 6 + [0] * 6
    e = ds.entries[3]
    assert t.start[0] == e.valid_start and t.start[5] + 6288 <= e.valid_stop
    x = gather(ds, t)
    assert x.shape == (12, 3, 6288) and x.dtype == np.float32 and x.flags.c_contiguous
    for j in (0, 5, 7):
        s, a = int(t.session[j]), int(t.start[j])
        assert np.array_equal(x[j], ds.signal(s)[a : a + 6288].T)
    y = labels_for(ds, t)
    assert y.dtype == np.float32 and y[0] == np.float32(ds.entries[3].label_ft)
    sub = t.subset(t.session == 0)
    assert len(sub) == 6 and np.array_equal(gather(ds, sub), x[6:])
    assert gather(ds, t.subset([])).shape == (0, 3, 6288)


def test_to_2d_row_by_row():
    x = np.arange(2 * 3 * 10000, dtype=np.float32).reshape(2, 3, 10000)
    img = to_2d(x)
    assert img.shape == (2, 3, 100, 100)
    assert img[1, 2, 3, 4] == x[1, 2, 304]
    with pytest.raises(InputError):
        to_2d(np.zeros((1, 3, 6288)))


def test_normalizer(paper_ds: Dataset):
    train = [0, 5, 30]
    norm = Normalizer.fit(paper_ds, train)
    ref = np.concatenate([paper_ds.valid(i) for i in train]).astype(np.float64)
    assert np.allclose(norm.mean, ref.mean(axis=0), rtol=0, atol=1e-12)
    assert np.allclose(norm.std, ref.std(axis=0), rtol=1e-10)
    other = Normalizer.fit(paper_ds, [1])
    assert other != norm  # fitted on the given sessions only
    x = gather(paper_ds, build_windows(paper_ds, train, 6288))
    z = norm.apply(x)
    assert z.dtype == np.float32 and z.shape == x.shape
    assert abs(float(z.mean())) < 0.05 and abs(float(z.std()) - 1) < 0.05
    assert Normalizer.from_dict(norm.to_dict()) == norm
    with pytest.raises(InputError):
        Normalizer.from_dict({"mean": [0, 0], "std": [1, 1]})


# ---- splits -------------------------------------------------------------------------


def test_session_split_no_session_on_two_sides(paper_ds: Dataset):
    for fold in range(5):
        sp = make_split(paper_ds, "session", 6288, fold=fold, seed=3)
        tr, va, te = (set(sp.sessions(p).tolist()) for p in ("train", "val", "test"))
        assert not (tr & va) and not (tr & te) and not (va & te)
        assert tr | va | te == set(range(50))
        assert len(te) == 10 and len(va) == 6  # 2/2/1 per surface; 15 % of the other 40


def test_every_session_is_tested_exactly_once(paper_ds: Dataset):
    seen = Counter()
    for fold in range(5):
        seen.update(make_split(paper_ds, "session", 6288, fold=fold).sessions("test").tolist())
    assert seen == Counter({i: 1 for i in range(50)})


@pytest.mark.parametrize("seed", [0, 1, 7])
def test_strata_proportions_hold_in_every_test_fold(paper_ds: Dataset, seed: int):
    groups = strata(paper_ds)
    for fold in session_folds(paper_ds, 5, seed):
        counts = Counter(
            (paper_ds.entries[s].surface, speed_class(paper_ds.entries[s].speed_mph)) for s in fold
        )
        for key, ids in groups.items():
            assert abs(counts[key] - len(ids) / 5) < 1, (key, counts[key])


def test_validation_is_stratified_too(paper_ds: Dataset):
    sp = make_split(paper_ds, "session", 6288, fold=2)
    val = Counter(
        (paper_ds.entries[s].surface, speed_class(paper_ds.entries[s].speed_mph))
        for s in sp.sessions("val")
    )
    assert set(val) == set(strata(paper_ds)) and set(val.values()) == {1}


def test_session_split_is_deterministic(paper_ds: Dataset):
    a = make_split(paper_ds, "session", 6288, fold=1, seed=4)
    b = make_split(paper_ds, "session", 6288, fold=1, seed=4)
    c = make_split(paper_ds, "session", 6288, fold=1, seed=5)
    for part in ("train", "val", "test"):
        assert np.array_equal(getattr(a, part).start, getattr(b, part).start)
        assert np.array_equal(a.sessions(part), b.sessions(part))
    assert not np.array_equal(a.sessions("test"), c.sessions("test"))


def test_session_windows_stay_in_valid_spans(paper_ds: Dataset):
    sp = make_split(paper_ds, "session", 6288, fold=0)
    for t in (sp.train, sp.val, sp.test):
        for s, a in zip(t.session, t.start, strict=True):
            e = paper_ds.entries[s]
            assert e.valid_start <= a and a + 6288 <= e.valid_stop


def test_paper_split_leaks_and_we_can_measure_it(paper_ds: Dataset):
    sp = make_split(paper_ds, "paper", 6288, fold=0)
    n = len(sp.train) + len(sp.val) + len(sp.test)
    assert n == len(build_windows(paper_ds, range(50), 6288))
    assert len(sp.test) == round(0.15 * n) and len(sp.val) == round(0.15 * n)
    train_sessions = set(sp.sessions("train").tolist())
    leaked = np.mean([s in train_sessions for s in sp.test.session])
    assert leaked > 0.9  # nearly every test window has a sibling window in training
    # ... and overlapping ones: a test window that shares samples with a train window.
    train_keys = {(int(s), int(a)) for s, a in zip(sp.train.session, sp.train.start, strict=True)}
    overlap = [
        (int(s), int(a) - 3144) in train_keys or (int(s), int(a) + 3144) in train_keys
        for s, a in zip(sp.test.session, sp.test.start, strict=True)
    ]
    assert np.mean(overlap) > 0.5
    # Folds are different shuffles; the same fold and seed is the same split.
    other = make_split(paper_ds, "paper", 6288, fold=1)
    assert not np.array_equal(sp.test.start, other.test.start) or not np.array_equal(
        sp.test.session, other.test.session
    )
    again = make_split(paper_ds, "paper", 6288, fold=0)
    assert np.array_equal(sp.test.session, again.test.session)
    assert np.array_equal(sp.test.start, again.test.start)


def test_bad_split_arguments(paper_ds: Dataset):
    with pytest.raises(InputError, match="fold 5 out of range"):
        make_split(paper_ds, "session", 6288, fold=5)
    with pytest.raises(InputError, match="out of range"):
        make_split(paper_ds, "session", 6288, fold=-1)
    with pytest.raises(InputError, match="unknown split protocol"):
        make_split(paper_ds, "random", 6288)
    with pytest.raises(InputError):
        make_split(paper_ds, "session", 6288, k=1, fold=0)
    with pytest.raises(InputError, match="unknown split part"):
        make_split(paper_ds, "session", 6288).sessions("dev")
