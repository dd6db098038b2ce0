"""Write every generated table and picture of the README and docs/ from the stored results.

One command regenerates them all after a stored result changes::

    python benchmarks/docs_tables.py            # README's table, docs' tables, docs/img/*.svg
    python benchmarks/docs_tables.py --check    # exit 1 where a block, a picture or a cited
                                                # figure disagrees with its stored file

A generated block sits between ``<!-- generated: NAME ... -->`` and ``<!-- /generated: NAME
-->`` in its page; :data:`BLOCKS` says which page, which file and which function writes it.
The README's results table is ``readme_table.py``'s (called from here); the pictures are
``docs_figures.py``'s; ``--check`` also runs ``check_claims.py`` (every figure in prose that
names its source). ``tests/test_generated_docs.py`` runs the check in the default suite.
"""

from __future__ import annotations

import json
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))  # benchmarks/: _provenance
import check_claims  # noqa: E402
import docs_figures  # noqa: E402
import readme_table  # noqa: E402
from _provenance import cpu_kind  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
DOCS = ROOT / "docs"


def load(name: str) -> dict[str, Any]:
    """A stored result file, by its path under the repository."""
    return json.loads((ROOT / name).read_text())


def _pm(mean: float, std: float, n: int) -> str:
    return f"{mean:.2f} ± {std:.2f}" if n > 1 else f"{mean:.2f}"


def _made(src: str) -> str:
    """'commit C on a CPU' from a stored file's provenance header."""
    prov = load(src)["provenance"]
    return f"at {prov['commit']} on a {prov['cpu']['cores']}-core {cpu_kind(prov['cpu'])}"


# --------------------------------------------------------------------------- evaluation
DEFAULT_RUN = "benchmarks/results/reproduce_default_avx512_bf16.json"


def default_run_table() -> list[str]:
    """The default profile's rows, both protocols, as its stored run holds them."""
    rec = load(DEFAULT_RUN)
    oracle = {r["protocol"]: r["mae_ft_mean"] for r in rec["rows"] if r["model"] == "oracle"}
    lines = [
        "| protocol | model | kind | MAE (ft) | folds | note |",
        "|---|---|---|---|---|---|",
    ]
    for r in rec["rows"]:
        below = r["kind"] != "reference" and r["mae_ft_mean"] < oracle[r["protocol"]]
        why = {"paper": "the split leaks", "session": "this set's own draw"}[r["protocol"]]
        mark = f" (below the oracle: {why})" if below else ""
        lines.append(
            f"| {r['protocol']} | `{r['model']}` | {r['kind']} | "
            f"{_pm(r['mae_ft_mean'], r['mae_ft_std'], r['n_folds'])}{mark} | {r['n_folds']} | "
            f"{r['note']} |"
        )
    return [
        *lines,
        "",
        f"Test MAE per window (mean ± standard deviation over folds) of the simulated default "
        f"data set (one car, {rec['n_sessions']} sessions), made {_made(DEFAULT_RUN)} "
        f"(`{DEFAULT_RUN}`). A fitted row below the oracle is no model beating the floor: "
        "under the paper protocol the shuffled split leaks, under the session protocol it is "
        "a 50-session set's own draw; the fresh sessions (the README's table) carry the claim.",
    ]


CAR1 = "benchmarks/results/fresh_car_1.json"
CARS = ("68-75", "60-67", "52-59")


