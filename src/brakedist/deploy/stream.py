"""Streaming prediction: session-CSV rows in, one JSON line per hop out.

A :class:`Streamer` keeps a ring buffer of one window (``L`` samples at the model's rate, or
the matching span at the input's rate when that is resampled) and, every hop (``L // 2``
samples, as in :mod:`brakedist.data.windows`), predicts the window that ends at the newest
sample and writes ``{"time_s", "start_time_s", "row", "estimate_ft", "interval_ft", "flags",
"latency_ms"}``. Memory is the ring buffer plus one hop of text, whatever the stream's
length.

What the stream may do, and what comes out:

- a NaN or inf sample, or a malformed row (wrong field count, text): the row becomes a NaN
  sample at its expected time; every window holding it is flagged ``nonfinite`` (a
  malformed row adds ``malformed`` and its row number) with no estimate and no interval;
- a gap (a step of more than 1.5 sample periods) or a clock step (time standing still or
  going back): one line flagged ``gap`` / ``clock_step`` with the row, and the buffer
  starts filling again after it (no window spans the break);
- another sample rate, detected from the first rows: resampled (``resampled``) when close
  (:func:`brakedist.deploy.guards.rate_ratio`), refused (InputError, exit 2) when far;
- a header other than ``time_s,ax_g,ay_g,az_g``: refused (InputError).

An ``ordertrack`` model also runs the vehicle check over the stream (``watch_vehicle``): each
line carries ``"vehicle": {"hops", "ood_share", "refit"}``, and once it says refit every
estimate is the coarse one, flagged ``vehicle`` and without an interval.

``latency_ms`` runs from reading the row that completes the hop to the line's
serialisation: the last chunk's parsing, the guards, the model; ``cpu_ms`` is this
thread's CPU time over the same span (the difference is time spent waiting for a core).
"""

from __future__ import annotations

import json
import math
import time
import warnings
from collections.abc import Iterable
from typing import IO

import numpy as np

from brakedist.data.contract import SESSION_HEADER
from brakedist.deploy import guards
from brakedist.deploy.intervals import interval
from brakedist.deploy.runtime import predict_with_flags
from brakedist.errors import InputError
from brakedist.stats.conformal import Calibration

HEADER = ",".join(SESSION_HEADER).encode()
#: Rows used to read the input's sample rate before the first window (0.08 s at 25 kHz:
#: a clock of six decimals then gives the rate to about 1e-5).
RATE_ROWS = 2048
#: Rows parsed at a time while a hop fills.
CHUNK_ROWS = 256
#: Relative tolerance of the stream's rate against a ratio of small integers.
RATE_TOL = 2e-4
#: A step above this many sample periods is a gap; at or below ``CLOCK_STEP_LIMIT`` a step.
GAP_LIMIT = 1.5
CLOCK_STEP_LIMIT = 0.5
#: Rows of the margin cut off each end of a resampled window (the filter's edge).
RESAMPLE_PAD = 64


def parse_rows(lines: list[bytes], first_row: int) -> tuple[np.ndarray, list[int]]:
    """Parse CSV rows ``time_s,ax_g,ay_g,az_g``.

    The fast path parses the whole hop at C speed; if any line has other than four fields
    or anything but numbers, every line is parsed alone and the bad ones become NaN rows.

    Args:
        lines: raw lines (with or without their newline).
        first_row: 1-based data-row number of ``lines[0]``.

    Returns:
        ``(rows, bad)``: float64 (n, 4) with NaN rows where malformed, and the 1-based row
        numbers of the malformed lines.
    """
    n = len(lines)
    if n == 0:
        return np.zeros((0, 4)), []
    text = b"".join(lines).replace(b"\r", b"")
    if text.count(b",") == 3 * n and all(ln.count(b",") == 3 for ln in lines):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # numpy warns when the text has junk: handled
            v = np.fromstring(text.replace(b"\n", b","), dtype=np.float64, sep=",")
        if v.size == 4 * n:
            return v.reshape(n, 4), []
    out = np.full((n, 4), np.nan)
    bad = []
    for i, ln in enumerate(lines):
        parts = ln.strip().split(b",")
        try:
            if len(parts) != 4:
                raise ValueError
            out[i] = [float(p) for p in parts]
        except ValueError:
            bad.append(first_row + i)
    return out, bad


