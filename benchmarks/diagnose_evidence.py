"""The evidence table: the wheel-rate comb per band in the real recordings and in the simulator.

For the two public in-cabin microphone recordings of ``../shared/real/`` (a Volvo 340 at a
shown 120 km/h; the ISO 532-1 "vehicle interior 40 km/h" signal) and for simulated sessions
at the same speeds (the default car on asphalt and on concrete, and on asphalt with
``road.asphalt.tread_gain`` 0.1 and 0, the robustness rows' settings), ``brakedist diagnose``'s
analysis is run at one common finest resolution (0.5 Hz, so that tone-to-background ratios
compare: a tone's share of a bin grows as the bin narrows), and the comb's score and excess
level per octave band (at the rate found in a real recording, at the true rate in a simulated
one) are written side by side to ``benchmarks/results/diagnose_evidence.json``.

For each real recording the spectrum is stored too, decimated for the evidence page's picture
(``docs_figures.py``): the maximum in each 1 % wide frequency bin, and the frequencies of the
harmonics the search marked (whitened level z >= 3).

Simulated sessions: 20 s long (so that 120 km/h has some 10 s at constant speed before the
brake), the exact speed forced, the span from the start to 0.2 s before the brake light
analysed (the driver's wander, 0.2 % rms, included), all three axes' power summed. The real
recordings are microphones (sound pressure); the simulator writes windshield acceleration.

Usage: python benchmarks/diagnose_evidence.py [--real DIR] [--out FILE] [--params FILE.toml ...]
"""

from __future__ import annotations

import argparse
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # benchmarks/: _provenance
from _provenance import write_result  # noqa: E402

from brakedist.diagnose import (
    comb,
    diagnose,
    diagnose_source,
    from_array,
    open_source,
    parse_tyre,
    select_channels,
)
from brakedist.sim import ProtocolConfig, plan_sessions, simulate_session
from brakedist.sim.params import params_from_tables
from brakedist.sim.protocol import make_vehicle

REPO = Path(__file__).resolve().parents[1]
DF_FLOOR_HZ = 0.5
REAL = {
    "volvo340_120kmh": ("noisex92_volvo340_120kmh.wav", 120.0, "175/70R13"),
    "iso532_40kmh": ("iso532-1_ts15_vehicle_interior_40kmh.wav", 40.0, None),
}
VARIANTS = {
    "sim asphalt": ("asphalt", {}),
    "sim concrete": ("concrete", {}),
    "sim asphalt tread_gain 0.1": ("asphalt", {"road": {"asphalt": {"tread_gain": 0.1}}}),
    "sim asphalt tread_gain 0": ("asphalt", {"road": {"asphalt": {"tread_gain": 0.0}}}),
}


def _row(d, truth_hz: float | None = None) -> dict:
    rep = d.to_dict()
    return {
        "wheel_rate_hz": None if d.wheel is None else round(d.wheel.hz, 4),
        "wheel_rate_se_hz": None if d.wheel is None else round(d.wheel.se_hz, 4),
        "true_wheel_rate_hz": truth_hz,
        "score_at_bands_rate": round(d.wheel_score, 2),
        "bands_read_at_hz": round(d.best_hz, 4),
        "bands": [
            {k: b[k] for k in ("lo_hz", "hi_hz", "harmonics", "score", "excess_db", "level_db")}
            for b in rep["bands"]
        ],
        "order_bands": rep["order_bands"],
        "tread_pitch_comb": rep["tread_pitch_comb"],
        "tracker": rep["tracker"],
        "speed": rep["speed"],
    }


def spectrum(d, rel_width: float = 0.01) -> dict:
    """The recording's spectrum for a picture: the max dB in each ``rel_width`` bin, and the
    harmonics the search marked (z >= ``comb.Z_BAND``), Hz."""
    f, db = np.asarray(d.spectrum_hz), np.asarray(d.spectrum_db)
    keep = f > 0
    f, db = f[keep], db[keep]
    edges = np.exp(np.arange(np.log(f[0]), np.log(f[-1]) + rel_width, rel_width))
    idx = np.digitize(f, edges)
    out_f, out_db = [], []
    for i in np.unique(idx):
        m = idx == i
        j = np.argmax(db[m])
        out_f.append(round(float(f[m][j]), 2))
        out_db.append(round(float(db[m][j]), 1))
    marked = []
    if d.wheel is not None:
        hit = np.asarray(d.harmonic_z) >= comb.Z_BAND
        marked = [round(float(h), 2) for h in np.asarray(d.harmonic_orders)[hit] * d.wheel.hz]
    return {"freq_hz": out_f, "db": out_db, "marked_hz": marked, "bin_rel_width": rel_width}


