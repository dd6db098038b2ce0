"""What the studies that score ``ordertrack+context`` car by car share: their options (the
cars, the rates, the cached sets, the output) and where their result goes by default."""

from __future__ import annotations

import argparse
from pathlib import Path


def cars_parser(doc: str, cars: str = "+") -> argparse.ArgumentParser:
    """A study's options: ``--cars`` (``cars``: argparse's nargs), ``--rates``, ``--data``
    (cache the simulated sets there) and ``--out``; its description the docstring's first
    line."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--cars", type=int, nargs=cars, default=[0, 1])
    ap.add_argument("--rates", type=float, nargs=cars, default=[25000.0, 1000.0])
    ap.add_argument("--data", type=Path, default=None, help="cache the simulated sets here")
    ap.add_argument("--out", type=Path, default=None)
    return ap


def result_path(a: argparse.Namespace, prefix: str) -> Path:
    """``--out``, else ``studies/results/<prefix>_cars_<seeds>.json``."""
    name = f"{prefix}_cars_" + "_".join(str(c) for c in a.cars) + ".json"
    return a.out or Path(__file__).resolve().parent / "results" / name
