"""Every bad input of DESIGN section 2: `brakedist validate` exits 2 with one clear line."""

from __future__ import annotations

import json
import os
import zipfile
from collections.abc import Callable
from pathlib import Path

import pytest
from typer.testing import CliRunner

from brakedist.cli import app
from brakedist.data.cache import SessionCache, key_for_bytes
from brakedist.data.validate import validate_dataset
from conftest import write_tiny_dataset

BAD = "session_03.csv"


def run_validate(*args: str | Path):
    # Typer makes a lone registered command the root command; the full CLI has several.
    name = ["validate"] if len(app.registered_commands) > 1 else []
    return CliRunner().invoke(app, [*name, *map(str, args)])


def edit_lines(path: Path, fn: Callable[[list[str]], list[str]]) -> None:
    lines = path.read_text().split("\n")
    path.write_text("\n".join(fn(lines)))


def set_line(i: int, text: str) -> Callable[[list[str]], list[str]]:
    def fn(lines: list[str]) -> list[str]:
        lines[i] = text
        return lines

    return fn


def sessions(root: Path) -> Path:
    return root / "brake_data_csv"


def entry_row(root: Path, row: int, **change: str) -> None:
    """Change fields of data_entry.csv's data row ``row`` (1-based)."""
    lines = (root / "data_entry.csv").read_text().split("\n")
    header = lines[0].split(",")
    cells = lines[row].split(",")
    for k, v in change.items():
        cells[header.index(k)] = v
    lines[row] = ",".join(cells)
    (root / "data_entry.csv").write_text("\n".join(lines))