class Streamer:
    """The state of one stream: the ring buffer, the clock and the model.

    Args:
        predictor: a loaded model (:func:`brakedist.deploy.runtime.load_predictor`).
        surface: the road surface if known (else the widest calibrated interval).
        hop: samples between outputs (default ``L // 2``).
        name: the stream's name in error lines.
        vehicle_check: run an ``ordertrack`` model's vehicle check over the stream.
    """

    def __init__(
        self,
        predictor,
        *,
        surface: str | None = None,
        hop: int | None = None,
        name: str = "<stdin>",
        vehicle_check: bool = True,
    ):
        self.pred = predictor
        self.L = int(predictor.contract["window_length"])
        self.fs = float(predictor.contract["sample_rate"])
        self.hop = self.L // 2 if hop is None else int(hop)
        if self.hop < 1:
            raise InputError(f"hop must be >= 1, got {self.hop}")
        self.calibration = predictor.calibration
        self.cal = Calibration.from_dict(self.calibration) if self.calibration else None
        if surface is not None and self.cal is not None:
            self.cal.half_widths(surface)  # an uncalibrated surface: one line, exit 2
        self.surface = surface
        self.name = name
        self.rate: float | None = None
        self.ratio: tuple[int, int] | None = None
        self._pending: list[np.ndarray] = []  # rows before the rate is known (< RATE_ROWS)
        self._pending_bad: list[int] = []
        self.rows_seen = 0
        # One prediction and one pass of the guards before the first row: the first hop's
        # latency is then the model's, not a lazy predictor's build or scipy's import.
        z = np.zeros((1, 3, self.L), dtype=np.float32)
        predictor.predict(z)
        guards.window_flags(z, np.zeros(1), self.calibration, self.fs)
        if hasattr(predictor, "watch_vehicle"):  # a tracker; after the warm-up window
            if vehicle_check:
                predictor.watch_vehicle(self.hop)  # a fresh count for this stream
            else:
                predictor.monitor = None  # not one a caller started before
        self.monitor = getattr(predictor, "monitor", None)

    def _setup(self, rate: float) -> None:
        """Size the ring for the input's rate (resampled when close, refused when far)."""
        try:
            self.ratio = guards.rate_ratio(rate, self.fs, tol=RATE_TOL)
        except InputError as err:
            raise InputError(err.message, file=self.name) from None
        self.rate = rate
        if self.ratio is None:
            self.n_ring, self.n_hop = self.L, self.hop
        else:
            up, down = self.ratio
            self.n_ring = math.ceil(self.L * down / up) + 2 * RESAMPLE_PAD
            self.n_hop = max(1, round(self.hop * down / up))
        self.buf = np.zeros((self.n_ring, 3), dtype=np.float32)
        self.tbuf = np.zeros(self.n_ring, dtype=np.float64)
        self.pos = 0  # next write index
        self.filled = 0
        self.since = 0  # samples since the last output
        self.last_t: float | None = None
        self.bad_rows: list[int] = []  # malformed rows still in the ring

    def need(self) -> int:
        """Rows to read before the next output is due (at least 1)."""
        if self.rate is None:
            return max(1, RATE_ROWS - sum(len(p) for p in self._pending))
        if self.filled < self.n_ring:
            return self.n_ring - self.filled
        return max(1, self.n_hop - self.since)

    def feed(self, lines: list[bytes], t_arrival=None) -> list[dict]:
        """Take rows; return the lines due (gaps, steps and hops, in order).

        Args:
            lines: raw CSV lines, in order.
            t_arrival: ``(time.perf_counter(), time.thread_time())`` when the last of them
                was read (default: now).

        Returns:
            The output records (``latency_ms`` filled by :meth:`emit`'s caller).
        """
        if t_arrival is None:
            t_arrival = (time.perf_counter(), time.thread_time())
        first = self.rows_seen + 1
        rows, bad = parse_rows(lines, first)
        self.rows_seen += len(lines)
        if self.rate is None:  # still reading the rate: hold the rows
            self._pending.append(rows)
            self._pending_bad += bad
            got = np.concatenate(self._pending)
            if len(got) < RATE_ROWS:
                return []
            tt = got[:, 0][np.isfinite(got[:, 0])]
            span = float(tt[-1] - tt[0]) if tt.size >= 2 else 0.0
            if not span > 0:
                raise InputError("no increasing time_s in the first rows", file=self.name)
            self._setup((tt.size - 1) / span)
            rows, bad, first = got, self._pending_bad, 1
            self._pending, self._pending_bad = [], []
        return self._push(rows, first, bad, t_arrival)

    def _push(self, rows: np.ndarray, first: int, bad: list[int], t_arrival: tuple) -> list[dict]:
        """Append rows, splitting at clock breaks (one flagged line each, then a refill)."""
        period = 1.0 / self.rate
        t = rows[:, 0].copy()
        if not np.isfinite(t).all():  # a malformed row sits at its expected time
            for j in np.flatnonzero(~np.isfinite(t)).tolist():
                before = t[j - 1] if j else self.last_t
                t[j] = (before if before is not None and np.isfinite(before) else 0.0) + period
        prev = self.last_t
        dt = np.diff(t, prepend=t[0] - period if prev is None else prev)
        brk = np.flatnonzero((dt > GAP_LIMIT * period) | (dt <= CLOCK_STEP_LIMIT * period))
        breaks = set(brk.tolist())
        bounds = sorted({0, *breaks, len(t)})
        out = []
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            if a in breaks:
                flag = "gap" if dt[a] > 0 else "clock_step"
                out.append(
                    self._record(
                        t[a],
                        None,
                        None,
                        [flag],
                        row=first + a,
                        t_arrival=t_arrival,
                        extra={"step_s": round(float(dt[a]), 9)},
                    )
                )
                self.filled = self.since = 0  # no window spans the break
                self.bad_rows = []
            if b > a:
                out += self._append(rows[a:b], t[a:b], first + a, bad, t_arrival)
        return out

    def _append(self, rows, times, first: int, bad: list[int], t_arrival: tuple) -> list[dict]:
        """Write continuous rows into the ring; a prediction each time a hop completes."""
        out = []
        a = 0
        while a < len(rows):
            full = self.filled >= self.n_ring
            take = min(
                len(rows) - a, (self.n_hop - self.since) if full else (self.n_ring - self.filled)
            )
            idx = (self.pos + np.arange(take)) % self.n_ring
            self.buf[idx] = rows[a : a + take, 1:]
            self.tbuf[idx] = times[a : a + take]
            self.pos = (self.pos + take) % self.n_ring
            self.last_t = float(times[a + take - 1])
            self.bad_rows += [r for r in bad if first + a <= r < first + a + take]
            if full:
                self.since += take
                due = self.since >= self.n_hop
            else:
                self.filled += take
                due = self.filled >= self.n_ring
            a += take
            if due:
                self.since = 0
                out.append(self._predict(first + a - 1, t_arrival))
        return out

    def _window(self) -> np.ndarray:
        """The ring's contents oldest first, at the model's rate: (1, 3, L) float32."""
        w = np.roll(self.buf, -self.pos, axis=0)  # (n_ring, 3)
        if self.ratio is not None:
            # scipy.signal only for a stream at another rate.
            from scipy.signal import resample_poly

            up, down = self.ratio
            r = resample_poly(w.astype(np.float64), up, down, axis=0)
            pad = (r.shape[0] - self.L) // 2
            w = r[pad : pad + self.L].astype(np.float32)
        return np.ascontiguousarray(w.T[None])

    def _predict(self, row: int, t_arrival: tuple) -> dict:
        x = self._window()
        t_end = float(self.tbuf[(self.pos - 1) % self.n_ring])
        t_start = float(self.tbuf[self.pos % self.n_ring])
        pred, own = np.array([np.nan]), [[]]
        if np.isfinite(x).all():
            pred, own = predict_with_flags(self.pred, x)
        flags = guards.window_flags(
            x, pred, self.calibration, self.fs, resampled=self.ratio is not None
        )[0]
        flags = sorted(set(flags) | set(own[0]))
        # Malformed rows still inside the window (older ones have rolled out).
        self.bad_rows = [r for r in self.bad_rows if r > row - self.n_ring]
        extra = {} if self.monitor is None else {"vehicle": self.monitor.verdict()}
        if self.bad_rows:
            flags = sorted(set(flags) | {"malformed"})
            extra["malformed_rows"] = self.bad_rows[:10]
        p = float(pred[0]) if np.isfinite(pred[0]) else None
        return self._record(
            t_end,
            p,
            interval(p, flags, self.cal, self.surface),
            flags,
            row=row,
            t_arrival=t_arrival,
            extra={"start_time_s": t_start, **extra},
        )

    def _record(self, t, est, ivl, flags, *, row, t_arrival, extra=None) -> dict:
        rec = {
            "time_s": round(float(t), 9),
            "row": int(row),
            "estimate_ft": None if est is None else round(est, 3),
            "interval_ft": ivl,
            "flags": flags,
        }
        rec.update(extra or {})
        rec["_t_arrival"] = t_arrival
        return rec


