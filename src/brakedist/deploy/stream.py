"""Streaming prediction: session-CSV rows in, one JSON line per hop out.

A :class:`Streamer` keeps a ring buffer of one window (``L`` samples at the model's rate, or
the matching span at the input's rate when that is resampled) and, every hop (``L // 2``
samples, as in :mod:`brakedist.data.windows`), predicts the window that ends at the newest
sample and writes ``{"time_s", "start_time_s", "row", "estimate_ft", "interval_ft", "flags",
"latency_ms"}``. Memory is the ring buffer plus one hop of text, whatever the stream's
length.

What the stream may do, and what comes out:

- a NaN or inf sample (or one beyond float32's range): every window holding it is flagged
  ``nonfinite``, with no estimate and no interval;
- a row that cannot be read (a wrong field count, text, an empty field, a NUL byte, a time
  that is not finite or beyond :data:`MAX_TIME_S`, a line longer than
  :data:`brakedist.io.MAX_STREAM_LINE_BYTES`): it is counted and takes its expected time and
  the previous row's samples; every window holding it is flagged ``malformed`` with its row
  numbers and no interval, and with no estimate either once such rows are more than
  :data:`MAX_MALFORMED_SHARE` of the window;
- a model output that is NaN or infinite: flagged ``nonfinite_prediction``, the estimate
  ``null`` (every line is strict JSON);
- the header again (files concatenated, a followed file replaced): skipped; the clock
  going back then gives a ``clock_step`` line;
- a gap (a step of more than 1.5 sample periods) or a clock step (time standing still or
  going back): one line flagged ``gap`` / ``clock_step`` with the row, and the buffer
  starts filling again after it (no window spans the break);
- another sample rate, read off the first rows (:func:`estimate_rate`: a line fitted to
  the clock's readable rows, robust to unreadable rows, a wrong time or a gap): resampled
  (``resampled``) when close (:func:`brakedist.data.guards.rate_ratio`), refused
  (InputError, exit 2) when far;
- a header other than ``time_s,ax_g,ay_g,az_g``: refused (InputError).

An ``ordertrack`` model also runs the vehicle check over the stream (``watch_vehicle``): each
line carries ``"vehicle": {"hops", "ood_share", "refit"}``, and once it says refit every
estimate is the coarse one, flagged ``vehicle`` and without an interval.

``latency_ms`` runs from reading the row that completes the hop to the line's
serialisation: the last chunk's parsing, the guards, the model; ``cpu_ms`` is this
thread's CPU time over the same span (the difference is time spent waiting for a core).
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Iterable
from typing import IO

import numpy as np

from brakedist.data import guards
from brakedist.data.layout import SESSION_HEADER
from brakedist.deploy.intervals import interval
from brakedist.deploy.runtime import predict_with_flags
from brakedist.errors import BrakedistWarning, InputError, excerpt
from brakedist.io import MAX_STREAM_LINE_BYTES, OVERLONG, json_text
from brakedist.stats.conformal import Calibration

HEADER = ",".join(SESSION_HEADER).encode()
#: Rows used to read the input's sample rate before the first window (0.08 s at 25 kHz:
#: a clock of six decimals then gives the rate to about 1e-5).
RATE_ROWS = 2048
#: Readable rows on the clock's line needed to read the rate; rows are read on (up to
#: ``RATE_ROWS_MAX``) while fewer than this have come.
RATE_MIN_ROWS = RATE_ROWS // 2
RATE_ROWS_MAX = 8 * RATE_ROWS
#: Largest |time_s| a row may carry, s (about 317 years: a Unix time fits, and float64
#: still resolves a 25 kHz period there; past it a clock's steps are lost to rounding).
MAX_TIME_S = 1e10
#: Share of a window's rows that may be unreadable (held from the previous row) and still
#: give an estimate.
MAX_MALFORMED_SHARE = 0.05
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
    A row whose time is not finite or beyond :data:`MAX_TIME_S` is bad too (its samples
    are not trusted either).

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
    out = _parse_fast(lines)
    if out is None:
        out = np.full((n, 4), np.nan)
        for i, ln in enumerate(lines):
            parts = ln.strip().split(b",")
            if len(parts) == 4:
                try:
                    out[i] = [float(p) for p in parts]
                except ValueError:  # text, an empty field, a NUL byte: a NaN row
                    pass
    with np.errstate(invalid="ignore"):
        bad_time = ~(np.abs(out[:, 0]) <= MAX_TIME_S)  # NaN too
    # A parse failure leaves the whole row NaN; a literal NaN sample keeps its time.
    bad = np.flatnonzero(bad_time)
    out[bad] = np.nan
    return out, (bad + first_row).tolist()


def _parse_fast(lines: list[bytes]) -> np.ndarray | None:
    """All lines at C speed, or None where any is not four plain numbers."""
    text = b"".join(lines).replace(b"\r", b"")
    n = len(lines)
    if b"\x00" in text or text.count(b",") != 3 * n or any(ln.count(b",") != 3 for ln in lines):
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # older numpy warns where newer raises
            v = np.fromstring(text.replace(b"\n", b","), dtype=np.float64, sep=",")
    except ValueError:  # junk in a field (numpy >= 2.3 raises)
        return None
    return v.reshape(n, 4) if v.size == 4 * n else None


def estimate_rate(t: np.ndarray) -> float | None:
    """The sample rate of consecutive rows read off their clock, robust to bad rows.

    The rows' times are fitted by a line against their row index: a first line through
    one of the longest runs of rows whose steps are near the median step, then refitted on
    every row within 0.4 sample periods of the line until that set no longer changes; of
    the runs tried, the line that holds the most rows wins. An unreadable row (NaN) keeps
    its place in the count, a wrong time or a gap lies off the line, and a clock rounded
    to a few decimals still gives the rate to its precision over the whole span.

    Args:
        t: (n,) times of consecutive rows, s (NaN where a row could not be read).

    Returns:
        The rate, Hz, or None when fewer than :data:`RATE_MIN_ROWS` rows lie on one line
        of positive slope.
    """
    idx = np.flatnonzero(np.isfinite(t))
    if idx.size < RATE_MIN_ROWS:
        return None
    tv = t[idx] - t[idx[0]]  # relative: a Unix clock keeps its precision
    dt, di = np.diff(tv), np.diff(idx)
    steps = dt[dt > 0] / di[dt > 0]
    if steps.size == 0:
        return None
    p = float(np.median(steps))
    # Runs of rows joined by steps near p: the seeds of the fit.
    near = np.abs(dt - di * p) <= 0.5 * p
    edges = np.flatnonzero(np.diff(np.concatenate([[0], near.astype(np.int8), [0]])))
    starts, stops = edges[::2], edges[1::2]  # rows starts[k] .. stops[k] are one run
    best: tuple[int, float] | None = None
    for k in np.argsort(starts - stops, kind="stable")[:RATE_SEEDS].tolist():
        inl = np.zeros(idx.size, bool)
        inl[starts[k] : stops[k] + 1] = True
        fit = _line_fit(idx, tv, inl)
        if fit is not None and (best is None or fit[0] > best[0]):
            best = fit
    if best is None or best[0] < RATE_MIN_ROWS:
        return None
    return 1.0 / best[1]


#: Runs of steady steps tried as the first line of :func:`estimate_rate`.
RATE_SEEDS = 3


def _line_fit(idx: np.ndarray, tv: np.ndarray, inl: np.ndarray) -> tuple[int, float] | None:
    """Grow a seed set of rows to every row on its line: ``(rows on it, slope)``."""
    for _ in range(10):
        x, y = idx[inl].astype(np.float64), tv[inl]
        xm, ym = x.mean(), y.mean()
        den = ((x - xm) ** 2).sum()
        slope = float(((x - xm) * (y - ym)).sum() / den) if den > 0 else 0.0
        if not slope > 0:
            return None
        new = np.abs(tv - (ym + slope * (idx - xm))) <= 0.4 * slope
        if (new == inl).all():
            break
        inl = new
    return int(inl.sum()), slope


def _hold(x: np.ndarray, bad: np.ndarray, prev: np.ndarray) -> np.ndarray:
    """Samples with each unreadable row's taken from the readable row before it.

    Args:
        x: (n, 3) samples.
        bad: (n,) the rows that could not be read.
        prev: (3,) the samples before ``x[0]`` (the last row written).
    """
    x = np.vstack([prev[None], x])
    src = np.where(np.concatenate([[False], bad]), 0, np.arange(len(x)))
    np.maximum.accumulate(src, out=src)
    return x[src][1:]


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
        self.L = predictor.contract.window_length
        # A tracker with context reads its own past: the ring holds C more samples, NaN
        # until the stream has them (the first output comes after L rows all the same).
        self.C = predictor.contract.context_samples
        self.fs = predictor.contract.sample_rate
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
        self._pending: list[np.ndarray] = []  # rows before the rate is known
        self._pending_bad: list[int] = []
        self._rate_at = RATE_ROWS  # pending rows at the next try to read the rate
        self.rows_seen = 0
        self.n_malformed = 0  # rows that could not be read, over the whole stream
        self.first_malformed: int | None = None
        # One prediction and one pass of the guards before the first row: the first hop's
        # latency is then the model's, not a lazy predictor's build or scipy's import.
        z = np.zeros((1, 3, self.C + self.L), dtype=np.float32)
        predictor.predict(z)
        guards.window_flags(z[..., self.C :], np.zeros(1), self.calibration, self.fs)
        # After the warm-up window: a fresh count for this stream (a network has no check).
        self.monitor = predictor.watch_vehicle(self.hop if vehicle_check else None)

    def _setup(self, rate: float) -> None:
        """Size the ring for the input's rate (resampled when close, refused when far)."""
        try:
            self.ratio = guards.rate_ratio(rate, self.fs, tol=RATE_TOL)
        except InputError as err:
            raise InputError(err.message, file=self.name) from None
        self.rate = rate
        if self.ratio is None:
            self.n_ring, self.n_hop = self.C + self.L, self.hop
            self.n_first = self.L  # rows before the first output: one window
        else:
            up, down = self.ratio
            self.n_ring = math.ceil((self.C + self.L) * down / up) + 2 * RESAMPLE_PAD
            self.n_hop = max(1, round(self.hop * down / up))
            self.n_first = self.n_ring - math.ceil(self.C * down / up)
        self.buf = np.zeros((self.n_ring, 3), dtype=np.float32)
        self.tbuf = np.zeros(self.n_ring, dtype=np.float64)
        self.pos = 0  # next write index
        self.filled = 0
        self.since = 0  # samples since the last output
        self.last_t: float | None = None
        self.bad_rows: list[int] = []  # malformed rows still in the ring
        self.written = False  # any row in the ring yet (the sample a malformed row holds)

    def need(self) -> int:
        """Rows to read before the next output is due (at least 1)."""
        if self.rate is None:
            return max(1, self._rate_at - sum(len(p) for p in self._pending))
        if self.filled < self.n_first:
            return self.n_first - self.filled
        return max(1, self.n_hop - self.since)

    def feed(self, lines: list[bytes], t_arrival=None) -> list[dict]:
        """Take rows; return the lines due (gaps, steps and hops, in order).

        Args:
            lines: raw CSV lines, in order.
            t_arrival: ``(time.perf_counter(), time.thread_time())`` when the last of them
                was read (default: now).

        Returns:
            The output records, each with its rows' arrival time under ``_t_arrival``
            (:func:`run_stream` turns it into ``latency_ms`` and ``cpu_ms`` as it writes
            the line).
        """
        if t_arrival is None:
            t_arrival = (time.perf_counter(), time.thread_time())
        first = self.rows_seen + 1
        rows, bad = parse_rows(lines, first)
        self.rows_seen += len(lines)
        if bad:
            self.n_malformed += len(bad)
            if self.first_malformed is None:
                self.first_malformed = bad[0]
        if self.rate is None:  # still reading the rate: hold the rows
            self._pending.append(rows)
            self._pending_bad += bad
            if sum(len(p) for p in self._pending) < self._rate_at:
                return []
            got = np.concatenate(self._pending)
            self._pending = [got]
            rate = estimate_rate(got[:, 0])
            if rate is None:
                if len(got) < RATE_ROWS_MAX:
                    self._rate_at = len(got) + RATE_ROWS  # too few readable rows: read on
                    return []
                raise InputError(
                    f"no steady clock in the first {len(got)} rows "
                    f"({len(self._pending_bad)} of them unreadable): time_s must increase "
                    "by one sample period a row",
                    file=self.name,
                )
            self._setup(rate)
            rows, bad, first = got, self._pending_bad, 1
            self._pending, self._pending_bad = [], []
        return self._push(rows, first, bad, t_arrival)

    def _push(self, rows: np.ndarray, first: int, bad: list[int], t_arrival: tuple) -> list[dict]:
        """Append rows, splitting at clock breaks (one flagged line each, then a refill)."""
        period = 1.0 / self.rate
        t = rows[:, 0].copy()
        is_bad = np.zeros(len(t), bool)
        if bad:
            is_bad[np.asarray(bad) - first] = True
            # A malformed row sits at its expected time, with the last readable samples.
            good = np.flatnonzero(~is_bad)
            for j in np.flatnonzero(is_bad).tolist():
                if j:
                    t[j] = t[j - 1] + period
                elif self.last_t is not None:
                    t[j] = self.last_t + period
                else:  # the stream's first rows: counted back from the first readable one
                    t[j] = t[good[0]] - good[0] * period if good.size else 0.0
            last = self.buf[(self.pos - 1) % self.n_ring] if self.written else np.zeros(3)
            rows = np.column_stack([t, _hold(rows[:, 1:], is_bad, last)])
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
            full = self.filled >= self.n_first  # a window's worth: outputs every hop
            take = min(
                len(rows) - a, (self.n_hop - self.since) if full else (self.n_first - self.filled)
            )
            idx = (self.pos + np.arange(take)) % self.n_ring
            with np.errstate(over="ignore"):  # past float32's range: inf, flagged nonfinite
                self.buf[idx] = rows[a : a + take, 1:]
            self.written = True
            self.tbuf[idx] = times[a : a + take]
            self.pos = (self.pos + take) % self.n_ring
            self.last_t = float(times[a + take - 1])
            self.bad_rows += [r for r in bad if first + a <= r < first + a + take]
            if full:
                self.since += take
                due = self.since >= self.n_hop
                self.filled = min(self.n_ring, self.filled + take)  # the context fills on
            else:
                self.filled += take
                due = self.filled >= self.n_first
            a += take
            if due:
                self.since = 0
                out.append(self._predict(first + a - 1, t_arrival))
        return out

    def _window(self) -> np.ndarray:
        """The ring's contents oldest first, at the model's rate: (1, 3, C + L) float32, the
        context's samples the stream has not yet had (since its start or a break) NaN."""
        w = np.roll(self.buf, -self.pos, axis=0)  # (n_ring, 3)
        n = self.C + self.L
        if self.ratio is not None:
            # scipy.signal only for a stream at another rate.
            from scipy.signal import resample_poly

            up, down = self.ratio
            r = resample_poly(w.astype(np.float64), up, down, axis=0)
            pad = (r.shape[0] - n) // 2
            w = r[pad : pad + n].astype(np.float32)
            held = min(n, round(self.filled * up / down) - pad)
        else:
            held = self.filled
        if held < n:
            w = w.copy()
            w[: n - held] = np.nan
        return np.ascontiguousarray(w.T[None])

    def _predict(self, row: int, t_arrival: tuple) -> dict:
        xc = self._window()
        x = xc[..., self.C :]  # the window itself (the guards judge it, not its context)
        t_end = float(self.tbuf[(self.pos - 1) % self.n_ring])
        t_start = float(self.tbuf[(self.pos - self.n_first) % self.n_ring])
        # Malformed rows still inside the window (older ones have rolled out).
        self.bad_rows = [r for r in self.bad_rows if r > row - self.n_first]
        pred, own = np.array([np.nan]), [[]]
        usable = len(self.bad_rows) <= MAX_MALFORMED_SHARE * self.n_first
        if usable and np.isfinite(x).all():
            pred, own = predict_with_flags(self.pred, xc)
        flags = guards.window_flags(
            x, pred if usable else None, self.calibration, self.fs, resampled=self.ratio is not None
        )[0]
        flags = sorted(set(flags) | set(own[0]))
        extra = {} if self.monitor is None else {"vehicle": self.monitor.verdict()}
        if self.bad_rows:
            flags = sorted(set(flags) | {"malformed"})
            extra["malformed_rows"] = self.bad_rows[:10]
            extra["malformed_count"] = len(self.bad_rows)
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


