"""results.json through one schema: typed rows written and read back, bad files refused."""

from __future__ import annotations

import json
import math

import pytest

from brakedist.errors import InputError
from brakedist.results import Fresh, ModelRow, Results, RobustResult
from brakedist.runfolder import ReproductionFolder, RunFolder, sweep_run


def _same(a, b) -> bool:
    """Equal as JSON values, NaN equal to NaN (an empty group's MAE)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


@pytest.fixture(scope="module")
def quick_results(quick_reproduction):
    out, code, output = quick_reproduction
    assert code == 0, output
    return ReproductionFolder(out)


def test_results_json_reads_back_typed_and_unchanged(quick_results, tmp_path):
    raw = json.loads(quick_results.results_json.read_text())
    res = Results.load(quick_results.results_json)
    assert all(isinstance(r, ModelRow) for r in res.rows) and res.rows
    assert isinstance(res.fresh, Fresh) and res.fresh.rows
    assert all(isinstance(r, RobustResult) for r in res.robustness) and res.robustness
    assert _same(res.to_dict(), raw)  # every key the file has is a field, and back
    res.save(tmp_path / "again.json")
    assert _same(json.loads((tmp_path / "again.json").read_text()), raw)


@pytest.mark.parametrize(
    ("damage", "where"),
    [
        (lambda d: d["rows"][0].pop("mae_ft_mean"), "rows[0]: no field 'mae_ft_mean'"),
        (lambda d: d["rows"][1].update(n_folds="five"), "rows[1].n_folds: expected int"),
        (lambda d: d["fresh"]["rows"][0].update(mae_ci=3.0), "fresh.rows[0].mae_ci"),
        (lambda d: d.update(schema="other-9"), "schema 'other-9'"),
        (lambda d: d.update(rows={}), "rows: expected a list"),
    ],
)
def test_a_damaged_results_json_names_the_field(quick_results, tmp_path, damage, where):
    d = json.loads(quick_results.results_json.read_text())
    damage(d)
    bad = tmp_path / "results.json"
    bad.write_text(json.dumps(d))
    with pytest.raises(InputError, match="results.json") as err:
        Results.load(bad)
    assert where in str(err.value)


def test_the_layout_is_the_reproductions(quick_results):
    """The folders reproduce wrote are the ones the layout names."""
    rf = quick_results
    assert rf.results_md.is_file() and rf.report_html.is_file() and rf.fresh_data.is_dir()
    assert "ordertrack" in rf.models() and "session" in rf.protocols("specnet")
    folds = rf.folds("specnet", "session")
    assert [f.path.name for f in folds] == ["fold0", "fold1"]  # the quick profile's folds
    for f in folds:
        assert isinstance(f, RunFolder) and f.is_run() and f.best_ckpt.is_file()
        assert f.predictions_csv.is_file() and f.metrics_json.is_file()
    assert rf.run("ordertrack", "session", 0).ordertrack_npz.is_file()
    assert sweep_run(rf.sweep, "paper", 6288).is_run()