# Each case: (id, mutation of the tiny data set, file named in the message, row or None,
# words expected in the message, extra CLI args).
CASES: list[tuple[str, Callable[[Path], None], str, int | None, str, tuple[str, ...]]] = [
    (
        "entry-missing-column",
        lambda r: edit_lines(
            r / "data_entry.csv",
            lambda ls: [",".join(x.split(",")[:4] + x.split(",")[5:]) for x in ls if x],
        ),
        "data_entry.csv",
        None,
        "missing column(s) speed_mph",
        (),
    ),
    (
        "entry-extra-column",
        lambda r: edit_lines(
            r / "data_entry.csv",
            lambda ls: [ls[0] + ",driver"] + [x + ",bob" for x in ls[1:] if x],
        ),
        "data_entry.csv",
        None,
        "unexpected column(s) 'driver'",
        (),
    ),
    (
        "entry-short-row",
        lambda r: edit_lines(r / "data_entry.csv", set_line(4, "12,session_03.csv,5000")),
        "data_entry.csv",
        4,
        "expected 6 columns, found 3",
        (),
    ),
    (
        "entry-text-label",
        lambda r: entry_row(r, 4, label_ft="abc"),
        "data_entry.csv",
        4,
        "label_ft 'abc' is not a number",
        (),
    ),
    (
        "entry-nan-label",
        lambda r: entry_row(r, 4, label_ft="nan"),
        "data_entry.csv",
        4,
        "must be finite",
        (),
    ),
    (
        "entry-inf-speed",
        lambda r: entry_row(r, 4, speed_mph="inf"),
        "data_entry.csv",
        4,
        "speed_mph is inf",
        (),
    ),
    (
        "label-not-positive",
        lambda r: entry_row(r, 4, label_ft="0"),
        "data_entry.csv",
        4,
        "label_ft 0 is not positive",
        (),
    ),
    (
        "label-negative",
        lambda r: entry_row(r, 4, label_ft="-3"),
        "data_entry.csv",
        4,
        "not positive",
        (),
    ),
    (
        "index-reversed",
        lambda r: entry_row(r, 4, valid_start="30000", valid_stop="5000"),
        "data_entry.csv",
        4,
        "reversed",
        (),
    ),
    (
        "index-negative",
        lambda r: entry_row(r, 4, valid_start="-1"),
        "data_entry.csv",
        4,
        "negative index",
        (),
    ),
    (
        "index-fractional",
        lambda r: entry_row(r, 4, valid_start="10.5"),
        "data_entry.csv",
        4,
        "not a whole number",
        (),
    ),
    (
        "index-beyond-file",
        lambda r: entry_row(r, 4, valid_stop="40000"),
        "data_entry.csv",
        4,
        "beyond the 37500 rows",
        (),
    ),
    (
        "span-shorter-than-window",
        lambda r: entry_row(r, 4, valid_stop="9000"),
        "data_entry.csv",
        4,
        "shorter than one window of 6288",
        (),
    ),
    (
        "span-shorter-than-given-window",
        lambda r: None,
        "data_entry.csv",
        1,
        "shorter than one window of 30000",
        ("--window-length", "30000"),
    ),
    (
        "duplicate-file",
        lambda r: entry_row(r, 4, file="session_00.csv"),
        "data_entry.csv",
        4,
        "duplicate file 'session_00.csv' (first at row 1)",
        (),
    ),
    (
        "entry-path-outside",
        lambda r: entry_row(r, 4, file="../secret.csv"),
        "data_entry.csv",
        4,
        "points outside the data set",
        (),
    ),
    (
        "entry-empty",
        lambda r: (r / "data_entry.csv").write_text(""),
        "data_entry.csv",
        None,
        "empty file",
        (),
    ),
    (
        "entry-header-only",
        lambda r: edit_lines(r / "data_entry.csv", lambda ls: ls[:1]),
        "data_entry.csv",
        None,
        "no sessions",
        (),
    ),
    (
        "csv-missing",
        lambda r: (sessions(r) / BAD).unlink(),
        "data_entry.csv",
        4,
        f"'{BAD}' is missing",
        (),
    ),
    (
        "csv-missing-column",
        lambda r: edit_lines(
            sessions(r) / BAD, lambda ls: [x.rsplit(",", 1)[0] for x in ls if x] + [""]
        ),
        BAD,
        None,
        "header must be time_s,ax_g,ay_g,az_g",
        (),
    ),
    (
        "csv-extra-column",
        lambda r: edit_lines(
            sessions(r) / BAD,
            lambda ls: [ls[0] + ",temp_c"] + [x + ",20" for x in ls[1:] if x] + [""],
        ),
        BAD,
        None,
        "header must be time_s,ax_g,ay_g,az_g",
        (),
    ),
    (
        "csv-short-row",
        lambda r: edit_lines(sessions(r) / BAD, set_line(200, "0.00796,0.1,0.2")),
        BAD,
        200,
        "expected 4 columns, found 3",
        (),
    ),
    (
        "csv-long-row",
        lambda r: edit_lines(sessions(r) / BAD, set_line(200, "0.00796,0.1,0.2,0.3,0.4")),
        BAD,
        200,
        "expected 4 columns, found 5",
        (),
    ),
    (
        "csv-nan",
        lambda r: edit_lines(sessions(r) / BAD, set_line(100, "0.00396,0.1,nan,0.3")),
        BAD,
        100,
        "ay_g is nan",
        (),
    ),
    (
        "csv-inf",
        lambda r: edit_lines(sessions(r) / BAD, set_line(100, "0.00396,0.1,0.2,-inf")),
        BAD,
        100,
        "az_g is -inf",
        (),
    ),
    (
        "csv-beyond-float32",
        lambda r: edit_lines(sessions(r) / BAD, set_line(100, "0.00396,1e50,0.2,0.3")),
        BAD,
        100,
        "beyond float32 range",
        (),
    ),
    (
        "csv-text",
        lambda r: edit_lines(sessions(r) / BAD, set_line(100, "0.00396,0.1,oops,0.3")),
        BAD,
        100,
        "ay_g 'oops' is not a number",
        (),
    ),
    (
        "csv-empty-field",
        lambda r: edit_lines(sessions(r) / BAD, set_line(100, "0.00396,0.1,,0.3")),
        BAD,
        100,
        "ay_g '' is not a number",
        (),
    ),
    (
        "csv-nan-time",
        lambda r: edit_lines(sessions(r) / BAD, set_line(100, "nan,0.1,0.2,0.3")),
        BAD,
        100,
        "time_s is nan",
        (),
    ),
    (
        "clock-non-uniform",
        lambda r: edit_lines(sessions(r) / BAD, set_line(100, "0.003965,0.1,0.2,0.3")),
        BAD,
        100,
        "non-uniform clock",
        (),
    ),
    (
        "clock-non-monotonic",
        lambda r: edit_lines(sessions(r) / BAD, set_line(100, "0.00392,0.1,0.2,0.3")),
        BAD,
        100,
        "clock not increasing",
        (),
    ),
    (
        "clock-dropped-sample",
        lambda r: edit_lines(sessions(r) / BAD, lambda ls: ls[:100] + ls[101:]),
        BAD,
        100,
        "non-uniform clock",
        (),
    ),
    (
        "csv-empty",
        lambda r: (sessions(r) / BAD).write_bytes(b""),
        BAD,
        None,
        "empty file",
        (),
    ),
    (
        "csv-header-only",
        lambda r: (sessions(r) / BAD).write_text("time_s,ax_g,ay_g,az_g\n"),
        BAD,
        None,
        "need at least 2",
        (),
    ),
    (
        "csv-one-row",
        lambda r: (sessions(r) / BAD).write_text("time_s,ax_g,ay_g,az_g\n0,0.1,0.2,0.3\n"),
        BAD,
        None,
        "need at least 2",
        (),
    ),
    (
        "csv-truncated",
        lambda r: (sessions(r) / BAD).write_bytes((sessions(r) / BAD).read_bytes()[:-30]),
        BAD,
        None,  # the row depends on where the cut falls; checked below
        "truncated file",
        (),
    ),
    (
        "sample-rate-differs",
        lambda r: edit_lines(
            sessions(r) / BAD,
            lambda ls: (
                [ls[0]]
                + [f"{i / 24000:.9f}," + x.split(",", 1)[1] for i, x in enumerate(ls[1:]) if x]
                + [""]
            ),
        ),
        BAD,
        None,
        "sample rate 24000 Hz differs from 25000 Hz",
        (),
    ),
    (
        "no-sessions-folder",
        lambda r: os.rename(sessions(r), r / "other"),
        "tiny",
        None,
        "neither brake_data_csv/ nor brake_data_csv.zip",
        (),
    ),
    (
        "truth-missing-row",
        lambda r: edit_lines(r / "truth.csv", lambda ls: ls[:-2] + [""]),
        "truth.csv",
        None,
        "no row for 1 session(s)",
        (),
    ),
]


