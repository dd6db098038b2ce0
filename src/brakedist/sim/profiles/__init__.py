"""``--params`` profiles shipped with the package (``brakedist simulate --params FILE``).

Each ``NAME.toml`` here overrides some of :mod:`brakedist.sim.params`' defaults and says in its
comments where each value comes from:

``real_cabin``  the tyre tones' band strengths of two real in-cabin recordings
                (``docs/evidence.md``): a weaker tread comb, stronger low wheel orders
                (the cabin family off: one car, as recorded).
``bright``      the first default car, before the cabin family: the tyre's own tones in
                every car (so figures measured on it can be rerun).
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from brakedist.errors import InputError


def profile_path(name: str) -> Path:
    """The file of a shipped profile (InputError for an unknown one).

    Args:
        name: the profile's name, without ``.toml``.
    """
    path = Path(str(files(__name__).joinpath(f"{name}.toml")))
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in path.parent.glob("*.toml")))
        raise InputError(f"unknown simulator profile {name!r}; shipped: {known}")
    return path


def profile_text(name: str) -> str:
    """The TOML text of a shipped profile.

    Args:
        name: the profile's name, without ``.toml``.
    """
    return profile_path(name).read_text()
