"""The embedded default: the paper's full protocol simulated and validated (slow: ~1 min)."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from brakedist.cli import app

runner = CliRunner()


@pytest.mark.slow
def test_default_simulated_set_validates(tmp_path):
    out = tmp_path / "default"
    res = runner.invoke(app, ["simulate", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["validate", str(out), "--json", "--quiet"])
    assert res.exit_code == 0, res.output
    s = json.loads(res.output)
    assert s["n_sessions"] == 50
    assert s["sample_rate_hz"] == 25000.0
    assert s["sessions_per_surface"] == {"asphalt": 25, "concrete": 25}
    cells = s["sessions_per_surface_speed"]
    for surface in ("asphalt", "concrete"):
        assert [cells[f"{surface}/{c}"] for c in ("15", "20", "25")] == [10, 10, 5]
    assert 8.0 <= s["duration_s"]["min"] and s["duration_s"]["max"] <= 15.5
    assert s["valid_span_s"]["min"] >= 1.5 - 1e-3 and s["valid_span_s"]["max"] <= 5.0 + 1e-3
    # The paper's window: every session gives at least ten 6288-sample windows.
    assert s["windows_per_length"]["6288"] >= 50 * 10
