"""The real-cabin profile's band strengths, set from a real recording's measured comb.

The evidence table (``benchmarks/results/diagnose_evidence.json``, ``docs/evidence.md``) measures
the wheel-rate comb's mean excess over its band's background, per octave band, in two public
in-cabin microphone recordings and in the simulator at the same speeds. This script sets two of
the simulator's mechanisms so that the simulated excess per band equals the one measured in the
ISO 532-1 "vehicle interior 40 km/h" recording: 40 km/h is the protocol's top speed (25 mph),
so its bands hold the wheel orders the data set's sessions hold. The Volvo 340 at 120 km/h,
three times faster than any session, is the check beside it, not a target (one speed-independent
tyre cannot match both: with the tread gain alone, the Volvo's tracker band asks for 0.017, the
ISO car's for 0.078). Nothing here reads a model, a training set or a test set.

1. **The tread comb**: ``road.<surface>.tread_gain`` (one value for both surfaces: the tyre is
   one), the gain at which the simulated excess averaged over the bands from 160 to 2560 Hz
   (the tracker's band at this speed) equals the recording's.
2. **The low wheel orders**: ``tire.rfv_harmonics_n``, the radial force variation's harmonics of
   orders 2-29 (order 30 on is the tread region), one amplitude for the orders inside each
   octave band from 10 to 160 Hz at this speed (orders 2-3, 4-7, 8-14, 15-29 of the simulated
   car's 5.47 Hz), the amplitude at which that band's simulated excess equals the recording's.
   The first order is ``rfv_n``, 40 N from uniformity specs, kept. A band that the tread comb's
   spread alone already makes stronger than the recording's gets no harmonics (0 N).

The five values are found together by bisection on their logarithms (each excess grows with its
own value; the tread's spread reaches the 80-160 Hz band too, so each step simulates all five),
on the evidence table's simulated session (20 s on asphalt at 40 km/h) averaged over ``--seeds``
(0 and 1). ``diagnose_evidence.py --params`` on another seed checks the result at both speeds.
The values, and the simulated excess beside the real one per band at both recordings' speeds,
are written to ``benchmarks/results/cabin_profile_calibration.json``; they go into
``src/brakedist/sim/profiles/real_cabin.toml`` rounded, with this file named there.

Usage: python benchmarks/calibrate_cabin_profile.py [--seeds 0 1]
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
from _provenance import RESULTS, write_result
from diagnose_evidence import simulated

from brakedist.sim import SimParams

EVIDENCE = RESULTS / "diagnose_evidence.json"
TARGET = "iso532_40kmh"
CHECK = "volvo340_120kmh"
TRACKER_BANDS = (160.0, 2560.0)  # band edges, Hz: the tracker's band at 40 km/h
LOW_BANDS = (10.0, 20.0, 40.0, 80.0)  # lower edges of the octave bands below 160 Hz
MAX_ORDER = 29  # highest harmonic of the non-uniformity (30 on: diagnose's tread orders)
GAIN_RANGE = (1e-3, 1.0)  # the bisection's brackets
AMP_RANGE_N = (0.05, 500.0)
STEPS = 10  # 2^-10 of the log brackets: 0.7 % of the gain, 0.9 % of an amplitude


def order_groups(speed_mps: float) -> list[list[int]]:
    """The wheel orders 2..MAX_ORDER of the simulated car inside each of LOW_BANDS."""
    f0 = speed_mps / (2 * np.pi * SimParams().tire.rolling_radius_m)
    groups = []
    for lo in LOW_BANDS:
        ks = [k for k in range(2, MAX_ORDER + 1) if lo <= k * f0 < 2 * lo]
        groups.append(ks)
    return groups


def harmonics(groups: list[list[int]], amps: list[float]) -> list[float]:
    """Amplitudes of orders 2..MAX_ORDER, N, one per group (0 for an order in none)."""
    out = [0.0] * (MAX_ORDER - 1)
    for ks, a in zip(groups, amps, strict=True):
        for k in ks:
            out[k - 2] = round(a, 2)
    return out


def tables(gain: float, harm: list[float]) -> dict:
    return {
        "road": {"asphalt": {"tread_gain": gain}, "concrete": {"tread_gain": gain}},
        "tire": {"rfv_harmonics_n": harm},
    }


def excess(row: dict) -> dict[float, float]:
    return {b["lo_hz"]: b["excess_db"] for b in row["bands"] if b["excess_db"] is not None}


def sim_excess(speed_mps: float, gain: float, harm: list[float], seeds: list[int]) -> dict:
    """Simulated excess per band, dB, averaged over the seeds."""
    per = [excess(simulated(speed_mps, "asphalt", tables(gain, harm), s)[0]) for s in seeds]
    return {lo: float(np.mean([p[lo] for p in per])) for lo in per[0] if all(lo in p for p in per)}


def gaps(sim: dict, real: dict) -> list[float]:
    """Simulated minus real excess, dB: the tracker's bands' mean, then each low band."""
    tracker = [lo for lo in real if TRACKER_BANDS[0] <= lo < TRACKER_BANDS[1]]
    return [float(np.mean([sim[lo] - real[lo] for lo in tracker]))] + [
        sim[lo] - real[lo] for lo in LOW_BANDS
    ]


def side_by_side(sim: dict, real: dict) -> list[dict]:
    return [
        {"lo_hz": lo, "real_db": real[lo], "sim_db": round(sim[lo], 2)}
        for lo in sorted(real)
        if lo in sim
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--out", type=Path, default=RESULTS / "cabin_profile_calibration.json")
    args = ap.parse_args()
    speeds = json.loads(EVIDENCE.read_text())["speeds"]
    real = excess(speeds[TARGET]["real"])
    v = speeds[TARGET]["speed_kmh"] / 3.6
    groups = order_groups(v)
    lo = [math.log(GAIN_RANGE[0])] + [math.log(AMP_RANGE_N[0])] * len(groups)
    hi = [math.log(GAIN_RANGE[1])] + [math.log(AMP_RANGE_N[1])] * len(groups)
    for step in range(STEPS):
        mid = [0.5 * (a + b) for a, b in zip(lo, hi, strict=True)]
        gain, amps = math.exp(mid[0]), [math.exp(m) for m in mid[1:]]
        g = gaps(sim_excess(v, round(gain, 5), harmonics(groups, amps), args.seeds), real)
        for i, gi in enumerate(g):
            if gi > 0:
                hi[i] = mid[i]
            else:
                lo[i] = mid[i]
        print(
            f"step {step}: gain {gain:.4f}, amplitudes "
            + ", ".join(f"{a:.2f}" for a in amps)
            + " N; gaps "
            + ", ".join(f"{x:+.2f}" for x in g)
            + " dB",
            flush=True,
        )
    final = [0.5 * (a + b) for a, b in zip(lo, hi, strict=True)]
    gain = round(math.exp(final[0]), 4)
    # A band still too strong at the bracket's floor needs no harmonics of its own (the tread
    # comb's spread already fills it): its amplitude is 0.
    floor = math.log(AMP_RANGE_N[0])
    amps = [
        0.0 if low == floor else round(math.exp(m), 2)
        for low, m in zip(lo[1:], final[1:], strict=True)
    ]
    harm = harmonics(groups, amps)
    bands, default = {}, {}
    for key in (TARGET, CHECK):
        vk, rk = speeds[key]["speed_kmh"] / 3.6, excess(speeds[key]["real"])
        bands[key] = side_by_side(sim_excess(vk, gain, harm, args.seeds), rk)
        default[key] = side_by_side(excess(speeds[key]["sim asphalt"]), rk)
    record = {
        "what": __doc__.split("\n\n")[0].replace("\n", " "),
        "evidence": "benchmarks/results/diagnose_evidence.json",
        "target": TARGET,
        "check": CHECK,
        "seeds": args.seeds,
        "tread_gain": gain,
        "order_groups": [
            {"band_hz": [b, 2 * b], "orders": [ks[0], ks[-1]], "amplitude_n": a}
            for b, ks, a in zip(LOW_BANDS, groups, amps, strict=True)
        ],
        "rfv_harmonics_n": harm,
        "bands": bands,
        "default_bands": default,
    }
    write_result(args.out, record)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
