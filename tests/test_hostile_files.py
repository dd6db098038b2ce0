"""Hostile recordings, model files and options on the newer surfaces: one line, exit 2.

The same rules as ``tests/test_hostile.py``: a refusal is exit 2 with exactly one stderr
line of at most 300 characters, no traceback, nothing written outside its place, and the
child's peak RSS under a bound; an acceptance is exit 0 with nothing stray on stderr.
Classes covered: recordings whose block links loop or whose counts exceed the file (MDF4,
MDF3, TDMS), damaged ordertrack model files (and a hypothesis fuzz of their fields),
simulate's options and its workers, two writers into one folder, import's output size,
npTDMS's own warnings, windows too short for a model, and the CLI's conventions (usage
errors, Ctrl-C, ``calibrate --full-scale-g``, an 8-bit WAV refused from its header).
"""

from __future__ import annotations

import json
import math
import os
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from asammdf import MDF, Signal
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from nptdms import ChannelObject, GroupObject, TdmsWriter
from typer.testing import CliRunner

from brakedist.cli import app
from brakedist.data import formats
from brakedist.data.layout import SessionEntry
from brakedist.data.writer import write_dataset, write_session_csv
from brakedist.errors import InputError
from brakedist.models.ordertrack import OrderTracker
from test_hostile import CLI, MAX_LINE, RSS_VALIDATE_MB, assert_refused, run_cli, snapshot

AXES = ("ax_g", "ay_g", "az_g")
FS = 25_000.0
#: A refusal of a looping or over-counting file must come well within this (s).
QUICK_S = 30


def _signal(n: int = 3000, seed: int = 0) -> np.ndarray:
    return (0.01 * np.random.default_rng(seed).standard_normal((n, 3))).astype(np.float32)


def _one_line(res) -> str:
    """An in-process CLI result that is a refusal by the rules: the line it printed."""
    assert res.exit_code == 2, (res.exit_code, res.output[-2000:])
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("error: ") and len(lines[0]) <= MAX_LINE, lines[0]
    assert "Traceback" not in res.output
    assert res.stdout == ""
    return lines[0]


def _env(tmp_path: Path) -> dict:
    return {"BRAKEDIST_CACHE": str(tmp_path / "cache"), "MPLCONFIGDIR": str(tmp_path / "mpl")}


def _skips(tmp_path: Path) -> tuple[Path, ...]:
    return (tmp_path / "cache", tmp_path / "mpl")


# ---- recordings whose structure loops or over-counts -------------------------------------


def _mdf_bytes(version: str) -> bytes:
    path_dir = Path(os.environ.get("TMPDIR", "/tmp"))
    t = np.arange(3000) / FS
    x = _signal()
    mdf = MDF(version=version)
    mdf.append([Signal(x[:, j], t, name=nm, unit="g") for j, nm in enumerate(AXES)])
    out = path_dir / f"brakedist-test-{os.getpid()}-{version}.mf4"
    out = Path(mdf.save(out, overwrite=True))  # asammdf names an MDF 3 file .mdf
    mdf.close()
    data = out.read_bytes()
    out.unlink()
    return data


def _mdf4_blocks(d: bytes) -> dict[bytes, list[int]]:
    """Offsets of each MDF4 block kind, in the order the links reach them."""
    out: dict[bytes, list[int]] = {}
    todo, seen = [64], set()
    while todo:
        at = todo.pop(0)
        if at in seen or not at:
            continue
        seen.add(at)
        n = struct.unpack_from("<Q", d, at + 16)[0]
        out.setdefault(d[at + 2 : at + 4], []).append(at)
        todo.extend(struct.unpack_from(f"<{n}Q", d, at + 24))
    return out


def _link4(d: bytes, block: int, index: int, value: int) -> bytes:
    b = bytearray(d)
    struct.pack_into("<Q", b, block + 24 + 8 * index, value)
    return bytes(b)


def _last_channel(d: bytes, cns: list[int]) -> int:
    """The channel whose next link is 0: the end of the chain."""
    return next(c for c in cns if struct.unpack_from("<Q", d, c + 24)[0] == 0)


#: One link rewired: the case -> (block, link index, target), from the file's bytes and
#: the offsets of its data group, channel group and channels.
_MDF4_LINKS = {
    # the channel chain's last link back to its start
    "cn-next-to-first": lambda d, dg, cg, cns: (_last_channel(d, cns), 0, cns[0]),
    "cn-self": lambda d, dg, cg, cns: (cns[1], 0, cns[1]),
    "cn-composition-self": lambda d, dg, cg, cns: (cns[1], 1, cns[1]),
    "dg-self": lambda d, dg, cg, cns: (dg, 0, dg),
    # a channel group's next link onto its data group
    "cg-next-to-dg": lambda d, dg, cg, cns: (cg, 0, dg),
    "hd-to-hd": lambda d, dg, cg, cns: (64, 0, 64),
    "link-past-end": lambda d, dg, cg, cns: (cns[1], 0, 10**12),
    "link-mid-block": lambda d, dg, cg, cns: (cns[1], 0, cns[1] + 3),
}


