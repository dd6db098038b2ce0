"""The pictures of the README and docs/, each drawn from one stored result file.

Each figure is a pure function (the data read from its file in, a matplotlib Figure out) and
is written as a small SVG under ``docs/img/`` (text kept as text). The SVG carries, in an XML
comment, the stored file it was drawn from and a SHA-256 of the figures it plotted (and of
this script), so ``docs_tables.py --check`` tells a picture that no longer matches its file
without comparing drawings, which differ by matplotlib version. ``python
benchmarks/docs_tables.py`` redraws them all.
"""

from __future__ import annotations

import hashlib
import io
import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
IMG = ROOT / "docs" / "img"
TAG = re.compile(r"<!-- brakedist figure (\S+) from (\S+), data sha256 ([0-9a-f]{64}) -->")
BLUE, RED, GREY, ORANGE = "#4c72b0", "#c44e52", "#8c8c8c", "#dd8452"


def _load(name: str) -> dict[str, Any]:
    return json.loads((ROOT / name).read_text())


# --------------------------------------------------------------------------- the headline
HEADLINE = "benchmarks/results/reproduce_default_avx512_bf16.json"


def headline_data() -> dict[str, Any]:
    """Each model's MAE on the fresh sessions with its interval, and the oracle's."""
    fresh = _load(HEADLINE)["fresh"]
    rows = sorted(fresh["rows"], key=lambda r: r["mae_ft"])
    return {
        "n_sessions": fresh["n_sessions"],
        "rows": [
            {"model": r["model"], "mae": r["mae_ft"], "ci": r["mae_ci"], "kind": r["kind"]}
            for r in rows
        ],
    }


def headline_figure(d: dict[str, Any]) -> Figure:
    """MAE on the fresh sessions, each model with its 95 % interval, the oracle's band."""
    rows = d["rows"][::-1]
    fig, ax = plt.subplots(figsize=(6.4, 0.32 * len(rows) + 1.1))
    y = np.arange(len(rows))
    for i, r in enumerate(rows):
        color = RED if r["model"] == "ordertrack" else (GREY if r["kind"] == "reference" else BLUE)
        lo, hi = r["ci"]
        ax.errorbar(r["mae"], i, xerr=[[r["mae"] - lo], [hi - r["mae"]]], fmt="o", color=color)
        if r["model"] == "oracle":
            ax.axvspan(lo, hi, color=GREY, alpha=0.15, lw=0)
    ax.set_yticks(y, [r["model"] for r in rows])
    ax.set_xlabel(
        f"MAE, ft, on {d['n_sessions']} fresh simulated sessions of one car (95 % interval)"
    )
    ax.grid(True, axis="x", alpha=0.3)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- evidence
EVIDENCE = "benchmarks/results/diagnose_evidence.json"
TITLES = {
    "volvo340_120kmh": "Volvo 340, 120 km/h shown (NOISEX-92)",
    "iso532_40kmh": "ISO 532-1 vehicle interior, 40 km/h",
}


def spectra_data() -> dict[str, Any]:
    """Each real recording's stored spectrum and the harmonics diagnose marked."""
    out = {}
    for key, block in _load(EVIDENCE)["speeds"].items():
        real = block["real"]
        out[key] = {
            "wheel_hz": real["wheel_rate_hz"],
            "spectrum": real["spectrum"],
            "tread_orders": real["tread_pitch_comb"]["orders"],
        }
    return out


def spectra_figure(d: dict[str, Any]) -> Figure:
    """Each recording's spectrum with the comb's harmonics marked and the tread orders shaded."""
    fig, axes = plt.subplots(len(d), 1, figsize=(7.0, 2.6 * len(d)))
    for ax, (key, r) in zip(np.atleast_1d(axes), d.items(), strict=True):
        sp = r["spectrum"]
        f, db = np.asarray(sp["freq_hz"]), np.asarray(sp["db"])
        ax.semilogx(
            f,
            db,
            lw=0.6,
            color=BLUE,
            label=f"spectrum (max per {100 * sp['bin_rel_width']:g} % bin)",
        )
        hz = np.asarray(sp["marked_hz"])
        if hz.size:
            ax.plot(hz, np.interp(hz, f, db) + 3, "v", ms=3, color=RED, label="harmonics at z >= 3")
        a, b = r["tread_orders"]
        ax.axvspan(a * r["wheel_hz"], b * r["wheel_hz"], color=ORANGE, alpha=0.12, lw=0)
        ax.set_title(f"{TITLES[key]}: wheel rate {r['wheel_hz']:.2f} Hz", fontsize=9)
        ax.set_ylabel("dB")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="lower left", fontsize=7)
    np.atleast_1d(axes)[-1].set_xlabel("frequency, Hz (shaded: orders 30-150, the tread pitch)")
    fig.tight_layout()
    return fig


def bands_data() -> dict[str, Any]:
    """The comb's excess per octave band: each real car against the simulated default car."""
    out = {}
    for key, block in _load(EVIDENCE)["speeds"].items():
        rows = {}
        for name in ("real", "sim asphalt", "sim asphalt tread_gain 0.1"):
            rows[name] = [
                [b["lo_hz"], b["hi_hz"], b["excess_db"]]
                for b in block[name]["bands"]
                if b.get("excess_db") is not None
            ]
        out[key] = rows
    return out


