"""Units: the one owner of the conversion constants (g, ft, mph) and their helpers.

Every module converts through these names, never through its own literal: the simulator
(SI inside, g and ft at its edge), the data readers (m/s2 recordings to g), the models
with a physics head (m/s and m/s^2 to ft) and the report (mph to m/s).
"""

from __future__ import annotations

#: Standard gravity (ISO 80000-3; CGPM 1901), m/s^2 per g. The accelerometer data are in g.
G = 9.80665
#: The international foot, m (exact). Labels are braking distances in ft.
FT = 0.3048
#: One mile per hour, m/s (exact: 1609.344 m / 3600 s). Nominal speeds are in mph.
MPH = 0.44704


def mph_to_mps(mph: float) -> float:
    """Miles per hour to metres per second.

    Args:
        mph: speed, mph.

    Returns:
        The speed, m/s.
    """
    return mph * MPH


def mps_to_mph(mps: float) -> float:
    """Metres per second to miles per hour.

    Args:
        mps: speed, m/s.

    Returns:
        The speed, mph.
    """
    return mps / MPH


def m_to_ft(m: float) -> float:
    """Metres to feet.

    Args:
        m: length, m.

    Returns:
        The length, ft.
    """
    return m / FT


def ft_to_m(ft: float) -> float:
    """Feet to metres.

    Args:
        ft: length, ft.

    Returns:
        The length, m.
    """
    return ft * FT