def _mdf4_case(kind: str) -> bytes:
    d = _mdf_bytes("4.10")
    blocks = _mdf4_blocks(d)
    dg, cg, cns = blocks[b"DG"][0], blocks[b"CG"][0], blocks[b"CN"]
    if kind in _MDF4_LINKS:
        return _link4(d, *_MDF4_LINKS[kind](d, dg, cg, cns))
    if kind == "cycle-count":  # 2**40 records in a file of a few kB
        b = bytearray(d)
        n_links = struct.unpack_from("<Q", d, cg + 16)[0]
        struct.pack_into("<Q", b, cg + 24 + 8 * n_links + 8, 1 << 40)
        return bytes(b)
    raise AssertionError(kind)


def _mdf3_case(kind: str) -> bytes:
    d = bytearray(_mdf_bytes("3.30"))
    dg = struct.unpack_from("<I", d, 64 + 4)[0]
    cg = struct.unpack_from("<I", d, dg + 8)[0]
    cn = struct.unpack_from("<I", d, cg + 8)[0]
    if kind == "mdf3-cn-self":
        struct.pack_into("<I", d, cn + 4, cn)
    elif kind == "mdf3-dg-self":
        struct.pack_into("<I", d, dg + 4, dg)
    elif kind == "mdf3-records":
        struct.pack_into("<I", d, cg + 22, 2**32 - 1)
    return bytes(d)


def _tdms_bytes(tmp: Path) -> bytes:
    x = _signal()
    props = {"wf_increment": 1.0 / FS, "wf_start_offset": 0.0, "unit_string": "g"}
    chans = [ChannelObject("accel", nm, x[:, j], properties=props) for j, nm in enumerate(AXES)]
    path = tmp / "base.tdms"
    with TdmsWriter(path) as w:
        w.write_segment([GroupObject("accel"), *chans])
        w.write_segment([GroupObject("accel"), *chans])
    data = path.read_bytes()
    path.unlink()
    return data


def _tdms_index(d: bytes) -> int:
    """Offset of the first channel's raw data index (data type, dimension, values)."""
    at = 28 + 4
    for _ in range(3):  # '/', the group, then the first channel
        at += 4 + struct.unpack_from("<I", d, at)[0]
        header = struct.unpack_from("<I", d, at)[0]
        at += 4
        if header not in (0, 0xFFFFFFFF):
            return at
        at += 4  # its property count (0 for '/' and the group)
    raise AssertionError("no raw data index")


def _tdms_case(kind: str, tmp: Path) -> bytes:
    d = bytearray(_tdms_bytes(tmp))
    if kind == "tdms-next-segment-self":  # next segment offset 0: the segment points at itself
        struct.pack_into("<Q", d, 12, 0)
    elif kind == "tdms-raw-offset-past-end":
        struct.pack_into("<Q", d, 20, 1 << 62)
    elif kind == "tdms-object-count":
        struct.pack_into("<I", d, 28, 2**31)
    elif kind == "tdms-value-count":
        struct.pack_into("<Q", d, _tdms_index(bytes(d)) + 8, 1 << 40)
    elif kind == "tdms-version":
        struct.pack_into("<I", d, 8, 1234)
    return bytes(d)


LOOPING = {
    # name: (file suffix, bytes builder, words of the line)
    **{
        k: ("mf4", lambda tmp, k=k: _mdf4_case(k), "cycle")
        for k in ("cn-next-to-first", "cn-self", "cn-composition-self", "dg-self", "hd-to-hd")
    },
    "cg-next-to-dg": ("mf4", lambda tmp: _mdf4_case("cg-next-to-dg"), "cycle"),
    "link-past-end": ("mf4", lambda tmp: _mdf4_case("link-past-end"), "outside the file"),
    "link-mid-block": ("mf4", lambda tmp: _mdf4_case("link-mid-block"), "no block"),
    "cycle-count": ("mf4", lambda tmp: _mdf4_case("cycle-count"), "more than the file holds"),
    "mdf3-cn-self": ("mdf", lambda tmp: _mdf3_case("mdf3-cn-self"), "cycle"),
    "mdf3-dg-self": ("mdf", lambda tmp: _mdf3_case("mdf3-dg-self"), "cycle"),
    "mdf3-records": ("mdf", lambda tmp: _mdf3_case("mdf3-records"), "more than the file"),
    "tdms-next-segment-self": (
        "tdms",
        lambda tmp: _tdms_case("tdms-next-segment-self", tmp),
        "runs past the segment",
    ),
    "tdms-raw-offset-past-end": (
        "tdms",
        lambda tmp: _tdms_case("tdms-raw-offset-past-end", tmp),
        "runs past",
    ),
    "tdms-object-count": (
        "tdms",
        lambda tmp: _tdms_case("tdms-object-count", tmp),
        "do not fit",
    ),
    "tdms-value-count": (
        "tdms",
        lambda tmp: _tdms_case("tdms-value-count", tmp),
        "more than the file holds",
    ),
    "tdms-version": ("tdms", lambda tmp: _tdms_case("tdms-version", tmp), "version"),
}