def run_stream(streamer: Streamer, lines: Iterable[bytes], out: IO[str]) -> dict:
    """Feed lines through a streamer and write one JSON line per output.

    Args:
        streamer: the stream's state.
        lines: raw lines, the header first.
        out: where the JSON lines go (flushed after each).

    Returns:
        A summary: rows, lines written, flagged lines.

    Raises:
        InputError: no header, a header other than the contract's, or a sample rate too far
            from the model's.
    """
    it = iter(lines)
    head = next(it, None)
    if head is None:
        raise InputError(
            "empty stream: expected the header time_s,ax_g,ay_g,az_g", file=streamer.name
        )
    if head.strip().lstrip(b"\xef\xbb\xbf").replace(b" ", b"") != HEADER:
        raise InputError(
            f"first line must be the header {HEADER.decode()}, got {head[:60]!r}",
            file=streamer.name,
            row=0,
        )
    n_out = n_flag = 0
    batch: list[bytes] = []
    need = streamer.need()

    def flush(b: list[bytes], t_arr: tuple[float, float]) -> None:
        nonlocal n_out, n_flag
        for rec in streamer.feed(b, t_arr):
            t0, c0 = rec.pop("_t_arrival")
            # Taken as the line is serialised: a line cannot carry its own write time.
            rec["latency_ms"] = round((time.perf_counter() - t0) * 1e3, 3)
            rec["cpu_ms"] = round((time.thread_time() - c0) * 1e3, 3)  # without waits
            out.write(json.dumps(rec, allow_nan=False) + "\n")
            out.flush()
            n_out += 1
            n_flag += bool(rec["flags"])

    for ln in it:
        if not ln.strip():
            continue
        batch.append(ln)
        # Parsed in chunks as they come: a hop's output waits only for its last chunk.
        if len(batch) >= need or len(batch) >= CHUNK_ROWS:
            flush(batch, (time.perf_counter(), time.thread_time()))
            batch = []
            need = streamer.need()
    if batch:
        flush(batch, (time.perf_counter(), time.thread_time()))
    return {"rows": streamer.rows_seen, "lines": n_out, "flagged_lines": n_flag}
