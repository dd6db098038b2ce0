"""A recording's speed channel: MDF4 (written by asammdf) -> `brakedist import` ->
data_entry.csv's optional measured_speed_mph -> the `measured_speed` reference row."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from asammdf import MDF, Signal
from typer.testing import CliRunner

from brakedist.cli import app
from brakedist.data.convert import import_dataset
from brakedist.data.dataset import Dataset, load_dataset
from brakedist.data.index_files import entry_csv_text
from brakedist.data.layout import SessionEntry
from brakedist.data.speed_channel import speed_on_clock
from brakedist.data.windows import build_windows
from brakedist.errors import InputError
from brakedist.experiments.scoring import references_on
from brakedist.units import MPH

FS = 25_000.0
N = 30_000
SPAN = (4_000, 26_000)
T0 = 0.5  # the accelerometer's clock starts here: the speed must be read on the same clock
KMH_PER_MPH = MPH * 3.6


def write_mf4(path: Path, *, speed=None, name="vehicle_speed", unit="km/h") -> Path:
    """ax_g/ay_g/az_g at 25 kHz from T0, and a speed channel at 50 Hz from 0.4 s to 1.8 s.

    ``speed``: a function of time (s) giving the channel's values, or None for no channel.
    """
    rng = np.random.default_rng(0)
    t = T0 + np.arange(N) / FS
    x = (0.01 * rng.standard_normal((N, 3))).astype(np.float32)
    mdf = MDF(version="4.10")
    mdf.append(
        [Signal(x[:, j], t, name=c, unit="g") for j, c in enumerate(("ax_g", "ay_g", "az_g"))]
    )
    if speed is not None:
        ts = np.arange(0.4, 1.8, 0.02)
        mdf.append([Signal(speed(ts), ts, name=name, unit=unit)])
    mdf.save(path, overwrite=True)
    mdf.close()
    return path


def source(tmp_path: Path, sessions: dict[str, dict]) -> Path:
    """A data set folder of MDF4 recordings: file name -> write_mf4's keywords."""
    src = tmp_path / "src"
    (src / "brake_data_csv").mkdir(parents=True)
    rows = ["label_ft,file,valid_start,valid_stop,speed_mph,surface"]
    for i, (file, kw) in enumerate(sessions.items()):
        write_mf4(src / "brake_data_csv" / file, **kw)
        rows.append(f"{20 + i},{file},{SPAN[0]},{SPAN[1]},30,asphalt")
    (src / "data_entry.csv").write_text("\n".join(rows) + "\n")
    return src


def test_speed_channel_round_trips_through_import(tmp_path: Path):
    src = source(
        tmp_path,
        {
            # 30 mph, constant, in km/h at 50 Hz.
            "const.mf4": {"speed": lambda t: np.full(t.shape, 30 * KMH_PER_MPH)},
            # A ramp in m/s, found case-insensitively: its median over the valid span is its
            # value at the span's middle time, T0 + 14999.5 / FS on the accelerometer clock.
            "ramp.mf4": {"speed": lambda t: 10.0 + 2.0 * t, "name": "Vehicle_Speed", "unit": "m/s"},
            "none.mf4": {},
        },
    )
    out = import_dataset(src, tmp_path / "out")
    ds = load_dataset(out)
    m = ds.measured_speeds_mph
    assert abs(m[0] - 30.0) <= 0.01
    t_mid = T0 + (SPAN[0] + SPAN[1] - 1) / 2 / FS
    assert abs(m[1] - (10.0 + 2.0 * t_mid) / MPH) <= 0.01
    assert np.isnan(m[2]) and ds.entries[2].measured_speed_mph is None
    lines = (out / "data_entry.csv").read_text().splitlines()
    assert lines[0].endswith(",surface,measured_speed_mph") and lines[3].endswith("asphalt,")
    # The written file reads back to the same entries.
    assert entry_csv_text(ds.entries) == (out / "data_entry.csv").read_text()


def test_named_speed_channel_in_mph(tmp_path: Path):
    src = source(
        tmp_path,
        {"a.mf4": {"speed": lambda t: np.full(t.shape, 17.5), "name": "CAN_VS", "unit": "mph"}},
    )
    # Not one of the default names: without --speed-channel the column is not written.
    plain = import_dataset(src, tmp_path / "plain")
    assert "measured_speed_mph" not in (plain / "data_entry.csv").read_text()
    r = CliRunner().invoke(
        app,
        ["import", str(src), "--out", str(tmp_path / "o"), "--quiet", "--speed-channel", "can_vs"],
    )
    assert r.exit_code == 0, r.output
    assert abs(load_dataset(tmp_path / "o").measured_speeds_mph[0] - 17.5) <= 0.01


