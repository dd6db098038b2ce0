"""Hostile files and careless use (issue 11): every bad input is one short line and exit 2.

Each corpus case runs the real CLI in a child process and asserts what a user sees and
what the machine keeps: the exit status (2: never 1, never an abort), exactly one stderr
line of at most 300 characters, no traceback, no secret from the input echoed, nothing
written outside ``--out`` (or the session cache), and the child's peak RSS under a stated
bound. The peak is the child's own ``VmHWM``, read as it exits: ``ru_maxrss`` from
``wait4`` would not do, since Linux folds the high-water mark of the image an ``exec``
replaces (here the forking pytest process, torch and all) into the child's figure.
A hypothesis fuzz of ``data_entry.csv`` and session CSV bytes may only ever end in exit 0
or 2.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from brakedist.cli import app
from brakedist.data import layout, writer
from brakedist.data.dataset import load_dataset
from brakedist.errors import BrakedistWarning, InputError
from conftest import write_tiny_dataset

#: Peak RSS bounds of one child, MiB. A validate child needs ~110 MiB; predict imports
#: torch (~350 MiB for a refusal, ~540 MiB for a full prediction with Lightning).
RSS_VALIDATE_MB = 300
RSS_TORCH_MB = 800
#: The issue's bound for refusing a 1 GB zip bomb.
RSS_BOMB_MB = 500
MAX_LINE = 300
SECRET = "SECRET-TOKEN-7f3a9c"
BAD = "session_03.csv"

CLI = """
import os, sys
from brakedist.cli import main
sys.argv[0] = "brakedist"
try:
    main()
finally:
    with open("/proc/self/status") as f:
        hwm = [ln.split()[1] for ln in f if ln.startswith("VmHWM")][0]
    with open(os.environ["BRAKEDIST_TEST_RSS"], "w") as f:
        f.write(hwm)