def simulated(speed_mps: float, surface: str, tables: dict, seed: int) -> tuple[dict, float]:
    """One simulated session at ``speed_mps``, diagnosed: (row, seconds)."""
    t0 = time.perf_counter()
    params = params_from_tables(tables, "diagnose_evidence")
    cfg = ProtocolConfig(
        sessions_per_surface=1,
        surfaces=(surface,),
        speeds_mph=(speed_mps / 0.44704,),
        duration_s=(20.0, 20.0),
        seed=seed,
    )
    plan = plan_sessions(cfg)[0]
    s = simulate_session(plan, cfg, params, make_vehicle(cfg, params), exact_speed_mps=speed_mps)
    x = s.signal_g[: s.brake_index - int(0.2 * cfg.sample_rate)]
    truth = speed_mps / (2 * np.pi * params.tire.rolling_radius_m)
    # The band table is read at the true wheel rate: how strong the comb is there, whatever
    # the search picked (the picked rate is reported beside it).
    d = diagnose_source(
        from_array(x, cfg.sample_rate), [0, 1, 2], df_floor_hz=DF_FLOOR_HZ, at_hz=truth
    )
    return _row(d, round(truth, 4)), time.perf_counter() - t0


def _real(path: Path, fname: str, tyre: str | None) -> dict:
    """A real recording's row: the wheel rate as ``brakedist diagnose`` finds it (its own
    resolution, as a user runs it), then the bands read at that rate at the common 0.5 Hz
    (where the search at 0.5 Hz alone finds no comb, its lines are read all the same)."""
    t = parse_tyre(tyre) if tyre else None
    found = diagnose(path, speed_mps=None, tyre=t)
    rate = None if found.wheel is None else found.wheel.hz
    src = open_source(path)
    d = diagnose_source(
        src, select_channels(src, None), tyre=t, df_floor_hz=DF_FLOOR_HZ, at_hz=rate
    )
    row = _row(d)
    row["wheel_rate_hz"] = None if rate is None else round(rate, 4)
    row["wheel_rate_se_hz"] = None if found.wheel is None else round(found.wheel.se_hz, 4)
    return {"file": fname, "tyre": tyre, **row, "spectrum": spectrum(d)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--real", type=Path, default=REPO.parent / "shared" / "real")
    ap.add_argument("--seed", type=int, default=0, help="the simulated sessions' seed")
    ap.add_argument(
        "--params",
        type=Path,
        action="append",
        default=[],
        help="a --params TOML file whose simulated sessions (asphalt) join the table as "
        "'sim FILE-STEM' (repeatable)",
    )
    ap.add_argument(
        "--out", type=Path, default=REPO / "benchmarks" / "results" / "diagnose_evidence.json"
    )
    args = ap.parse_args()
    variants = dict(VARIANTS)
    for path in args.params:
        tables = tomllib.loads(path.read_text())
        variants[f"sim {path.stem}"] = ("asphalt", tables)
    result: dict = {
        "what": __doc__.split("\n\n")[1].replace("\n", " "),
        "df_floor_hz": DF_FLOOR_HZ,
        "speeds": {},
    }
    for key, (fname, kmh, tyre) in REAL.items():
        path = args.real / fname
        block: dict = {"speed_kmh": kmh}
        if path.is_file():
            block["real"] = _real(path, fname, tyre)
        else:
            block["real"] = {"file": fname, "skipped": f"not found under {args.real}"}
        for name, (surface, tables) in variants.items():
            row, secs = simulated(kmh / 3.6, surface, tables, args.seed)
            block[name] = row
            print(
                f"{key} {name}: {row['wheel_rate_hz']} Hz (true {row['true_wheel_rate_hz']}) "
                f"in {secs:.1f} s",
                flush=True,
            )
        result["speeds"][key] = block
    write_result(args.out, result)  # the provenance header every result file carries
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
