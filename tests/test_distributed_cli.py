"""Distributed training launched as a user launches it: the real ``brakedist`` command in a
child process, two CPU ranks over gloo.

Every launch (Lightning's ``ddp`` launcher, which re-runs the command line per rank;
``ddp_spawn``; ``torchrun``; ``reproduce``) must train as one process does, with rank 0
alone owning the run folder and printing; a rank that fails brings the others down with
its own exit status and one line; a killed run resumes to the bits of one never killed.

The data set is the 12-session tiny set, the model the linear baseline on 1000-sample
windows, so a launch costs little more than two imports of torch and Lightning. Failures
are injected into rank 1 only by a ``sitecustomize`` module on its ``PYTHONPATH``.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from brakedist.errors import InputError
from brakedist.ranks import current_launch, timeout_s
from brakedist.train.checkpoint import read_checkpoint
from brakedist.train.config import TrainConfig
from conftest import write_tiny_dataset

pytestmark = pytest.mark.skipif(not torch.distributed.is_available(), reason="no torch.distributed")

#: The console script next to this interpreter (Lightning's launcher re-runs argv[0]).
BRAKEDIST = shutil.which("brakedist", path=str(Path(sys.executable).parent)) or shutil.which(
    "brakedist"
)
TORCHRUN = shutil.which("torchrun", path=str(Path(sys.executable).parent)) or shutil.which(
    "torchrun"
)
#: Seconds any one launch may take before the test fails (not hangs).
LAUNCH_TIMEOUT_S = 240
REPRODUCE_TIMEOUT_S = 900
TRAIN = ["--model", "linear", "--protocol", "paper", "--preset", "quick", "--length", "1000"]
#: Two ranks against one: float summation order only (tests/test_ddp.py measures 1e-4 ft).
TOL_FT = 1e-3

#: Makes rank 1 (LOCAL_RANK=1) fail as BRAKEDIST_TEST_FAIL says: "WHEN:HOW:FOLDER", WHEN
#: "start" (before it joins the others) or "epoch" (once FOLDER/last.ckpt exists), HOW
#: "exit2" (one error line, exit 2: what bad input does) or "kill" (SIGKILL: the OOM killer).
INJECT = """
import os, signal, sys, threading, time
_spec = os.environ.get("BRAKEDIST_TEST_FAIL", "")
if _spec and os.environ.get("LOCAL_RANK") == "1":
    _when, _how, _folder = _spec.split(":", 2)
    def _fail():
        if _how == "kill":
            os.kill(os.getpid(), signal.SIGKILL)
        sys.stderr.write("error: injected failure\\n")
        sys.stderr.flush()
        os._exit(2)
    def _later():
        while not os.path.exists(os.path.join(_folder, "last.ckpt")):
            time.sleep(0.05)
        _fail()
    if _when == "start":
        _fail()
    threading.Thread(target=_later, daemon=True).start()