def other_cars_table() -> list[str]:
    """The tracker on other simulated cars: car seed 1 and the new-car files' summaries."""
    run = load(CAR1)["runs"][0]
    ot, un = run["fresh"]["ordertrack"], run["unseen_speeds"]
    ci = ot["ratio_ci"]
    lines = [
        "| check | cars | x the oracle, mean (max) | at most 1.15x | speed RMSE, mean | file |",
        "|---|---|---|---|---|---|",
        f"| another car, 5 fold trackers, {run['fresh_sessions']} fresh sessions | "
        f"{run['car_seed']} | {ot['ratio_to_oracle']:.2f} [{ci[0]:.2f}, {ci[1]:.2f}] | | "
        f"{ot['speed_rmse_mph']:.2f} mph | `{Path(CAR1).name}` |",
        f"| the same car, {' and '.join(f'{v:g}' for v in un['speeds_mph'])} mph only (never "
        f"trained on) | {run['car_seed']} | {un['ratio_to_oracle']:.2f} | | "
        f"{un['speed_rmse_mph']:.2f} mph | `{Path(CAR1).name}` |",
    ]
    for cars in CARS:
        sm = load(f"benchmarks/results/ordertrack_cars_{cars}.json")["summary"]
        r = sm["ratio_to_oracle"]
        lines.append(
            f"| new cars, current tracker | {cars} | {r['mean']:.3f} ({r['max']:.3f}) | "
            f"{sm['cars_at_most_1.15x_oracle']} of {sm['cars']} | "
            f"{sm['speed_rmse_mph']['mean']:.3f} mph | `ordertrack_cars_{cars}.json` |"
        )
    return [*lines, "", "Simulated cars, each with its own fresh simulated sessions."]


# --------------------------------------------------------------------------- training
TRAIN = {
    "amx": "benchmarks/results/train_amx.json",
    "avx512_bf16": "benchmarks/results/train_avx512bf16.json",
    "avx2": "benchmarks/results/train_quick_avx2.json",
}
NETS = ("resnet2d", "resnet1d", "resnet1d_gap", "specnet", "physnet", "linear")


def _rate(rec: dict, model: str, precision: str) -> float | None:
    """Windows/s in the layout fit uses (channels-last for resnet2d)."""
    cl = model == "resnet2d"
    for r in rec["rows"]:
        if (r["model"], r["precision"], bool(r["channels_last"])) == (model, precision, cl):
            if not r.get("compiled"):
                return r["windows_per_s"]
    return None


def _num(x: float) -> str:
    return f"{x:,.0f}" if x >= 1000 else f"{x:.1f}"


def _gflops(x: float) -> str:
    return f"{x:,.0f}" if x >= 10 else f"{x:.1f}"


def _speed_cell(rec: dict, model: str) -> str:
    a, b = _rate(rec, model, "32"), _rate(rec, model, "bf16")
    if a is None or b is None:
        return "not run"
    paired = rec.get("paired_speedup_vs_fp32", {}).get(model)
    if paired and model == "resnet2d":  # channels-last bf16 over channels-last fp32
        ratio = f"{paired['bf16_cl'] / paired['32_cl']:.2f}x per round"
    elif paired:
        ratio = f"{paired['bf16']:.2f}x per round"
    else:
        ratio = f"{b / a:.2f}x"
    return f"{_num(a)} → {_num(b)} ({ratio})"


def precision_table() -> list[str]:
    """bf16 against fp32 per CPU kind, windows/s in the layout fit uses."""
    recs = {k: load(v) for k, v in TRAIN.items()}
    head = [
        f"`{k}`: {rec['provenance']['cpu']['cores']}-core {cpu_kind(rec['provenance']['cpu'])}"
        f"{', `--quick`' if rec.get('quick') else ''} (`{Path(TRAIN[k]).name}`)"
        for k, rec in recs.items()
    ]
    lines = [f"| model | {' | '.join(head)} |", "|---" * (len(head) + 1) + "|"]
    for m in NETS:
        lines.append(f"| {m} | {' | '.join(_speed_cell(r, m) for r in recs.values())} |")
    mm = [
        f"{r['matmul_gflops']['float32_2t']:.0f} / {_gflops(r['matmul_gflops']['bfloat16_2t'])}"
        for r in recs.values()
    ]
    lines.append(f"| matmul 2048², 2 threads, GFLOP/s fp32 / bf16 | {' | '.join(mm)} |")
    loads = recs["avx512_bf16"].get("load_average")
    if loads:
        flat = [loads["start"][0], loads["end"][0]]  # 1-minute load averages
        flat += [v[0] for m in loads["per_model"].values() for v in m.values()]
        lines += [
            "",
            f"The `avx512_bf16` file was measured beside other jobs (load average "
            f"{min(flat):.1f}-{max(flat):.1f}, recorded per model): its rates are upper "
            "bounds, and its ratio is the median over rounds of the fp32 step time over the "
            "bf16 step in the same round.",
        ]
    return lines


