"""The README is a product page whose results table is generated from stored results."""

from __future__ import annotations

import json
import re
from pathlib import Path

from conftest import load_module

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def test_the_results_table_is_the_stored_results():
    table = load_module(ROOT / "benchmarks" / "readme_table.py")
    text = README.read_text()
    assert table.current(text) == table.render(), "run python benchmarks/readme_table.py"
    # every row's figures come from the stored file: the headline is there to the digit
    rows = {r["model"]: r for r in json.loads(table.SOURCE.read_text())["fresh"]["rows"]}
    best = rows["ordertrack+context"]
    lo, hi = best["mae_ci"]
    assert "| `ordertrack+context` |" in table.current(text)
    assert f"{best['mae_ft']:.2f} [{lo:.2f}, {hi:.2f}]" in text


def test_the_readme_reads_as_a_product_page():
    text = README.read_text()
    lines = text.splitlines()
    assert len(lines) <= 250
    heads = [ln[3:] for ln in lines if ln.startswith("## ")]
    order = ["Install", "Quick start", "Models", "Python API", "Data layout", "Deployment"]
    assert [h for h in heads if h in order] == order
    assert heads[-2].startswith("Tests") and heads[-1].startswith("Citing")
    # the results come before the install, on the first screen and a half
    assert text.index("| `ordertrack` |") < text.index("## Install")
    assert lines.index("## Install") < 40
    # the two set-up commands stand on their own lines
    block = text.split("## Install", 1)[1].split("```bash\n", 1)[1].split("```", 1)[0]
    assert block.splitlines() == ["make test", "make demo"]


def test_every_page_the_readme_links_exists():
    links = re.findall(r"\]\(([^)#]+)\)", README.read_text())
    assert links, "the README links its documentation"
    missing = [p for p in links if "://" not in p and not (ROOT / p).exists()]
    assert missing == []


def test_no_internal_numbering_of_work():
    pattern = re.compile(r"\bstops? [0-9]+", re.I)
    files = [README, ROOT / "CHANGELOG.md"]
    for folder in ("docs", "src", "benchmarks", "tests"):
        files += [p for p in (ROOT / folder).rglob("*") if p.suffix in {".md", ".py", ".json"}]
    hits = [f"{p.relative_to(ROOT)}" for p in files if pattern.search(p.read_text())]
    assert len(files) > 50 and hits == []
