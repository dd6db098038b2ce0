"""The schema of ``results.json``: typed rows, written and read through one definition.

``reproduce`` builds these dataclasses and writes them with :meth:`Results.save`; the
report and the benchmarks read them back with :meth:`Results.load`, which refuses a file
whose rows lack a field or carry a field of the wrong kind (one line naming the file and
the field). The JSON keys are the field names, so a results.json stays readable by
anything that reads plain JSON.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from brakedist.errors import InputError, excerpt
from brakedist.io import write_json

SCHEMA = "brakedist-results-1"

_KINDS = {int: (int,), float: (int, float), str: (str,), bool: (bool,), dict: (dict,)}


def plain(obj: Any) -> Any:
    """``obj`` as JSON would give it back: numpy scalars as numbers, tuples as lists."""

    def default(o: Any) -> Any:
        return o.tolist() if hasattr(o, "tolist") else str(o)

    return json.loads(json.dumps(obj, default=default))


def _check(value: Any, hint: Any, where: str) -> Any:
    """``value`` read as ``hint`` (dataclasses, lists, dicts, optionals, scalars)."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _check(value, inner, where)
    if dataclasses.is_dataclass(hint):
        return _from_dict(hint, value, where)
    if origin is list:
        if not isinstance(value, list):
            raise InputError(f"{where}: expected a list, got {type(value).__name__}")
        (inner,) = typing.get_args(hint) or (Any,)
        return [_check(v, inner, f"{where}[{i}]") for i, v in enumerate(value)]
    if origin is dict or hint is dict:
        if not isinstance(value, dict):
            raise InputError(f"{where}: expected an object, got {type(value).__name__}")
        return value
    if hint is Any:
        return value
    ok = _KINDS.get(hint)
    if ok and (not isinstance(value, ok) or (hint is not bool and isinstance(value, bool))):
        raise InputError(f"{where}: expected {hint.__name__}, got {excerpt(repr(value), 40)}")
    return float(value) if hint is float else value


def _from_dict(cls: type, d: Any, where: str) -> Any:
    if not isinstance(d, dict):
        raise InputError(f"{where}: expected an object, got {type(d).__name__}")
    hints = typing.get_type_hints(cls)
    kw = {}
    for f in dataclasses.fields(cls):
        if f.name in d:
            kw[f.name] = _check(d[f.name], hints[f.name], f"{where}.{f.name}")
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise InputError(f"{where}: no field {f.name!r}")
    return cls(**kw)


def from_plain(cls: type, d: Any, where: str) -> Any:
    """A dataclass of this schema (or one built of its parts) from its JSON form, every
    field checked (InputError naming the field)."""
    return _from_dict(cls, d, where)


@dataclass
class ModelRow:
    """One model (or reference) on one protocol: fold mean and spread of its test errors."""

    model: str
    kind: str  # reference | baseline | paper | ours | peer | fusion (a speed channel as input)
    protocol: str  # paper | session
    note: str
    n_folds: int
    mae_ft_mean: float
    mae_ft_std: float
    rmse_ft_mean: float
    rmse_ft_std: float
    p95_abs_err_ft_mean: float
    p95_abs_err_ft_std: float
    session_mae_ft_mean: float
    session_mae_ft_std: float
    by_surface: dict[str, float] = field(default_factory=dict)
    by_speed_mph: dict[str, float] = field(default_factory=dict)
    folds: list[dict[str, Any]] = field(default_factory=list)
    paper_ft: float | None = None
    paper_note: str | None = None
    seconds: float | None = None
    macs_per_window: Any = None  # an int, or ordertrack's breakdown (a dict)
    speed_rmse_mph: float | None = None