def _cache_keys() -> set[str]:
    return set(SessionCache(os.environ["BRAKEDIST_CACHE"]).entries())


@pytest.mark.parametrize(
    ("case", "mutate", "file", "row", "words", "args"), CASES, ids=[c[0] for c in CASES]
)
def test_bad_input_exits_2_with_one_line(
    tiny_dataset: Path, case, mutate, file: str, row: int | None, words: str, args: tuple[str, ...]
):
    root = tiny_dataset
    mutate(root)
    bad_bytes = (sessions(root) / BAD).read_bytes() if (sessions(root) / BAD).exists() else b""
    result = run_validate(root, *args)
    err = result.stderr
    assert result.exit_code == 2, (result.exit_code, result.output)
    assert "Traceback" not in result.output
    lines = [ln for ln in err.splitlines() if ln.strip()]
    if case == "span-shorter-than-given-window":
        assert len(lines) == 12  # every session is too short for this window
    else:
        assert len(lines) == 1, err
    line = lines[0]
    assert line.startswith("error: ")
    assert file in line
    if row is not None:
        assert f", row {row}:" in line, line
    if case == "csv-truncated":
        assert ", row 37500:" in line, line  # the last row, the one cut short
    assert words in line, line
    assert result.stdout == ""
    # Nothing of the bad file reached the cache: a later run cannot trust a partial entry.
    # (A file that parses but disagrees with the data set, e.g. on the sample rate, is
    # cached correctly: the check runs again on every load.)
    if bad_bytes and file == BAD and case != "sample-rate-differs":
        assert key_for_bytes(bad_bytes) not in _cache_keys()


def test_valid_dataset_exits_0_and_prints_summary(tiny_dataset: Path):
    result = run_validate(tiny_dataset)
    assert result.exit_code == 0, result.output
    assert "sessions per surface and speed" in result.stdout
    assert result.stderr == ""


