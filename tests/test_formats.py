"""Recordings (MDF4, TDMS, WAV, mapped CSV): each written by its own library, read to the
same windows as the CSV path; `brakedist import`; bad recordings exit 2 with one line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from asammdf import MDF, Signal
from nptdms import ChannelObject, GroupObject, TdmsWriter
from typer.testing import CliRunner

from brakedist.cli import app
from brakedist.data import formats
from brakedist.data.convert import import_dataset
from brakedist.data.dataset import load_dataset
from brakedist.data.layout import SessionEntry
from brakedist.data.resample import resample, resample_ratio
from brakedist.data.session import read_session
from brakedist.data.windows import build_windows, gather
from brakedist.data.writer import write_dataset, write_session_csv
from brakedist.errors import InputError
from brakedist.estimator import BrakeDistanceRegressor
from brakedist.predict import predict_session
from brakedist.units import G

AXES = ("ax_g", "ay_g", "az_g")
N = 30_000
SPAN = (4_000, 26_000)


def signal(seed: int = 0, n: int = N) -> np.ndarray:
    """(n, 3) float32 in g: noise plus a tone, so resampling has something to move."""
    rng = np.random.default_rng(seed)
    t = np.arange(n)[:, None]
    x = 0.01 * rng.standard_normal((n, 3)) + 0.02 * np.sin(2 * np.pi * t / [57, 91, 133])
    return x.astype(np.float32)


def write_mf4(path: Path, x: np.ndarray, fs: float, names=AXES, unit: str = "g") -> Path:
    t = np.arange(len(x)) / fs
    mdf = MDF(version="4.10")
    mdf.append([Signal(x[:, j], t, name=nm, unit=unit) for j, nm in enumerate(names)])
    mdf.save(path, overwrite=True)
    mdf.close()
    return path


def write_tdms(
    path: Path, x: np.ndarray, fs: float | None, names=AXES, unit: str | None = "g"
) -> Path:
    props = {} if fs is None else {"wf_increment": 1.0 / fs, "wf_start_offset": 0.0}
    if unit is not None:
        props["unit_string"] = unit
    chans = [ChannelObject("accel", nm, x[:, j], properties=props) for j, nm in enumerate(names)]
    with TdmsWriter(path) as w:
        w.write_segment([GroupObject("accel"), *chans])
    return path


def write_wav(path: Path, x: np.ndarray, fs: float, subtype: str = "FLOAT") -> Path:
    sf.write(path, x, int(fs), subtype=subtype)
    return path


WRITERS = {"mf4": write_mf4, "tdms": write_tdms, "wav": write_wav}


@pytest.mark.parametrize("suffix", ["mf4", "tdms", "wav"])
def test_reader_round_trips_its_own_library(tmp_path: Path, suffix: str):
    x = signal()
    p = WRITERS[suffix](tmp_path / f"s.{suffix}", x, 25_000.0)
    sig, fs = read_session(p, str(p))
    assert fs == 25_000.0 and sig.dtype == np.float32 and sig.flags.c_contiguous
    assert np.abs(sig - x).max() <= 1e-6


def _datasets(tmp_path: Path, suffix: str, fs: float) -> tuple[Path, Path]:
    """The same two sessions as a CSV data set and as a data set of recordings."""
    xs = [signal(0), signal(1)]
    entries = [
        SessionEntry(12.0, "s0.csv", *SPAN, 15.0, "asphalt"),
        SessionEntry(30.0, "s1.csv", *SPAN, 25.0, "concrete"),
    ]
    pairs = zip([e.file for e in entries], xs, strict=True)
    csv_ds = write_dataset(tmp_path / "csv", entries, pairs, fs)
    rec = tmp_path / "rec"
    (rec / "brake_data_csv").mkdir(parents=True)
    text = (csv_ds / "data_entry.csv").read_text().replace(".csv,", f".{suffix},")
    (rec / "data_entry.csv").write_text(text)
    for i, x in enumerate(xs):
        WRITERS[suffix](rec / "brake_data_csv" / f"s{i}.{suffix}", x, fs)
    return csv_ds, rec


def _windows(ds_path: Path, length: int = 4096) -> np.ndarray:
    ds = load_dataset(ds_path)
    return gather(ds, build_windows(ds, range(ds.n_sessions), length))


@pytest.mark.parametrize("suffix", ["mf4", "tdms", "wav"])
def test_recordings_give_the_csv_windows_directly_and_after_import(tmp_path: Path, suffix: str):
    # 48 kHz: the audio DAQ rate; 25/48 is a ratio resample_poly must really compute.
    csv_ds, rec = _datasets(tmp_path, suffix, 48_000.0)
    # data_entry.csv naming .mf4/.tdms/.wav: the data layer reads them as it reads CSV.
    direct = _windows(rec)
    assert direct.shape[0] > 0 and np.abs(direct - _windows(csv_ds)).max() <= 1e-6
    # brakedist import: both resampled to 25 kHz the same way, then the same windows.
    a = import_dataset(csv_ds, tmp_path / "a")
    b = import_dataset(rec, tmp_path / "b")
    wa, wb = _windows(a), _windows(b)
    assert wa.shape == wb.shape and wa.shape[0] > 0
    assert np.abs(wa - wb).max() <= 1e-6
    ds = load_dataset(b)
    assert ds.sample_rate == 25_000.0 and ds.files == ["s0.csv", "s1.csv"]
    # The valid span keeps its times: 4000 / 48 kHz = 2083.3 rows -> 2084 at 25 kHz.
    assert (ds.entries[0].valid_start, ds.entries[0].valid_stop) == (2084, 13541)


def test_resampling_matches_resample_poly_and_keeps_a_tone():
    fs_in = 48_000.0
    t = np.arange(48_000) / fs_in
    x = np.stack([np.sin(2 * np.pi * 300 * t)] * 3, axis=1).astype(np.float32)
    y = resample(x, fs_in, 25_000.0)
    assert y.shape == (25_000, 3)
    # A 300 Hz tone (the tread-pitch band) survives: same amplitude away from the edges.
    t2 = np.arange(25_000) / 25_000.0
    ref = np.sin(2 * np.pi * 300 * t2)
    assert np.abs(y[1000:-1000, 0] - ref[1000:-1000]).max() < 1e-3
    assert resample_ratio(25_000.0, 25_000.0) == (1, 1)
    with pytest.raises(InputError, match="ratio"):
        resample_ratio(25_000.3, 25_000.0)


def test_units_and_column_maps(tmp_path: Path):
    x = signal()
    ms2 = (x.astype(np.float64) * G).astype(np.float32)
    # MDF4 and TDMS say their unit: m/s^2 is converted without options.
    for p in (
        write_mf4(tmp_path / "u.mf4", ms2, 25_000.0, unit="m/s^2"),
        write_tdms(tmp_path / "u.tdms", ms2, 25_000.0, unit="m/s²"),
    ):
        sig, _ = read_session(p, str(p))
        assert np.abs(sig - x).max() <= 1e-6, p
    # A WAV says nothing: --units does.
    p = write_wav(tmp_path / "u.wav", ms2, 25_000.0)
    sig, _ = formats.read_recording(p.read_bytes(), "u.wav", units="m/s2")
    assert np.abs(sig - x).max() <= 1e-6
    # Other channel names, through --columns (the MDF's clock is its master channel).
    p = write_mf4(tmp_path / "c.mf4", x, 25_000.0, names=("AccX", "AccY", "AccZ"))
    cmap = formats.ChannelMap.parse(",AccX,AccY,AccZ")
    sig, fs = formats.read_recording(p.read_bytes(), "c.mf4", columns=cmap)
    assert fs == 25_000.0 and np.abs(sig - x).max() <= 1e-6
    # A TDMS without waveform timing, clocked by a named time channel.
    t = (np.arange(N) / 25_000.0)[:, None]
    p = write_tdms(tmp_path / "t.tdms", np.hstack([t, x]), None, names=("t", *AXES))
    sig, fs = formats.read_recording(p.read_bytes(), "t.tdms", columns=formats.ChannelMap("t"))
    assert fs == 25_000.0 and np.abs(sig - x).max() <= 1e-6


def test_import_a_mapped_csv_in_m_per_s2(tmp_path: Path):
    x = signal()
    src = tmp_path / "src"
    (src / "brake_data_csv").mkdir(parents=True)
    (src / "data_entry.csv").write_text(
        "label_ft,file,valid_start,valid_stop,speed_mph\n12,log.csv,4000,26000,15\n"
    )
    t = np.arange(N) / 25_000.0
    a = x.astype(np.float64) * G
    rows = ["time,accx,accy,accz,temp"] + [
        f"{t[i]:.9f},{a[i, 0]:.17g},{a[i, 1]:.17g},{a[i, 2]:.17g},20" for i in range(N)
    ]
    (src / "brake_data_csv" / "log.csv").write_text("\n".join(rows) + "\n")
    r = CliRunner().invoke(
        app,
        ["import", str(src), "--out", str(tmp_path / "o"), "--columns", "time,accx,accy,accz"]
        + ["--units", "m/s2", "--quiet"],
    )
    assert r.exit_code == 0, r.output
    ds = load_dataset(tmp_path / "o")
    assert np.abs(ds.signal(0) - x).max() <= 1e-6


def _bad(tmp_path: Path, name: str, write) -> Path:
    src = tmp_path / "bad"
    (src / "brake_data_csv").mkdir(parents=True)
    (src / "data_entry.csv").write_text(
        f"label_ft,file,valid_start,valid_stop,speed_mph\n12,{name},4000,26000,15\n"
    )
    write(src / "brake_data_csv" / name)
    return src


X = signal()
BAD = {
    "missing channel": (
        "s.mf4",
        lambda p: write_mf4(p, X, 25_000.0, names=("x", "y", "z")),
        [],
        "no channel 'ax_g'",
    ),
    "wrong units": ("s.tdms", lambda p: write_tdms(p, X, 25_000.0, unit="V"), [], "'V'"),
    "units disagree": (
        "s.mf4",
        lambda p: write_mf4(p, X, 25_000.0, unit="m/s^2"),
        ["--units", "g"],
        "declares m/s2",
    ),
    "unknown units option": ("s.wav", lambda p: write_wav(p, X, 25_000.0), ["--units", "mV"], "mV"),
    "unknown rate": ("s.tdms", lambda p: write_tdms(p, X, None), [], "unknown sample rate"),
    "integer wav": ("s.wav", lambda p: write_wav(p, X, 25_000.0, "PCM_16"), [], "PCM_16"),
    "two-channel wav": ("s.wav", lambda p: write_wav(p, X[:, :2], 25_000.0), [], "2 channel"),
    "empty tdms": ("s.tdms", lambda p: p.write_bytes(b"TDSm garbage"), [], "holds no channel"),
    "not a wav": ("s.wav", lambda p: p.write_bytes(b"RIFF\0\0\0\0WAVE"), [], "not a readable"),
    # Only `import` resamples; the data layer reads any rate, so this one is import's alone.
    "odd rate": ("s.wav", lambda p: write_wav(p, X, 24_999.0), ["--sample-rate", "25000"], "ratio"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_recordings_exit_2_with_one_line(tmp_path: Path, case: str):
    name, write, extra, want = BAD[case]
    src = _bad(tmp_path, name, write)
    out = tmp_path / "out"
    r = CliRunner().invoke(app, ["import", str(src), "--out", str(out), "--quiet", *extra])
    assert r.exit_code == 2, (r.exit_code, r.output)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert want in lines[0] and "Traceback" not in r.output
    assert not out.exists()  # nothing half written
    # The data layer says the same when data_entry.csv names the file directly.
    if not extra:
        with pytest.raises(InputError, match=want.replace("(", r"\(")):
            load_dataset(src)


def test_predict_reads_a_recording_as_its_csv(tmp_path: Path):
    rng = np.random.default_rng(0)
    est = BrakeDistanceRegressor(model="linear", preset="quick", max_epochs=1)
    est.fit(rng.normal(0, 0.01, (8, 3, 6288)).astype(np.float32), np.linspace(10, 30, 8))
    model = est.save(tmp_path / "m.ckpt")
    x = signal()
    write_session_csv(tmp_path / "s.csv", x, 25_000.0)
    want = predict_session(model, tmp_path / "s.csv")
    for suffix in WRITERS:
        p = WRITERS[suffix](tmp_path / f"s.{suffix}", x, 25_000.0)
        got = predict_session(model, p)
        assert got["windows"] == want["windows"], suffix
    p = write_wav(tmp_path / "fast.wav", x, 48_000.0)
    with pytest.raises(InputError, match="brakedist import --sample-rate 25000"):
        predict_session(model, p)