BAD = {
    "unknown unit": ({"speed": lambda t: t * 0 + 3.0, "unit": "V"}, [], "'V'"),
    "no unit": ({"speed": lambda t: t * 0 + 3.0, "unit": ""}, [], "declares no unit"),
    "absent named channel": (
        {"speed": lambda t: t * 0 + 3.0},
        ["--speed-channel", "WheelSpeed_FL"],
        "no speed channel 'WheelSpeed_FL'",
    ),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_speed_channel_exits_2_with_one_line(tmp_path: Path, case: str):
    kw, extra, want = BAD[case]
    src = source(tmp_path, {"s.mf4": kw})
    out = tmp_path / "out"
    r = CliRunner().invoke(app, ["import", str(src), "--out", str(out), "--quiet", *extra])
    assert r.exit_code == 2, (r.exit_code, r.output)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert want in lines[0] and "s.mf4" in lines[0], lines[0]
    if case != "absent named channel":
        assert "vehicle_speed" in lines[0]
    assert not out.exists()


def test_speed_is_not_extrapolated():
    v = speed_on_clock(np.array([1.0, 2.0]), np.array([10.0, 20.0]), np.array([0.5, 1.5, 2.5]))
    assert np.isnan(v[0]) and v[1] == 15.0 and np.isnan(v[2])


def test_a_data_set_without_the_column_loads_as_before(tiny_dataset: Path):
    text = (tiny_dataset / "data_entry.csv").read_text()
    assert "measured_speed_mph" not in text
    ds = load_dataset(tiny_dataset)
    assert np.isnan(ds.measured_speeds_mph).all()
    assert entry_csv_text(ds.entries) == text  # writing it back is byte-identical
    tr = build_windows(ds, range(0, ds.n_sessions, 2), 4096)
    te = build_windows(ds, range(1, ds.n_sessions, 2), 4096)
    assert set(references_on(ds, tr, ds, te)) == {"nominal_speed", "oracle"}


@pytest.mark.parametrize(
    ("cell", "want"), [("fast", "'fast' is not a number"), ("-3", "-3 is not positive")]
)
def test_bad_measured_speed_names_file_and_row(tiny_dataset: Path, cell: str, want: str):
    p = tiny_dataset / "data_entry.csv"
    lines = p.read_text().splitlines()
    lines[0] += ",measured_speed_mph"
    lines[1:] = [ln + ("," if i != 2 else f",{cell}") for i, ln in enumerate(lines[1:], start=1)]
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as err:
        load_dataset(tiny_dataset)
    assert want in str(err.value) and err.value.row == 2 and "data_entry.csv" in str(err.value)


def test_measured_speed_reference_reproduces_a_closed_form_label():
    # Per surface d = a v + b v^2 (v in m/s), measured speed = the true speed: the reference
    # row must give each test session's label exactly, on speeds it was not fitted on.
    coef = {"asphalt": (0.35, 0.080), "concrete": (0.20, 0.105)}
    rng = np.random.default_rng(1)
    entries = []
    for i in range(16):
        surface = ("asphalt", "concrete")[i % 2]
        mph = float(rng.uniform(13, 27))
        v = mph * MPH
        a, b = coef[surface]
        d = a * v + b * v * v
        entries.append(SessionEntry(d, f"s{i}.csv", 0, 8192, round(mph / 5) * 5, surface, mph))
    signals = [np.zeros((8192, 3), np.float32) for _ in entries]
    ds = Dataset(Path("."), entries, FS, signals)
    train = build_windows(ds, range(10), 4096)
    test = build_windows(ds, range(10, 16), 4096)
    refs = references_on(ds, train, ds, test)
    truth = ds.labels[test.session]  # float64 (labels_for gives the float32 training labels)
    np.testing.assert_allclose(refs["measured_speed"], truth, rtol=1e-9)
    # The nominal table, keyed by speed class, cannot: the measured speed carries more.
    assert np.abs(refs["nominal_speed"] - truth).max() > 0.1
    # A session with no measured speed, on either side: no row rather than a partial one.
    gap = [*entries[:15], replace(entries[15], measured_speed_mph=None)]
    ds2 = Dataset(Path("."), gap, FS, signals)
    assert "measured_speed" not in references_on(ds2, train, ds2, test)
    assert "measured_speed" not in references_on(ds2, test, ds2, train)
