"""The contract's reader and writer: round trips, header handling, atomic writes."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest

from brakedist.data.dataset import load_dataset
from brakedist.data.index_files import read_data_entry, read_truth
from brakedist.data.layout import SessionEntry
from brakedist.data.session import read_session_csv
from brakedist.data.writer import session_csv_bytes, write_dataset, write_session_csv
from brakedist.errors import InputError
from conftest import TINY_ROWS, write_tiny_dataset


@pytest.mark.parametrize("fs", [25000.0, 44100.0, 1000.0, 12345.678])
def test_session_round_trip(tmp_path: Path, fs: float):
    rng = np.random.default_rng(1)
    x = (rng.standard_normal((5000, 3)) * [0.01, 1.0, 300.0]).astype(np.float32)
    p = tmp_path / "s.csv"
    write_session_csv(p, x, fs)
    assert p.read_text().startswith("time_s,ax_g,ay_g,az_g\n")
    y, fs2 = read_session_csv(p, "s.csv")
    assert y.dtype == np.float32 and y.flags.c_contiguous and y.shape == (5000, 3)
    assert np.array_equal(x, y)  # float32 survives the text round trip exactly
    assert fs2 == pytest.approx(fs, rel=1e-9)
    if fs.is_integer():
        assert fs2 == fs
    y2, _ = read_session_csv(p.read_bytes(), "s.csv")
    assert np.array_equal(y, y2)
    assert not list(tmp_path.glob(".*tmp"))  # no temp file left behind


def test_session_bytes_match_file(tmp_path: Path):
    x = np.zeros((10, 3), np.float32)
    write_session_csv(tmp_path / "a.csv", x, 100.0)
    assert (tmp_path / "a.csv").read_bytes() == session_csv_bytes(x, 100.0)


def test_writer_rejects_bad_shape(tmp_path: Path):
    with pytest.raises(InputError):
        write_session_csv(tmp_path / "a.csv", np.zeros((10, 2), np.float32), 100.0)
    with pytest.raises(InputError):
        write_session_csv(tmp_path / "a.csv", np.zeros((10, 3), np.float32), 0.0)


def test_quoted_header_and_crlf_are_accepted():
    data = b'"time_s","ax_g","ay_g","az_g"\r\n0,1,2,3\r\n0.5,4,5,6\r\n'
    x, fs = read_session_csv(data, "q.csv")
    assert fs == 2.0 and x.tolist() == [[1, 2, 3], [4, 5, 6]]


def test_data_entry_by_name_any_order(tmp_path: Path):
    p = tmp_path / "data_entry.csv"
    p.write_text("file,speed_mph,label_ft,valid_stop,valid_start\na.csv,15,12.5,900,100\n")
    (e,) = read_data_entry(p)
    assert e == SessionEntry(12.5, "a.csv", 100, 900, 15.0, "unknown")


def test_data_entry_without_header_paper_order(tmp_path: Path):
    p = tmp_path / "data_entry.csv"
    p.write_text("12,a.csv,100,900,15\n13,b.csv,0,500.0,20\n")
    a, b = read_data_entry(p)
    assert a == SessionEntry(12.0, "a.csv", 100, 900, 15.0, "unknown")
    assert b.valid_stop == 500 and b.speed_mph == 20.0


def test_data_entry_surfaces(tmp_path: Path):
    p = tmp_path / "data_entry.csv"
    p.write_text(
        "label_ft,file,valid_start,valid_stop,speed_mph,surface\n"
        "12,a.csv,0,9,15,Asphalt\n12,b.csv,0,9,15,concrete\n12,c.csv,0,9,15,gravel\n"
        "12,d.csv,0,9,15,\n"
    )
    assert [e.surface for e in read_data_entry(p)] == ["asphalt", "concrete", "unknown", "unknown"]


def test_data_entry_first_error_names_file_and_row(tmp_path: Path):
    p = tmp_path / "data_entry.csv"
    p.write_text(
        "label_ft,file,valid_start,valid_stop,speed_mph\n12,a.csv,0,9,15\n0,b.csv,0,9,15\n"
    )
    with pytest.raises(InputError) as ei:
        read_data_entry(p)
    assert str(ei.value) == f"{p}, row 2: label_ft 0 is not positive"


def test_truth_round_trip(tiny_dataset: Path):
    truth = read_truth(tiny_dataset / "truth.csv")
    assert len(truth) == 12
    row = truth["session_00.csv"]
    assert row.surface == "asphalt" and row.mu == 0.8
    assert row.speed_mps == pytest.approx(15 * 0.44704)


def test_dataset_api(tiny_dataset: Path):
    ds = load_dataset(tiny_dataset)
    assert ds.n_sessions == 12 and ds.sample_rate == 25000.0
    assert ds.labels.dtype == np.float64 and ds.labels.shape == (12,)
    assert ds.surfaces.tolist() == ["asphalt"] * 6 + ["concrete"] * 6
    assert ds.speeds_mph.tolist() == [15, 15, 20, 20, 25, 25] * 2
    assert ds.files[0] == "session_00.csv"
    assert ds.truth is not None and set(ds.truth) == set(ds.files)
    sig = ds.signal(2)
    assert sig.shape == (TINY_ROWS, 3) and sig.dtype == np.float32
    assert isinstance(sig, np.memmap) and not sig.flags.writeable
    e = ds.entries[2]
    assert np.array_equal(ds.valid(2), sig[e.valid_start : e.valid_stop])
    x, _ = read_session_csv(tiny_dataset / "brake_data_csv" / e.file, e.file)
    assert np.array_equal(sig, x)


def test_summary(tiny_dataset: Path):
    s = load_dataset(tiny_dataset).summary(lengths=(6288, 10000, 30000))
    assert s["windows_per_length"] == {"6288": 12 * 6, "10000": 12 * 4, "30000": 0}
    assert s["sessions_per_surface_speed"]["concrete/25"] == 2
    assert set(s["label_ft_per_speed_mph"]) == {"15", "20", "25"}
    assert s["label_ft"]["min"] <= s["label_ft"]["mean"] <= s["label_ft"]["max"]


def test_zip_variants_load_the_same(tmp_path: Path, tiny_dataset: Path):
    folder = load_dataset(tiny_dataset)
    zipped = load_dataset(write_tiny_dataset(tmp_path / "z", zip=True))
    with zipfile.ZipFile(tmp_path / "all.zip", "w") as zf:
        for p in tiny_dataset.rglob("*"):
            if p.is_file():
                zf.write(p, str(p.relative_to(tiny_dataset)))  # no top folder this time
    whole = load_dataset(tmp_path / "all.zip")
    for ds in (zipped, whole):
        assert ds.files == folder.files and ds.sample_rate == folder.sample_rate
        for i in (0, 11):
            assert np.array_equal(ds.signal(i), folder.signal(i))
    assert whole.truth is not None


def test_write_dataset_streams_and_refuses_to_overwrite(tmp_path: Path):
    out = tmp_path / "ds"
    write_tiny_dataset(out)
    before = (out / "data_entry.csv").read_text()
    with pytest.raises(InputError, match="not empty"):
        write_tiny_dataset(out)
    entries = read_data_entry(out / "data_entry.csv")

    def one_by_one():
        for e in entries:
            yield e.file, np.ones((TINY_ROWS, 3), np.float32)

    write_dataset(out, entries, one_by_one(), 25000.0, force=True)
    assert (out / "data_entry.csv").read_text() == before
    assert not (out / "truth.csv").exists()
    assert load_dataset(out).signal(0)[0].tolist() == [1, 1, 1]
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]  # no temp or old folders left


def test_write_dataset_failure_leaves_old_intact(tmp_path: Path):
    out = write_tiny_dataset(tmp_path / "ds")
    entries = read_data_entry(out / "data_entry.csv")

    def broken():
        yield entries[0].file, np.zeros((TINY_ROWS, 3), np.float32)
        raise RuntimeError("simulator crashed")

    with pytest.raises(RuntimeError):
        write_dataset(out, entries, broken(), 25000.0, force=True)
    assert load_dataset(out).n_sessions == 12
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]


def test_write_dataset_checks_signals(tmp_path: Path):
    entries = [SessionEntry(10.0, "a.csv", 0, 100, 15.0, "asphalt")]
    with pytest.raises(InputError, match="beyond"):
        write_dataset(tmp_path / "x", entries, [("a.csv", np.zeros((50, 3)))], 1000.0)
    with pytest.raises(InputError, match="no entry names"):
        write_dataset(tmp_path / "x", entries, [("b.csv", np.zeros((500, 3)))], 1000.0)
    with pytest.raises(InputError, match="no signal"):
        write_dataset(tmp_path / "x", entries, [], 1000.0)
    assert list(tmp_path.iterdir()) == []
    # A callable works too, and zip=True writes the sessions into brake_data_csv.zip.
    write_dataset(tmp_path / "x", entries, lambda f: np.zeros((500, 3)), 1000.0, zip=True)
    assert (tmp_path / "x" / "brake_data_csv.zip").is_file()
    assert load_dataset(tmp_path / "x").signal(0).shape == (500, 3)