@pytest.mark.parametrize("case", sorted(LOOPING))
def test_a_recording_that_loops_or_over_counts_is_one_line(tmp_path, case):
    # In process, every case: the reader's own refusal, through the one entry point.
    suffix, build, words = LOOPING[case]
    data = build(tmp_path)
    name = f"rec.{suffix}"
    t0 = time.monotonic()
    with pytest.raises(InputError, match=words) as err:
        formats.read_recording(data, name)
    assert time.monotonic() - t0 < QUICK_S
    assert str(err.value).startswith(name) and "not a readable" in str(err.value)


def _recording_dataset(root: Path, name: str, data: bytes) -> Path:
    (root / "brake_data_csv").mkdir(parents=True)
    (root / "brake_data_csv" / name).write_bytes(data)
    (root / "data_entry.csv").write_text(
        f"label_ft,file,valid_start,valid_stop,speed_mph\n20,{name},100,2900,20\n"
    )
    return root


@pytest.mark.parametrize(
    ("case", "verb"),
    [("cn-next-to-first", "import"), ("mdf3-dg-self", "validate"), ("tdms-value-count", "import")],
)
def test_cyclic_recording_ends_in_exit_2_within_seconds(tmp_path, case, verb):
    """The real CLI on a file that hung the reader at full CPU (or over-counts)."""
    suffix, build, words = LOOPING[case]
    ds = _recording_dataset(tmp_path / "ds", f"rec.{suffix}", build(tmp_path))
    before = snapshot(tmp_path, _skips(tmp_path))
    args = ["--out", tmp_path / "out"] if verb == "import" else []
    o = run_cli(verb, ds, *args, "--quiet", env=_env(tmp_path), timeout=QUICK_S)
    assert o.code != -9, f"{verb} did not end within {QUICK_S} s"
    assert_refused(o, f"rec.{suffix}", words, rss_mb=RSS_VALIDATE_MB)
    assert snapshot(tmp_path, _skips(tmp_path)) == before
    assert not (tmp_path / "out").exists()


def test_the_scans_accept_what_the_libraries_write(tmp_path):
    # The control: unchanged files (MDF 4 plain and compressed, MDF 3, two-segment TDMS)
    # pass the scans and read to the signal that was written.
    x = _signal()
    t = np.arange(3000) / FS
    for comp in (0, 2):
        mdf = MDF(version="4.10")
        mdf.append([Signal(x[:, j], t, name=nm, unit="g") for j, nm in enumerate(AXES)])
        mdf.save(tmp_path / f"c{comp}.mf4", overwrite=True, compression=comp)
        mdf.close()
        sig, fs = formats.read_recording((tmp_path / f"c{comp}.mf4").read_bytes(), "c.mf4")
        assert fs == FS and np.array_equal(sig, x)
    sig, _ = formats.read_recording(_mdf_bytes("3.30"), "s.mdf")
    assert np.array_equal(sig, x)
    sig, fs = formats.read_recording(_tdms_bytes(tmp_path), "s.tdms")
    assert fs == FS and np.array_equal(sig, np.vstack([x, x]))


def test_nptdms_warnings_never_reach_stderr(tmp_path):
    # A last segment cut short (LabVIEW died) reads with npTDMS's warning; a value count off
    # by a little is refused by the axes' lengths after npTDMS warned twice. Either way
    # stderr holds our lines only.
    d = bytearray(_tdms_bytes(tmp_path))
    second = 28 + struct.unpack_from("<Q", d, 12)[0]
    struct.pack_into("<Q", d, second + 12, 0xFFFFFFFFFFFFFFFF)
    ok = _recording_dataset(tmp_path / "ok", "s.tdms", bytes(d))
    res = CliRunner().invoke(app, ["import", str(ok), "--out", str(tmp_path / "o1"), "--quiet"])
    assert res.exit_code == 0, res.output
    assert res.stderr == ""
    d = bytearray(_tdms_bytes(tmp_path))
    struct.pack_into("<Q", d, _tdms_index(bytes(d)) + 8, 1)
    bad = _recording_dataset(tmp_path / "bad", "s.tdms", bytes(d))
    line = _one_line(CliRunner().invoke(app, ["validate", str(bad), "--quiet"]))
    assert "different numbers of samples" in line
    assert "WARNING" not in res.stderr and "[nptdms" not in res.stderr


