"""The CI dry run's test passes, from its own log: the default suite, the slow and the browser pass.

A CI dry run is ``.ci/run`` on a clean clone (``git clone /work/main /tmp/ciN && cd /tmp/ciN
&& CI=true bash .ci/run > /tmp/ciN.log 2>&1``). Its log holds pytest's summary line of each
pass (``967 passed, 1 skipped ... in 405.61s (0:06:45)``), in the order ``.ci/run`` runs them
(``make test``, ``make test-slow``, ``make test-browser``); this script reads those lines and
the default pass's slowest cases (``--durations``) and stores them with the provenance of
this machine (the CPU kind the timings belong to). Say in ``--load`` whether the cores were
quiet while it ran.

Usage: python benchmarks/record_ci_run.py LOG --commit SHA [--load TEXT] [--out FILE]
(default FILE: benchmarks/results/test_suite_ci_<cpu kind>.json).
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from _provenance import RESULTS, cpu_tag, write_result

#: The passes .ci/run runs, in its order (Makefile: test, test-slow, test-browser).
PASSES = ("default", "slow", "browser")
_SUMMARY = re.compile(r"^=*\s*(?P<body>\d+ (?:passed|failed).*?) in (?P<s>[\d.]+)s\b")
_COUNT = re.compile(r"(\d+) (passed|failed|skipped|deselected|xfailed|xpassed|errors?)\b")
_SLOW = re.compile(r"^(?P<s>[\d.]+)s (?P<phase>call|setup|teardown)\s+(?P<test>\S+)")


def summaries(text: str) -> list[dict]:
    """Each pytest summary line of the log, in order: its counts and seconds."""
    out = []
    for line in text.splitlines():
        m = _SUMMARY.match(line.strip())
        if m:
            counts = {k.rstrip("s") if k.startswith("error") else k: int(n)
                      for n, k in _COUNT.findall(m["body"])}  # fmt: skip
            out.append({"seconds": float(m["s"]), **counts})
    return out


def slowest(text: str, n: int = 15) -> list[dict]:
    """The first ``--durations`` table of the log (the default pass's), at most ``n`` rows."""
    rows = []
    for line in text.split("slowest", 1)[-1].splitlines()[1:]:
        m = _SLOW.match(line.strip())
        if not m:
            if rows:
                break
            continue
        rows.append({"seconds": float(m["s"]), "phase": m["phase"], "test": m["test"]})
    return rows[:n]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", type=Path, help="the dry run's log (stdout and stderr)")
    ap.add_argument("--commit", required=True, help="the commit the clone was made at")
    ap.add_argument("--load", default="not stated", help="what else ran on the cores")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    text = a.log.read_text(errors="replace")
    found = summaries(text)
    if len(found) < 2:
        raise SystemExit(f"error: {a.log}: {len(found)} pytest summaries, not the 2-3 of .ci/run")
    rec = {
        "what": "the CI dry run's test passes (.ci/run on a clean clone), from its log",
        "how": "git clone /work/main /tmp/ciN && cd /tmp/ciN && CI=true bash .ci/run",
        "measured_at_commit": a.commit,
        "load": a.load,
        "log": str(a.log),
    }
    for name, s in zip(PASSES, found, strict=False):
        rec[f"{name}_s"] = s["seconds"]
        rec[f"{name}_min"] = round(s["seconds"] / 60, 2)
        rec[f"{name}_passed"] = s.get("passed", 0)
        rec[f"{name}_failed"] = s.get("failed", 0)
    rec["default_slowest"] = slowest(text)
    out = a.out or RESULTS / f"test_suite_ci_{cpu_tag()}.json"
    print("wrote", write_result(out, rec))


if __name__ == "__main__":
    main()