"""


@dataclass
class Outcome:
    code: int
    stdout: str
    stderr: str
    peak_mb: float


def run_cli(*args, env: dict | None = None, cwd: Path | None = None, timeout: float = 180):
    """Run ``brakedist ARGS`` in a child; its exit status and its own peak RSS."""
    with (
        tempfile.TemporaryFile() as out,
        tempfile.TemporaryFile() as err,
        tempfile.TemporaryDirectory() as scratch,
    ):
        rss_file = Path(scratch) / "rss"
        p = subprocess.Popen(
            [sys.executable, "-c", CLI, *map(str, args)],
            stdout=out,
            stderr=err,
            env={**os.environ, **(env or {}), "BRAKEDIST_TEST_RSS": str(rss_file)},
            cwd=cwd,
        )
        try:
            code = p.wait(timeout)  # negative: killed by a signal (an abort is -6)
        except subprocess.TimeoutExpired:
            p.kill()
            code = p.wait()
        out.seek(0)
        err.seek(0)
        peak = int(rss_file.read_text()) / 1024 if rss_file.exists() else float("inf")
        return Outcome(
            code, out.read().decode(errors="replace"), err.read().decode(errors="replace"), peak
        )


def snapshot(root: Path, skip: tuple[Path, ...]) -> dict[str, tuple[int, int]]:
    """Every file under ``root`` (outside ``skip``) with its size and mtime."""
    out = {}
    for p in root.rglob("*"):
        if any(p == s or s in p.parents for s in skip):
            continue
        if p.is_file() or p.is_symlink():
            st_ = p.lstat()
            out[str(p.relative_to(root))] = (st_.st_size, st_.st_mtime_ns)
    return out


def assert_refused(o: Outcome, *needles: str, rss_mb: float, secret: str | None = SECRET):
    """Exit 2, one short line, no traceback, nothing on stdout, no secret, bounded RSS."""
    assert o.code == 2, (o.code, o.stderr[-2000:])
    lines = [ln for ln in o.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, o.stderr[-3000:]
    line = lines[0]
    assert line.startswith("error: "), line
    assert len(line) <= MAX_LINE, (len(line), line[:400])
    assert "Traceback" not in o.stderr + o.stdout
    assert o.stdout == ""
    if secret:
        assert secret not in o.stderr + o.stdout
    for n in needles:
        assert n in line, line
    assert o.peak_mb < rss_mb, f"peak RSS {o.peak_mb:.0f} MiB >= {rss_mb} MiB"
    return line


@pytest.fixture
def env(tmp_path: Path) -> dict:
    """A private cache and matplotlib folder for the children, inside tmp_path."""
    return {
        "BRAKEDIST_CACHE": str(tmp_path / "cache"),
        "MPLCONFIGDIR": str(tmp_path / "mpl"),
    }


def _skips(tmp_path: Path, *more: Path) -> tuple[Path, ...]:
    return (tmp_path / "cache", tmp_path / "mpl", *more)


# ---- data sets: the validate corpus ----------------------------------------------------


def _entry_lines(root: Path) -> list[str]:
    return (root / "data_entry.csv").read_text().splitlines()


def _set_entry(root: Path, row: int, col: str, value: str) -> None:
    lines = _entry_lines(root)
    header = lines[0].split(",")
    cells = lines[row].split(",")
    cells[header.index(col)] = value
    lines[row] = ",".join(cells)
    (root / "data_entry.csv").write_text("\n".join(lines) + "\n")


def _cr_only(root: Path) -> None:
    (root / "data_entry.csv").write_bytes("\r".join(_entry_lines(root)).encode() + b"\r")


def _huge_field(root: Path) -> None:
    _set_entry(root, 4, "surface", "x" * 200_000)


def _session(root: Path) -> Path:
    return root / "brake_data_csv" / BAD


def _one_line_50mb(root: Path) -> None:
    # One 50 MB line, no newline, the header's columns at its start.
    _session(root).write_bytes(b"time_s,ax_g,ay_g,az_g" + b"0" * (50 << 20))


def _long_data_line(root: Path) -> None:
    lines = _session(root).read_bytes().split(b"\n")
    lines[100] = b"0.00396," + b"1" * (5 << 20) + b",0,0"
    _session(root).write_bytes(b"\n".join(lines))


def _binary_session(root: Path) -> None:
    _session(root).write_bytes(_mdf_like())


def _mdf_like() -> bytes:
    rng = np.random.default_rng(0)
    head = b"MDF     4.10    amdf4lib" + b"\x00" * 40 + SECRET.encode()
    return head + rng.integers(0, 256, 200_000, dtype=np.uint8).tobytes()


def _link_out(root: Path) -> None:
    outside = root.parent / "private.txt"
    outside.write_text(f"{SECRET},a,b,c\n1,2,3,4\n")
    _session(root).unlink()
    _session(root).symlink_to(outside)


def _entry_link_out(root: Path) -> None:
    outside = root.parent / "private.csv"
    outside.write_text(f"label_ft,file,valid_start,valid_stop,speed_mph\n{SECRET},a,1,2,3\n")
    (root / "data_entry.csv").unlink()
    (root / "data_entry.csv").symlink_to(outside)


def _sessions_dir_link_out(root: Path) -> None:
    outside = root.parent / "elsewhere"
    shutil.move(root / "brake_data_csv", outside)
    (root / "brake_data_csv").symlink_to(outside)


def _dotdot_link(root: Path) -> None:
    # A link whose target is written with ".." and leaves the data set.
    outside = root.parent / "up.csv"
    outside.write_text(f"{SECRET}\n")
    _session(root).unlink()
    _session(root).symlink_to(Path("..") / ".." / "up.csv")


VALIDATE_CASES = [
    ("entry-cr-only", _cr_only, ("data_entry.csv", "CR only")),
    ("entry-field-over-131072", _huge_field, ("data_entry.csv", "longer than 131072")),
    ("label-1e30", lambda r: _set_entry(r, 4, "label_ft", "1e30"), ("row 4", "above 1000 ft")),
    ("label-1e308", lambda r: _set_entry(r, 4, "label_ft", "1e308"), ("row 4", "above 1000")),
    ("label-1e309-inf", lambda r: _set_entry(r, 4, "label_ft", "1e309"), ("must be finite",)),
    ("label-negative", lambda r: _set_entry(r, 4, "label_ft", "-5"), ("not positive",)),
    ("session-one-50mb-line", _one_line_50mb, (BAD, "longer than the limit")),
    ("session-5mb-data-line", _long_data_line, (BAD, "row 100", "longer than the limit")),
    ("session-binary", _binary_session, (BAD, "binary content")),
    ("session-link-outside", _link_out, (BAD, "outside the data set")),
    ("session-link-dotdot", _dotdot_link, (BAD, "outside the data set")),
    ("entry-link-outside", _entry_link_out, ("data_entry.csv", "outside the data set")),
    ("sessions-dir-link-outside", _sessions_dir_link_out, ("brake_data_csv", "outside")),
]


@pytest.mark.parametrize(
    ("mutate", "needles"), [c[1:] for c in VALIDATE_CASES], ids=[c[0] for c in VALIDATE_CASES]
)
def test_validate_refuses_hostile_data_set(tiny_dataset, tmp_path, env, mutate, needles):
    mutate(tiny_dataset)
    before = snapshot(tmp_path, _skips(tmp_path))
    o = run_cli("validate", tiny_dataset, "--quiet", env=env)
    assert_refused(o, *needles, rss_mb=RSS_VALIDATE_MB + 60)  # + the 50 MB file read
    assert snapshot(tmp_path, _skips(tmp_path)) == before


def _bomb(path: Path, member: str, inflated: int) -> Path:
    """A zip whose one member inflates to ``inflated`` bytes from ~1/700 of that."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        with zf.open(member, "w", force_zip64=True) as fh:
            fh.write(b"time_s,ax_g,ay_g,az_g\n")
            chunk = b"0,0,0,0\n" * (1 << 17)  # 1 MiB
            for _ in range(inflated // len(chunk)):
                fh.write(chunk)
    return path


def test_one_gb_zip_bomb_is_refused_in_bounded_memory(tmp_path, env):
    root = write_tiny_dataset(tmp_path / "z", zip=True)
    # Replace the sessions zip by one whose BAD member inflates to 1 GiB (1.6 MB on disk).
    sessions = root / "brake_data_csv.zip"
    with zipfile.ZipFile(sessions) as zf:
        keep = {n: zf.read(n) for n in zf.namelist() if not n.endswith(BAD)}
    _bomb(sessions, f"brake_data_csv/{BAD}", 1 << 30)
    with zipfile.ZipFile(sessions, "a") as zf:
        for n, data in keep.items():
            zf.writestr(n, data)
    with zipfile.ZipFile(sessions) as zf:
        bomb = zf.getinfo(f"brake_data_csv/{BAD}")
    assert bomb.file_size >= 1 << 30 and bomb.compress_size < 4 << 20
    o = run_cli("validate", root, "--quiet", env=env)
    assert_refused(o, BAD, "once inflated", "limit", rss_mb=RSS_BOMB_MB)


def test_zip_bomb_data_set_zip_and_lowered_cap(tmp_path, env):
    # A data set zip whose session inflates to 200 MiB, under a 64 MiB cap from the
    # environment: refused before any inflation, in a fraction of the inflated size.
    src = write_tiny_dataset(tmp_path / "src")
    z = tmp_path / "ds.zip"
    _bomb(z, f"tiny/brake_data_csv/{BAD}", 200 << 20)
    with zipfile.ZipFile(z, "a") as zf:
        for p in sorted(src.rglob("*")):
            if p.is_file() and p.name != BAD:
                zf.write(p, f"tiny/{p.relative_to(src)}")
    o = run_cli("validate", z, "--quiet", env={**env, "BRAKEDIST_MAX_SESSION_MB": "64"})
    assert_refused(o, f"tiny/brake_data_csv/{BAD}", "67,108,864", rss_mb=RSS_VALIDATE_MB)


def test_member_inflating_past_the_cap_is_stopped_while_streaming(tmp_path):
    # A member that declares a small size but inflates further is cut at the cap as it
    # inflates (here the declared size is forged in memory; zipfile itself then stops at
    # the declared size and its CRC check fails, which is a refusal too).
    z = _bomb(tmp_path / "b.zip", "s.csv", 64 << 20)
    with zipfile.ZipFile(z) as zf:
        info = zf.getinfo("s.csv")
        with pytest.raises(InputError, match="once inflated"):
            layout.read_member_capped(zf, info, 8 << 20, "b.zip:s.csv", "session CSV")
        info.file_size = 1 << 20  # a lie: under the cap
        with pytest.raises(InputError):
            layout.read_member_capped(zf, info, 8 << 20, "b.zip:s.csv", "session CSV")


def test_validate_json_is_strict(tiny_dataset, env):
    o = run_cli("validate", tiny_dataset, "--json", env=env)
    assert o.code == 0, o.stderr

    def no_constants(name):
        raise AssertionError(f"non-standard JSON constant {name}")

    json.loads(o.stdout, parse_constant=no_constants)
    from brakedist.io import json_text

    assert json.loads(json_text({"a": float("inf"), "b": [float("nan"), 1.0]})) == {
        "a": None,
        "b": [None, 1.0],
    }


# ---- the cache heals -------------------------------------------------------------------


@pytest.mark.parametrize(
    "damage",
    ["index-list", "index-wrong-entry", "sidecar-wrong-types", "sidecar-list", "sidecar-junk"],
)
def test_damaged_cache_is_rebuilt_with_one_warning(tiny_dataset, tmp_path, env, damage):
    assert run_cli("validate", tiny_dataset, "--quiet", env=env).code == 0
    root = tmp_path / "cache" / "v1"
    index = root / "stat-index.json"
    sidecar = sorted(p for p in root.glob("*.json") if p != index)[0]
    if damage == "index-list":
        index.write_text("[1, 2, 3]")
    elif damage == "index-wrong-entry":
        idx = json.loads(index.read_text())
        k = next(iter(idx))
        idx[k] = ["big", None, {}, 7]
        index.write_text(json.dumps(idx))
    elif damage == "sidecar-wrong-types":
        sidecar.write_text(json.dumps({"version": 1, "fs": "fast", "shape": "wide"}))
    elif damage == "sidecar-list":
        sidecar.write_text("[25000, [37500, 3]]")
    else:
        sidecar.write_text("{not json")
    o = run_cli("validate", tiny_dataset, "--quiet", env=env)
    assert o.code == 0, o.stderr
    lines = [ln for ln in o.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("warning: session cache"), o.stderr
    assert "Traceback" not in o.stderr
    again = run_cli("validate", tiny_dataset, "--quiet", env=env)
    assert again.code == 0 and again.stderr == "", again.stderr  # healed


def test_cache_warning_is_a_brakedist_warning(tiny_dataset, tmp_path):
    from brakedist.data.cache import SessionCache

    load_dataset(tiny_dataset, cache_dir=tmp_path / "c")
    (tmp_path / "c" / "v1" / "stat-index.json").write_text('"just a string"')
    with pytest.warns(BrakedistWarning, match="damaged index"):
        assert SessionCache(tmp_path / "c").lookup_stat(tmp_path, os.stat(tmp_path)) is None


# ---- model files that cannot run code --------------------------------------------------


class _Payload:
    """Unpickling this creates a marker file: proof that code in a model file ran."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, Path]:
    """A one-epoch linear run on the tiny data set (written in this process)."""
    root = tmp_path_factory.mktemp("hostile-run")
    ds = write_tiny_dataset(root / "tiny")
    run = root / "run"
    res = CliRunner().invoke(
        app,
        ["train", str(ds), "--model", "linear", "--preset", "quick", "--epochs", "1",
         "--quiet", "--out", str(run)],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    return ds, run


def _evil_run(run: Path, dest: Path, marker: Path) -> Path:
    """A copy of a run folder whose checkpoints carry a pickle payload."""
    shutil.copytree(run, dest)
    ckpt = torch.load(run / "best.ckpt", weights_only=True)
    ckpt["brakedist"]["note"] = _Payload(marker)
    for name in ("best.ckpt", "last.ckpt"):
        torch.save(ckpt, dest / name)
    return dest


def test_the_payload_is_real(trained, tmp_path):
    # The control: an unrestricted load of the crafted file does run the payload, so the
    # refusals below are refusals of a live exploit.
    marker = tmp_path / "ran"
    evil = _evil_run(trained[1], tmp_path / "evil", marker)
    torch.load(evil / "best.ckpt", weights_only=False)
    assert marker.exists()


@pytest.mark.parametrize("verb", ["predict", "evaluate", "train-resume"])
def test_crafted_checkpoint_is_refused_and_never_runs(trained, tmp_path, env, verb):
    ds, run = trained
    marker = tmp_path / "ran"
    evil = _evil_run(run, tmp_path / "evil", marker)
    csv = ds / "brake_data_csv" / "session_00.csv"
    if verb == "predict":
        o = run_cli("predict", evil, csv, env=env)
        file = "best.ckpt"
    elif verb == "evaluate":
        o = run_cli("evaluate", evil, "--out", tmp_path / "ev", "--quiet", env=env)
        file = "best.ckpt"
    else:
        o = run_cli(
            "train", ds, "--model", "linear", "--preset", "quick", "--epochs", "2",
            "--resume", "--quiet", "--out", evil, env=env,
        )  # fmt: skip
        file = "last.ckpt"
    assert_refused(o, file, "refused", "code", rss_mb=RSS_TORCH_MB)
    assert not marker.exists()


def test_lightning_resume_path_is_weights_only(trained, tmp_path):
    # trainer.fit(ckpt_path=...) reads through our CheckpointIO: the same refusal.
    from brakedist.train.checkpoint import AtomicCheckpointIO

    marker = tmp_path / "ran"
    evil = _evil_run(trained[1], tmp_path / "evil", marker)
    with pytest.raises(InputError, match="refused"):
        AtomicCheckpointIO().load_checkpoint(evil / "last.ckpt", weights_only=False)
    assert not marker.exists()
    # Our own files load through it (what a real resume does).
    ckpt = AtomicCheckpointIO().load_checkpoint(trained[1] / "last.ckpt")
    assert "state_dict" in ckpt and type(ckpt["hyper_parameters"]) is dict


def test_checkpoints_we_write_load_weights_only(trained):
    for name in ("best.ckpt", "last.ckpt"):
        ckpt = torch.load(trained[1] / name, weights_only=True)
        assert ckpt["brakedist"]["contract"]["window_length"] == 6288


# ---- predict: binary, long lines, too short, repeated ----------------------------------


def _predict_cases(tmp_path: Path) -> dict[str, tuple[Path, tuple[str, ...]]]:
    mdf = tmp_path / "recording.mf4"
    mdf.write_bytes(_mdf_like())
    long = tmp_path / "long.csv"
    long.write_bytes(b"time_s,ax_g,ay_g,az_g" + b"9" * (50 << 20))
    cr = tmp_path / "cr.csv"
    cr.write_bytes(b"time_s,ax_g,ay_g,az_g\r" + b"0,0,0,0\r" * 200)
    folder = tmp_path / "a_folder.csv"
    folder.mkdir()
    return {
        # .mf4 is read as MDF4 now (brakedist.data.formats): refused as a bad recording.
        "binary-mdf4": (mdf, ("recording.mf4", "not a readable")),
        "one-50mb-line": (long, ("long.csv", "longer than the limit")),
        "cr-only": (cr, ("cr.csv", "CR only")),
        "a-folder": (folder, ("a_folder.csv",)),
        "missing": (tmp_path / "nowhere.csv", ("nowhere.csv", "not found")),
    }


@pytest.mark.parametrize("case", ["binary-mdf4", "one-50mb-line", "cr-only", "a-folder", "missing"])
def test_predict_refuses_hostile_input(trained, tmp_path, env, case):
    path, needles = _predict_cases(tmp_path)[case]
    o = run_cli("predict", trained[1], path, env=env)
    line = assert_refused(o, *needles, rss_mb=RSS_TORCH_MB)
    assert line.isascii() and line.isprintable(), line  # no raw bytes of the file
    assert "MDF" not in line and "amdf4lib" not in line


def _short_csv(path: Path) -> Path:
    rows = "".join(f"{i / 25000:.9f},0,0,0\n" for i in range(3))
    path.write_text("time_s,ax_g,ay_g,az_g\n" + rows)
    return path


def _repeat_predict(trained, tmp_path, env, n: int) -> None:
    short = _short_csv(tmp_path / "short.csv")
    # Two at a time (the machine's two cores); each child is its own interpreter exit.
    with ThreadPoolExecutor(2) as pool:
        outs = list(pool.map(lambda _: run_cli("predict", trained[1], short, env=env), range(n)))
    codes = [o.code for o in outs]
    assert codes == [2] * n, codes  # an abort shows as -6 (SIGABRT, the shell's 134)
    for o in outs:
        assert_refused(o, "shorter than one window", rss_mb=RSS_TORCH_MB)


def test_predict_on_a_too_short_file_exits_2_every_time(trained, tmp_path, env):
    # 3 here keeps the default run under its time goal; the slow pass repeats it 100 times
    _repeat_predict(trained, tmp_path, env, 3)


@pytest.mark.slow
def test_predict_on_a_too_short_file_exits_2_every_time_many(trained, tmp_path, env):
    _repeat_predict(trained, tmp_path, env, 100)


# ---- output paths and run folders ------------------------------------------------------


def _train_args(ds: Path, out: Path, *extra: str) -> list:
    return ["train", ds, "--model", "linear", "--preset", "quick", "--epochs", "1", "--quiet",
            "--out", out, *extra]  # fmt: skip


@pytest.mark.parametrize("where", ["file", "unwritable", "under-a-file"])
@pytest.mark.parametrize("verb", ["train", "evaluate", "simulate"])
def test_bad_out_is_one_line(trained, tmp_path, env, verb, where):
    ds, run = trained
    if where == "file":
        out = tmp_path / "taken"
        out.write_text("mine")
        needle = "exists and is not a folder"
    elif where == "unwritable":
        # /proc refuses new entries even to root (a chmod'ed folder does not stop root).
        out = Path("/proc/brakedist-run")
        needle = "cannot"
    else:
        (tmp_path / "afile").write_text("mine")
        out = tmp_path / "afile" / "run"
        needle = "afile"
    before = snapshot(tmp_path, _skips(tmp_path))
    if verb == "train":
        o = run_cli(*_train_args(ds, out), env=env)
    elif verb == "evaluate":
        o = run_cli("evaluate", run, "--out", out, "--quiet", env=env)
    else:
        o = run_cli(
            "simulate", out, "--sessions-per-surface", "1", "--speeds-mph", "20",
            "--sample-rate", "5000", "--quiet", env=env,
        )  # fmt: skip
        if where == "file":
            needle = "exists"
    assert_refused(o, needle, rss_mb=RSS_TORCH_MB)
    assert snapshot(tmp_path, _skips(tmp_path)) == before


@pytest.mark.parametrize("where", ["file", "under-a-file", "unwritable"])
def test_a_wrong_train_out_is_refused_before_torch_loads(trained, tmp_path, where):
    """train checks --out before its seconds of imports (torch, Lightning), creating nothing."""
    (tmp_path / "afile").write_text("mine")
    out = {"file": tmp_path / "afile", "under-a-file": tmp_path / "afile" / "run",
           "unwritable": Path("/proc/brakedist-run")}[where]  # fmt: skip
    code = (
        "import sys\nfrom brakedist.cli import main\nsys.argv = sys.argv[:1] + sys.argv[1:]\n"
        "try:\n    main()\nexcept SystemExit as e:\n    print(e.code, 'torch' in sys.modules, "
        "'lightning' in sys.modules)\n"
    )
    args = [*_train_args(trained[0], out)]
    p = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True,
                       text=True, timeout=120)  # fmt: skip
    assert p.stdout.split() == ["2", "False", "False"], (p.stdout, p.stderr[-800:])
    assert p.stderr.startswith("error: ") and len(p.stderr.strip().splitlines()) == 1
    assert (tmp_path / "afile").read_text() == "mine" and not Path("/proc/brakedist-run").exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_out_folder_is_one_line(trained, tmp_path, env):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        o = run_cli(*_train_args(trained[0], ro), env=env)
        assert_refused(o, "cannot", rss_mb=RSS_TORCH_MB)
    finally:
        ro.chmod(0o755)


def test_second_writer_of_a_run_folder_is_refused(trained, tmp_path, env):
    from filelock import FileLock

    from brakedist.ownership import LOCK_NAME

    out = tmp_path / "busy"
    out.mkdir()
    (out / "mine.txt").write_text("another run's file")
    with FileLock(out / LOCK_NAME):  # what a first `train` holds while it runs
        o = run_cli(*_train_args(trained[0], out), env=env)
    assert_refused(o, "another brakedist process", rss_mb=RSS_TORCH_MB)
    assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME, "mine.txt"]


@pytest.mark.slow
def test_two_trains_into_one_folder(trained, tmp_path, env):
    out = tmp_path / "both"
    args = _train_args(trained[0], out)
    args[args.index("1")] = "30"  # long enough to overlap
    with ThreadPoolExecutor(2) as pool:
        a, b = pool.map(lambda _: run_cli(*args, env=env), range(2))
    assert sorted([a.code, b.code]) == [0, 2], (a.stderr, b.stderr)
    loser = a if a.code == 2 else b
    assert_refused(loser, "another brakedist process", rss_mb=RSS_TORCH_MB)


def test_failed_train_leaves_nothing(trained, tmp_path, monkeypatch):
    from brakedist.experiments.runs import train_run
    from brakedist.runfolder import RunSpec

    fit_mod = sys.modules["brakedist.train.fit"]  # the package re-exports fit(), shadowing it

    def broken(*a, **k):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(fit_mod, "fit", broken)
    spec = RunSpec(dataset=str(trained[0]), model="linear", preset="quick")
    out = tmp_path / "fresh"
    with pytest.raises(RuntimeError):
        train_run(spec, out, progress=False)
    assert not out.exists()  # no orphan run.json
    kept = tmp_path / "kept"
    kept.mkdir()
    (kept / "notes.txt").write_text("mine")
    with pytest.raises(RuntimeError):
        train_run(spec, kept, progress=False)
    assert sorted(p.name for p in kept.iterdir() if not p.name.startswith(".")) == ["notes.txt"]


def test_run_json_paths_are_absolute(trained, tmp_path, monkeypatch, env):
    ds, _ = trained
    work = tmp_path / "work"
    shutil.copytree(ds, work / "d")
    # In process (Lightning is loaded already): a relative data set path as typed.
    monkeypatch.chdir(work)
    res = CliRunner().invoke(app, list(map(str, _train_args(Path("d"), Path("r")))))
    assert res.exit_code == 0, res.output
    spec = json.loads((work / "r" / "run.json").read_text())["spec"]
    assert spec["dataset"] == str((work / "d").resolve())
    # From another folder, with another "./d" there, evaluate still scores the run's own.
    elsewhere = tmp_path / "elsewhere"
    (elsewhere / "d").mkdir(parents=True)
    monkeypatch.chdir(elsewhere)
    res = CliRunner().invoke(app, ["evaluate", str(work / "r"), "--out", "../ev", "--quiet"])
    assert res.exit_code == 0, res.output
    m = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert m["data"] == str((work / "d").resolve())
    # A run.json of the old kind (relative) is refused, not silently re-pointed.
    meta = json.loads((work / "r" / "run.json").read_text())
    meta["spec"]["dataset"] = "d"
    (work / "r" / "run.json").write_text(json.dumps(meta))
    o = run_cli(
        "evaluate", work / "r", "--out", tmp_path / "ev2", "--quiet", env=env, cwd=elsewhere
    )
    assert_refused(o, "relative path", rss_mb=RSS_TORCH_MB)


def test_killed_simulates_temp_folder_is_cleaned_by_the_next(tmp_path):
    from brakedist.data.layout import SessionEntry
    from brakedist.data.writer import write_dataset

    entries = [SessionEntry(20.0, "a.csv", 0, 100, 20.0, "asphalt")]
    sig = [("a.csv", np.zeros((200, 3), np.float32))]
    dead = tmp_path / ".d.tmp-killed"  # what a SIGKILLed writer leaves
    (dead / "brake_data_csv").mkdir(parents=True)
    (dead / "data_entry.csv").write_text("half")
    os.utime(dead, (time.time() - 3600, time.time() - 3600))
    live = tmp_path / ".d.tmp-live"  # a writer still at work (it holds the flock)
    live.mkdir()
    os.utime(live, (time.time() - 3600, time.time() - 3600))
    fd = writer._lock_dir(live)
    other = tmp_path / ".e.tmp-other"  # another data set's: not ours to touch
    other.mkdir()
    os.utime(other, (time.time() - 3600, time.time() - 3600))
    try:
        write_dataset(tmp_path / "d", entries, sig, 1000.0)
    finally:
        writer._unlock(fd)
    assert not dead.exists()
    assert live.exists() and other.exists()
    assert (tmp_path / "d" / "data_entry.csv").is_file()


@pytest.mark.slow
def test_killed_simulate_then_simulate_again(tmp_path, env):
    # The real thing: a simulate killed mid-write, then a second one into the same parent.
    args = ("simulate", tmp_path / "d", "--sessions-per-surface", "3", "--quiet")
    p = subprocess.Popen([sys.executable, "-c", CLI, *map(str, args)], env={**os.environ, **env})
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob(".d.tmp-*/brake_data_csv/*.csv")):
        assert time.monotonic() < deadline and p.poll() is None
        time.sleep(0.01)
    p.kill()
    p.wait()
    assert list(tmp_path.glob(".d.tmp-*"))
    time.sleep(11)  # past the grace period for a just-created folder
    o = run_cli(*args, env=env)
    assert o.code == 0, o.stderr
    assert not list(tmp_path.glob(".d.tmp-*"))


# ---- today's bad-input corpus (tests/test_data_validate.py), with the corpus rules ------


def _old_cases():
    from test_data_validate import CASES

    return CASES


@pytest.mark.parametrize("case", _old_cases(), ids=[c[0] for c in _old_cases()])
def test_existing_corpus_keeps_the_rules(tiny_dataset, tmp_path, case):
    # In process (the child-process cost of 39 cases is better spent above); the rules
    # of the corpus still hold: exit 2, lines of <= 300 characters, no traceback, no file
    # written outside the cache.
    name, mutate, file, _, words, args = case
    mutate(tiny_dataset)
    before = snapshot(tmp_path, (Path(os.environ["BRAKEDIST_CACHE"]),))
    res = CliRunner().invoke(app, ["validate", str(tiny_dataset), "--quiet", *args])
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert lines and all(ln.startswith("error: ") and len(ln) <= MAX_LINE for ln in lines)
    assert any(words in ln for ln in lines)
    assert snapshot(tmp_path, (Path(os.environ["BRAKEDIST_CACHE"]),)) == before


# ---- property-based fuzz: only ever exit 0 or 2 ----------------------------------------

_FS = 1000.0
_ROWS = 120


@pytest.fixture(scope="module")
def fuzz_base(tmp_path_factory) -> Path:
    """A minimal valid data set (two sessions of 120 rows at 1 kHz) to mutate."""
    from brakedist.data.layout import SessionEntry

    root = tmp_path_factory.mktemp("fuzz") / "base"
    entries = [
        SessionEntry(20.0, "a.csv", 10, 110, 20.0, "asphalt"),
        SessionEntry(30.0, "b.csv", 0, 120, 25.0, "concrete"),
    ]
    rng = np.random.default_rng(0)
    sig = [(e.file, rng.normal(0, 0.01, (_ROWS, 3)).astype(np.float32)) for e in entries]
    return writer.write_dataset(root, entries, sig, _FS)


_ALPHABET = b"0123456789.,-+eEnaifNA \t\r\n\"'x\x00\xff\xef\xbb\xbf"


def _mutated(base: bytes):
    """Strategy: ``base`` with a few bytes replaced, inserted or deleted, or pure junk."""

    @st.composite
    def mutate(draw):
        data = bytearray(base)
        for _ in range(draw(st.integers(1, 6))):
            op = draw(st.sampled_from(["replace", "insert", "delete", "truncate", "repeat"]))
            i = draw(st.integers(0, max(0, len(data) - 1)))
            if op == "replace" and data:
                data[i] = draw(st.sampled_from(_ALPHABET))
            elif op == "insert":
                data[i:i] = draw(st.binary(max_size=8)) + bytes([draw(st.sampled_from(_ALPHABET))])
            elif op == "delete":
                del data[i : i + draw(st.integers(1, 20))]
            elif op == "truncate":
                del data[i:]
            else:
                j = min(len(data), i + draw(st.integers(1, 40)))
                data[i:i] = bytes(data[i:j]) * draw(st.integers(1, 50))
        return bytes(data)

    return st.one_of(mutate(), st.binary(max_size=300))


def _validate_bytes(base: Path, work: Path, rel: str, data: bytes) -> None:
    if work.exists():
        shutil.rmtree(work)
    shutil.copytree(base, work)
    (work / rel).write_bytes(data)
    res = CliRunner().invoke(app, ["validate", str(work), "--quiet", "--window-length", "10"])
    assert res.exit_code in (0, 2), (res.exit_code, res.output[-2000:], res.exception)
    assert "Traceback" not in res.output
    if res.exit_code == 2:
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
        assert lines and all(ln.startswith("error: ") for ln in lines), res.stderr
        assert all(len(ln) <= MAX_LINE for ln in lines), max(lines, key=len)


_FUZZ = settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    database=None,
)


def test_fuzz_data_entry_bytes(fuzz_base, tmp_path):
    base = (fuzz_base / "data_entry.csv").read_bytes()

    @_FUZZ
    @given(_mutated(base))
    def check(data):
        _validate_bytes(fuzz_base, tmp_path / "w", "data_entry.csv", data)

    check()


def test_fuzz_session_bytes(fuzz_base, tmp_path):
    base = (fuzz_base / "brake_data_csv" / "a.csv").read_bytes()

    @_FUZZ
    @given(_mutated(base))
    def check(data):
        _validate_bytes(fuzz_base, tmp_path / "w", "brake_data_csv/a.csv", data)

    check()
