"""benchmarks/run_all.py: every benchmark, check_intervals.py with the run and sets it needs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "run_all.py"


def test_run_all_runs_check_intervals_after_what_it_needs(tmp_path):
    out = subprocess.run(
        [sys.executable, str(SCRIPT), "--dry-run", "--work", str(tmp_path / "w")],
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    ).stdout
    jobs = [ln[3:].split() for ln in out.splitlines() if ln.startswith("== ")]
    names = [Path(j[0]).name for j in jobs]
    assert {"bench_inference.py", "bench_stream.py", "check_intervals.py"} <= set(names)
    assert not (tmp_path / "w").exists()  # a dry run makes nothing
    check = jobs[names.index("check_intervals.py")]
    run = check[check.index("--run") + 1]
    sets = check[check.index("--sets") + 1 : check.index("--tyre")]
    tyre = check[check.index("--tyre") + 1]
    assert len(sets) == 3 and len(set(sets)) == 3
    before = jobs[: names.index("check_intervals.py")]
    # Each input is written by an earlier command: the run by train, each set by simulate.
    made = {j[j.index("--out") + 1] if "--out" in j else j[2] for j in before if len(j) > 2}
    assert {run, tyre, *sets} <= made
    trains = [j for j in before if j[1:2] == ["train"]]
    assert len(trains) == 1 and trains[0][2] in made  # trained on a set simulated before
    assert all(str(tmp_path / "w") in p for p in (run, tyre, *sets))


def test_the_tyre_parameters_parse():
    sys.path.insert(0, str(SCRIPT.parent))
    try:
        import run_all
    finally:
        sys.path.remove(str(SCRIPT.parent))
    import tempfile

    from brakedist.sim.params import load_params

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "tyre.toml"
        p.write_text(run_all.TYRE)
        assert load_params(p).tire.pitches == 60 != load_params(None).tire.pitches
