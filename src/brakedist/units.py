"""Units: the one owner of the conversion constants g, ft and mph.

Every module converts through these names, never through its own literal: the simulator
(SI inside, g and ft at its edge), the data readers (m/s2 recordings to g), the models
with a physics head (m/s and m/s^2 to ft) and the report (mph to m/s). Convert by
multiplying or dividing: ``mph * MPH`` is m/s, ``metres / FT`` is ft, ``mps2 / G`` is g.
"""

from __future__ import annotations

#: Standard gravity (ISO 80000-3; CGPM 1901), m/s^2 per g. The accelerometer data are in g.
G = 9.80665
#: The international foot, m (exact). Labels are braking distances in ft.
FT = 0.3048
#: One mile per hour, m/s (exact: 1609.344 m / 3600 s). Nominal speeds are in mph.
MPH = 0.44704
