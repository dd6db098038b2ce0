"""Every figure in the README's and docs' prose that is a measured result names its source.

A cited figure is followed by an HTML comment that names the stored file and the key::

    1.03x<!-- src: benchmarks/results/X.json fresh.rows[model=M].ratio_to_oracle -->

The key is a dotted path; ``[name=value]`` picks the list item whose ``name`` is ``value``
(``[a=x,b=y]``: both), ``[3]`` an index, ``['radius 0.34 m']`` a key that holds dots or spaces
(never right after another bracket: Markdown reads ``[1]['k']`` as a reference link, so a
step there is written dotted, ``[1].k``);
``a.b~c.d`` subtracts another key's value, and a
trailing ``*100`` or ``/60`` scales it. The figure is the last number written before the
comment (``1,500``, ``+8.8``, ``-0.4``); the stored value must equal it to as many decimals
as it shows (within half a unit of its last digit). ``python benchmarks/check_claims.py``
lists every mismatch, exits 1 on one, and prints how many figures it checked;
``docs_tables.py --check`` runs it too.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
#: The pages whose prose is checked (generated blocks are checked by docs_tables.py).
PAGES = (
    "README.md",
    "CHANGELOG.md",
    "benchmarks/README.md",
    *(
        f"docs/{p}"
        for p in (
            "evaluation.md",
            "training.md",
            "evidence.md",
            "ordertrack.md",
            "deployment.md",
            "simulator.md",
            "index.md",
            "safety.md",
            "distributed.md",
            "architecture.md",
        )
    ),
)
CITE = re.compile(r"<!-- src: (\S+) (.+?) -->")
NUMBER = re.compile(r"[-+]?\d[\d,]*(?:\.\d+)?")
STEP = re.compile(r"\['([^']+)'\]|([^.\[\]]+)|\[(\d+)\]|\[([^\]]+=[^\]]+)\]")
SCALE = re.compile(r"^(.*?)(?:([*/])([\d.]+))?$")
# Markdown reads ``x[1]['k']`` as a reference link ``[1]['k']``, even in a comment, and
# mkdocs-autorefs fails the strict build on its missing target: a step right after a bracket
# is written dotted (``x[1].k``, which the steps read too).
ADJACENT = re.compile(r"\]\[")


def lookup(rec: Any, path: str) -> Any:
    """The value at ``path`` (dots, ``[i]``, ``[key=value]``) in ``rec``."""
    for quoted, name, index, where in STEP.findall(path):
        if quoted or name:
            rec = rec[quoted or name]
        elif index:
            rec = rec[int(index)]
        else:
            want = dict(c.split("=", 1) for c in where.split(","))
            rec = next(r for r in rec if all(str(r.get(k)) == v for k, v in want.items()))
    return rec


def value(source: str, key: str) -> float:
    """The cited value: ``key`` in ``source``, less another key after ``-``, scaled."""
    rec = json.loads((ROOT / source).read_text())
    path, op, factor = SCALE.match(key).groups()
    first, _, minus = path.partition("~")
    v = float(lookup(rec, first)) - (float(lookup(rec, minus)) if minus else 0.0)
    if op == "*":
        v *= float(factor)
    elif op == "/":
        v /= float(factor)
    return v


def figure_before(text: str, end: int) -> str | None:
    """The last number written before position ``end`` (on the same line or the one before)."""
    window = text[max(0, end - 120) : end]
    found = list(NUMBER.finditer(window))
    if not found:
        return None
    m = found[-1]
    # "0.59-0.74": the dash joins a range, it is no minus sign
    joined = m.start() > 0 and (window[m.start() - 1].isdigit() or window[m.start() - 1] == ">")
    return m.group(0)[1:] if joined and m.group(0)[0] in "+-" else m.group(0)


def check_page(page: str) -> tuple[int, list[str]]:
    """(figures checked, mismatches) of one page."""
    text = (ROOT / page).read_text()
    n, bad = 0, []
    for m in CITE.finditer(text):
        line = text.count("\n", 0, m.start()) + 1
        written = figure_before(text, m.start())
        where = f"{page}:{line}"
        if ADJACENT.search(m.group(2)):
            bad.append(
                f"{where}: write the key {m.group(2)} with a dot after each ']': Markdown "
                "takes '][' for a reference link and the strict docs build fails"
            )
            continue
        if written is None:
            bad.append(f"{where}: no figure before the citation of {m.group(1)}")
            continue
        try:
            got = value(m.group(1), m.group(2))
        except (OSError, KeyError, IndexError, StopIteration, TypeError, ValueError) as e:
            bad.append(f"{where}: {m.group(1)} {m.group(2)} cannot be read ({e!r})")
            continue
        w = written.replace(",", "")
        decimals = len(w.split(".")[1]) if "." in w else 0
        n += 1
        if abs(got - float(w)) > 0.5 * 10.0**-decimals + 1e-9:
            bad.append(
                f"{where}: {written} is written, {m.group(1)} {m.group(2)} holds {got:.{decimals}f}"
            )
    return n, bad


def problems(verbose: bool = False) -> list[str]:
    """Every mismatch over :data:`PAGES`."""
    total, bad = 0, []
    for page in PAGES:
        n, b = check_page(page)
        total += n
        bad += b
    if verbose:
        print(f"{total} cited figures checked over {len(PAGES)} pages, {len(bad)} mismatches")
    return bad


def main() -> int:
    bad = problems(verbose=True)
    for b in bad:
        print(b, file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