def test_an_8_bit_wav_is_refused_from_its_header(tmp_path):
    # 100 MB of 8-bit PCM: refused before any sample is decoded (800 MB as float64).
    n = (100 << 20) // 3
    path = tmp_path / "big.wav"
    sf.write(path, np.zeros((n, 3), np.float32), 25000, subtype="PCM_U8")
    assert path.stat().st_size > 100 << 20
    ds = tmp_path / "ds"
    (ds / "brake_data_csv").mkdir(parents=True)
    path.rename(ds / "brake_data_csv" / "big.wav")
    (ds / "data_entry.csv").write_text(
        "label_ft,file,valid_start,valid_stop,speed_mph\n20,big.wav,100,9000,20\n"
    )
    o = run_cli("validate", ds, "--quiet", env=_env(tmp_path))
    assert_refused(o, "big.wav", "PCM_U8", "integer PCM", rss_mb=RSS_VALIDATE_MB + 110)


# ---- damaged ordertrack model files -----------------------------------------------------


@pytest.fixture(scope="module")
def tracker_file(tmp_path_factory) -> tuple[Path, Path, OrderTracker]:
    """A tiny fitted tracker, its file and a session CSV to predict on."""
    from test_ordertrack import _car, _sessions, _window

    rng = np.random.default_rng(0)
    amps = _car(rng)
    train = _sessions(rng, amps, 6, windows=2)
    X = train.X
    tracker = OrderTracker(FS).fit(X, train.y, train.meta())
    root = tmp_path_factory.mktemp("tracker")
    path = root / "model.npz"
    tracker.save(path)
    sig = np.concatenate([_window(rng, 9.0, amps, "asphalt").T for _ in range(2)])
    csv = root / "session.csv"
    write_session_csv(csv, sig.astype(np.float32), FS)
    return path, csv, tracker


def _arrays(path: Path) -> tuple[dict, dict[str, np.ndarray]]:
    with np.load(path) as z:
        a = {k: z[k] for k in z.files}
    return json.loads(bytes(a.pop("meta")).decode()), a


def _write(path: Path, meta: dict | bytes, arrays: dict[str, np.ndarray]) -> Path:
    blob = meta if isinstance(meta, bytes) else json.dumps(meta).encode()
    np.savez(path, meta=np.frombuffer(blob, np.uint8), **arrays)
    return path


def _flip_bits(data: bytes) -> bytes:
    b = bytearray(data)
    for i in np.random.default_rng(1).choice(len(b), 40, replace=False):
        b[i] ^= 0x20
    return bytes(b)


