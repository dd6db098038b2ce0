"""What ``brakedist diagnose`` picks on the protocol's own valid spans, against the truth.

``diagnose_evidence.py`` reads 20 s cruises; a user of the paper's layout has each session's
valid span instead (1.5-5 s of constant speed before the brake). This script simulates
sessions of the default protocol (the speed channel on, so that the true speed over the
span is known: its ``valid_speed_mps``), runs the comb search on each span's three axes as
``brakedist diagnose`` does with no tyre and no speed, and sorts each pick by what it is:

- ``wheel``: within 1 % of the true wheel rate ``v / (2 pi r)``;
- ``wheelbase ripple``: within 1 % of ``v / wheelbase``, the front and rear axles' sum
  (docs/evidence.md, known limits);
- ``other``: any other comb; ``none``: no comb found.

and counts, by kind, the picks ``diagnose`` flags "may be the wheelbase ripple" (neither the
ripple test nor the rule by rate could judge them: ``comb.ripple_test_runs``).

Beside each pick: the span, the finest Welch bin the span affords
(:func:`brakedist.diagnose.spectrum.resolution_floor_hz`) and how many of those bins one
period of the ripple spans; the ripple test (``comb.ripple_balance``) needs
``comb.RIPPLE_BINS`` of them in a band before it runs.

Usage: python benchmarks/diagnose_sessions.py [--profiles default bright] [--seed 0]
           [--per-surface 12] [--out FILE]
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # benchmarks/: _provenance
from _provenance import RESULTS, write_result  # noqa: E402

from brakedist.diagnose import comb, diagnose_source, from_array  # noqa: E402
from brakedist.diagnose.spectrum import resolution_floor_hz  # noqa: E402
from brakedist.sim import ProtocolConfig, plan_sessions, simulate_session  # noqa: E402
from brakedist.sim.params import load_params  # noqa: E402
from brakedist.sim.profiles import profile_path  # noqa: E402
from brakedist.sim.protocol import make_vehicle  # noqa: E402

#: A pick within this share of a rate is that rate.
MATCH = 0.01


def kind(picked: float | None, wheel_hz: float, ripple_hz: float) -> str:
    """What a picked rate is (see the module docstring)."""
    if picked is None:
        return "none"
    if abs(picked / wheel_hz - 1) < MATCH:
        return "wheel"
    if abs(picked / ripple_hz - 1) < MATCH:
        return "wheelbase ripple"
    return "other"


def profile_rows(profile: str, seed: int, per_surface: int) -> list[dict]:
    """Each session's row for one simulator profile."""
    params = load_params(None if profile == "default" else profile_path(profile))
    cfg = ProtocolConfig(seed=seed, speed_channel=True, sessions_per_surface=per_surface)
    car = make_vehicle(cfg, params)
    circ = 2 * np.pi * params.tire.rolling_radius_m
    rows = []
    for plan in plan_sessions(cfg):
        s = simulate_session(plan, cfg, params, car)
        x = s.signal_g[s.valid_start : s.valid_stop]
        v = float(s.extras["valid_speed_mps"])
        wheel, ripple = v / circ, v / params.vehicle.wheelbase_m
        d = diagnose_source(from_array(x, cfg.sample_rate), [0, 1, 2])
        picked = None if d.wheel is None else float(d.wheel.hz)
        floor = resolution_floor_hz(x.shape[0], cfg.sample_rate)
        rows.append(
            {
                "surface": plan.surface,
                "span_s": round(x.shape[0] / cfg.sample_rate, 3),
                "true_wheel_hz": round(wheel, 4),
                "ripple_hz": round(ripple, 4),
                "picked_hz": None if picked is None else round(picked, 4),
                "pick": kind(picked, wheel, ripple),
                "may_be_ripple_flag": bool(d.ripple["may_be_wheelbase_ripple"]),
                "bin_hz": round(floor, 4),
                "ripple_period_bins": round(ripple / floor, 2),
            }
        )
    return rows


def summary(rows: list[dict]) -> dict:
    """Counts of each kind of pick, and the spans on which the ripple test can run."""
    counts = Counter(r["pick"] for r in rows)
    return {
        "sessions": len(rows),
        **{k: counts.get(k, 0) for k in ("wheel", "wheelbase ripple", "other", "none")},
        "ripple_test_runs": sum(r["ripple_period_bins"] >= comb.RIPPLE_BINS for r in rows),
        # diagnose's caution ("may be the wheelbase ripple") by what the pick is.
        "flagged_may_be_ripple": {
            k: sum(r["may_be_ripple_flag"] for r in rows if r["pick"] == k)
            for k in ("wheel", "wheelbase ripple", "other")
        },
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profiles", nargs="+", default=["default", "bright"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--per-surface", type=int, default=12)
    ap.add_argument("--out", type=Path, default=RESULTS / "diagnose_sessions.json")
    a = ap.parse_args()
    out = {"seed": a.seed, "per_surface": a.per_surface, "match": MATCH, "profiles": {}}
    for p in a.profiles:
        rows = profile_rows(p, a.seed, a.per_surface)
        out["profiles"][p] = {"summary": summary(rows), "sessions": rows}
        print(p, out["profiles"][p]["summary"], flush=True)
    print("wrote", write_result(a.out, out))


if __name__ == "__main__":
    main()
