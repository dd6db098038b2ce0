"""The README's quick start, executed exactly as printed (slow: about 2-3 min on 2 cores)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def quickstart_commands() -> list[str]:
    """The quick start's command lines, as the README prints them."""
    section = README.read_text().split("## Quick start", 1)[1].split("\n## ", 1)[0]
    block = re.findall(r"```bash\n(.*?)```", section, flags=re.S)
    assert len(block) == 1, "the quick start is one block of commands"
    return [ln for ln in block[0].splitlines() if ln.strip() and not ln.startswith("#")]


def test_the_quick_start_is_five_or_six_commands_of_brakedist():
    cmds = quickstart_commands()
    assert 5 <= len(cmds) <= 6 and all(c.startswith("brakedist ") for c in cmds)
    verbs = [c.split()[1] for c in cmds]
    assert verbs[-4:] == ["train", "evaluate", "predict", "stream"] and "simulate" in verbs


@pytest.mark.slow
def test_the_quick_start_runs_as_printed(tmp_path):
    env = {
        **os.environ,
        "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
        "BRAKEDIST_CACHE": str(tmp_path / "cache"),
        "MPLCONFIGDIR": str(tmp_path / "mpl"),
    }
    outputs = []
    for cmd in quickstart_commands():
        res = subprocess.run(
            ["bash", "-o", "pipefail", "-c", cmd],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert res.returncode == 0, (cmd, res.stderr[-2000:])
        outputs.append(res.stdout)
    evaluate, predict, stream = outputs[-3:]
    line = r"^ordertrack\+context \(external\): MAE \d+\.\d\d ft"
    assert re.search(line, evaluate, re.M), evaluate
    assert "oracle" in evaluate and "nominal_speed" in evaluate
    assert predict.splitlines()[0] == "window_start,prediction_ft"
    lines = [json.loads(x) for x in stream.splitlines()]
    assert len(lines) == 3 and all(x["estimate_ft"] is None or x["estimate_ft"] > 0 for x in lines)