@dataclass
class FreshRow:
    """One model on the fresh sessions: MAE and its ratio to the oracle, with intervals."""

    model: str
    kind: str
    mae_ft: float
    mae_ci: list[float]
    ratio_to_oracle: float | None = None
    ratio_ci: list[float] | None = None
    macs_per_window: int | None = None
    n_fold_models: int | None = None
    speed_rmse_mph: float | None = None
    speed_scale_error_pct: float | None = None
    speed_rmse_rescaled_mph: float | None = None
    speed_scale_se_pct: float | None = None
    vehicle_ood_share: float | None = None  # ordertrack: the vehicle check's mean share
    vehicle_refits: int | None = None  # ... and the fold trackers it judged out of fit


@dataclass
class Fresh:
    """The fresh-sessions evaluation: what was scored and its rows."""

    data: str
    seed: int
    car_seed: int
    n_sessions: int
    n_windows: int
    length: int
    folds: list[int]
    note: str
    rows: list[FreshRow]


@dataclass
class RobustResult:
    """One robustness row: the order tracker under changed physics beside its references."""

    name: str
    note: str
    test_only: bool
    n_train_sessions: int
    n_test_sessions: int
    mae_ft: dict[str, float]
    ratio_to_oracle: float | None = None  # None: the quarter-second tracker was not fitted
    ratio_to_nominal: float | None = None
    surface_accuracy: float | None = None
    fallback_fraction: float | None = None
    speed_rmse_mph: float | None = None
    ood_fraction: float | None = None
    vehicle_check: dict | None = None
    not_fitted: str | None = None  # why the quarter-second tracker could not be fitted
    context: dict | None = None  # ordertrack+context's figures (or its ``not_fitted``)


@dataclass
class IntervalRow:
    """One model, surface and level: calibrated out of fold, measured on fresh sessions.

    Coverages are shares (0-1), each fresh session weighted once; None where the level is
    withheld (too few calibration sessions) or not measured (CV+ needs every fold model).
    """

    model: str
    kind: str
    surface: str
    level: str  # "80" | "90" | "95"
    n_calibration_sessions: int
    n_fresh_sessions: int
    n_fold_models: int
    half_width_ft: float | None = None
    expected_coverage: float | None = None
    expected_sd: float | None = None
    coverage: float | None = None
    coverage_min: float | None = None
    coverage_max: float | None = None
    upper_coverage: float | None = None
    mean_width_ft: float | None = None
    cvplus_coverage: float | None = None
    cvplus_upper_coverage: float | None = None
    cvplus_mean_width_ft: float | None = None


@dataclass
class Intervals:
    """The intervals stage (``experiments.fresh_intervals``): its rows and the figure's file."""

    note: str
    levels: list[str]
    folds: list[int]
    n_fresh_sessions: int
    figure_model: str
    csv: str  # relative to the reproduction folder
    rows: list[IntervalRow]


@dataclass
class Results:
    """Everything a reproduction measured (``RUN/results.json``)."""

    profile: str
    profile_note: str
    data: str
    dataset: dict[str, Any]
    seed: int
    config: dict[str, Any]
    versions: dict[str, str]
    timings: dict[str, float]
    paper: dict[str, Any]
    leak: str
    sweep: dict[str, Any]
    rows: list[ModelRow]
    fresh: Fresh | None = None
    robustness: list[RobustResult] = field(default_factory=list)
    intervals: Intervals | None = None
    headline: dict[str, Any] = field(default_factory=dict)
    schema: str = SCHEMA

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready data (the file's form)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Any, where: str = "results.json") -> Results:
        """Read the file's form back, checking every field (InputError naming the field)."""
        res = _from_dict(cls, d, where)
        if res.schema != SCHEMA:
            raise InputError(f"{where}: schema {res.schema!r}, expected {SCHEMA!r}")
        return res

    def save(self, path: str | Path) -> None:
        """Write the results atomically."""
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | Path) -> Results:
        """Read and check ``results.json``.

        Raises:
            InputError: unreadable, not JSON, or a field missing or of the wrong kind.
        """
        path = Path(path)
        try:
            raw = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise InputError(f"unreadable results.json ({excerpt(str(err), 120)})", path) from None
        try:
            return cls.from_dict(raw, "results.json")
        except InputError as err:
            raise InputError(str(err), path) from None
