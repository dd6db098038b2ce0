"""The report: every figure renders and is not empty; the page's structure is complete."""

from __future__ import annotations

import base64
import html
import io
import json
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from brakedist.errors import InputError


@pytest.fixture(scope="module")
def quick_run(quick_reproduction) -> Path:
    """The session's quick reproduction (see conftest), its own report removed."""
    run, code, output = quick_reproduction
    assert code == 0, output
    (run / "report.html").unlink(missing_ok=True)  # the tests below write it themselves
    return run


@pytest.fixture(scope="module")
def run_data(quick_run: Path):
    from brakedist.report.collect import collect

    return collect(quick_run)


def _png_ok(png: bytes) -> None:
    """A PNG that decodes to a non-blank image."""
    from matplotlib.image import imread

    img = imread(io.BytesIO(png), format="png")
    assert img.ndim == 3 and img.shape[0] > 50 and img.shape[1] > 50
    colours = np.unique(img.reshape(-1, img.shape[2])[::7], axis=0)
    assert len(colours) > 5, "blank image"


def _drawn(fig) -> None:
    """At least one visible axes holds data artists."""
    visible = [ax for ax in fig.axes if ax.get_visible()]
    assert visible
    assert any(ax.lines or ax.collections or ax.patches for ax in visible)


# ---- figures ------------------------------------------------------------------------


def test_sweep_figure_marks_chosen_length(run_data):
    from brakedist.report import figures as F

    sweep = run_data.results["sweep"]
    fig = F.sweep_figure(sweep)
    _drawn(fig)
    ax = fig.axes[0]
    stars = [ln for ln in ax.lines if ln.get_marker() == "*"]
    assert len(stars) == len(sweep["chosen_by_protocol"])
    assert {float(s.get_xdata()[0]) for s in stars} == {
        float(v) for v in sweep["chosen_by_protocol"].values()
    }
    _png_ok(F.to_png(fig))


def test_learning_curves_one_panel_per_model(run_data):
    from brakedist.report import figures as F

    fig = F.learning_curves_figure(run_data.curves)
    titles = {ax.get_title() for ax in fig.axes if ax.get_visible()}
    assert titles == set(run_data.curves)
    for ax in fig.axes:
        if ax.get_visible():
            assert len(ax.lines) == 2 * len(run_data.curves[ax.get_title()])  # train + val
    _png_ok(F.to_png(fig))


def test_predicted_vs_measured_has_identity_and_surfaces(run_data):
    from brakedist.report import figures as F

    fig = F.predicted_vs_measured_figure(run_data.predictions)
    _drawn(fig)
    ax = fig.axes[0]
    labels = {t.get_text() for t in ax.get_legend().get_texts()}
    assert "identity" in labels and {"asphalt", "concrete"} <= labels
    _png_ok(F.to_png(fig))


def test_error_by_group_figure(run_data):
    from brakedist.report import figures as F
    from brakedist.report.collect import error_models

    models = error_models(run_data.results, run_data.predictions)
    assert {"resnet1d", "resnet2d"} <= set(models)
    fig = F.error_by_group_figure({m: run_data.predictions[m] for m in models})
    assert len(fig.axes) == 2  # one panel per protocol
    for ax in fig.axes:
        assert ax.patches
    _png_ok(F.to_png(fig))


def test_raw_windows_and_spectra(run_data):
    from brakedist.report import figures as F

    w = run_data.windows
    assert len(w) == 6  # 2 surfaces x 3 speed classes
    assert all(x["signal"].shape == (6288, 3) for x in w)
    fig = F.raw_windows_figure(w)
    assert sum(len(ax.lines) for ax in fig.axes) == 3 * len(w)
    _png_ok(F.to_png(fig))
    fig = F.spectra_figure(w)
    _drawn(fig)
    _png_ok(F.to_png(fig))
    # Each panel marks its tones as labelled vertical lines: 2 tones, 3 on concrete.
    for ax, win in zip(
        sorted(fig.axes, key=lambda a: a.get_title()),
        sorted(w, key=lambda x: f"{x['surface']}, {x['speed_class']} mph"),
        strict=True,
    ):
        texts = " ".join(t.get_text() for t in ax.texts)
        assert "tread pitch" in texts and "wheel" in texts
        assert ("tining" in texts) == (win["surface"] == "concrete")


def test_label_vs_oracle(run_data):
    from brakedist.report import figures as F

    o = run_data.oracle
    assert o is not None and len(o["label_ft"]) == run_data.results["dataset"]["n_sessions"]
    fig = F.label_vs_oracle_figure(o["label_ft"], o["expected_ft"], o["surface"])
    _drawn(fig)
    _png_ok(F.to_png(fig))


def test_figures_survive_empty_input():
    from brakedist.report import figures as F

    for fig in (
        F.sweep_figure({}),
        F.learning_curves_figure({}),
        F.predicted_vs_measured_figure({}),
        F.raw_windows_figure([]),
        F.spectra_figure([]),
        F.label_vs_oracle_figure([], [], []),
    ):
        assert F.to_png(fig)[:4] == b"\x89PNG"


def test_tones_follow_speed_and_surface():
    from brakedist.report.collect import tones_hz

    t = tones_hz(10.0, "concrete")
    assert t["wheel"] == pytest.approx(10.0 / (2 * np.pi * 0.323), rel=1e-3)
    assert t["tread pitch"] == pytest.approx(67 * t["wheel"], rel=1e-6)
    assert t["tining"] == pytest.approx(10.0 / 0.0127, rel=1e-3)
    assert "tining" not in tones_hz(10.0, "asphalt")


