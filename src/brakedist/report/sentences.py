"""Sentences read off a results.json, shared by results.md and the report page."""

from __future__ import annotations


def speed_sensor_sentence(fresh: dict | None) -> str | None:
    """What the accelerometer adds over a measured speed, on the fresh sessions; None
    unless the set has a speed channel (``measured_speed`` and ``ordertrack+speed`` rows).

    Args:
        fresh: results.json's ``fresh`` section.
    """
    rows = {r["model"]: r for r in (fresh or {}).get("rows", [])}
    if not {"measured_speed", "ordertrack+speed"} <= set(rows):
        return None

    def ft(name: str) -> str:
        r = rows[name]
        lo, hi = r["mae_ci"]
        return f"{r['mae_ft']:.2f} ft [{lo:.2f}, {hi:.2f}]"

    alone = (
        f"; the accelerometer alone (`ordertrack`): {ft('ordertrack')}"
        if ("ordertrack" in rows)
        else ""
    )
    gain = rows["measured_speed"]["mae_ft"] - rows["ordertrack+speed"]["mae_ft"]
    return (
        "What the accelerometer adds over a measured speed: a speed sensor alone "
        f"(`measured_speed`, the surface given): {ft('measured_speed')}; the tracker fused "
        f"with it (`ordertrack+speed`, the surface read off the window): "
        f"{ft('ordertrack+speed')}{alone}. The fusion is {abs(gain):.2f} ft "
        f"{'better' if gain > 0 else 'worse'} than the sensor alone (95 % intervals over "
        "sessions, not of the difference)."
    )


def vehicle_verdict(check: dict | None) -> str:
    """A robustness row's vehicle check in a word: refit, fits, or '-' (none, too few)."""
    if not check or check.get("refit") is None:
        return "-"
    return "refit" if check["refit"] else "fits"