def amx_table() -> list[str]:
    """The AMX machine in full: fp32 and bf16, both layouts of resnet2d, share of peak."""
    rec = load(TRAIN["amx"])
    lines = [
        "| model | fp32 win/s | bf16 win/s | bf16 / fp32 |",
        "|---|---|---|---|",
    ]
    for m in NETS:
        layouts = [False, True] if m == "resnet2d" else [False]
        for cl in layouts:
            rate = {
                r["precision"]: r["windows_per_s"]
                for r in rec["rows"]
                if r["model"] == m and bool(r["channels_last"]) == cl and not r.get("compiled")
            }
            name = f"{m} channels-last (what `fit` uses)" if cl else m
            lines.append(
                f"| {name} | {_num(rate['32'])} | {_num(rate['bf16'])} | "
                f"{rate['bf16'] / rate['32']:.2f}x |"
            )
    g = rec["matmul_gflops"]
    return [
        *lines,
        "",
        f"Peaks in the same run: 2048² `torch.matmul` fp32 {g['float32_1t']:.0f} GFLOP/s on 1 "
        f"thread, {g['float32_2t']:.0f} on 2; bf16 {g['bfloat16_1t']:,.0f} on 1, "
        f"{g['bfloat16_2t']:,.0f} on 2 (`{TRAIN['amx']}`, {_made(TRAIN['amx'])}).",
    ]


WALL = {
    "avx512_bf16": "benchmarks/results/reproduce_default_avx512_bf16.json",
    "amx": "benchmarks/results/reproduce_default_amx.json",
    "avx2": "benchmarks/results/reproduce_default_avx2.json",
}


def wall_time_table() -> list[str]:
    """The default profile's wall time per CPU kind, with resnet2d's session folds."""
    lines = [
        "| CPU (cores) | commit | resnet2d's session folds | wall time | less those folds "
        "(an estimate) | goal met | file |",
        "|---|---|---|---|---|---|---|",
    ]
    for src in WALL.values():
        rec = load(src)
        cpu, t = rec["provenance"]["cpu"], rec["timings_s"]
        folds = t.get("resnet2d/session_s")
        less = "" if folds is None else f"{(rec['total_s'] - folds) / 60:.1f} min"
        lines.append(
            f"| {cpu_kind(cpu)} ({cpu['cores']}) | {rec['provenance']['commit']} | "
            f"{'not trained' if folds is None else f'{folds:.0f} s'} | "
            f"**{rec['total_s'] / 60:.1f} min** | {less} | "
            f"{'yes' if rec['total_s'] <= rec['goal_s'] else 'no'} | `{Path(src).name}` |"
        )
    return lines


PAPER_RUN = "benchmarks/results/reproduce_paper_avx512_bf16.json"


def paper_settings_table() -> list[str]:
    """The paper's CNNs under its settings, fold 0 of its protocol, from the stage record."""
    rec = load(PAPER_RUN)
    lines = [
        "| run (paper protocol, fold 0, the paper's settings) | windows | best epoch / run "
        "| precision | s/epoch | wall | test MAE (the paper's) |",
        "|---|---|---|---|---|---|---|",
    ]
    for m in ("resnet1d", "resnet2d"):
        f = rec["stages"].get(f"{m}/paper/fold0")
        if f is None:
            continue
        prec = "bf16" if f["precision"] == "bf16" else "fp32"
        lines.append(
            f"| {m} | {f['n_train_windows']} | {f['best_epoch']} / {f['epochs_run']} | {prec} | "
            f"{f['train_seconds'] / f['epochs_run']:.1f} | {f['train_seconds'] / 60:.1f} min | "
            f"**{f['mae_ft']:.2f} ft** ({rec['paper_ft'][m]}) |"
        )
    return [*lines, "", f"`{PAPER_RUN}`, made {_made(PAPER_RUN)}."]


# --------------------------------------------------------------------------- evidence
EVIDENCE = "benchmarks/results/diagnose_evidence.json"
CABIN = "benchmarks/results/diagnose_evidence_real_cabin_seed2.json"
SIM_ROWS = (
    "sim asphalt", "sim concrete", "sim asphalt tread_gain 0.1", "sim asphalt tread_gain 0",
    "sim bright",
)  # fmt: skip