def _is_header(ln: bytes) -> bool:
    return ln.strip().lstrip(b"\xef\xbb\xbf").replace(b" ", b"") == HEADER


def run_stream(streamer: Streamer, lines: Iterable[bytes], out: IO[str]) -> dict:
    """Feed lines through a streamer and write one JSON line per output.

    Unreadable rows are counted and flagged, never a stop; when any came, one
    :class:`~brakedist.errors.BrakedistWarning` at the end says how many.

    Args:
        streamer: the stream's state.
        lines: raw lines, the header first (a line longer than
            :data:`~brakedist.io.MAX_STREAM_LINE_BYTES` is an unreadable row;
            :func:`brakedist.io.read_lines` caps them as they are read).
        out: where the JSON lines go (flushed after each).

    Returns:
        A summary: rows, lines written, flagged lines, malformed rows.

    Raises:
        InputError: no header, a header other than the contract's, no steady clock in the
            first rows, or a sample rate too far from the model's.
    """
    it = iter(lines)
    head = next(it, None)
    if head is None:
        raise InputError(
            "empty stream: expected the header time_s,ax_g,ay_g,az_g", file=streamer.name
        )
    if len(head) > MAX_STREAM_LINE_BYTES + 2 or not _is_header(head):
        what = "a line over the length limit" if head is OVERLONG else excerpt(head)
        raise InputError(
            f"first line must be the header {HEADER.decode()}, got {what}",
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
            out.write(json_text(rec, indent=None) + "\n")  # strict: NaN would be null
            out.flush()
            n_out += 1
            n_flag += bool(rec["flags"])

    for ln in it:
        if len(ln) > MAX_STREAM_LINE_BYTES + 2:  # a caller's own over-long line (+ CR LF)
            ln = OVERLONG
        if not ln.strip():
            continue
        if ln[:1] in b"t\xef " and _is_header(ln):  # the header again: a file concatenated
            continue
        batch.append(ln)
        # Parsed in chunks as they come: a hop's output waits only for its last chunk.
        if len(batch) >= need or len(batch) >= CHUNK_ROWS:
            flush(batch, (time.perf_counter(), time.thread_time()))
            batch = []
            need = streamer.need()
    if batch:
        flush(batch, (time.perf_counter(), time.thread_time()))
    if streamer.n_malformed:
        warnings.warn(
            f"{streamer.name}: {streamer.n_malformed} of {streamer.rows_seen} rows could not "
            f"be read (first: row {streamer.first_malformed}); their windows are flagged "
            "malformed",
            BrakedistWarning,
            stacklevel=2,
        )
    return {
        "rows": streamer.rows_seen,
        "lines": n_out,
        "flagged_lines": n_flag,
        "malformed_rows": streamer.n_malformed,
    }
