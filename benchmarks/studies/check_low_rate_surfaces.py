"""Where ``ordertrack+context`` fails at 1 kHz and 500 Hz: by surface and by context held.

The robustness table's low-rate rows (car 0: training seed 0, test seed 500, 12 + 12
sessions a surface, resampled by ``brakedist import``) read ``ordertrack+context`` at 2-3x
the oracle before the vehicle check. This study fits it as that row does and splits its test
windows by surface and by the context each holds, with the share of windows whose speed is
more than 0.5 mph off (truth.csv), and records the fit's out-of-session errors of the fine and
the coarse speed per surface for each of its two trackers (what kept the fine speed: the
coarse one must win by ``fallback_z`` paired standard errors). Car 0 is a tuning car;
nothing here was chosen, it says where to look.

``--variants`` reruns the same sets (same seeds) under changed concrete physics, to find
which of its cues misleads the read: ``no joints`` (faulting and joint dip 0), ``no tining
jitter`` (the tines' centres exactly 12.7 mm apart), ``no tining``. A diagnosis of the
simulated road, not a change to it.

Run: ``.venv/bin/python benchmarks/studies/check_low_rate_surfaces.py [--rates 1000 500]
[--variants 'no joints' ...] [--data DIR] [--out JSON]`` (a few minutes a variant on 2 cores;
the two 25 kHz sets are simulated once into ``--data`` when they are not there). Writes
benchmarks/studies/results/low_rate_surfaces_car0.json.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _provenance
from _provenance import write_result  # noqa: E402

MPH = 0.44704
BUCKETS = ((0.0, 0.01), (0.2, 0.5), (0.5, 0.8), (0.8, 1.5), (1.5, 60.0))
OFF_MPH = 0.5
#: Changed concrete physics (``--params`` TOML), each on the baseline's seeds.
VARIANTS = {
    "baseline": "",
    "no joints": "[road.concrete]\nfaulting_m = 0.0\njoint_depth_m = 0.0\n",
    "no tining jitter": "[road.concrete]\ntining_jitter_m = 0.0\n",
    "no tining": "[road.concrete]\ntining_depth_m = 0.0\n",
}


def sets(rate: float, root: Path, toml: str = ""):
    """The robustness row's training and test sets of car 0 at ``rate`` (under ``toml``)."""
    from brakedist.data import load_dataset
    from brakedist.data.convert import import_dataset
    from brakedist.sim import ProtocolConfig, load_params, simulate_dataset

    root.mkdir(parents=True, exist_ok=True)
    (root / "physics.toml").write_text(toml)
    out = []
    for name, seed in (("rtr0", 0), ("rte0", 500)):
        base = root / name
        if not (base / "data_entry.csv").is_file():
            cfg = ProtocolConfig(sessions_per_surface=12, seed=seed, car_seed=0)
            simulate_dataset(base, cfg, load_params(root / "physics.toml"), progress=False)
        at = root / f"{name}@{rate:g}"
        if not at.exists():
            import_dataset(base, at, sample_rate=rate)
        out.append(load_dataset(at))
    return out


def _share(err: np.ndarray, oracle: np.ndarray, off: np.ndarray, m: np.ndarray) -> dict:
    return {
        "windows": int(m.sum()),
        "ratio_to_oracle": float(err[m].mean() / oracle[m].mean()),
        "speed_off_share": float(off[m].mean()),
    }


def one(rate: float, root: Path, variant: str = "baseline") -> dict:
    from brakedist.data import build_windows, gather, labels_for
    from brakedist.experiments.scoring import references_on
    from brakedist.experiments.speed import true_speeds
    from brakedist.models.contract import fit_windows
    from brakedist.models.ordertrack.context import held_samples

    tr, te = sets(rate, root, VARIANTS[variant])
    length = int(round(6288 * rate / 25000))
    ttr = build_windows(tr, range(tr.n_sessions), length)
    tte = build_windows(te, range(te.n_sessions), length)
    model = fit_windows("ordertrack+context", tr, ttr)
    y = labels_for(te, tte).astype(float)
    oracle = np.abs(references_on(tr, ttr, te, tte)["oracle"] - y)
    x = gather(te, tte, model.context_samples)
    det = model.predict_details(x)  # per window, before the vehicle check
    err = np.abs(det["distance_ft"] - y)
    off = np.abs(det["speed_mps"] - true_speeds(te, tte)) / MPH > OFF_MPH
    held = np.maximum(held_samples(x) - model.window_length, 0) / model.sample_rate
    surface = te.surfaces[tte.session]
    return {
        "variant": variant,
        "rate_hz": rate,
        "all": _share(err, oracle, off, np.ones(len(y), bool)),
        "coarse_only_ratio": float(np.abs(det["coarse_distance_ft"] - y).mean() / oracle.mean()),
        "by_surface": {s: _share(err, oracle, off, surface == s) for s in np.unique(surface)},
        "by_context": [
            {"context_s": [lo, hi], **_share(err, oracle, off, (held >= lo) & (held < hi))}
            for lo, hi in BUCKETS
            if ((held >= lo) & (held < hi)).any()
        ],
        "out_of_session_mae_ft": {
            "window": model.fit_report.out_of_session_mae_ft,
            "context": model.context.fit_report.out_of_session_mae_ft,
        },
        "uses_coarse": {
            "window": dict(zip(model.surfaces, map(bool, model.state.use_coarse), strict=True)),
            "context": dict(
                zip(model.context.surfaces, map(bool, model.context.state.use_coarse), strict=True)
            ),
        },
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", type=float, nargs="+", default=[1000.0, 500.0])
    ap.add_argument("--variants", nargs="+", default=["baseline"], choices=list(VARIANTS))
    ap.add_argument("--data", type=Path, default=None, help="cache the simulated sets here")
    default_out = Path(__file__).resolve().parent / "results" / "low_rate_surfaces_car0.json"
    ap.add_argument("--out", type=Path, default=default_out)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = a.data or Path(tmp)
        # The baseline's sets in the cache's root (as before); each variant's in its own.
        runs = [
            one(r, root if v == "baseline" else root / v.replace(" ", "_"), v)
            for v in a.variants
            for r in a.rates
        ]
    for r in runs:
        print(r["variant"], r["rate_hz"], r["all"], r["by_surface"])
    record = {
        "what": __doc__.split("\n\n")[0],
        "car_seed": 0,
        "speed_off_mph": OFF_MPH,
        "variants": {v: VARIANTS[v] for v in a.variants},
        "runs": runs,
    }
    print("wrote", write_result(a.out, record))


if __name__ == "__main__":
    main()
