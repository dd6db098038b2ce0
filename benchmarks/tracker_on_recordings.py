"""The fitted tracker's own speed reader on the two real in-cabin recordings.

``brakedist diagnose`` finds a wheel-rate comb in both public microphone recordings of
``../shared/real/`` (docs/evidence.md). This script asks the *model* instead: a fitted tracker
file (``ordertrack`` or ``ordertrack+context``, default: the default run's session fold 0,
``make demo``'s ``runs/ordertrack+context/session/fold0/model.npz``) reads the speed of every
window of each recording, with its context, and the wheel rate that speed means on the
tyre it was trained on (its speed scale is pinned by the simulated car's nominal column:
``v / (2 pi 0.323 m)``), beside the rate ``diagnose`` reads and the stated speed.

What it can and cannot test, said before the figures: the recordings are microphones (sound
pressure, one channel, given to all three axes alike), of cars whose tyre and cabin the model
never saw; the tracker's coarse speed comes from band levels learned on windshield vibration
in g, and its fine search is confined to the speeds it was trained on (11-30 mph on the
default car's tyre: wheel rates of about 2.5-6.6 Hz). The Volvo's 18.2 Hz at 120 km/h lies far
outside that range: the model cannot read it, and the script says so instead of reporting a
number. The ISO car's 40 km/h (about 5.3 Hz on its unknown tyre) lies inside it.

Usage: python benchmarks/tracker_on_recordings.py [--model FILE.npz] [--real DIR] [--out FILE]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # benchmarks/: _provenance
from _provenance import RESULTS, write_result  # noqa: E402

from brakedist.diagnose import diagnose_source, open_source  # noqa: E402
from brakedist.models.ordertrack import OrderTracker  # noqa: E402
from brakedist.sim.params import SimParams  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
REAL = {
    "volvo340_120kmh": ("noisex92_volvo340_120kmh.wav", 120.0),
    "iso532_40kmh": ("iso532-1_ts15_vehicle_interior_40kmh.wav", 40.0),
}
DEFAULT_MODEL = Path("runs/demo/runs/ordertrack+context/session/fold0/model.npz")


def _windows(sig: np.ndarray, tracker: OrderTracker) -> np.ndarray:
    """Every window (hop L/2) of a mono recording at the model's rate, the channel given to
    all three axes, each with its context (NaN before the recording began)."""
    c, n = tracker.context_samples, tracker.window_length
    starts = np.arange(0, sig.size - n + 1, n // 2)
    pad = np.concatenate([np.full(c, np.nan, np.float32), sig.astype(np.float32)])
    x = np.stack([pad[s : s + c + n] for s in starts])
    return np.repeat(x[:, None, :], 3, axis=1)


def _recording(path: Path, fs_model: float) -> np.ndarray:
    """The recording's first channel, resampled to the model's rate, unit variance."""
    from fractions import Fraction

    from scipy.signal import resample_poly

    src = open_source(path)
    sig = np.concatenate([b[:, 0] for b in src.blocks([0])])
    ratio = Fraction(fs_model / src.fs).limit_denominator(1000)
    sig = resample_poly(sig, ratio.numerator, ratio.denominator)
    return (sig - sig.mean()) / (sig.std() + 1e-12)


def one(name: str, file: Path, stated_kmh: float, tracker: OrderTracker) -> dict:
    """The model's speed read on one recording, beside diagnose's wheel rate."""
    circ = 2 * np.pi * SimParams().tire.rolling_radius_m
    d = diagnose_source(open_source(file), [0])
    x = _windows(_recording(file, tracker.sample_rate), tracker)
    det = tracker.predict_details(x)
    v = det["speed_mps"]
    lo, hi = (float(u) for u in tracker.state.train_speed_range)
    out = {
        "file": file.name,
        "stated_kmh": stated_kmh,
        "diagnose_wheel_rate_hz": None if d.wheel is None else round(d.wheel.hz, 4),
        "trained_wheel_rates_hz": [round(lo / circ, 3), round(hi / circ, 3)],
        "n_windows": int(len(v)),
        "context_fraction": float(np.mean(det.get("speed_source", np.array([])) == "context")),
        "fallback_fraction": float(np.mean(det["fallback"])),
        "ood_fraction": float(np.mean(det["ood"])),
        "tracker_speed_mps_median": float(np.median(v)),
        "tracker_speed_mps_iqr": [float(q) for q in np.percentile(v, [25, 75])],
        "tracker_wheel_rate_hz_median": float(np.median(v) / circ),
    }
    dr = out["diagnose_wheel_rate_hz"]
    out["readable"] = dr is not None and lo / circ <= dr <= hi / circ
    if dr is not None:
        out["tracker_over_diagnose"] = out["tracker_wheel_rate_hz_median"] / dr
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, default=REPO / DEFAULT_MODEL)
    ap.add_argument("--real", type=Path, default=REPO.parent / "shared" / "real")
    ap.add_argument("--out", type=Path, default=RESULTS / "tracker_on_recordings.json")
    args = ap.parse_args()
    tracker = OrderTracker.load(args.model)
    rec = {
        "what": "the fitted tracker's own speed reader on the real in-cabin recordings "
        "(microphones: one channel as all three axes), beside diagnose's wheel rate",
        "model": str(args.model),
        "model_name": tracker.name,
        "recordings": {},
    }
    for name, (file, kmh) in REAL.items():
        path = args.real / file
        if not path.is_file():
            print(f"{name}: {path} not found, skipped")
            continue
        rec["recordings"][name] = one(name, path, kmh, tracker)
        print(name, rec["recordings"][name])
    write_result(args.out, rec)


if __name__ == "__main__":
    main()