def test_spectrum_peak_at_a_tone():
    from brakedist.report.figures import spectrum

    fs = 25000.0
    t = np.arange(6288) / fs
    x = np.stack([np.sin(2 * np.pi * 330.0 * t)] * 3, axis=1)
    f, p = spectrum(x, fs)
    assert abs(f[np.argmax(p[:, 2])] - 330.0) < 10.0


# ---- the page -----------------------------------------------------------------------


class _Page(HTMLParser):
    def __init__(self):
        super().__init__()
        self.rows: list[tuple[str, str]] = []
        self.imgs: list[str] = []
        self.ids: set[str] = set()
        self.figures: list[str] = []
        self.urls: list[str] = []
        self.scripts = 0

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            self.ids.add(a["id"])
        if "data-figure" in a and tag == "figure":
            self.figures.append(a["data-figure"])
        if tag == "tr" and "data-model" in a:
            self.rows.append((a["data-model"], a["data-protocol"]))
        if tag == "img":
            self.imgs.append(a.get("src", ""))
        if tag == "script":
            self.scripts += 1
        for k in ("src", "href"):
            if k in a and not (a[k].startswith(("data:", "#"))):
                self.urls.append(a[k])


@pytest.fixture(scope="module")
def page(quick_run: Path, tmp_path_factory: pytest.TempPathFactory):
    from brakedist.report import write_report

    mp = pytest.MonkeyPatch()
    mp.setenv("BRAKEDIST_CACHE", str(tmp_path_factory.mktemp("cache2")))
    try:
        path = write_report(quick_run)
    finally:
        mp.undo()
    text = path.read_text(encoding="utf-8")
    parser = _Page()
    parser.feed(text)
    return path, text, parser


def test_page_written_in_run(page, quick_run: Path):
    path, text, _ = page
    assert path == quick_run / "report.html"
    assert text.startswith("<!DOCTYPE html>")
    assert not list(quick_run.glob(".report.html.*")), "temporary file left behind"


def test_page_table_has_a_row_per_model_and_protocol(page, quick_run: Path):
    _, _, p = page
    results = json.loads((quick_run / "results.json").read_text())
    table = [row for row in p.rows if row[1] != "fresh"]  # the fresh table has its own test
    assert sorted(table) == sorted((r["model"], r["protocol"]) for r in results["rows"])


def test_page_states_the_leak_near_the_table(page, quick_run: Path):
    _, text, _ = page
    leak = json.loads((quick_run / "results.json").read_text())["leak"]
    i, j = text.find(leak), text.find('id="results-table"')
    assert i > 0 and j > i and j - i < 3000


def test_page_embeds_every_figure(page):
    _, _, p = page
    expected = {
        "sweep",
        "curves",
        "pred_vs_measured",
        "error_by_group",
        "raw_windows",
        "spectra",
        "label_vs_oracle",
    }
    assert set(p.figures) == expected
    assert len(p.imgs) == len(expected)
    for src in p.imgs:
        assert src.startswith("data:image/png;base64,")
        _png_ok(base64.b64decode(src.split(",", 1)[1]))


def test_page_is_self_contained(page):
    _, text, p = page
    assert p.urls == [], p.urls
    assert p.scripts == 0
    assert not re.search(r"url\(\s*['\"]?(https?:|//)", text)


def test_page_has_provenance(page, quick_run: Path):
    _, text, p = page
    results = json.loads((quick_run / "results.json").read_text())
    assert {"provenance", "dataset-summary", "versions", "timings", "run-summary"} <= p.ids
    assert results["versions"]["torch"] in text
    assert "<details>" in text and '"sweep_lengths"' in html.unescape(text)  # config JSON
    assert "paper-comparison" in p.ids and "3.79" in text and "3.19" in text


def test_page_without_data_set_still_renders(quick_run: Path, tmp_path: Path):
    from brakedist.report import write_report

    run = tmp_path / "run"
    run.mkdir()
    results = json.loads((quick_run / "results.json").read_text())
    results["data"] = str(tmp_path / "gone")
    (run / "results.json").write_text(json.dumps(results))
    text = write_report(run, tmp_path / "r.html").read_text()
    assert "data set not found" in text
    assert text.count("<tr data-model=") + text.count('" data-model=') >= len(results["rows"])


def test_bad_run_is_an_input_error(tmp_path: Path):
    from brakedist.report import write_report

    with pytest.raises(InputError, match="results.json"):
        write_report(tmp_path)
    (tmp_path / "results.json").write_text("{not json")
    with pytest.raises(InputError, match="unreadable"):
        write_report(tmp_path)


def test_cli_report(quick_run: Path, tmp_path: Path):
    from typer.testing import CliRunner

    from brakedist.cli import app

    out = tmp_path / "page.html"
    res = CliRunner().invoke(app, ["report", str(quick_run), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert out.is_file() and "results-table" in out.read_text()
    res = CliRunner().invoke(app, ["report", str(tmp_path / "nope")])
    assert res.exit_code == 2
    assert "not a run folder" in res.output


def test_page_shows_the_fresh_sessions_and_the_robustness_table(page, quick_run: Path):
    _, text, p = page
    results = json.loads((quick_run / "results.json").read_text())
    assert {"fresh", "fresh-table", "robustness", "robustness-table"} <= p.ids
    for r in results["fresh"]["rows"]:
        assert f'data-model="{r["model"]}"' in text
    for r in results["robustness"]:
        assert f'data-row="{r["name"]}"' in text
