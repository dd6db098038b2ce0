"""Every generated table and picture of the docs is its stored file, and every figure that
names its source in prose is the figure that file holds (benchmarks/docs_tables.py)."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest

from brakedist.experiments.fresh_intervals import intervals_markdown
from brakedist.experiments.summary import _in_sample_note

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))  # the scripts import each other by name
tables = importlib.import_module("docs_tables")
claims = importlib.import_module("check_claims")
figures = importlib.import_module("docs_figures")


def test_every_generated_block_is_its_stored_file():
    assert len(tables.BLOCKS) >= 10
    assert tables.stale_blocks() == [], "run python benchmarks/docs_tables.py"


def test_every_picture_was_drawn_from_its_stored_file():
    assert figures.stale() == [], "run python benchmarks/docs_tables.py"
    for name in figures.PICTURES:
        assert (ROOT / "docs" / "img" / name).stat().st_size < 150_000, name


def test_every_picture_is_shown_with_alt_text():
    pages = {p: (ROOT / p).read_text() for p in ("README.md", *claims.PAGES)}
    for name in figures.PICTURES:
        shown = [t for t in pages.values() if f"img/{name})" in t]
        assert shown, f"{name} is on no page"
        for text in shown:
            alt = text.split(f"img/{name})")[0].rsplit("![", 1)[1]
            assert len(alt) > 40, f"{name}: the alt text should say what it shows"


def test_every_cited_figure_is_its_stored_value():
    bad = claims.problems()
    assert bad == [], bad
    n = sum(claims.check_page(p)[0] for p in claims.PAGES)
    assert n >= 100  # the README's and the docs' prose figures that name their source


def test_an_edited_figure_fails_the_check(tmp_path, monkeypatch):
    readme = (ROOT / "README.md").read_text()
    key = "rows[name=real-cabin profile].context.ratio_to_oracle"
    stored = claims.value("benchmarks/results/robust_rows.json", key)
    cited = f"{stored:.2f}<!-- src: benchmarks/results/robust_rows.json {key} -->"
    assert cited in readme
    edited = f"{stored + 0.1:.2f}"
    (tmp_path / "README.md").write_text(readme.replace(cited, edited + cited[4:], 1))
    monkeypatch.setattr(claims, "ROOT", tmp_path)
    (tmp_path / "benchmarks").symlink_to(ROOT / "benchmarks")
    n, bad = claims.check_page("README.md")
    assert len(bad) == 1 and f"{edited} is written" in bad[0]
    assert f"holds {stored:.2f}" in bad[0]


def test_a_bracket_after_a_bracket_is_refused_and_its_dotted_form_read(tmp_path, monkeypatch):
    """Markdown took ``runs[car_seed=102]['ordertrack/off']`` in a comment for a reference
    link and the strict docs build failed in a CI dry run: the check refuses ``][`` and reads
    the dotted form; a quoted key after a name (``by['a/b']``) stays allowed."""
    (tmp_path / "r.json").write_text('{"runs": [{"by": {"a/b": 1.25}}]}')
    monkeypatch.setattr(claims, "ROOT", tmp_path)
    (tmp_path / "page.md").write_text(
        "a 1.25<!-- src: r.json runs[0]['by'].a/b -->"
        " and 1.25<!-- src: r.json runs[0].by.a/b -->"
        " and 1.25<!-- src: r.json runs[0].by['a/b'] -->"
    )
    n, bad = claims.check_page("page.md")
    assert n == 2 and len(bad) == 1 and "runs[0]['by'].a/b with a dot after each ']'" in bad[0]


def test_a_changed_stored_figure_makes_its_block_stale(monkeypatch):
    real = tables.load

    def tampered(name):
        rec = real(name)
        if name == tables.ROBUST:
            rec["rows"][0]["mae_ft"]["ordertrack"] += 0.5
        return rec

    monkeypatch.setattr(tables, "load", tampered)
    assert any("robust" in p for p in tables.stale_blocks())


def test_a_fitted_row_below_the_oracle_is_called_the_sets_own_draw():
    h = {"ratio_to_oracle": 0.87, "fresh": {"mae_ft": 1.15, "ratio_to_oracle": 1.03}}
    note = _in_sample_note(h)
    assert "own draw" in note and "1.03x" in note and "carry the claim" in note
    assert _in_sample_note({"ratio_to_oracle": 1.02}) == ""


def test_coverage_far_outside_sampling_is_said():
    row = {
        "model": "specnet",
        "surface": "asphalt",
        "level": 80,
        "n_calibration_sessions": 25,
        "n_fresh_sessions": 50,
        "half_width_ft": 2.0,
        "coverage": 0.62,
        "coverage_min": 0.59,
        "coverage_max": 0.66,
        "expected_coverage": 0.8,
        "expected_sd": 0.05,
    }
    lines = intervals_markdown({"note": "calibrated per surface", "rows": [row]})
    assert any("Outside what sampling explains" in ln and "62.0" in ln for ln in lines)
    near = intervals_markdown({"note": "x", "rows": [{**row, "coverage": 0.78}]})
    assert not any("Outside" in ln for ln in near)


def test_a_key_with_dots_or_spaces_is_cited_in_quotes():
    rec = {"rows": [{"name": "tyre radius 0.34 m", "by": {"radius 0.34 m": {"x": 1.5}}}]}
    assert claims.lookup(rec, "rows[name=tyre radius 0.34 m].by['radius 0.34 m'].x") == 1.5
    with pytest.raises(KeyError):
        claims.lookup(rec, "rows[0].by.radius 0.34 m.x")  # split at the dots: no such key
