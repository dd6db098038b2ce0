"""Streaming: ring buffer, hops, and every bad thing a stream can do (brakedist.deploy.stream)."""

from __future__ import annotations

import io
import json
import threading
import time
import tracemalloc

import numpy as np
import pytest

from brakedist.deploy.runtime import InputContract, WindowOnly
from brakedist.deploy.stream import Streamer, parse_rows, run_stream
from brakedist.errors import BrakedistWarning, InputError
from brakedist.io import follow_lines
from brakedist.stats.conformal import fit_calibration

FS, L = 25_000.0, 6288
RAMP = np.linspace(0.0, 1.0, L)


class StandIn(WindowOnly):
    """A Predictor (brakedist.deploy.runtime's interface) whose output depends on sample
    order: a ramp-weighted sum of az, so a window cut or ordered wrongly shows."""

    def __init__(self, calibration=None):
        self.contract = InputContract(FS, L, "stand-in")
        self.calibration = calibration

    def predict(self, x):
        return 20.0 + (np.asarray(x, np.float64)[:, 2, :] * RAMP).sum(axis=1)


def _signal(n, seed=0):
    rng = np.random.default_rng(seed)
    return (0.01 * rng.standard_normal((n, 3))).astype(np.float32)


def _csv_lines(sig, fs=FS, t0=0.0):
    t = t0 + np.arange(len(sig)) / fs
    rows = [
        f"{ti:.9f},{a:.9g},{b:.9g},{c:.9g}\n".encode() for ti, (a, b, c) in zip(t, sig, strict=True)
    ]
    return [b"time_s,ax_g,ay_g,az_g\n", *rows]


def _run(lines, pred=None, **kw):
    out = io.StringIO()
    summary = run_stream(Streamer(pred or StandIn(), **kw), lines, out)
    return [json.loads(s) for s in out.getvalue().splitlines()], summary