def bands_figure(d: dict[str, Any]) -> Figure:
    """Per octave band, the comb's excess over its background, real against simulated."""
    fig, axes = plt.subplots(1, len(d), figsize=(8.0, 3.0), sharey=True)
    styles = {"real": (RED, "real car"), "sim asphalt": (BLUE, "simulated, default")}
    styles["sim asphalt tread_gain 0.1"] = (GREY, "simulated, tread gain 0.1")
    for ax, (key, rows) in zip(np.atleast_1d(axes), d.items(), strict=True):
        for name, (color, label) in styles.items():
            b = np.asarray(rows[name], float)
            centre = np.sqrt(b[:, 0] * b[:, 1])
            ax.semilogx(centre, b[:, 2], "o-", ms=3, color=color, label=label)
        ax.axhline(0, color="k", lw=0.6)
        ax.set_title(TITLES[key], fontsize=9)
        ax.set_xlabel("octave band centre, Hz")
        ax.grid(True, which="both", alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("comb excess over background, dB")
    np.atleast_1d(axes)[0].legend(fontsize=7)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- the tracker
TRACKER = "benchmarks/results/tracker_view.json"


def tracker_data() -> dict[str, Any]:
    """One window as the tracker reads it (benchmarks/tracker_view.py)."""
    return {k: v for k, v in _load(TRACKER).items() if k != "provenance"}


def tracker_figure(d: dict[str, Any]) -> Figure:
    """The window's whitened log spectrum, the template moved to the speed read, the search."""
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7.0, 5.0))
    f = np.asarray(d["freq_hz"])
    a1.semilogx(f, d["window"], lw=0.7, color=BLUE, label="the window (whitened log spectrum)")
    a1.semilogx(
        f, d["template_at_read"], lw=0.7, color=RED, label="the template, at the speed read"
    )
    a1.set_xlabel("frequency, Hz (the tracker's band)")
    a1.set_ylabel("standardised log power")
    a1.legend(fontsize=7, loc="upper right")
    a1.grid(True, which="both", alpha=0.3)
    v = np.asarray(d["search_mph"])
    a2.plot(v, d["search_score"], color=BLUE, lw=0.8)
    a2.axvline(d["read_mph"], color=RED, lw=1, label=f"read {d['read_mph']:.2f} mph")
    a2.axvline(d["true_mph"], color="k", ls="--", lw=0.8, label=f"true {d['true_mph']:.2f} mph")
    a2.axvline(
        d["nominal_mph"], color=GREY, ls=":", lw=0.8, label=f"nominal {d['nominal_mph']} mph"
    )
    a2.set_xlabel("speed of the template shift, mph")
    a2.set_ylabel("match score")
    a2.legend(fontsize=7)
    a2.grid(True, alpha=0.3)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- the registry
@dataclass(frozen=True)
class Picture:
    """One picture: the file it reads, the data it takes from it and how it is drawn."""

    source: str
    data: Callable[[], dict[str, Any]]
    draw: Callable[[dict[str, Any]], Figure]


PICTURES: dict[str, Picture] = {
    "headline.svg": Picture(HEADLINE, headline_data, headline_figure),
    "evidence_spectra.svg": Picture(EVIDENCE, spectra_data, spectra_figure),
    "evidence_bands.svg": Picture(EVIDENCE, bands_data, bands_figure),
    "ordertrack_window.svg": Picture(TRACKER, tracker_data, tracker_figure),
}


def digest(data: dict[str, Any]) -> str:
    """SHA-256 of the plotted figures and of this script (a changed drawing redraws)."""
    h = hashlib.sha256(json.dumps(data, sort_keys=True).encode())
    h.update(Path(__file__).read_bytes())
    return h.hexdigest()


def svg(name: str) -> str:
    """The picture ``name`` as SVG text, tagged with its source and data digest."""
    pic = PICTURES[name]
    data = pic.data()
    fig = pic.draw(data)
    buf = io.StringIO()
    with plt.rc_context({"svg.fonttype": "none", "svg.hashsalt": "brakedist"}):
        fig.savefig(buf, format="svg", metadata={"Date": None})
    plt.close(fig)
    text = buf.getvalue()
    head, sep, rest = text.partition("?>\n")
    tag = f"<!-- brakedist figure {name} from {pic.source}, data sha256 {digest(data)} -->\n"
    return head + sep + tag + rest


def write_all() -> list[Path]:
    """Draw every picture into docs/img/; the files written."""
    IMG.mkdir(parents=True, exist_ok=True)
    out = []
    for name in PICTURES:
        path = IMG / name
        path.write_text(svg(name))
        out.append(path)
    return out


def stale() -> list[str]:
    """Every picture that is missing or was drawn from other figures than its file holds."""
    problems = []
    for name, pic in PICTURES.items():
        path = IMG / name
        m = TAG.search(path.read_text()) if path.is_file() else None
        if m is None:
            problems.append(f"docs/img/{name}: missing or not drawn by docs_figures.py")
        elif m.group(3) != digest(pic.data()):
            problems.append(f"docs/img/{name}: drawn from other figures than {pic.source} holds")
    return problems
