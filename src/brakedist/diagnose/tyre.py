"""ISO metric tyre codes (``175/70R13``): the size, the circumference, the wheel rate.

The size arithmetic of the ISO metric code (ISO 4000-1, the sidewall marking): section width
W mm, aspect ratio A % (sidewall height = A/100 x W), rim diameter D inches, so the unloaded
outer diameter is ``D x 25.4 mm + 2 x A/100 x W``. A loaded, rolling tyre turns on a smaller
effective radius: its rolling circumference is typically 2-3 % less than the unloaded one
(``ROLLING_ALLOWANCE``), which is the spread this module states with every speed it gives.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from brakedist.errors import InputError, excerpt

#: A loaded rolling circumference is this fraction of the unloaded one: 2-3 % less,
#: the deflection of a passenger tyre under its load (the range the real recordings'
#: PROVENANCE.md states; the simulator's 235/50R17 rolls at 0.323 m, 3 % under its
#: unloaded 0.333 m).
ROLLING_ALLOWANCE = (0.97, 0.98)
#: Rolling circumferences of passenger cars without a stated tyre, m: from 155/65R13
#: (unloaded 1.67 m, rolling 1.62 m) to 265/70R17 (unloaded 2.52 m), by the same arithmetic.
PASSENGER_CIRCUMFERENCE_M = (1.6, 2.5)

# Width / aspect, a construction letter (R radial, ZR/VR/HR speed-rated radial, D/B bias),
# the rim; an optional P/LT prefix, spaces, and a load index and speed symbol after it.
_CODE = re.compile(
    r"^\s*(?:P|LT|T)?\s*(\d{3})\s*/\s*(\d{2,3})\s*(?:[ZVHW]?R|D|B|-)\s*(\d{2}(?:\.\d)?)"
    r"(?:\s*C)?(?:\s+\d{2,3}(?:/\d{2,3})?\s*[A-Z]?)?\s*$",
    re.IGNORECASE,
)


@dataclass(frozen=True)
class Tyre:
    """A tyre size from its ISO metric code.

    Attributes:
        code: the code as given.
        width_mm: section width, mm.
        aspect_pct: sidewall height over width, %.
        rim_in: rim diameter, inches.
    """

    code: str
    width_mm: float
    aspect_pct: float
    rim_in: float

    @property
    def diameter_m(self) -> float:
        """Unloaded outer diameter, m."""
        return (self.rim_in * 25.4 + 2.0 * self.aspect_pct / 100.0 * self.width_mm) / 1000.0

    @property
    def circumference_m(self) -> float:
        """Unloaded circumference, m."""
        return math.pi * self.diameter_m

    def rolling_circumference_m(self) -> tuple[float, float]:
        """The loaded rolling circumference, m, as the range ``ROLLING_ALLOWANCE`` gives."""
        c = self.circumference_m
        return (ROLLING_ALLOWANCE[0] * c, ROLLING_ALLOWANCE[1] * c)


def parse_tyre(code: str) -> Tyre:
    """Parse an ISO metric tyre code such as ``175/70R13``, ``P235/50 R17 95V``.

    Args:
        code: the sidewall marking.

    Returns:
        The tyre.

    Raises:
        InputError: the code does not parse, or its size is not a road tyre's.
    """
    m = _CODE.match(str(code))
    if m is None:
        raise InputError(
            f"tyre code {excerpt(str(code))} does not parse: give the ISO metric size as "
            "WIDTH/ASPECT R RIM, e.g. 175/70R13"
        )
    width, aspect, rim = float(m.group(1)), float(m.group(2)), float(m.group(3))
    if not (100 <= width <= 400 and 20 <= aspect <= 100 and 10 <= rim <= 24):
        raise InputError(
            f"tyre code {excerpt(str(code))}: {width:g} mm / {aspect:g} % / {rim:g} in is not "
            "a road tyre's size (width 100-400 mm, aspect 20-100 %, rim 10-24 in)"
        )
    return Tyre(str(code).strip(), width, aspect, rim)


def speed_range_mps(wheel_hz: float, circumference_m: tuple[float, float]) -> tuple[float, float]:
    """The road speed a wheel rate implies over a range of rolling circumferences, m/s.

    Args:
        wheel_hz: wheel revolutions per second, Hz.
        circumference_m: (smallest, largest) rolling circumference, m.
    """
    return (wheel_hz * circumference_m[0], wheel_hz * circumference_m[1])


#: UN ECE R39 on speedometers: the shown speed never reads low, and at most 10 % + 4 km/h
#: high: ``true <= shown <= 1.1 true + 4 km/h``.
R39_SCALE = 1.1
R39_OFFSET_MPS = 4.0 / 3.6


def true_speed_range_mps(shown_mps: float) -> tuple[float, float]:
    """The true speeds a speedometer reading allows under UN ECE R39, m/s.

    Args:
        shown_mps: the speed shown (or stated), m/s.
    """
    return (max(0.0, (shown_mps - R39_OFFSET_MPS) / R39_SCALE), shown_mps)


#: A GPS receiver's speed over ground is a true speed, held to this share or this many
#: m/s, whichever is more (L: consumer receivers at a steady speed, Doppler-derived).
GPS_SHARE = 0.02
GPS_FLOOR_MPS = 0.3


def stated_true_range_mps(speed_mps: float, is_true: bool = False) -> tuple[float, float]:
    """The true speeds a stated speed allows, m/s: a speedometer's under UN ECE R39, or a
    true (GPS) speed's within ``GPS_SHARE`` or ``GPS_FLOOR_MPS``.

    Args:
        speed_mps: the stated speed, m/s.
        is_true: the speed is a true one (GPS), not a speedometer's.
    """
    if not is_true:
        return true_speed_range_mps(speed_mps)
    tol = max(GPS_SHARE * speed_mps, GPS_FLOOR_MPS)
    return (max(0.0, speed_mps - tol), speed_mps + tol)