def test_json_summary(tiny_dataset: Path):
    result = run_validate(tiny_dataset, "--json")
    assert result.exit_code == 0, result.output
    s = json.loads(result.stdout)
    assert s["n_sessions"] == 12
    assert s["sample_rate_hz"] == 25000.0
    assert s["sessions_per_surface"] == {"asphalt": 6, "concrete": 6}
    assert s["sessions_per_speed_mph"] == {"15": 4, "20": 4, "25": 4}
    assert s["windows_per_length"]["6288"] == 12 * ((25000 - 6288) // 3144 + 1)
    assert s["windows_per_length"]["10000"] == 12 * ((25000 - 10000) // 5000 + 1)
    assert s["duration_s"]["max"] == pytest.approx(1.5)
    assert s["valid_span_s"]["min"] == pytest.approx(1.0)


def test_all_problems_are_reported(tiny_dataset: Path):
    entry_row(tiny_dataset, 2, label_ft="-1")
    edit_lines(sessions(tiny_dataset) / BAD, set_line(10, "0.00036,x,0,0"))
    (sessions(tiny_dataset) / "session_07.csv").unlink()
    summary, problems = validate_dataset(tiny_dataset)
    assert summary is None
    assert len(problems) == 3, problems
    assert any("row 2" in p and "label_ft" in p for p in problems)
    assert any(BAD in p and "row 10" in p for p in problems)
    assert any("session_07.csv" in p and "missing" in p for p in problems)
    # The good sessions were cached meanwhile; the bad one was not.
    assert len(_cache_keys()) == 9


def _zip_dataset(root: Path, dest: Path, extra: dict[str, bytes] | None = None) -> Path:
    with zipfile.ZipFile(dest, "w") as zf:
        for p in sorted(root.rglob("*")):
            if p.is_file():
                zf.write(p, f"tiny/{p.relative_to(root)}")
        for name, data in (extra or {}).items():
            zf.writestr(name, data)
    return dest


@pytest.mark.parametrize("evil", ["../evil.csv", "/etc/evil.csv", "tiny/../../evil.csv"])
def test_zip_slip_is_refused(tiny_dataset: Path, tmp_path: Path, evil: str):
    z = _zip_dataset(tiny_dataset, tmp_path / "ds.zip", {evil: b"x"})
    result = run_validate(z)
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "ds.zip" in lines[0] and "points outside" in lines[0]
    assert "Traceback" not in result.output
    assert _cache_keys() == set()


def test_zip_slip_inside_sessions_zip(tmp_path: Path):
    root = write_tiny_dataset(tmp_path / "tiny", zip=True)
    with zipfile.ZipFile(root / "brake_data_csv.zip", "a") as zf:
        zf.writestr("../../evil.csv", b"x")
    result = run_validate(root)
    assert result.exit_code == 2
    assert "brake_data_csv.zip" in result.stderr and "points outside" in result.stderr


def test_zipped_dataset_validates(tiny_dataset: Path, tmp_path: Path):
    z = _zip_dataset(tiny_dataset, tmp_path / "ds.zip")
    result = run_validate(z, "--json")
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["n_sessions"] == 12


def test_bad_member_in_zipped_dataset_names_member_and_row(tiny_dataset: Path, tmp_path: Path):
    edit_lines(sessions(tiny_dataset) / BAD, set_line(7, "0.00024,0.1,nan,0.3"))
    z = _zip_dataset(tiny_dataset, tmp_path / "ds.zip")
    result = run_validate(z)
    assert result.exit_code == 2
    line = result.stderr.strip()
    assert f"ds.zip:tiny/brake_data_csv/{BAD}, row 7:" in line, line
    assert len(_cache_keys()) == 11


def test_not_a_dataset(tmp_path: Path):
    result = run_validate(tmp_path / "nowhere")
    assert result.exit_code == 2
    assert "no such data set" in result.stderr
    (tmp_path / "x.txt").write_text("hi")
    result = run_validate(tmp_path / "x.txt")
    assert result.exit_code == 2
    assert "not a data set" in result.stderr
