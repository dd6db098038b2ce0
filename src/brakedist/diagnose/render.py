"""The diagnosis for people: a few lines of text, and the figures written to a folder."""

from __future__ import annotations

from pathlib import Path

from brakedist.diagnose import comb
from brakedist.diagnose.analysis import Diagnosis
from brakedist.diagnose.figures import band_figure, score_figure, spectrum_figure
from brakedist.errors import InputError
from brakedist.io import atomic_write, ensure_dir
from brakedist.report.figures import to_png

#: The figures ``--out`` gets, by file name.
FIGURES = ("spectrum.png", "band_scores.png", "rate_search.png")


def check_out(out: str | Path) -> None:
    """Refuse a figure folder that already holds one of :data:`FIGURES`: ``--out`` never
    replaces a file (a user's, or an earlier diagnosis's); checked before any work.

    Args:
        out: the folder (it need not exist).

    Raises:
        InputError: the folder is a file, or a figure of that name is there already.
    """
    folder = Path(out)
    if folder.exists() and not folder.is_dir():
        raise InputError("--out exists and is not a folder", folder)
    for name in FIGURES:
        if (folder / name).exists() or (folder / name).is_symlink():
            raise InputError(
                f"--out already holds {name}: diagnose never replaces a file (give an empty "
                "or new folder)",
                folder,
            )


def text_report(d: Diagnosis) -> list[str]:
    """The diagnosis in lines of text.

    Args:
        d: the diagnosis.
    """
    lines = [f"{d.name}: {d.fs:g} Hz, {d.duration_s:.1f} s, channels {', '.join(d.channels)}"]
    lines.append(f"searched wheel rates {d.searched_hz[0]:.3g}-{d.searched_hz[1]:.3g} Hz")
    if d.wheel is None:
        lines.append(
            f"wheel-rate comb: absent (best score {d.wheel_score:.1f} < {comb.Z_DETECT:g} at "
            f"{d.best_hz:.4g} Hz)"
        )
    else:
        w = d.wheel
        # Without a tyre or a speed nothing says the comb turns with a wheel (a tracked
        # vehicle's sprockets, a fan, a gear mesh make speed-locked combs too).
        what = "wheel rate" if d.tyre is not None or "stated_kmh" in d.speed else (
            "speed-locked comb (the wheel's rate only if the vehicle rolls on tyres)"
        )  # fmt: skip
        lines.append(
            f"{what}: {w.hz:.4f} +- {w.se_hz:.4f} Hz (score {d.wheel_score:.1f}; {w.method})"
        )
        lines += _ripple_lines(d)
    shows = [
        f"{b['lo_hz']:g}-{b['hi_hz']:g} Hz ({b['score']:.1f})"
        for b in d.bands
        if b["score"] is not None and b["score"] >= comb.Z_BAND
    ]
    lines.append("bands where the comb shows: " + (", ".join(shows) if shows else "none"))
    t = d.tread
    lines.append(
        f"tread-pitch comb (orders {t['orders'][0]}-{t['orders'][1]}): "
        + (
            f"shows, score {t['score']:.1f}, envelope peak at order {t['envelope_peak_order']} "
            f"({t['envelope_peak_hz']} Hz)"
            if t["shows"]
            else f"not shown (score {t['score']})"
        )
        + (
            " (orders of the picked rate, which may be the wheelbase ripple's)"
            if t.get("read_at_a_rate_that_may_be_the_ripple")
            else ""
        )
    )
    sp = d.speed
    if "implied_kmh" in sp:
        lines.append(
            f"speed on {sp['tyre']}: {sp['implied_kmh'][0]:.1f}-{sp['implied_kmh'][1]:.1f} km/h"
        )
    elif d.wheel is not None:
        lines.append("tyre unknown: no speed implied (give --tyre)")
    if "stated_kmh" in sp:
        verdict = {None: "nothing to compare (no comb found)", True: "consistent"}
        lines.append(
            f"stated {sp['stated_kmh']} km/h by {sp['stated_by']} (true "
            f"{sp['true_kmh_allowed'][0]}-{sp['true_kmh_allowed'][1]} km/h): "
            + verdict.get(sp["consistent"], "NOT consistent with the comb found")
        )
    tr = d.tracker
    if tr["band_hz"] is not None:
        lines.append(
            f"order tracker: band {tr['band_hz'][0]:g}-{tr['band_hz'][1]:g} Hz at this speed "
            f"(from {tr['speed_from']}), bandwidth {tr['bandwidth']} "
            f"({100 * tr['covered']:.0f} %), "
            f"comb score there {tr['comb_score']}, clipped {'yes' if tr['clipped'] else 'no'}: "
            + ("ready" if tr["ready"] else "NOT ready")
            + (
                " (the comb may be the wheelbase ripple: state a speed, or record longer)"
                if not tr["ready"] and d.ripple.get("may_be_wheelbase_ripple")
                else ""
            )
        )
    elif d.wheel is not None:
        lines.append(
            "order tracker: NOT ready (a speed-locked comb, not yet the wheel: give --tyre "
            "or a speed to place the tracker's band)"
        )
    return lines


def _ripple_lines(d: Diagnosis) -> list[str]:
    """The caution where the pick may be the wheelbase ripple (see ``comb`` step 4c)."""
    rp = d.ripple
    if not rp.get("may_be_wheelbase_ripple"):
        return []
    need = rp["span_needed_s"]
    out = [
        f"caution: {d.duration_s:.1f} s is too short to tell this comb's lines from the "
        "wheelbase ripple (the front and rear axles on the same road, "
        f"{rp['ripple_ratio'][0]:g}-{rp['ripple_ratio'][1]:g} x the wheel's rate); "
        + (f"that test needs {need:.1f} s here" if need else "no span is long enough here")
    ]
    ratio = d.speed.get("rate_over_stated_wheel_rate")
    lo, hi = rp["ripple_ratio"]
    if ratio and d.speed.get("consistent") is False and ratio[0] < hi and ratio[1] > lo:
        out.append(
            f"  its rate is {ratio[0]:.2f}-{ratio[1]:.2f} x the wheel rate the stated speed "
            "implies on this tyre, where a wheelbase ripple's would be"
        )
    return out


def write_figures(d: Diagnosis, out: str | Path) -> list[Path]:
    """Write the spectrum, the band scores and the search as PNG files, each atomically.

    Args:
        d: the diagnosis.
        out: the folder (created if missing; none of :data:`FIGURES` may be in it).

    Returns:
        The files written.

    Raises:
        InputError: see :func:`check_out`.
    """
    check_out(out)
    folder = ensure_dir(out)
    title = Path(d.name).name
    figs = {
        FIGURES[0]: spectrum_figure(
            d.spectrum_hz,
            d.spectrum_db,
            d.wheel.hz if d.wheel else None,
            d.harmonic_orders if d.wheel else d.harmonic_orders[:0],
            d.harmonic_z,
            title,
        ),
        FIGURES[1]: band_figure(d.bands, title),
        FIGURES[2]: score_figure(d.f0, d.score, d.wheel.hz if d.wheel else None, title),
    }
    return [atomic_write(folder / name, to_png(fig)) for name, fig in figs.items()]
