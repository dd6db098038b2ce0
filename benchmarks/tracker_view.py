"""One window as the order tracker reads it, stored for the picture on docs/ordertrack.md.

Simulates a small training set of the default car (seed 0, ``--per-surface`` sessions a
surface), fits ``ordertrack`` on it, and reads one window of a fresh session of the same car
(seed 7, car seed 0; the first window that the tracker reads on its fine speed, not on
the coarse fallback): the window's whitened log
spectrum over the tracker's band (summed over the three axes), its surface's template moved
to the speed it read, and the match score of every shift of the search, as a speed. With the
speed read, the session's exact speed (truth.csv) and its nominal speed.

Usage: python benchmarks/tracker_view.py [--per-surface N] [--work DIR] [--out FILE]
"""

from __future__ import annotations

import argparse
import csv
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # benchmarks/: _provenance
from _provenance import RESULTS, write_result  # noqa: E402

import brakedist  # noqa: E402
from brakedist.models.ordertrack.logspec import spectra  # noqa: E402
from brakedist.models.ordertrack.match import _scores  # noqa: E402
from brakedist.units import MPH  # noqa: E402


def _truth_mph(data: Path, file: str) -> float:
    with open(data / "truth.csv", newline="") as fh:
        for row in csv.DictReader(fh):
            if Path(row["file"]).name == Path(file).name:
                return float(row["speed_mps"]) / MPH
    raise KeyError(file)


def view(work: Path, per_surface: int) -> dict:
    """Fit on a small set and read one fresh window: what the picture plots."""
    train = brakedist.simulate(work / "train", sessions_per_surface=per_surface, seed=0)
    fresh = brakedist.simulate(work / "fresh", sessions_per_surface=2, seed=7, car_seed=0)
    # (sessions_per_surface=2: a handful of windows to take the first trusted one from)
    X, y, _ = brakedist.windows(train)
    meta = brakedist.window_metadata(train)
    est = brakedist.BrakeDistanceRegressor(model="ordertrack").fit(X, y, **meta)
    tr = est.tracker_
    st, cfg = tr.state, tr.config
    ds = brakedist.load_dataset(fresh)
    xf, _, _ = brakedist.windows(ds)
    mf = brakedist.window_metadata(ds)
    i = int(np.argmin(tr.predict_details(xf)["fallback"]))  # the first window not fallen back
    x = xf[i : i + 1]
    S, feats = spectra(x, tr.sample_rate, cfg, st.grid.lo_hz, st.grid.hi_hz)
    pick = np.argmax(feats @ st.surf_coef.T + st.surf_intercept, 1)
    det = tr.predict_details(x)
    scores = _scores(S, st, pick)[0]
    j = int(pick[0])
    k0, k1 = (int(v) for v in st.shift_range)
    ks = np.arange(k0, k1 + 1)
    v_mps = cfg.v_ref_mps * np.exp(ks * cfg.du + st.surface_offset[j])
    k_read = int(
        round((np.log(det["speed_mps"][0] / cfg.v_ref_mps) - st.surface_offset[j]) / cfg.du)
    )
    b0, b1 = (int(b) for b in st.band_bins)
    u = np.exp(st.grid.u)
    window = (S[0] - st.fixed[j]).sum(0)[b0:b1]
    template = st.templates[j].sum(0)[b0 - k_read : b1 - k_read]
    ok = scores > -1e5
    first = ds.entries[int(mf["groups"][i])].file
    return {
        "what": __doc__.split("\n\n")[1].replace("\n", " "),
        "per_surface": per_surface,
        "surface_read": str(det["surface"][0]),
        "surface_true": str(mf["surface"][i]),
        "window_index": i,
        "freq_hz": [round(float(f), 1) for f in u[b0:b1:2]],  # every second bin
        "window": [round(float(s), 2) for s in window[::2]],
        "template_at_read": [round(float(s), 2) for s in template[::2]],
        "search_mph": [round(float(v / MPH), 3) for v in v_mps[ok]],
        "search_score": [round(float(s), 4) for s in scores[ok]],
        "read_mph": round(float(det["speed_mps"][0] / MPH), 3),
        "fallback": bool(det["fallback"][0]),
        "nominal_mph": int(mf["speed_mph"][i]),
        "true_mph": round(_truth_mph(Path(fresh), first), 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--per-surface", type=int, default=8)
    ap.add_argument("--work", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=RESULTS / "tracker_view.json")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rec = view(args.work or Path(tmp), args.per_surface)
    write_result(args.out, rec)
    print(f"wrote {args.out}: read {rec['read_mph']} mph, true {rec['true_mph']} mph")


if __name__ == "__main__":
    main()
