"""benchmarks/record_ci_run.py: a CI dry run's pytest summaries and slowest cases, from its log."""

from __future__ import annotations

from pathlib import Path

from conftest import load_module

ROOT = Path(__file__).resolve().parents[1]

LOG = """\
ruff check . && lint-imports
All checks passed!
============================= slowest 15 durations =============================
16.11s call     tests/test_a.py::test_slow_one
4.86s setup    tests/test_b.py::test_fixture_heavy
(1 durations < 0.005s hidden.)
967 passed, 1 skipped, 69 deselected, 1 xfailed, 21 warnings in 405.61s (0:06:45)
68 passed, 970 deselected, 15 warnings in 1182.86s (0:19:42)
1 passed, 1037 deselected, 15 warnings in 131.07s (0:02:11)
"""


def test_each_pass_and_the_slowest_cases_are_read_from_the_log(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    mod = load_module(ROOT / "benchmarks" / "record_ci_run.py")
    got = mod.summaries(LOG)
    assert [g["seconds"] for g in got] == [405.61, 1182.86, 131.07]
    assert got[0]["passed"] == 967 and got[0]["deselected"] == 69 and got[0]["xfailed"] == 1
    assert got[1]["passed"] == 68 and "failed" not in got[1]
    assert mod.slowest(LOG) == [
        {"seconds": 16.11, "phase": "call", "test": "tests/test_a.py::test_slow_one"},
        {"seconds": 4.86, "phase": "setup", "test": "tests/test_b.py::test_fixture_heavy"},
    ]
    (failed,) = mod.summaries("== 2 failed, 965 passed in 400.00s (0:06:40) ==")
    assert failed == {"seconds": 400.0, "failed": 2, "passed": 965}  # a failing pass counts too