def _cell(band: dict | None) -> str:
    if band is None or band.get("score") is None:
        return ""
    return f"{band['score']:.1f} / {band['excess_db']:+.1f}"


def _bands(row: dict) -> dict[tuple, dict]:
    return {(b["lo_hz"], b["hi_hz"]): b for b in row["bands"] if b.get("score") is not None}


def evidence_table(speed: str) -> list[str]:
    """One speed's band table: the real recording beside the simulated rows."""
    block = load(EVIDENCE)["speeds"][speed]
    cols = ["real", *SIM_ROWS]
    per = {c: _bands(block[c]) for c in cols}
    edges = sorted(per["real"], key=lambda e: e[0])
    lines = [
        "| band, Hz | real | sim asphalt | sim concrete | sim asph. tg 0.1 | sim asph. tg 0 | "
        "sim bright (asphalt) |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for lo, hi in edges:
        cells = " | ".join(_cell(per[c].get((lo, hi))) for c in cols)
        lines.append(f"| {lo:g}-{hi:g} | {cells} |")
    for i, name in enumerate(("orders 2-4", "orders 5-29")):
        vals = " | ".join(_order_score(block[c], i + 1) for c in cols)
        lines.append(f"| **{name}** | {vals} |")
    tread = " | ".join(f"{block[c]['tread_pitch_comb']['score']:.2f}" for c in cols)
    lines.append(f"| **orders 30-150 (tread)** | {tread} |")
    read = [f"{block[c]['bands_read_at_hz']:.4f}" for c in cols]
    read = [f"{read[0]} (found)", *(f"{r} (true)" for r in read[1:])]
    lines.append(f"| wheel rate read at, Hz | {' | '.join(read)} |")
    picked = " | ".join(
        "none" if block[c]["wheel_rate_hz"] is None else f"{block[c]['wheel_rate_hz']:.4f}"
        for c in cols
    )
    lines.append(f"| rate the search picked, Hz | {picked} |")
    return [*lines, "", f"`{EVIDENCE}`, made {_made(EVIDENCE)}."]


def _order_score(row: dict, i: int) -> str:
    s = row["order_bands"][i]["score"]
    return "" if s is None else f"{s:.2f}"


def cabin_table() -> list[str]:
    """The real-cabin profile against the ISO car and the default car, on seed 2."""
    block = load(CABIN)["speeds"]["iso532_40kmh"]
    real, default = _bands(block["real"]), _bands(block["sim asphalt"])
    prof = _bands(block["sim real_cabin"])
    lines = [
        "| band, Hz | ISO 532-1 car, 40 km/h | default car | real-cabin profile | "
        "profile - real, dB |",
        "|---|---:|---:|---:|---:|",
    ]
    for e in sorted(real, key=lambda e: e[0]):
        if e not in prof:
            continue
        d = prof[e]["excess_db"] - real[e]["excess_db"]
        lines.append(
            f"| {e[0]:g}-{e[1]:g} | {_cell(real[e])} | {_cell(default.get(e))} | "
            f"{_cell(prof[e])} | {d:+.1f} |"
        )
    tread = [block[c]["tread_pitch_comb"]["score"] for c in ("real", "sim asphalt")]
    tread.append(block["sim real_cabin"]["tread_pitch_comb"]["score"])
    lines.append(
        f"| **orders 30-150 (tread), score** | {' | '.join(f'{t:.1f}' for t in tread)} | |"
    )
    return [*lines, "", f"`{CABIN}`, made {_made(CABIN)}."]


# --------------------------------------------------------------------------- robustness
ROBUST = "benchmarks/results/robust_rows.json"
ROBUST_ROWS = (
    "baseline", "real-cabin profile", "Volvo-like cabin", "bright profile", "sample rate 5 kHz",
    "sample rate 1 kHz", "sample rate 500 Hz",
)  # fmt: skip


def _tracker_cells(fig: dict | None, mae: float | None = None) -> str:
    """A tracker's MAE, x oracle, x table, speed RMSE and share fallen back (or not fitted)."""
    if not fig or fig.get("not_fitted") or fig.get("ratio_to_oracle") is None:
        return "not fitted | | | | "
    m = fig["mae_ft"] if mae is None else mae
    return (
        f"{m:.2f} | {fig['ratio_to_oracle']:.2f} | {fig['ratio_to_nominal']:.2f} | "
        f"{fig['speed_rmse_mph']:.2f} | {fig['fallback_fraction']:.0%}"
    )


def robust_table() -> list[str]:
    """Both trackers on the rows built from the real recordings, the family's ends and the
    rates, beside the baseline and the references, from robust_rows.json."""
    rec = load(ROBUST)
    rows = {r["name"]: r for r in rec["rows"]}
    lines = [
        "| row | nominal table (ft) | oracle (ft) | ordertrack (ft) | x oracle | x table | "
        "speed RMSE (mph) | fell back | ordertrack+context (ft) | x oracle | x table | "
        "speed RMSE (mph) | fell back |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name in ROBUST_ROWS:
        if name not in rows:
            continue
        r = rows[name]
        m = r["mae_ft"]
        lines.append(
            f"| {name} | {m['nominal_speed']:.2f} | {m['oracle']:.2f} | "
            f"{_tracker_cells(r, m.get('ordertrack'))} | {_tracker_cells(r.get('context'))} |"
        )
    per = rec["sessions_per_surface"]
    return [
        *lines,
        "",
        f"Simulated sessions of one car (training set seed {rec['seed']}, test set seed 500, "
        f"{per['train']} and {per['test']} sessions a surface), made {_made(ROBUST)} "
        f"(`{ROBUST}`).",
    ]


CONTEXT = "benchmarks/results/context_tracker.json"


def context_cars_table() -> list[str]:
    """Both trackers on each car of the family no setting was chosen on, beside the floor."""
    rec = load(CONTEXT)
    lines = [
        "| car seed | tread factor | low orders | imbalance (kg m) | true-speed floor, x oracle "
        "| ordertrack, x oracle | speed RMSE (mph) | ordertrack+context, x oracle | "
        "speed RMSE (mph) | read with context |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for c in rec["cars"]:
        cab, m = c["cabin"], c["models"]
        p, x = m["ordertrack"], m["ordertrack+context"]
        lines.append(
            f"| {c['car_seed']} | {cab['tread_factor']:.3f} | x{cab['low_order_factor']:.2f} | "
            f"{cab['imbalance_kg_m']:.4f} | {c['true_speed_fit_ratio']:.2f} | "
            f"{p['ratio_to_oracle']:.2f} | {p['speed_rmse_mph']:.2f} | "
            f"{x['ratio_to_oracle']:.2f} | {x['speed_rmse_mph']:.2f} | "
            f"{x['context_fraction']:.0%} |"
        )
    sm = rec["summary"]
    lines.append(
        f"| **mean** | | | | | {sm['ordertrack']['mean_ratio_to_oracle']:.2f} | "
        f"{sm['ordertrack']['mean_speed_rmse_mph']:.2f} | "
        f"{sm['ordertrack+context']['mean_ratio_to_oracle']:.2f} | "
        f"{sm['ordertrack+context']['mean_speed_rmse_mph']:.2f} | |"
    )
    n = rec["cars"][0]
    return [
        *lines,
        "",
        f"{n['n_train_sessions']} training and {n['n_fresh_sessions']} fresh simulated sessions "
        f"a car, made {_made(CONTEXT)} (`{CONTEXT}`).",
    ]


# --------------------------------------------------------------------------- deployment
INT8 = "benchmarks/studies/results/int8_calibrations.json"


def int8_table() -> list[str]:
    """int8 against float per calibration, on each run's test windows."""
    rec = load(INT8)
    names = ("minmax", "percentile", "percentile+ends", "minmax+all")
    lines = [
        "| resnet2d run (session fold 0) | float MAE | MinMax | **percentile (the export's)** "
        "| percentile, first/last layer float | MinMax, all training windows |",
        "|---|---|---|---|---|---|",
    ]
    for r in rec["runs"]:
        if r["model"] != "resnet2d":
            continue
        v = {x["variant"]: x for x in r["variants"]}
        cells = [f"{v[n]['mae_change_ft']:+.3f}" for n in names]
        cells[1] = f"**{cells[1]}**"
        cells[3] += f" ({v['minmax+all']['calibration_windows']} windows)"
        lines.append(
            f"| {r['preset']}, seed {r['seed']} ({r['test_windows']} test windows) | "
            f"{r['mae_ft_float']:.2f} ft | {' | '.join(cells)} |"
        )
    return [*lines, "", f"`{INT8}`, made {_made(INT8)}."]


# --------------------------------------------------------------------------- the registry
@dataclass(frozen=True)
class Block:
    """One generated block: its page, the stored file it reads and the function that writes it."""

    page: str
    source: str
    render: Callable[[], list[str]]


BLOCKS: dict[str, Block] = {
    "default-run": Block("docs/evaluation.md", DEFAULT_RUN, default_run_table),
    "other-cars": Block("docs/evaluation.md", CAR1, other_cars_table),
    "robust-eval": Block("docs/evaluation.md", ROBUST, robust_table),
    "precision": Block("docs/training.md", TRAIN["avx512_bf16"], precision_table),
    "amx-rates": Block("docs/training.md", TRAIN["amx"], amx_table),
    "wall-time": Block("docs/training.md", WALL["avx512_bf16"], wall_time_table),
    "paper-settings": Block("docs/training.md", PAPER_RUN, paper_settings_table),
    "evidence-120": Block("docs/evidence.md", EVIDENCE, lambda: evidence_table("volvo340_120kmh")),
    "evidence-40": Block("docs/evidence.md", EVIDENCE, lambda: evidence_table("iso532_40kmh")),
    "cabin-check": Block("docs/evidence.md", CABIN, cabin_table),
    "robust-evidence": Block("docs/evidence.md", ROBUST, robust_table),
    "context-cars": Block("docs/ordertrack.md", CONTEXT, context_cars_table),
    "int8": Block("docs/deployment.md", INT8, int8_table),
}
MARK = re.compile(r"<!-- generated: ([\w-]+) [^>]*-->\n(.*?)<!-- /generated: \1 -->", re.S)


def start(name: str) -> str:
    """The opening marker of a block (it names the script and the stored file)."""
    return (
        f"<!-- generated: {name} (benchmarks/docs_tables.py from {BLOCKS[name].source}); "
        "do not edit -->"
    )


def rendered(name: str) -> str:
    """A block as it should stand, markers included."""
    body = "\n".join(BLOCKS[name].render())
    return f"{start(name)}\n{body}\n<!-- /generated: {name} -->"


def stale_blocks() -> list[str]:
    """Every block that is missing, unknown or differs from its stored file, in words."""
    problems = []
    pages = {b.page for b in BLOCKS.values()}
    for page in sorted(pages):
        text = (ROOT / page).read_text()
        found = {m.group(1): m.group(0) for m in MARK.finditer(text)}
        want = [n for n, b in BLOCKS.items() if b.page == page]
        problems += [f"{page}: block {n} is not in the page" for n in want if n not in found]
        problems += [f"{page}: block {n} is not generated here" for n in found if n not in want]
        problems += [
            f"{page}: block {n} differs from {BLOCKS[n].source}"
            for n in want
            if n in found and found[n] != rendered(n)
        ]
    return problems


def write_blocks() -> list[str]:
    """Rewrite every block in its page; the pages written."""
    written = []
    for page in sorted({b.page for b in BLOCKS.values()}):
        path = ROOT / page
        text = path.read_text()
        new = MARK.sub(lambda m: rendered(m.group(1)) if m.group(1) in BLOCKS else m[0], text)
        if new != text:
            path.write_text(new)
            written.append(page)
    return written


def main() -> int:
    if "--check" in sys.argv:
        problems = stale_blocks() + docs_figures.stale() + check_claims.problems()
        if readme_table.current(readme_table.README.read_text()) != readme_table.render():
            problems.append("README.md: the results table differs from its stored run")
        for p in problems:
            print(p, file=sys.stderr)
        if problems:
            print("run python benchmarks/docs_tables.py", file=sys.stderr)
        return 1 if problems else 0
    readme_table.main()
    for page in write_blocks():
        print(f"wrote the generated blocks of {page}")
    for path in docs_figures.write_all():
        print(f"wrote {path.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
