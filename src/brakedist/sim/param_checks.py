"""What a simulator parameter may be: its type, range and size, from one table.

A ``--params`` TOML file (or a data set's ``simulation.json``) overrides the fields of the
frozen dataclasses of :mod:`brakedist.sim.params`. Every value is checked here before it is
used, so an impossible car is one line (exit 2) and a huge one is refused before any memory
is spent on it. The checks read the dataclass fields generically:

- the **type** comes from the field's annotation: a float takes any finite real number (not a
  boolean), an int an integer, a ``tuple[float, ...]`` a list of them, a nested dataclass
  (``Mode``) a table of its own fields;
- the **range** comes from :data:`FIELD_RULES` where a field is named there, else from its
  SI suffix (:data:`SUFFIX_RULES`: masses, stiffnesses and radii positive, lengths and times
  not negative, each below a bound far above any car's), else :data:`DEFAULT_RULE`;
- the **size** of a tuple is capped (:data:`MAX_ITEMS`, or the field's rule), and a pair of
  floats is a ``(low, high)`` range whose low may not exceed its high.

A new field of a parameter class is checked by these rules without a change here; a table
row is needed only where its range is narrower than its suffix's.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass
from typing import Any

from brakedist.errors import InputError


@dataclass(frozen=True)
class Rule:
    """The values a number may take: ``lo <= x <= hi`` (``lo < x`` where ``open_lo``), or
    exactly 0 where ``zero_off`` (0 switches the mechanism off); tuples up to ``max_items``
    entries (at least ``min_items``)."""

    lo: float
    hi: float
    open_lo: bool = False
    zero_off: bool = False
    max_items: int | None = None
    min_items: int = 0

    def admits(self, x: float) -> bool:
        """Whether the (finite) number ``x`` is in range."""
        if self.zero_off and x == 0:
            return True
        above = x > self.lo if self.open_lo else x >= self.lo
        return above and x <= self.hi

    def text(self) -> str:
        """The range in words, for the error line."""
        lo = f"> {self.lo:g}" if self.open_lo else f">= {self.lo:g}"
        zero = "0 (off) or " if self.zero_off else ""
        return f"{zero}{lo} and <= {self.hi:g}"


#: Tuples hold at most this many entries unless their rule says otherwise.
MAX_ITEMS = 16
#: Fields whose range is narrower than their suffix's (L: each bound a wide margin around
#: any passenger car, tight enough that no value makes the simulator's arrays huge).
FIELD_RULES: dict[str, Rule] = {
    # Friction utilisation: the simulator clips every stop to brakes.MU_RANGE (0.3-1.2), so
    # a mean outside it would be silently replaced.
    "mu_mean": Rule(0.3, 1.2),
    "mu_sigma": Rule(0.0, 0.5),
    "rolling_radius_m": Rule(0.1, 1.0),
    # A tread of 10-300 pitches (passenger tyres 60-75); memory grows with the count.
    "pitches": Rule(10, 300),
    "pitch_ratios": Rule(0.1, 10.0, open_lo=True, max_items=16, min_items=1),
    "rfv_harmonics_n": Rule(0.0, 1e4, max_items=64),
    "modes": Rule(0.0, 0.0, max_items=32, min_items=1),
    "zeta": Rule(0.0, 10.0, open_lo=True),
    "pitch_zeta": Rule(0.0, 10.0, open_lo=True),
    "axes": Rule(-100.0, 100.0),
    "order2_axes": Rule(-100.0, 100.0),
    # Spacings set how many joints, tines and grooves a road holds: 0 (none) or a floor.
    "joint_spacing_m": Rule(0.5, 100.0, zero_off=True),
    "tining_spacing_m": Rule(1e-3, 1.0, zero_off=True),
    "macro_min_m": Rule(1e-4, 1.0, open_lo=True),
    "macro_max_m": Rule(1e-4, 10.0, open_lo=True),
    "pitch_pulse_m": Rule(1e-4, 1.0, open_lo=True),
    "contact_length_m": Rule(1e-3, 1.0, open_lo=True),
    "tread_block_m": Rule(1e-4, 1.0, open_lo=True),
    "wheelbase_m": Rule(0.5, 20.0),
    "track_m": Rule(0.5, 5.0),
    "gear_ratios": Rule(0.1, 20.0, open_lo=True, min_items=1, max_items=12),
    "final_drive": Rule(0.5, 20.0),
    "upshift_mph": Rule(0.0, 200.0, max_items=11),
    "idle_rpm": Rule(100.0, 5000.0),
    "bits": Rule(2, 32),
    "antialias_fraction": Rule(0.05, 0.5, open_lo=True),
    "antialias_order": Rule(1, 16),
    "full_scale_g": Rule(0.0, 1e6, open_lo=True),
    "message_period_s": Rule(1e-4, 10.0),
    "abs_hz": Rule(0.0, 1e3, open_lo=True),
    "abs_depth": Rule(0.0, 1.0),
    "converter_slip": Rule(0.0, 0.5),
    "tread_wear_m": Rule(0.0, 0.02),
}
#: Ranges by SI suffix, the longest suffix first (a field named in FIELD_RULES wins).
SUFFIX_RULES: tuple[tuple[str, Rule], ...] = (
    ("_n_s_m", Rule(0.0, 1e7)),  # damping
    ("_n_m", Rule(0.0, 1e10, open_lo=True)),  # stiffness
    ("_kg", Rule(0.0, 1e5, open_lo=True)),  # mass
    ("_m3", Rule(0.0, 1e-2)),  # road PSD level
    ("_hz", Rule(0.0, 1e5)),
    ("_mps", Rule(0.0, 100.0)),
    ("_ft", Rule(0.0, 100.0)),
    ("_rad_s2_m", Rule(0.0, 1.0)),
    ("_m", Rule(0.0, 100.0)),  # lengths, depths, rms heights
    ("_s", Rule(0.0, 60.0)),  # times
    ("_g", Rule(0.0, 1e3)),
    ("_n", Rule(0.0, 1e5)),  # forces
)
#: Everything else (gains, ratios, exponents, coherences): finite and of sane size.
DEFAULT_RULE = Rule(-1e3, 1e3)


def rule_for(name: str) -> Rule:
    """The rule of a field, by name, then by SI suffix, else the default.

    Args:
        name: the field's name.
    """
    if name in FIELD_RULES:
        return FIELD_RULES[name]
    for suffix, rule in SUFFIX_RULES:
        if name.endswith(suffix):
            return rule
    return DEFAULT_RULE


class _Bad(ValueError):
    """A value that breaks its rule (the message names the field's place)."""


def check_field(cls: type, name: str, value: Any) -> Any:
    """The TOML value of field ``name`` of dataclass ``cls``, checked and converted.

    Args:
        cls: the parameter class (``TireParams``, ``SurfaceParams``, ...).
        name: one of its fields.
        value: what the file gives.

    Returns:
        The value as the dataclass holds it (floats, ints, tuples, dataclasses).

    Raises:
        ValueError: the value's type, range or size, in words (the caller names the file).
    """
    hint = typing.get_type_hints(cls)[name]
    return _convert(hint, value, name, rule_for(name))


def _convert(hint: Any, value: Any, name: str, rule: Rule) -> Any:
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        return _record(hint, value, name)
    if origin is tuple:
        return _tuple(typing.get_args(hint), value, name, rule)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return _convert(args[0], value, name, rule)
    if hint is bool:
        if not isinstance(value, bool):
            raise _Bad(f"{name} must be true or false, got {_shown(value)}")
        return value
    return _number(hint, value, name, rule)


def _number(hint: Any, value: Any, name: str, rule: Rule) -> float | int:
    want_int = hint is int
    if isinstance(value, bool) or not isinstance(value, int | float):
        kind = "an integer" if want_int else "a number"
        raise _Bad(f"{name} must be {kind}, got {_shown(value)}")
    if want_int and not isinstance(value, int):
        raise _Bad(f"{name} must be an integer, got {_shown(value)}")
    if not math.isfinite(value) or not rule.admits(value):
        raise _Bad(f"{name} = {_shown(value)} is out of range: it must be {rule.text()}")
    return int(value) if want_int else float(value)


def _tuple(args: tuple, value: Any, name: str, rule: Rule) -> tuple:
    if not isinstance(value, list | tuple):
        raise _Bad(f"{name} must be a list, got {_shown(value)}")
    cap = MAX_ITEMS if rule.max_items is None else rule.max_items
    variadic = len(args) == 2 and args[1] is Ellipsis
    if variadic and not rule.min_items <= len(value) <= cap:
        raise _Bad(f"{name} must hold {rule.min_items}-{cap} entries, got {len(value)}")
    if not variadic and len(value) != len(args):
        raise _Bad(f"{name} must hold {len(args)} entries, got {len(value)}")
    hints = [args[0]] * len(value) if variadic else list(args)
    out = tuple(
        _convert(h, v, f"{name}[{i}]", rule)
        for i, (h, v) in enumerate(zip(hints, value, strict=True))
    )
    if (
        not variadic
        and len(out) == 2
        and all(isinstance(v, float) for v in out)
        and out[0] > out[1]
    ):
        raise _Bad(f"{name} is a (low, high) range: {out[0]:g} is above {out[1]:g}")
    return out


def _record(cls: type, value: Any, name: str) -> Any:
    """A nested dataclass (a ``Mode``) from a table holding every one of its fields."""
    if not isinstance(value, dict):
        raise _Bad(f"{name} must be a table, got {_shown(value)}")
    names = [f.name for f in dataclasses.fields(cls)]
    if set(value) != set(names):
        raise _Bad(f"{name} must have exactly the fields {', '.join(names)}")
    kw = {
        k: _convert(typing.get_type_hints(cls)[k], value[k], f"{name}.{k}", rule_for(k))
        for k in names
    }
    return cls(**kw)


def _shown(value: Any) -> str:
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return f"a list of {len(value)}"
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def checked(cls: type, name: str, value: Any, where: str, source: str) -> Any:
    """:func:`check_field`, its error as one :class:`InputError` line naming the table.

    Args:
        cls: the parameter class.
        name: the field.
        value: the file's value.
        where: the table (``tire``, ``road.asphalt``).
        source: the file.
    """
    try:
        return check_field(cls, name, value)
    except _Bad as err:
        raise InputError(f"[{where}] {err}", file=source) from None


def check_params(params: Any, source: str) -> None:
    """Checks across fields, once every table is read: a band's shortest wavelength below
    its longest, upshift speeds in the order of the gears, the cabin family's ranges.

    Args:
        params: the ``SimParams``.
        source: the file (named in errors).

    Raises:
        InputError: the first field pair that contradicts itself.
    """
    for surf, p in params.road.items():
        if not p.macro_min_m < p.macro_max_m:
            raise InputError(
                f"[road.{surf}] macro_min_m {p.macro_min_m:g} must be below macro_max_m "
                f"{p.macro_max_m:g}",
                file=source,
            )
    for name in ("tread_factor", "low_order_factor", "imbalance_kg_m"):
        lo, hi = getattr(params.cabin, name)
        if not (0 <= lo <= hi and (lo > 0 or hi == 0)):
            raise InputError(
                f"[cabin] {name} = [{lo:g}, {hi:g}] is not a log-uniform range: it needs "
                "0 < low <= high (or both 0)",
                file=source,
            )
    pt = params.powertrain
    if len(pt.upshift_mph) != len(pt.gear_ratios) - 1:
        raise InputError(
            f"[powertrain] upshift_mph needs {len(pt.gear_ratios) - 1} (low, high) pairs, one "
            f"per shift of {len(pt.gear_ratios)} gears; got {len(pt.upshift_mph)}",
            file=source,
        )