"""


def _env(extra: dict | None = None) -> dict:
    env = {**os.environ, **(extra or {})}
    # Never inherit a launcher's variables from the shell that runs the tests.
    for key in ("RANK", "LOCAL_RANK", "NODE_RANK", "WORLD_SIZE", "TORCHELASTIC_RUN_ID"):
        env.pop(key, None)
    return env


def _run(args: list[str], env: dict | None = None, timeout: float = LAUNCH_TIMEOUT_S):
    return subprocess.run(args, capture_output=True, text=True, timeout=timeout, env=_env(env))


def _train(data: Path, out: Path, *extra: str, env: dict | None = None, launch=()):
    return _run([*launch, BRAKEDIST, "train", str(data), *TRAIN, *extra, "--out", str(out)], env)


def _torchrun() -> list[str]:
    return [TORCHRUN, "--standalone", "--nproc-per-node", "2", "--no-python"]


def _errors(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.startswith("error:")]


def _weights(ckpt: Path) -> dict[str, torch.Tensor]:
    return read_checkpoint(ckpt)["state_dict"]


@pytest.fixture
def inject(tmp_path: Path) -> dict:
    """The environment that puts the rank-1 fault injection on the path."""
    folder = tmp_path / "inject"
    folder.mkdir()
    (folder / "sitecustomize.py").write_text(INJECT)
    path = [str(folder), os.environ.get("PYTHONPATH", "")]
    return {"PYTHONPATH": os.pathsep.join(p for p in path if p)}


# -- the launch environment, read by the one helper ------------------------------------


@pytest.mark.parametrize(
    ("env", "launcher", "main", "world"),
    [
        ({}, "", True, 1),
        ({"LOCAL_RANK": "1", "NODE_RANK": "0", "WORLD_SIZE": "2"}, "lightning", False, 2),
        ({"LOCAL_RANK": "0", "NODE_RANK": "0", "WORLD_SIZE": "2"}, "lightning", True, 2),
        ({"NODE_RANK": "1", "WORLD_SIZE": "2"}, "lightning", False, 2),  # another machine, by hand
        ({"TORCHELASTIC_RUN_ID": "x", "RANK": "1", "LOCAL_RANK": "1", "WORLD_SIZE": "2"},
         "torchrun", False, 2),
        ({"TORCHELASTIC_RUN_ID": "x", "RANK": "0", "LOCAL_RANK": "0", "WORLD_SIZE": "4"},
         "torchrun", True, 4),
        ({"SLURM_NTASKS": "2", "SLURM_PROCID": "1", "SLURM_JOB_NAME": "j"}, "slurm", False, 2),
        ({"SLURM_NTASKS": "1", "SLURM_PROCID": "0", "SLURM_JOB_NAME": "j"}, "slurm", True, 1),
        # An interactive SLURM shell: Lightning's own launcher, whose children inherit
        # SLURM_PROCID=0 and must still see that they are not rank 0.
        ({"SLURM_NTASKS": "1", "SLURM_PROCID": "0", "SLURM_JOB_NAME": "bash", "LOCAL_RANK": "1",
          "WORLD_SIZE": "2"}, "lightning", False, 2),
        # torchrun inside a SLURM job: torchrun's ranks, as Lightning reads them.
        ({"SLURM_NTASKS": "1", "SLURM_PROCID": "0", "SLURM_JOB_NAME": "j",
          "TORCHELASTIC_RUN_ID": "x", "RANK": "1", "WORLD_SIZE": "2"}, "torchrun", False, 2),
    ],
)  # fmt: skip
def test_the_launch_is_read_from_the_launchers_environment(env, launcher, main, world):
    got = current_launch(env)
    assert (got.launcher, got.main, got.world) == (launcher, main, world)


@pytest.mark.parametrize("value", ["x", "-1", "1.5"])
def test_a_malformed_rank_variable_is_bad_input(value):
    with pytest.raises(InputError, match="LOCAL_RANK"):
        current_launch({"LOCAL_RANK": value})


def test_the_timeout_is_bounded_and_checked(monkeypatch):
    monkeypatch.delenv("BRAKEDIST_DDP_TIMEOUT_S", raising=False)
    assert 0 < timeout_s() < 3600
    monkeypatch.setenv("BRAKEDIST_DDP_TIMEOUT_S", "30")
    assert timeout_s() == 30
    for bad in ("nan", "0", "-5", "inf", "soon"):
        monkeypatch.setenv("BRAKEDIST_DDP_TIMEOUT_S", bad)
        with pytest.raises(InputError, match="BRAKEDIST_DDP_TIMEOUT_S"):
            timeout_s()


def test_settings_that_disagree_with_torchrun_are_bad_input(monkeypatch):
    from brakedist.train.ddp import check_launch

    for k, v in {"TORCHELASTIC_RUN_ID": "x", "RANK": "0", "WORLD_SIZE": "2"}.items():
        monkeypatch.setenv(k, v)
    check_launch(TrainConfig(devices=2, strategy="ddp"))  # as started: accepted
    with pytest.raises(InputError, match="torchrun started 2 processes"):
        check_launch(TrainConfig(devices=3, batch_size=63))
    with pytest.raises(InputError, match="ddp_spawn"):
        check_launch(TrainConfig(devices=2, strategy="ddp_spawn"))


# -- launches of the real command ------------------------------------------------------


@pytest.mark.slow  # 15 s of two processes training; make test-slow (and CI) runs it
def test_devices_2_trains_with_one_owner_of_the_folder(tiny_dataset, tmp_path):
    """The default strategy (Lightning's ddp launcher re-runs this command as rank 1):
    exit 0, one JSON document on stdout (rank 0's), the run files written once."""
    out = tmp_path / "run"
    res = _train(tiny_dataset, out, "--epochs", "1", "--devices", "2", "--quiet", "--json")
    assert res.returncode == 0, res.stderr[-2000:]
    assert not _errors(res.stderr) and "Traceback" not in res.stderr
    printed = json.loads(res.stdout)  # one document: a second rank's would not parse
    assert printed == json.loads((out / "metrics.json").read_text())
    assert printed["n_windows"] > 0 and printed["epochs_run"] == 1
    meta = json.loads((out / "run.json").read_text())
    assert meta["train_config"]["devices"] == 2
    names = {p.name for p in out.iterdir()}
    assert names == {
        ".brakedist.lock",
        "run.json",
        "best.ckpt",
        "last.ckpt",
        "curves.csv",
        "metrics.json",
        "predictions.csv",
    }


@pytest.fixture(scope="module")
def one_process(tmp_path_factory) -> tuple[Path, dict]:
    """A tiny data set and the metrics of a one-process run on it (2 epochs)."""
    root = tmp_path_factory.mktemp("one")
    data = write_tiny_dataset(root / "tiny")
    env = {"BRAKEDIST_CACHE": str(root / "cache"), "MPLCONFIGDIR": str(root / "mpl")}
    res = _train(data, root / "run", "--epochs", "2", "--quiet", "--json", env=env)
    assert res.returncode == 0, res.stderr[-2000:]
    return data, json.loads(res.stdout)


@pytest.mark.slow  # ~20 s each on 2 shared cores
@pytest.mark.parametrize("how", ["ddp", "ddp_spawn", "torchrun"])
def test_each_launch_trains_as_one_process(one_process, tmp_path, how):
    data, one = one_process
    out = tmp_path / "run"
    args = ["--epochs", "2", "--devices", "2", "--quiet", "--json"]
    if how == "torchrun":
        if TORCHRUN is None:
            pytest.skip("no torchrun")
        res = _train(data, out, *args, "--strategy", "ddp", launch=_torchrun())
    else:
        res = _train(data, out, *args, "--strategy", how)
    assert res.returncode == 0, res.stderr[-2000:]
    assert not _errors(res.stderr) and "Traceback" not in res.stderr
    two = json.loads(res.stdout)  # rank 0 alone printed
    assert two["n_windows"] == one["n_windows"] and two["epochs_run"] == 2
    for key in ("mae_ft", "rmse_ft", "best_val_mae_ft"):
        assert abs(two[key] - one[key]) < TOL_FT, (key, two[key], one[key])
    assert (out / "metrics.json").is_file() and not list(out.glob("*.tmp*"))


@pytest.mark.slow  # ~20 s each
@pytest.mark.parametrize(
    ("when", "how", "code", "line"),
    [
        ("epoch", "exit2", 2, "error: injected failure"),
        ("start", "exit2", 2, "error: injected failure"),  # rank 0 waits in the rendezvous
        ("epoch", "kill", 1, "error: training process 1 was killed by SIGKILL"),
    ],
)
def test_a_failed_rank_brings_the_others_down_with_one_line(
    tiny_dataset, tmp_path, inject, when, how, code, line
):
    out = tmp_path / "run"
    env = {**inject, "BRAKEDIST_TEST_FAIL": f"{when}:{how}:{out}"}
    t0 = time.monotonic()
    res = _train(tiny_dataset, out, "--epochs", "200", "--devices", "2", "--quiet", env=env)
    assert res.returncode == code, res.stderr[-2000:]
    errors = _errors(res.stderr)
    assert len(errors) == 1 and errors[0].startswith(line), res.stderr[-2000:]
    assert "Traceback" not in res.stderr and "Killed" not in res.stderr
    assert not out.exists()  # the failed run's folder removed, as after any failure
    assert time.monotonic() - t0 < 120  # not the rendezvous timeout


@pytest.mark.slow  # ~20 s
@pytest.mark.skipif(TORCHRUN is None, reason="no torchrun")
def test_a_failed_rank_under_torchrun_ends_the_run(tiny_dataset, tmp_path, inject):
    """torchrun stops the other rank and reports; of ours, each rank prints one line."""
    out = tmp_path / "run"
    env = {**inject, "BRAKEDIST_TEST_FAIL": f"epoch:exit2:{out}"}
    args = ["--epochs", "200", "--devices", "2", "--strategy", "ddp", "--quiet"]
    res = _train(tiny_dataset, out, *args, env=env, launch=_torchrun())
    assert res.returncode != 0
    ours = _errors(res.stderr)
    assert "error: injected failure" in ours and len(ours) <= 2, res.stderr[-2000:]
    assert all(len(ln) < 300 for ln in ours)
    assert not (out / "metrics.json").exists()


@pytest.mark.slow  # ~50 s: three launches
def test_resume_after_a_killed_two_process_run_is_bit_for_bit(tiny_dataset, tmp_path):
    args = [*TRAIN, "--epochs", "12", "--devices", "2", "--quiet"]
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    res = _run([BRAKEDIST, "train", str(tiny_dataset), *args, "--out", str(whole)])
    assert res.returncode == 0, res.stderr[-2000:]

    # Killed (both ranks, SIGKILL to the process group) once the first epoch is saved.
    cmd = [BRAKEDIST, "train", str(tiny_dataset), *args, "--out", str(killed)]
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    p = subprocess.Popen(cmd, env=_env(), start_new_session=True, **quiet)
    try:
        deadline = time.monotonic() + LAUNCH_TIMEOUT_S
        while not (killed / "last.ckpt").exists() and p.poll() is None:
            assert time.monotonic() < deadline, "no checkpoint appeared"
            time.sleep(0.02)
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(LAUNCH_TIMEOUT_S)
    assert p.returncode == -signal.SIGKILL
    assert not (killed / "metrics.json").exists()  # killed mid-training, not after it
    saved = read_checkpoint(killed / "last.ckpt")["epoch"]
    assert saved < 11

    res = _run([BRAKEDIST, "train", str(tiny_dataset), *args, "--resume", "--out", str(killed)])
    assert res.returncode == 0, res.stderr[-2000:]
    a, b = _weights(whole / "last.ckpt"), _weights(killed / "last.ckpt")
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert _weights(whole / "best.ckpt").keys() == _weights(killed / "best.ckpt").keys()
    assert all(
        torch.equal(_weights(whole / "best.ckpt")[k], _weights(killed / "best.ckpt")[k]) for k in a
    )
    assert (whole / "curves.csv").read_text() == (killed / "curves.csv").read_text()
    assert (whole / "predictions.csv").read_bytes() == (killed / "predictions.csv").read_bytes()
    mw, mk = (json.loads((f / "metrics.json").read_text()) for f in (whole, killed))
    for m in (mw, mk):
        m.pop("train_seconds")
    assert mw == mk


#: ``brakedist reproduce`` with the quick profile cut to two models, one sweep length, one
#: fold per protocol and no robustness rows: each training spawns two ranks (~20 s of
#: imports on CPU), and the full quick profile's ~20 trainings would take 10 min or more.
#: The command line is the user's; only the profile table is smaller.
REPRODUCE = """
import sys
from dataclasses import replace
from brakedist.cli import main
from brakedist.experiments.profiles import PROFILES, ModelPlan
PROFILES["quick"] = replace(
    PROFILES["quick"],
    paper_folds=(0,),
    session_folds=(0,),
    sweep_lengths=(1000,),
    models=(
        ModelPlan("linear", "baseline", "quick", {"epochs": 1}),
        ModelPlan("specnet", "ours", "quick", {"epochs": 1}),
    ),
    robust_rows=(),
)
sys.argv = ["brakedist", *sys.argv[1:]]
main()
"""


@pytest.mark.slow  # ~3 min on 2 cores: six trainings, each spawning two ranks
def test_reproduce_devices_2(tiny_dataset, tmp_path):
    out = tmp_path / "rq"
    res = _run(
        [sys.executable, "-c", REPRODUCE, "reproduce", "--data", str(tiny_dataset)]
        + ["--profile", "quick", "--fresh-sessions", "0", "--devices", "2", "--quiet"]
        + ["--out", str(out)],
        timeout=REPRODUCE_TIMEOUT_S,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert not _errors(res.stderr) and "Traceback" not in res.stderr
    assert res.stderr.strip() == "", res.stderr[-2000:]  # --quiet holds in spawned ranks
    results = json.loads((out / "results.json").read_text())
    assert {"linear", "specnet", "ours_ensemble"} <= {r["model"] for r in results["rows"]}
    runs = list(out.rglob("run.json"))
    assert len(runs) == 6  # 2 sweep runs, 2 models x 2 protocols
    for meta in runs:  # every training ran on two spawned ranks
        cfg = json.loads(meta.read_text())["train_config"]
        assert (cfg["devices"], cfg["strategy"]) == (2, "ddp_spawn"), meta
