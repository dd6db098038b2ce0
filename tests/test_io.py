"""The one atomic writer (``brakedist.io.atomic_write``) and its one permission rule."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import numpy as np
import pytest

from brakedist.data.writer import write_session_csv
from brakedist.errors import InputError
from brakedist.io import atomic_write, default_mode, write_text_atomic


@pytest.fixture
def umask_027():
    old = os.umask(0o027)
    try:
        yield
    finally:
        os.umask(old)


def _mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


def test_bytes_text_and_a_writer_all_land_whole(tmp_path: Path):
    atomic_write(tmp_path / "a.bin", b"\x00\x01")
    atomic_write(tmp_path / "b.txt", "ü\n")
    atomic_write(tmp_path / "c.npy", lambda fh: np.save(fh, np.arange(3)), fsync=True)
    assert (tmp_path / "a.bin").read_bytes() == b"\x00\x01"
    assert (tmp_path / "b.txt").read_text(encoding="utf-8") == "ü\n"
    assert np.load(tmp_path / "c.npy").tolist() == [0, 1, 2]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.bin", "b.txt", "c.npy"]


def test_every_file_gets_the_mode_a_plain_open_gives(tmp_path: Path, umask_027):
    # mkstemp would leave 0600; the rule is 0666 less the umask, for every writer of ours.
    assert default_mode() == 0o640 and default_mode(folder=True) == 0o750
    atomic_write(tmp_path / "a", b"x")
    write_text_atomic(tmp_path / "sub" / "b", "y")
    write_session_csv(tmp_path / "s.csv", np.zeros((4, 3), np.float32), 25_000.0)
    with open(tmp_path / "plain", "w") as fh:
        fh.write("z")
    modes = {p: _mode(tmp_path / p) for p in ("a", "sub/b", "s.csv", "plain")}
    assert set(modes.values()) == {0o640}, modes


def test_a_failed_write_leaves_the_old_file_and_no_temp(tmp_path: Path):
    target = tmp_path / "f"
    target.write_text("old")

    def boom(fh) -> None:
        fh.write(b"half")
        raise RuntimeError("killed mid-write")

    with pytest.raises(RuntimeError):
        atomic_write(target, boom)
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["f"]


def test_write_text_atomic_says_in_one_line_why_it_cannot(tmp_path: Path):
    (tmp_path / "file").write_text("")
    with pytest.raises(InputError, match="parent of this path is a file|not a folder"):
        write_text_atomic(tmp_path / "file" / "x.json", "{}")