def _expected(sig):
    starts = np.arange(0, len(sig) - L + 1, L // 2)
    x = np.stack([sig[s : s + L].T for s in starts])
    return starts, StandIn().predict(x)


def test_one_line_per_hop_with_the_windows_a_file_would_give():
    sig = _signal(5 * L)
    recs, summary = _run(_csv_lines(sig))
    starts, want = _expected(sig)
    assert len(recs) == len(starts) and summary["rows"] == len(sig)
    np.testing.assert_allclose([r["estimate_ft"] for r in recs], want, atol=2e-3)
    assert [r["row"] for r in recs] == (starts + L).tolist()  # 1-based row of the last sample
    assert recs[0]["start_time_s"] == 0.0
    assert recs[1]["time_s"] == pytest.approx((L // 2 + L - 1) / FS)
    assert all(r["flags"] == [] and r["latency_ms"] >= 0 for r in recs)


def test_nan_and_malformed_rows_flag_the_windows_holding_them():
    sig = _signal(4 * L)
    lines = _csv_lines(sig)
    lines[1 + 2 * L] = b"%.9f,nan,0,0\n" % (2 * L / FS)  # data row 2L + 1
    lines[1 + 3 * L + 5] = b"oops,1,2\n"  # data row 3L + 6: malformed
    with pytest.warns(BrakedistWarning, match="1 of 25152 rows could not be read"):
        recs, summary = _run(lines)
    assert summary["malformed_rows"] == 1
    starts, want = _expected(sig)
    held = sig.copy()
    held[3 * L + 5] = held[3 * L + 4]  # a malformed row holds the previous row's samples
    want_held = StandIn().predict(np.stack([held[s : s + L].T for s in starts]))
    assert len(recs) == len(starts)
    for r, s, w in zip(recs, starts, want_held, strict=True):
        holds_nan = s <= 2 * L < s + L
        holds_bad = s <= 3 * L + 5 < s + L
        assert ("nonfinite" in r["flags"]) == holds_nan
        assert ("malformed" in r["flags"]) == holds_bad
        if holds_bad:
            assert r["malformed_rows"] == [3 * L + 6] and r["malformed_count"] == 1
        if holds_nan:
            assert r["estimate_ft"] is None
        elif holds_bad:  # an estimate from the held sample, but no interval
            assert r["estimate_ft"] == pytest.approx(w, abs=2e-3)
        if r["flags"]:
            assert r["interval_ft"] is None
    clean = [i for i, r in enumerate(recs) if not r["flags"]]
    assert clean  # the stream went on
    np.testing.assert_allclose([recs[i]["estimate_ft"] for i in clean], want[clean], atol=2e-3)


def test_a_gap_and_a_clock_step_give_a_flagged_line_and_a_refill():
    a, b, c = _signal(2 * L, 1), _signal(2 * L, 2), _signal(2 * L, 3)
    lines = _csv_lines(a)
    lines += _csv_lines(b, t0=10.0)[1:]  # a gap of ~9.5 s
    lines += _csv_lines(c, t0=5.0)[1:]  # the clock steps back
    recs, _ = _run(lines)
    kinds = [r["flags"] for r in recs if r["estimate_ft"] is None]
    assert kinds == [["gap"], ["clock_step"]]
    gap = next(r for r in recs if r["flags"] == ["gap"])
    assert gap["row"] == 2 * L + 1 and gap["step_s"] > 9
    # After each break, one window per hop of the new piece only (none spans a break).
    per_piece = len(_expected(a)[0])
    assert len(recs) == 3 * per_piece + 2
    after_gap = recs[recs.index(gap) + 1]
    assert after_gap["start_time_s"] == pytest.approx(10.0)
    np.testing.assert_allclose(after_gap["estimate_ft"], _expected(b)[1][0], atol=2e-3)


def test_a_close_rate_is_resampled_and_a_far_one_refused():
    n = int(0.6 * 25_600)
    t = np.arange(n) / 25_600
    sig = np.stack([np.sin(2 * np.pi * 300 * t)] * 3, axis=1).astype(np.float32) * 0.01
    recs, _ = _run(_csv_lines(sig, fs=25_600.0))
    assert recs and all(r["flags"] == ["resampled"] for r in recs)
    with pytest.raises(InputError, match="within 10%"):
        _run(_csv_lines(_signal(L), fs=50_000.0))


def test_bad_header_and_empty_stream_are_one_line_errors():
    with pytest.raises(InputError, match="header"):
        _run([b"t,x,y,z\n", b"0,1,2,3\n"])
    with pytest.raises(InputError, match="empty"):
        _run([])


def test_intervals_come_with_a_calibration_and_the_surface():
    rng = np.random.default_rng(0)
    ses = np.repeat(np.arange(40), 5)
    surf = np.where(ses < 20, "asphalt", "concrete")
    err = np.where(surf == "asphalt", 1.0, 3.0) * np.abs(rng.standard_normal(ses.size))
    cal = fit_calibration(err, ses, surf, (-1e9, 1e9)).to_dict()
    lines = _csv_lines(_signal(2 * L))
    r_a = _run(lines, StandIn(cal), surface="asphalt")[0][0]
    r_u = _run(lines, StandIn(cal))[0][0]
    lo, hi = r_a["interval_ft"]["90"]
    assert lo < r_a["estimate_ft"] < hi
    assert (hi - lo) < np.diff(r_u["interval_ft"]["90"])[0]  # unknown surface: the wider
    with pytest.raises(InputError, match="not calibrated"):
        Streamer(StandIn(cal), surface="gravel")


class _Discard(io.TextIOBase):
    """An output that keeps nothing (so only the streamer's own memory is measured)."""

    def write(self, s: str) -> int:
        return len(s)


def _rows(n: int):
    """The header, then ``n`` rows made one at a time (the input holds no memory either)."""
    yield b"time_s,ax_g,ay_g,az_g\n"
    sig = _signal(L)
    for i in range(n):
        a, b, c = sig[i % L]
        yield f"{i / FS:.9f},{a:.9g},{b:.9g},{c:.9g}\n".encode()


#: A short hop: many lines out per row in, so a record kept per hop shows.
HOP = 256


def _traced_bytes(n: int) -> tuple[int, int]:
    """Peak and still-held bytes Python allocated while streaming ``n`` rows."""
    tracemalloc.start()
    try:
        s = Streamer(StandIn(), hop=HOP)
        run_stream(s, _rows(n), _Discard())
        held, peak = tracemalloc.get_traced_memory()
        del s
        return peak, held
    finally:
        tracemalloc.stop()


def test_memory_does_not_grow_with_the_stream():
    """Eight times the rows cost no more memory, anywhere (tracemalloc sees every
    allocation: the ring, the clock, counters, anything a hop might append to)."""
    run_stream(Streamer(StandIn(), hop=HOP), _rows(L), _Discard())  # warm caches, untraced
    short_peak, short_held = _traced_bytes(3 * L)
    long_peak, long_held = _traced_bytes(24 * L)
    # Allocator noise; a float kept per row would add ~1.2 MB, a dict kept per hop ~0.3 MB.
    slack = 64 << 10
    assert long_peak <= short_peak + slack, (short_peak, long_peak)
    assert long_held <= short_held + slack, (short_held, long_held)


def test_parse_rows_fast_and_slow_paths_agree():
    good = [b"0.1,1,2,3\n", b"0.2,4,5,6\n"]
    rows, bad = parse_rows(good, 1)
    assert bad == [] and rows.tolist() == [[0.1, 1, 2, 3], [0.2, 4, 5, 6]]
    rows, bad = parse_rows([b"0.1,1,2\n", b"0.2,4,5,6,7\n", b"0.3,x,5,6\n", b"0.4,1,1,1\r\n"], 7)
    assert bad == [7, 8, 9] and rows[3].tolist() == [0.4, 1, 1, 1]
    assert np.isnan(rows[:3]).all()


def test_follow_reads_a_growing_file(tmp_path):
    path = tmp_path / "live.csv"
    lines = _csv_lines(_signal(2 * L))
    path.write_bytes(b"".join(lines[:100]) + lines[100][:7])  # ends mid-line

    def writer():
        time.sleep(0.2)
        with open(path, "ab") as fh:
            fh.write(lines[100][7:])
            fh.write(b"".join(lines[101:]))

    th = threading.Thread(target=writer)
    th.start()
    got = list(follow_lines(path, poll_s=0.02, idle_timeout_s=1.0))
    th.join()
    assert got == lines


@pytest.mark.slow
def test_calibrate_evaluate_and_stream_commands_end_to_end(tiny_dataset, tmp_path):
    """train -> calibrate (the run's own set: its test sessions) -> evaluate -> stream."""
    from typer.testing import CliRunner

    from brakedist.cli import app

    runner = CliRunner()
    run = tmp_path / "run"
    args = ["train", str(tiny_dataset), "--model", "linear", "--preset", "quick"]
    r = runner.invoke(app, [*args, "--length", "2000", "--out", str(run), "--quiet"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(
        app, ["calibrate", str(run), "--data", str(tiny_dataset), "--json", "--quiet"]
    )
    assert r.exit_code == 0, r.output
    cal = json.loads(r.stdout)
    assert cal["meta"]["calibration_sessions"] == "the run's test sessions"
    assert (run / "calibration.json").is_file()
    r = runner.invoke(app, ["evaluate", str(run), "--json", "--quiet"])
    assert r.exit_code == 0, r.output
    m = json.loads(r.stdout)
    assert m["intervals"]["note"].startswith("on the calibration sessions")
    head = (run / "predictions.csv").read_text().splitlines()[0].split(",")
    assert head[-6:] == ["lo80_ft", "hi80_ft", "lo90_ft", "hi90_ft", "lo95_ft", "hi95_ft"]
    csv = sorted((tiny_dataset / "brake_data_csv").glob("*.csv"))[0].read_bytes()
    r = runner.invoke(app, ["stream", str(run)], input=csv)
    assert r.exit_code == 0, r.output
    lines = [json.loads(s) for s in r.stdout.splitlines()]
    assert lines and all(
        {"time_s", "estimate_ft", "interval_ft", "flags", "latency_ms"} <= set(x) for x in lines
    )
    r = runner.invoke(app, ["stream", str(run)], input=b"not,a,header\n1,2,3\n")
    assert r.exit_code == 2 and "header" in r.output
    # predict takes the surface too: a calibrated one is accepted, another refused (the
    # tiny calibration is too small for any level, so no width is compared here).
    one = sorted((tiny_dataset / "brake_data_csv").glob("*.csv"))[0]
    r = runner.invoke(app, ["predict", str(run), str(one), "--json", "--surface", "asphalt"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["windows"]
    r = runner.invoke(app, ["predict", str(run), str(one), "--surface", "gravel"])
    assert r.exit_code == 2 and "not calibrated" in r.output