#: Damage to the file's bytes: the case -> the bytes written instead.
_BYTE_DAMAGE = {
    "empty": lambda data: b"",
    "truncated": lambda data: data[: len(data) // 2],
    "truncated-head": lambda data: data[:100],
    "bit-flipped": _flip_bits,
    "not-a-zip": lambda data: b"\x93NUMPY" + b"\x00" * 200,
}
#: A field of the file's meta replaced: the case -> (field, value).
_BAD_META = {
    "nested-config": ("config", json.loads("[" * 50 + "1" + "]" * 50)),
    "surfaces-duplicate": ("surfaces", ["asphalt", "asphalt"]),
}
#: A setting replaced in the meta's config: the case -> (setting, value).
_BAD_SETTINGS = {
    "setting-string": ("nsig", "3"),
    "setting-list": ("v_ref_mps", [8.9]),
    "setting-bool-as-number": ("shared_lag", 1),
    "setting-float-count": ("coarse_k", 2.5),
    "band-reversed": ("band_hz", [3000.0, 150.0]),
    "negative-reference-speed": ("v_ref_mps", -8.9),
    "unknown-setting": ("exploit", 1),
}
#: State arrays replaced: the case -> the new arrays, from the file's.
_BAD_ARRAYS = {
    "empty-templates": lambda a: {"templates": np.zeros((2, 3, 0), np.float32)},
    "empty-features": lambda a: {
        "feat_mean": np.zeros(0),
        "feat_scale": np.zeros(0),
        "surf_coef": np.zeros((2, 0)),
    },
    "empty-neighbours": lambda a: {
        "coarse_feats": np.zeros((0, 144), np.float32),
        "coarse_logv": np.zeros(0),
    },
    "negative-distance-term": lambda a: {"dist_coef": -np.abs(a["dist_coef"])},
    "zero-feature-scale": lambda a: {"feat_scale": np.zeros_like(a["feat_scale"])},
    "float-shift-range": lambda a: {"shift_range": a["shift_range"].astype(float)},
    "float-use-coarse": lambda a: {"use_coarse": a["use_coarse"].astype(float)},
    "shift-range-overflow": lambda a: {"shift_range": np.array([-(2**63), 2**63 - 1])},
}


def _damaged(src: Path, dest: Path, case: str) -> Path:
    if case in _BYTE_DAMAGE:
        dest.write_bytes(_BYTE_DAMAGE[case](src.read_bytes()))
        return dest
    meta, a = _arrays(src)
    if case == "nested-json":
        return _write(dest, b"[" * 100_000 + b"]" * 100_000, a)
    if case in _BAD_META:
        field, value = _BAD_META[case]
        meta[field] = value
    elif case in _BAD_SETTINGS:
        setting, value = _BAD_SETTINGS[case]
        meta["config"][setting] = value
    elif case in _BAD_ARRAYS:
        a.update(_BAD_ARRAYS[case](a))
    else:
        raise AssertionError(case)
    return _write(dest, meta, a)


DAMAGED = [
    "empty", "truncated", "truncated-head", "bit-flipped", "not-a-zip", "nested-json",
    "nested-config", "setting-string", "setting-list", "setting-bool-as-number",
    "setting-float-count", "band-reversed", "negative-reference-speed", "unknown-setting",
    "empty-templates", "empty-features", "empty-neighbours", "negative-distance-term",
    "zero-feature-scale", "float-shift-range", "float-use-coarse", "shift-range-overflow",
    "surfaces-duplicate",
]  # fmt: skip


@pytest.mark.parametrize("case", DAMAGED)
def test_a_damaged_tracker_file_is_one_line_at_predict(tracker_file, tmp_path, case):
    model, csv, _ = tracker_file
    bad = _damaged(model, tmp_path / "bad.npz", case)
    with pytest.raises(InputError):
        OrderTracker.load(bad)
    before = snapshot(tmp_path, ())
    line = _one_line(CliRunner().invoke(app, ["predict", str(bad), str(csv)]))
    assert "bad.npz" in line
    assert snapshot(tmp_path, ()) == before


@pytest.mark.parametrize("case", ["empty", "negative-reference-speed"])
def test_a_damaged_tracker_file_exits_2_from_the_real_cli(tracker_file, tmp_path, case):
    # The empty file printed Click's "Aborted!" (exit 1); a negative reference speed
    # predicted negative distances with exit 0.
    model, csv, _ = tracker_file
    bad = _damaged(model, tmp_path / "bad.npz", case)
    o = run_cli("predict", bad, csv, env=_env(tmp_path))
    assert "Aborted" not in o.stderr
    assert_refused(o, "bad.npz", rss_mb=RSS_VALIDATE_MB + 200)


def test_the_undamaged_tracker_file_predicts(tracker_file):
    # The control for the cases above and the fuzz below.
    model, csv, _ = tracker_file
    res = CliRunner().invoke(app, ["predict", str(model), str(csv), "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert 0 < out["median_ft"] < 1000


#: What the fuzz does to a setting or an array: each an ordinary value turned hostile.
_NUMBERS = st.sampled_from(
    [0, -1, 1, 0.5, 2.0, -1e-9, 1e-300, 1e300, float("nan"), float("inf"), -float("inf"), 10**30]
)
_VALUES = st.one_of(
    _NUMBERS,
    st.sampled_from([None, True, False, "x", "", [], [1], [1, 2], [[1]], {}, {"a": 1}]),
)


@st.composite
def _mutation(draw, meta: dict, arrays: dict[str, np.ndarray]):
    meta = json.loads(json.dumps(meta))
    arrays = dict(arrays)
    for _ in range(draw(st.integers(1, 3))):
        where = draw(st.sampled_from(["config", "meta", "array", "array-shape", "array-dtype"]))
        if where == "config":
            key = draw(st.sampled_from(sorted(meta["config"])))
            old = meta["config"][key]
            if isinstance(old, int | float) and not isinstance(old, bool) and draw(st.booleans()):
                meta["config"][key] = old * draw(_NUMBERS)
            else:
                meta["config"][key] = draw(_VALUES)
        elif where == "meta":
            key = draw(st.sampled_from(["sample_rate", "surfaces", "format"]))
            meta[key] = draw(_VALUES)
        else:
            key = draw(st.sampled_from(sorted(arrays)))
            a = arrays[key]
            if a.dtype.kind not in "fiub" and where != "array-shape":
                continue  # an earlier draw made it text ("U3"): no numbers to scale or cast
            if where == "array":
                b = np.array(a, dtype=np.float64 if a.dtype.kind == "f" else a.dtype)
                if b.size:
                    idx = draw(st.integers(0, b.size - 1))
                    flat = b.reshape(-1)
                    v = draw(_NUMBERS)
                    if b.dtype.kind in "iub":
                        v = int(v) if math.isfinite(v) and abs(v) < 2**62 else 2**62
                    else:
                        v = float(v)
                    flat[idx] = flat[idx] * v if draw(st.booleans()) else v
                    b = flat.reshape(a.shape).astype(a.dtype)
                arrays[key] = b
            elif where == "array-shape":
                arrays[key] = draw(
                    st.sampled_from([a.reshape(-1), a.reshape(-1)[:-1], a[:0], np.stack([a, a])])
                )
            else:
                arrays[key] = a.astype(draw(st.sampled_from([np.float32, np.int64, bool, "U3"])))
    return meta, arrays


def test_fuzz_tracker_file_fields(tracker_file, tmp_path):
    """Any mutation of a real file's settings and arrays either loads and predicts finite,
    positive distances, or is refused at load with an InputError: never a crash, a NaN or a
    negative distance later."""
    model, _, tracker = tracker_file
    meta, arrays = _arrays(model)
    rng = np.random.default_rng(3)
    windows = np.stack([rng.normal(0, 1e-3, (3, 6288)) for _ in range(2)]).astype(np.float32)

    @settings(
        max_examples=60,
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    )
    @given(_mutation(meta, arrays))
    def check(mutated):
        m, a = mutated
        path = _write(tmp_path / "fuzz.npz", m, a)
        try:
            loaded = OrderTracker.load(path)
        except InputError:
            return
        with np.errstate(all="ignore"):
            d = loaded.predict(windows)
        assert np.isfinite(d).all() and (d > 0).all(), (d, m["config"])

    check()


# ---- windows too short for a model ------------------------------------------------------


@pytest.mark.slow
def test_every_registered_model_takes_its_default_length():
    # The finite-output probe must not refuse what the models are built for.
    from brakedist.models.registry import check_length, default_length, list_models

    for m in list_models():
        name = getattr(m, "name", m)
        check_length(name, default_length(name))


@pytest.mark.parametrize("length", [2])
def test_specnet_refuses_windows_it_cannot_use(length):
    from brakedist.models.registry import check_length

    with pytest.raises(InputError, match=f"cannot use windows of {length} samples"):
        check_length("specnet", length)


def test_estimator_refuses_too_short_windows_at_fit_and_predict():
    from brakedist.estimator import BrakeDistanceRegressor

    rng = np.random.default_rng(0)
    y = rng.uniform(10, 30, 8)
    est = BrakeDistanceRegressor(model="specnet", preset="quick", max_epochs=1)
    with pytest.raises(InputError, match="cannot use windows of 2 samples"):
        est.fit(rng.normal(0, 0.01, (8, 3, 2)), y)
    est.fit(rng.normal(0, 0.01, (8, 3, 512)).astype(np.float32), y)
    for bad in (2,):
        with pytest.raises(InputError, match=f"cannot use windows of {bad} samples"):
            est.predict(rng.normal(0, 0.01, (2, 3, bad)))
    for good in (64, 512):  # what it can use still predicts, finite
        assert np.isfinite(est.predict(rng.normal(0, 0.01, (2, 3, good)))).all()


# ---- simulate: its options, its workers, one writer per folder --------------------------

_SIM = ["--sessions-per-surface", "1", "--speeds-mph", "20", "--sample-rate", "5000", "--quiet"]


@pytest.mark.parametrize(
    ("option", "value", "needle"),
    [
        ("--sample-rate", "nan", "--sample-rate"),
        ("--sample-rate", "inf", "--sample-rate"),
        ("--sample-rate", "-inf", "--sample-rate"),
        ("--sample-rate", "1e12", "--sample-rate"),
        ("--speeds-mph", "nan", "--speeds-mph"),
        ("--speeds-mph", "20,inf", "--speeds-mph"),
        ("--speed-tolerance-mph", "nan", "--speed-tolerance-mph"),
        ("--seed", "-1", "--seed"),
        ("--car-seed", "-3", "--car-seed"),
        ("--sessions-per-surface", "1000000000", "--sessions-per-surface"),
    ],
)
def test_simulate_refuses_numbers_it_cannot_record(tmp_path, option, value, needle):
    before = snapshot(tmp_path, ())
    res = CliRunner().invoke(app, ["simulate", str(tmp_path / "d"), *_SIM, option, value])
    assert needle in _one_line(res)
    assert snapshot(tmp_path, ()) == before and not (tmp_path / "d").exists()


def _children(pid: int) -> list[int]:
    """Live child processes of ``pid`` (a zombie waiting for its reaper is not live)."""
    out = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            status = (p / "status").read_text()
        except OSError:
            continue
        fields = dict(ln.split(":\t", 1) for ln in status.splitlines() if ":\t" in ln)
        if fields.get("PPid", "").strip() == str(pid) and not fields["State"].startswith("Z"):
            out.append(int(p.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/status").read_text().split("State:\t")[1][0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def _start_simulate(out: Path, tmp_path: Path, n: str = "4", *more: str) -> subprocess.Popen:
    args = ["simulate", out, "--sessions-per-surface", n, "--quiet", *more]
    return subprocess.Popen(
        [sys.executable, "-c", CLI, *map(str, args)],
        env={**os.environ, **_env(tmp_path), "BRAKEDIST_TEST_RSS": str(tmp_path / "rss")},
        stderr=subprocess.PIPE,
    )


def _workers_of(p: subprocess.Popen, deadline_s: float = 60) -> list[int]:
    deadline = time.monotonic() + deadline_s
    while time.monotonic() < deadline:
        kids = _children(p.pid)
        if len(kids) >= 2:
            return kids
        assert p.poll() is None, p.stderr.read().decode()
        time.sleep(0.05)
    raise AssertionError("no worker processes started")


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads /proc")
def test_a_terminated_simulate_takes_its_workers_along(tmp_path):
    p = _start_simulate(tmp_path / "d", tmp_path)
    workers = _workers_of(p)
    p.send_signal(signal.SIGTERM)
    assert p.wait(30) == 128 + signal.SIGTERM
    deadline = time.monotonic() + 10
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_alive(w) for w in workers), workers
    assert not (tmp_path / "d").exists()  # the folder it had claimed, still empty, is gone


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads /proc")
@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGINT])
def test_a_killed_or_interrupted_simulate_leaves_no_workers(tmp_path, how):
    p = _start_simulate(tmp_path / "d", tmp_path)
    workers = _workers_of(p)
    p.send_signal(how)
    code = p.wait(30)
    if how == signal.SIGINT:
        assert code == 130
        lines = [ln for ln in p.stderr.read().decode().splitlines() if ln.strip()]
        assert lines == ["error: interrupted"], lines
    deadline = time.monotonic() + 10
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_alive(w) for w in workers), workers


def test_a_second_simulate_into_the_same_new_folder_is_refused(tmp_path):
    out = tmp_path / "d"
    first = _start_simulate(out, tmp_path, "2", "--sample-rate", "10000")
    deadline = time.monotonic() + 60
    while not out.exists():  # the first has claimed the folder
        assert time.monotonic() < deadline and first.poll() is None
        time.sleep(0.02)
    second = run_cli(
        "simulate", out, "--sessions-per-surface", "2", "--sample-rate", "5000", "--quiet",
        env=_env(tmp_path),
    )  # fmt: skip
    # Refused either way: while the first runs, by its lock; once it is done, as not empty.
    line = assert_refused(second, "d", rss_mb=RSS_VALIDATE_MB)
    assert "another brakedist process" in line or "not empty" in line, line
    assert first.wait(120) == 0, first.stderr.read().decode()
    names = sorted(p.name for p in out.iterdir())
    assert names == ["brake_data_csv", "data_entry.csv", "simulation.json", "truth.csv"]
    assert len(list((out / "brake_data_csv").iterdir())) == 4
    assert '"sample_rate": 10000.0' in (out / "simulation.json").read_text()  # the first's


def _entries() -> tuple[list[SessionEntry], list[tuple[str, np.ndarray]]]:
    return [SessionEntry(20.0, "a.csv", 0, 100, 20.0, "asphalt")], [("a.csv", _signal(200))]


def test_a_folder_another_process_writes_is_refused_by_every_writer(tmp_path):
    # What a first writer holds (the same flock), held here through another descriptor.
    import fcntl

    out = tmp_path / "busy"
    out.mkdir()
    fd = os.open(out, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        entries, sig = _entries()
        with pytest.raises(InputError, match="another brakedist process"):
            write_dataset(out, entries, sig, 1000.0)
        ds = tmp_path / "src"
        write_dataset(ds, entries, sig, 1000.0)
        res = CliRunner().invoke(app, ["import", str(ds), "--out", str(out), "--quiet"])
        assert "another brakedist process" in _one_line(res)
        res = CliRunner().invoke(app, ["simulate", str(out), *_SIM])
        assert "another brakedist process" in _one_line(res)
    finally:
        os.close(fd)
    assert list(out.iterdir()) == []
    write_dataset(out, *_entries(), 1000.0)  # free again: the next writer goes ahead
    assert (out / "data_entry.csv").is_file()


# ---- import: nothing written that the reader would refuse -------------------------------


def _wav_dataset(root: Path, fs: int, n: int) -> Path:
    (root / "brake_data_csv").mkdir(parents=True)
    sf.write(root / "brake_data_csv" / "s.wav", _signal(n), fs, subtype="FLOAT")
    (root / "data_entry.csv").write_text(
        f"label_ft,file,valid_start,valid_stop,speed_mph\n20,s.wav,10,{n - 10},20\n"
    )
    return root


@pytest.mark.parametrize(
    ("fs", "n", "rate", "cap_mb"),
    [(25, 10_000, "25000", None), (100, 4_000, "25000", "16"), (1000, 30_000, "100000", "64")],
)
def test_import_refuses_a_session_the_reader_would_refuse_before_writing(
    tmp_path, monkeypatch, fs, n, rate, cap_mb
):
    # A 25 Hz WAV upsampled 1000x was a 392 MB session that validate then refused.
    if cap_mb:
        monkeypatch.setenv("BRAKEDIST_MAX_SESSION_MB", cap_mb)
    ds = _wav_dataset(tmp_path / "ds", fs, n)
    before = snapshot(tmp_path, ())
    t0 = time.monotonic()
    res = CliRunner().invoke(
        app, ["import", str(ds), "--out", str(tmp_path / "out"), "--sample-rate", rate, "--quiet"]
    )
    line = _one_line(res)
    assert "over the reader's limit" in line and "row 1" in line
    assert time.monotonic() - t0 < 20  # refused from the row count, never converted
    assert snapshot(tmp_path, ()) == before and not (tmp_path / "out").exists()


def test_the_writer_drops_a_data_set_with_a_session_over_the_cap(tmp_path, monkeypatch):
    monkeypatch.setenv("BRAKEDIST_MAX_SESSION_MB", "0.01")
    entries, sig = _entries()
    sig = [("a.csv", _signal(2000))]  # ~60 kB of CSV, over a 10 kB cap
    for zip_ in (False, True):
        with pytest.raises(InputError, match="not written"):
            write_dataset(tmp_path / "d", entries, sig, 1000.0, zip=zip_)
        assert list(tmp_path.iterdir()) == []


# ---- the CLI's conventions --------------------------------------------------------------

USAGE = [
    (["train", "--bogus"], "No such option"),
    (["simulate"], "Missing argument"),
    (["simulate", "d", "--sample-rate", "fast"], "--sample-rate"),
    (["validate", "d", "--window-length", "0"], "--window-length"),
    (["no-such-command"], "No such command"),
    (["predict", "only-one-argument"], "Missing argument"),
    (["import", "d"], "Missing option"),
]


@pytest.mark.parametrize(("args", "needle"), USAGE, ids=[" ".join(a) for a, _ in USAGE])
def test_a_usage_error_is_one_line(args, needle):
    line = _one_line(CliRunner().invoke(app, args))
    assert needle in line and "--help" in line
    assert "─" not in line and "╭" not in line  # not Click's box


def test_usage_errors_from_the_real_cli(tmp_path):
    o = run_cli("simulate", tmp_path / "d", "--speeds-mph", env=_env(tmp_path))
    assert_refused(o, "--speeds-mph", rss_mb=RSS_VALIDATE_MB)
    o = run_cli(env=_env(tmp_path))  # bare `brakedist`: the help, as before
    assert o.code == 2 and "Usage" in o.stdout and "Traceback" not in o.stderr


def test_ctrl_c_in_a_command_is_one_line_and_exit_130(tmp_path, monkeypatch):
    from brakedist.data import validate as validate_mod

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(validate_mod, "validate_dataset", interrupted)
    res = CliRunner().invoke(app, ["validate", str(tmp_path), "--quiet"])
    assert res.exit_code == 130
    assert [ln for ln in res.stderr.splitlines() if ln.strip()] == ["error: interrupted"]


def test_ctrl_c_a_library_turns_into_exit_1_is_still_130(tmp_path, monkeypatch):
    # Lightning catches the KeyboardInterrupt, shuts down and calls exit(1): with no
    # message, train exited 1. The signal itself decides.
    from brakedist.data import validate as validate_mod

    def like_lightning(*a, **k):
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(5)
        except KeyboardInterrupt:
            sys.exit(1)

    monkeypatch.setattr(validate_mod, "validate_dataset", like_lightning)
    # What was there before (Python's default handler; SIG_IGN where the test run itself
    # was started in the background by a shell) must be put back.
    before = signal.getsignal(signal.SIGINT)
    res = CliRunner().invoke(app, ["validate", str(tmp_path), "--quiet"])
    assert res.exit_code == 130
    assert [ln for ln in res.stderr.splitlines() if ln.strip()] == ["error: interrupted"]
    assert threading.current_thread() is threading.main_thread()
    assert signal.getsignal(signal.SIGINT) is before  # put back


@pytest.mark.slow
def test_ctrl_c_during_train_is_one_line_and_exit_130(tmp_path):
    from conftest import write_tiny_dataset

    ds = write_tiny_dataset(tmp_path / "tiny")
    out = tmp_path / "run"
    args = ["train", ds, "--model", "linear", "--preset", "quick", "--epochs", "200",
            "--quiet", "--out", out]  # fmt: skip
    p = subprocess.Popen(
        [sys.executable, "-c", CLI, *map(str, args)],
        env={**os.environ, **_env(tmp_path), "BRAKEDIST_TEST_RSS": str(tmp_path / "rss")},
        stderr=subprocess.PIPE,
        stdout=subprocess.PIPE,
    )
    deadline = time.monotonic() + 240
    while not (out / "last.ckpt").exists():  # an epoch is done: Lightning's loop runs
        assert time.monotonic() < deadline and p.poll() is None, p.stderr.read().decode()
        time.sleep(0.1)
    p.send_signal(signal.SIGINT)
    assert p.wait(120) == 130
    lines = [ln for ln in p.stderr.read().decode().splitlines() if ln.strip()]
    assert lines == ["error: interrupted"], lines


@pytest.mark.parametrize("value", ["nan", "0", "-5", "inf", "1e9"])
def test_calibrate_refuses_a_full_scale_that_is_no_range(tmp_path, value):
    from brakedist.deploy.conformal_run import calibrate_run

    with pytest.raises(InputError, match="--full-scale-g"):
        calibrate_run(tmp_path / "run", tmp_path / "data", full_scale_g=float(value))
    run = tmp_path / "run"
    run.mkdir()
    res = CliRunner().invoke(
        app, ["calibrate", str(run), "--data", str(tmp_path), "--full-scale-g", value]
    )
    assert "--full-scale-g" in _one_line(res)
    assert not (run / "calibration.json").exists()
