"""Scenario files (TOML, schema in docs/design.md) -> validated :class:`Scenario`.

This is the only place where dB values become linear: everything downstream works in watts,
linear gains and metres. Local coordinates: x = east, y = north [m], origin at ``[origin]``.

Every value is checked where it enters: finite, in a physical range, and every size that sets
memory or run time is bounded by one of the ``MAX_*`` constants below (README "Scenario"), so a
file either loads in well under a second or is refused with one line naming the field.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import sys
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from ..errors import ScenarioError
from . import channel, vehicle

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

#: Margin [m] around users, targets, start and end when ``[search]`` is absent.
DEFAULT_SEARCH_MARGIN_M = 100.0
DEFAULT_SEARCH_STEP_M = 20.0

# --- Limits. Generous for the paper's setting (M = 12, K = 8, J = 18, N = 25, a 1 km square at
# 20 m = 2601 search points), small enough that no file can exhaust memory or run for hours.
#: Scenario file size [bytes]; the paper's scenario is 2 kB, 10^4 explicit sensing points about
#: 300 kB; tomllib parses 512 KiB in about 0.5 s on a loaded core.
MAX_SCENARIO_BYTES = 1 << 19
#: Characters of ``name`` (it names the default output folder).
MAX_NAME_CHARS = 100
#: M. The per-location cone programs grow as M^2 per beam; the large-array method (issue 17) is
#: measured and tested up to 64.
MAX_ANTENNAS = 64
#: K.
MAX_USERS = 100
#: J, from ``sensing.grid`` (nx * ny) or ``sensing.points_m``.
MAX_SENSING_POINTS = 10_000
#: N.
MAX_SLOTS = 1000
#: T [s] (an hour: longer than a multirotor's endurance).
MAX_DURATION_S = 3600.0
#: Shortest slot T / N [s]: a waypoint mission cannot follow faster set-points.
MIN_SLOT_S = 0.1
#: Smallest search.step_m [m]: a MAVLink position's resolution (1e-7 deg, about 1.1 cm); the P1
#: compass search halves its spacing down to the step and keys points to 1e-6 m.
MIN_SEARCH_STEP_M = 0.01
#: Points of the search grid (``search.area_m`` / ``search.step_m``): one cone program each in
#: ``check`` and the Gamma_max map, e.g. the paper's 1 km square at a 4.5 m step.
MAX_SEARCH_POINTS = 50_000
#: Edges of the feasible-set graph (FP2): search points x neighbours within one flight step
#: V~max T / N (at least the grid diagonal); 16 bytes per edge and more in the graph search.
MAX_GRAPH_EDGES = 10_000_000
#: N x (K + J) x M: entries of the per-slot channel and steering arrays (complex, 16 bytes).
MAX_CHANNEL_ENTRIES = 10_000_000
#: |x|, |y| of every local position [m].
MAX_COORDINATE_M = 100_000.0
#: Physical ranges (inclusive).
ALTITUDE_RANGE_M = (1.0, 10_000.0)
SPEED_RANGE_MPS = (0.1, 100.0)
POWER_RANGE_W = (1e-6, 100.0)
SPACING_RANGE_WAVELENGTHS = (0.01, 10.0)
REF_GAIN_RANGE_DB = (-200.0, 0.0)
NOISE_RANGE_DBM = (-200.0, 30.0)
GAMMA_RANGE_DB = (-200.0, 100.0)         # or -inf: Gamma = 0, no sensing constraint
ALT_AMSL_RANGE_M = (-1000.0, 10_000.0)
MAX_WEIGHT = 1000.0

#: Which constant bounds which field (named in the error message).
_LIMIT_NAMES = {
    "radio.antennas": "MAX_ANTENNAS", "users": "MAX_USERS", "uav.slots": "MAX_SLOTS",
    "uav.duration_s": "MAX_DURATION_S", "sensing.points_m": "MAX_SENSING_POINTS",
    "name": "MAX_NAME_CHARS", "uav.altitude_m": "ALTITUDE_RANGE_M",
    "uav.max_speed_mps": "SPEED_RANGE_MPS", "radio.max_power_w": "POWER_RANGE_W",
    "radio.spacing_wavelengths": "SPACING_RANGE_WAVELENGTHS",
    "radio.ref_gain_db": "REF_GAIN_RANGE_DB", "radio.noise_dbm": "NOISE_RANGE_DBM",
    "origin.alt_amsl_m": "ALT_AMSL_RANGE_M", "search.step_m": "MIN_SEARCH_STEP_M",
}

Coordinate = Annotated[float, Field(ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M)]
Pair = Annotated[list[Coordinate], Field(min_length=2, max_length=2)]
IntPair = Annotated[list[int], Field(min_length=2, max_length=2)]


class _Strict(BaseModel):
    # allow_inf_nan=False: NaN and +-inf (TOML nan, inf, 1e400) are refused in every float.
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


class _Range(_Strict):
    x: Pair
    y: Pair

    @model_validator(mode="after")
    def _ordered(self) -> "_Range":
        for name in ("x", "y"):
            lo, hi = getattr(self, name)
            if hi < lo:
                raise ValueError(f"{name} must be [min, max] with min <= max")
        return self


class _Origin(_Strict):
    lat_deg: float = Field(ge=-90.0, le=90.0)
    lon_deg: float = Field(ge=-180.0, le=180.0)
    alt_amsl_m: float = Field(default=0.0, ge=ALT_AMSL_RANGE_M[0], le=ALT_AMSL_RANGE_M[1])


class _Radio(_Strict):
    antennas: int = Field(ge=1, le=MAX_ANTENNAS)
    spacing_wavelengths: float = Field(ge=SPACING_RANGE_WAVELENGTHS[0], le=SPACING_RANGE_WAVELENGTHS[1])
    max_power_w: float = Field(ge=POWER_RANGE_W[0], le=POWER_RANGE_W[1])
    ref_gain_db: float = Field(ge=REF_GAIN_RANGE_DB[0], le=REF_GAIN_RANGE_DB[1])
    noise_dbm: float = Field(ge=NOISE_RANGE_DBM[0], le=NOISE_RANGE_DBM[1])
    gamma_db: float = Field(allow_inf_nan=True)

    @field_validator("gamma_db")
    @classmethod
    def _gamma(cls, v: float) -> float:
        lo, hi = GAMMA_RANGE_DB
        if v == -math.inf:
            return v
        if not math.isfinite(v):
            raise ValueError("must be a finite number of dB, or -inf for Gamma = 0 (no sensing)")
        if not lo <= v <= hi:
            raise ValueError(f"must be in [{lo:g}, {hi:g}] dB (GAMMA_RANGE_DB), or -inf for Gamma = 0")
        return v


class _Uav(_Strict):
    altitude_m: float = Field(ge=ALTITUDE_RANGE_M[0], le=ALTITUDE_RANGE_M[1])
    max_speed_mps: float = Field(ge=SPEED_RANGE_MPS[0], le=SPEED_RANGE_MPS[1])
    start_m: Pair
    end_m: Pair
    duration_s: float = Field(gt=0.0, le=MAX_DURATION_S)
    slots: int = Field(ge=1, le=MAX_SLOTS)
    #: Optional acceleration limit [m/s^2]; absent = the paper's kinematic model (speed only).
    max_accel_mps2: float | None = Field(default=None, gt=0.0, allow_inf_nan=False)

    @model_validator(mode="after")
    def _slot_length(self) -> "_Uav":
        if self.duration_s / self.slots < MIN_SLOT_S:
            raise ValueError(f"duration_s / slots = {self.duration_s / self.slots:.3g} s is shorter than "
                             f"MIN_SLOT_S = {MIN_SLOT_S:g} s; use fewer slots or a longer duration")
        return self


class _User(_Strict):
    position_m: Pair
    weight: float = Field(default=1.0, ge=0.0, le=MAX_WEIGHT)


class _Sensing(_Strict):
    area_m: _Range | None = None
    grid: IntPair | None = None
    points_m: Annotated[list[Pair], Field(max_length=MAX_SENSING_POINTS)] | None = None

    @model_validator(mode="after")
    def _one_form(self) -> "_Sensing":
        if self.points_m is not None:
            if self.area_m is not None or self.grid is not None:
                raise ValueError("give either points_m or area_m + grid, not both")
            if not self.points_m:
                raise ValueError("points_m must list at least one point")
        else:
            if self.area_m is None or self.grid is None:
                raise ValueError("give area_m and grid (or points_m)")
            if min(self.grid) < 1:
                raise ValueError("grid must be >= 1 along x and y")
            if self.grid[0] * self.grid[1] > MAX_SENSING_POINTS:
                raise ValueError(f"grid {self.grid[0]} x {self.grid[1]} has more than "
                                 f"MAX_SENSING_POINTS = {MAX_SENSING_POINTS} points")
        return self


class _Search(_Strict):
    area_m: _Range
    step_m: float = Field(default=DEFAULT_SEARCH_STEP_M, ge=MIN_SEARCH_STEP_M)


class _ScenarioFile(_Strict):
    name: str = Field(min_length=1, max_length=MAX_NAME_CHARS)
    origin: _Origin
    radio: _Radio
    uav: _Uav
    users: list[_User] = Field(min_length=1, max_length=MAX_USERS)
    sensing: _Sensing
    search: _Search | None = None

    @field_validator("name")
    @classmethod
    def _printable(cls, v: str) -> str:
        if not v.isprintable():
            raise ValueError("must be printable text on one line (no control characters)")
        return v


@dataclasses.dataclass(frozen=True, eq=False)
class Scenario:
    """A validated scenario, linear units throughout.

    Attributes
    ----------
    users_m : (K, 2) float [m]      horizontal user positions u_k
    alpha : (K,) float              rate weights alpha_k
    targets_m : (J, 2) float [m]    sensing points m_j
    antennas : int                  M
    spacing_wavelengths : float     d / lambda
    max_power_w : float [W]         P_max
    ref_gain : float                beta (linear channel power gain at 1 m)
    noise_w : float [W]             sigma^2
    gamma : float                   Gamma (linear, 0 means no sensing constraint)
    altitude_m, max_speed_mps, duration_s : float
    start_m, end_m : (2,) float [m] q^I, q^F
    slots : int                     N
    search_x_m, search_y_m : (2,) float [m]   search box ([search] or the default box)
    search_step_m : float [m]
    origin : (lat_deg, lon_deg, alt_amsl_m)
    """

    name: str
    origin: tuple[float, float, float]
    antennas: int
    spacing_wavelengths: float
    max_power_w: float
    ref_gain: float
    noise_w: float
    gamma: float
    altitude_m: float
    max_speed_mps: float
    start_m: np.ndarray
    end_m: np.ndarray
    duration_s: float
    slots: int
    users_m: np.ndarray
    alpha: np.ndarray
    targets_m: np.ndarray
    search_x_m: np.ndarray
    search_y_m: np.ndarray
    search_step_m: float
    source: dict = dataclasses.field(repr=False)
    #: The [sensing] rectangle ((x0, x1), (y0, y1)) [m] when the points were given as an area.
    sensing_area_m: tuple | None = None
    #: True when the search box came from a [search] table (else it is the default box).
    search_given: bool = False
    #: [uav] max_accel_mps2 [m/s^2]: ||v[n+1] - v[n]|| <= A dt with rest at both ends
    #: (:mod:`dynamics`); None = the paper's kinematic model.
    max_accel_mps2: float | None = None

    @property
    def K(self) -> int:  # noqa: N802 - the paper's symbol
        return int(self.users_m.shape[0])

    @property
    def J(self) -> int:  # noqa: N802
        return int(self.targets_m.shape[0])

    @property
    def M(self) -> int:  # noqa: N802
        return self.antennas

    @property
    def slot_s(self) -> float:
        """Slot duration Delta_t = T / N [s]."""
        return self.duration_s / self.slots

    @property
    def max_step_m(self) -> float:
        """Largest displacement between consecutive slots, V_max = V~max * Delta_t [m] (eq. 13)."""
        return self.max_speed_mps * self.slot_s

    @functools.cached_property
    def channel(self) -> channel.LosUla:
        """The channel model of this scenario (:class:`channel.Channel`; LoS ULA, eqs 3-9)."""
        return channel.LosUla(users_m=self.users_m, targets_m=self.targets_m,
                              antennas=self.antennas, spacing_wavelengths=self.spacing_wavelengths,
                              altitude_m=self.altitude_m, ref_gain=self.ref_gain,
                              noise_w=self.noise_w)

    @functools.cached_property
    def vehicle_limits(self) -> tuple:
        """The UAV's limits on a trajectory (:mod:`vehicle`; the speed, eq. 13, and the
        acceleration with rest at both ends when ``max_accel_mps2`` is set) as the optimiser
        plans them: the acceleration at :attr:`plan_accel_mps2`."""
        return vehicle.limits(self.max_speed_mps, self.slot_s, self.plan_accel_mps2)

    @property
    def plan_accel_mps2(self) -> float | None:
        """The acceleration-norm limit the planners use [m/s^2]: below ``max_accel_mps2`` so that
        PX4, set to MPC_ACC_HOR = A / sqrt(2) per axis, flies the plan within A and on time
        (:func:`vehicle.plan_accel_mps2`); None = kinematic."""
        return vehicle.plan_accel_mps2(self.max_accel_mps2)

    @property
    def gamma_db(self) -> float:
        return 10.0 * math.log10(self.gamma) if self.gamma > 0 else -math.inf

    def search_grid(self, step_m: float | None = None) -> np.ndarray:
        """Grid of candidate UAV locations over the search box, (G, 2) float [m], row-major in y."""
        step = self.search_step_m if step_m is None else float(step_m)
        xs = _axis(self.search_x_m, step)
        ys = _axis(self.search_y_m, step)
        gx, gy = np.meshgrid(xs, ys)
        return np.column_stack([gx.ravel(), gy.ravel()])

    def replace(self, **changes: Any) -> "Scenario":
        """A copy with some fields changed, e.g. ``replace(gamma=0.0)`` for comm-only.

        ``gamma_db`` and ``antennas`` are accepted too (sweeps); the stored ``source`` is updated
        so that summary.json records the scenario that was actually solved.
        """
        source = {k: (dict(v) if isinstance(v, dict) else v) for k, v in self.source.items()}
        if "gamma_db" in changes:
            gdb = float(changes.pop("gamma_db"))
            changes["gamma"] = 0.0 if gdb == -math.inf else 10.0 ** (gdb / 10.0)
        if "gamma" in changes:
            g = float(changes["gamma"])
            source["radio"]["gamma_db"] = 10.0 * math.log10(g) if g > 0 else -math.inf
        if "antennas" in changes:
            source["radio"]["antennas"] = int(changes["antennas"])
        for key in ("slots", "duration_s", "max_speed_mps", "max_accel_mps2"):
            if key in changes:
                if changes[key] is None:
                    source["uav"].pop(key, None)
                else:
                    source["uav"][key] = changes[key]
        out = dataclasses.replace(self, source=source, **changes)
        _check_sizes(out, "scenario")
        return out

    def to_dict(self) -> dict:
        """The scenario as the TOML tables it came from (dB values as in the file)."""
        return to_jsonable(self.source)


def _axis_count(bounds: np.ndarray, step: float) -> float:
    """Grid points along one axis of the search box (a float: inf when step underflows)."""
    with np.errstate(over="ignore"):
        span = (float(bounds[1]) - float(bounds[0])) / step
    return math.floor(span + 1e-9) + 1.0 if math.isfinite(span) else math.inf


def _axis(bounds: np.ndarray, step: float) -> np.ndarray:
    lo = float(bounds[0])
    return lo + step * np.arange(int(_axis_count(bounds, step)))


def _check_sizes(sc: Scenario, where: str) -> None:
    """Refuse a scenario whose derived sizes exceed the MAX_* limits (also after ``replace``).

    Raises
    ------
    ScenarioError
        naming the fields that set the size and the limit.
    """
    if not 1 <= sc.antennas <= MAX_ANTENNAS:
        raise ScenarioError(f"{where}: radio.antennas: must be in [1, {MAX_ANTENNAS}] (MAX_ANTENNAS)")
    if not 1 <= sc.slots <= MAX_SLOTS:
        raise ScenarioError(f"{where}: uav.slots: must be in [1, {MAX_SLOTS}] (MAX_SLOTS)")
    if not sc.slot_s >= MIN_SLOT_S:
        raise ScenarioError(f"{where}: uav: duration_s / slots = {sc.slot_s:.3g} s is shorter than "
                            f"MIN_SLOT_S = {MIN_SLOT_S:g} s; use fewer slots or a longer duration")
    entries = sc.slots * (sc.K + sc.J) * sc.antennas
    if entries > MAX_CHANNEL_ENTRIES:
        raise ScenarioError(
            f"{where}: uav.slots x (users + sensing points) x radio.antennas = {sc.slots} x "
            f"({sc.K} + {sc.J}) x {sc.antennas} = {entries:.3g} exceeds MAX_CHANNEL_ENTRIES = "
            f"{MAX_CHANNEL_ENTRIES:.3g}; use fewer slots, sensing points or antennas")
    field = "search.step_m" if "search" in sc.source else "search"
    nx = _axis_count(sc.search_x_m, sc.search_step_m)
    ny = _axis_count(sc.search_y_m, sc.search_step_m)
    points = nx * ny
    if points > MAX_SEARCH_POINTS:
        box = (f"x=[{sc.search_x_m[0]:g}, {sc.search_x_m[1]:g}], "
               f"y=[{sc.search_y_m[0]:g}, {sc.search_y_m[1]:g}] m")
        fix = ("raise search.step_m or shrink search.area_m" if field == "search.step_m" else
               "add a [search] table with a smaller area_m or a larger step_m")
        raise ScenarioError(
            f"{where}: {field}: a {sc.search_step_m:g} m step over {box} gives {points:.3g} search "
            f"grid points, more than MAX_SEARCH_POINTS = {MAX_SEARCH_POINTS}; {fix}")
    # FP2 links grid points closer than one flight step (at least the grid diagonal).
    ratio = max(sc.max_step_m, sc.search_step_m * math.sqrt(2.0)) / sc.search_step_m
    neighbours = min(points, math.pi * (min(ratio, 1e9) + 1.0) ** 2)   # no float overflow
    edges = points * neighbours / 2.0
    if edges > MAX_GRAPH_EDGES:
        raise ScenarioError(
            f"{where}: {field}: a flight step V~max T/N = {sc.max_step_m:.4g} m links each of the "
            f"{points:.0f} search grid points ({sc.search_step_m:g} m apart) to about "
            f"{neighbours:.0f} others, {edges:.3g} graph edges in all, more than MAX_GRAPH_EDGES = "
            f"{MAX_GRAPH_EDGES:.3g}; raise search.step_m or uav.slots")


def to_jsonable(obj: Any) -> Any:
    """Plain JSON types for nested dicts/lists/tuples/numpy values; +-inf as strings."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        return x if math.isfinite(x) else ("-inf" if x < 0 else ("inf" if x > 0 else "nan"))
    return obj


def from_jsonable(tables: dict) -> dict:
    """Inverse of :func:`to_jsonable` for scenario tables: ``radio.gamma_db = "-inf"`` (Gamma = 0,
    the one non-finite value a valid scenario holds) back to the float ``-inf``."""
    radio = tables.get("radio")
    if isinstance(radio, dict) and radio.get("gamma_db") == "-inf":
        return {**tables, "radio": {**radio, "gamma_db": -math.inf}}
    return tables


def db_to_linear(db: float) -> float:
    """10^(dB/10); ``-inf`` -> 0."""
    return 0.0 if db == -math.inf else 10.0 ** (db / 10.0)


def dbm_to_watt(dbm: float) -> float:
    """dBm -> W."""
    return db_to_linear(dbm) * 1e-3


_PLAIN_KEY = re.compile(r"[A-Za-z0-9_-]{1,40}")
_MAX_SHOWN_ERRORS = 3


def _key_text(key: str) -> str:
    """A key as it appears in messages: plain keys as they are, others quoted and escaped
    (newlines, control characters), long ones cut, so a message stays one short line."""
    if _PLAIN_KEY.fullmatch(key):
        return key
    return repr(key if len(key) <= 40 else key[:40] + "...")


def _where_text(where: str) -> str:
    return where if where.isprintable() else repr(where)


def _field_name(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + _key_text(str(part))
    return out or "<file>"


_MESSAGES = {
    "greater_than_equal": "must be >= {ge}",
    "greater_than": "must be > {gt}",
    "less_than_equal": "must be <= {le}",
    "less_than": "must be < {lt}",
    "finite_number": "must be a finite number (not nan or inf)",
    "extra_forbidden": "unknown key (check the spelling against docs/design.md)",
    "missing": "required field is missing",
    "int_type": "must be an integer",
    "float_type": "must be a number",
    "string_type": "must be a string",
    "too_short": "must have at least {min_length} entries",
    "too_long": "must have at most {max_length} entries",
    "string_too_short": "must have at least {min_length} characters",
    "string_too_long": "must have at most {max_length} characters",
    "list_type": "must be a list",
    "model_type": "must be a table",
    "model_attributes_type": "must be a table",
    "dict_type": "must be a table",
}


def _limit_name(loc: tuple, kind: str) -> str | None:
    """The MAX_* / *_RANGE constant behind a range or length error at ``loc``, if any."""
    if kind not in ("less_than_equal", "greater_than_equal", "too_long", "string_too_long"):
        return None
    if loc and isinstance(loc[-1], int) and kind != "too_long":
        return "MAX_COORDINATE_M"
    plain = ".".join(str(p) for p in loc if not isinstance(p, int))
    if plain.endswith(".weight") and kind == "less_than_equal":
        return "MAX_WEIGHT"
    name = _LIMIT_NAMES.get(plain)
    if name is not None and name.startswith("MAX_") and kind == "greater_than_equal":
        return None          # "radio.antennas: must be >= 1": the lower bound is no MAX_* limit
    return name


def _format_errors(err: ValidationError) -> str:
    lines = []
    errors = err.errors()
    for e in errors[:_MAX_SHOWN_ERRORS]:
        loc = tuple(p for p in e["loc"] if not (isinstance(p, str) and p.startswith(("function-", "tagged-"))))
        template = _MESSAGES.get(e["type"])
        ctx = {k: (f"{v:g}" if isinstance(v, float) else v) for k, v in (e.get("ctx") or {}).items()}
        if template is not None:
            try:
                msg = template.format(**ctx)
            except (KeyError, IndexError):
                msg = template
        else:
            msg = e["msg"].removeprefix("Value error, ")
        if e["type"] in ("too_long", "too_short") and (ctx.get("max_length") == 2 or ctx.get("min_length") == 2):
            msg = "must be a pair [a, b]"
        limit = _limit_name(loc, e["type"])
        if limit is not None and msg != "must be a pair [a, b]":
            msg += f" ({limit})"
        lines.append(f"{_field_name(loc)}: {msg}")
    if len(errors) > _MAX_SHOWN_ERRORS:
        lines.append(f"and {len(errors) - _MAX_SHOWN_ERRORS} more")
    return "; ".join(lines)


def _precheck_sizes(data: Any) -> None:
    """Refuse over-long lists before validating their items, so 10^6 users fail at once."""
    if not isinstance(data, dict):
        return
    checks = (("users", data.get("users"), MAX_USERS, "MAX_USERS"),)
    sensing = data.get("sensing")
    if isinstance(sensing, dict):
        checks += (("sensing.points_m", sensing.get("points_m"), MAX_SENSING_POINTS,
                    "MAX_SENSING_POINTS"),)
    for field, value, limit, name in checks:
        if isinstance(value, list) and len(value) > limit:
            raise ValueError(f"{field}: {len(value)} entries, more than {name} = {limit}")


def parse_scenario(data: dict, *, where: str = "scenario") -> Scenario:
    """Validate a scenario given as parsed TOML tables.

    Raises
    ------
    ScenarioError
        naming the offending field, e.g. ``radio.antennas: must be >= 1``.
    """
    where = _where_text(where)
    try:
        _precheck_sizes(data)
        f = _ScenarioFile.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(f"{where}: {_format_errors(err)}") from None
    except ValueError as err:
        raise ScenarioError(f"{where}: {err}") from None

    s = f.sensing
    if s.points_m is not None:
        targets = np.asarray(s.points_m, dtype=float)
    else:
        xs = np.linspace(s.area_m.x[0], s.area_m.x[1], s.grid[0])
        ys = np.linspace(s.area_m.y[0], s.area_m.y[1], s.grid[1])
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        targets = np.column_stack([gx.ravel(), gy.ravel()])
    users = np.asarray([u.position_m for u in f.users], dtype=float)
    alpha = np.asarray([u.weight for u in f.users], dtype=float)
    if not np.any(alpha > 0):
        raise ScenarioError(f"{where}: users: at least one weight must be > 0")
    start = np.asarray(f.uav.start_m, dtype=float)
    end = np.asarray(f.uav.end_m, dtype=float)

    if f.search is not None:
        sx = np.asarray(f.search.area_m.x, dtype=float)
        sy = np.asarray(f.search.area_m.y, dtype=float)
        step = f.search.step_m
        for label, p in (("uav.start_m", start), ("uav.end_m", end)):
            if not (sx[0] <= p[0] <= sx[1] and sy[0] <= p[1] <= sy[1]):
                raise ScenarioError(
                    f"{where}: {label}: ({p[0]:g}, {p[1]:g}) lies outside search.area_m "
                    f"x=[{sx[0]:g}, {sx[1]:g}], y=[{sy[0]:g}, {sy[1]:g}]; enlarge the search area or move the point")
    else:
        pts = np.vstack([users, targets, start, end])
        m = DEFAULT_SEARCH_MARGIN_M
        sx = np.array([pts[:, 0].min() - m, pts[:, 0].max() + m])
        sy = np.array([pts[:, 1].min() - m, pts[:, 1].max() + m])
        step = DEFAULT_SEARCH_STEP_M

    area = None if s.area_m is None else ((float(s.area_m.x[0]), float(s.area_m.x[1])),
                                          (float(s.area_m.y[0]), float(s.area_m.y[1])))
    r = f.radio
    sc = Scenario(
        name=f.name,
        origin=(f.origin.lat_deg, f.origin.lon_deg, f.origin.alt_amsl_m),
        antennas=r.antennas,
        spacing_wavelengths=r.spacing_wavelengths,
        max_power_w=r.max_power_w,
        ref_gain=db_to_linear(r.ref_gain_db),
        noise_w=dbm_to_watt(r.noise_dbm),
        gamma=db_to_linear(r.gamma_db),
        altitude_m=f.uav.altitude_m,
        max_speed_mps=f.uav.max_speed_mps,
        start_m=start,
        end_m=end,
        duration_s=f.uav.duration_s,
        slots=f.uav.slots,
        max_accel_mps2=f.uav.max_accel_mps2,
        users_m=users,
        alpha=alpha,
        targets_m=targets,
        sensing_area_m=area,
        search_given=f.search is not None,
        search_x_m=sx,
        search_y_m=sy,
        search_step_m=float(step),
        source=f.model_dump(mode="python", exclude_none=True),
    )
    _check_sizes(sc, where)
    return sc


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file (UTF-8, at most MAX_SCENARIO_BYTES).

    Raises
    ------
    ScenarioError
        file missing, too large, not UTF-8, not TOML, or a field invalid (the message names it).
    """
    p = Path(path)
    where = _where_text(str(p))
    try:
        with open(p, "rb") as fh:
            raw = fh.read(MAX_SCENARIO_BYTES + 1)   # bounded: a device or huge file never hangs
    except OSError as exc:
        raise ScenarioError(f"{where}: cannot read scenario file ({exc.strerror or exc})") from None
    if len(raw) > MAX_SCENARIO_BYTES:
        raise ScenarioError(f"{where}: file is larger than MAX_SCENARIO_BYTES = {MAX_SCENARIO_BYTES} "
                            f"bytes; a scenario needs a few kB")
    try:
        text = raw.decode("utf-8-sig")              # a leading BOM (Windows editors) is dropped
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise ScenarioError(f"{where}: not UTF-8 text (byte 0x{raw[exc.start]:02x} on line {line}); "
                            f"save the file as UTF-8") from None
    try:
        data = tomllib.loads(text)
    except RecursionError:
        raise ScenarioError(f"{where}: not valid TOML: arrays or tables nested too deeply") from None
    except ValueError as exc:   # TOMLDecodeError, and int literals beyond Python's digit limit
        raise ScenarioError(f"{where}: not valid TOML: {_one_line(str(exc))}") from None
    return parse_scenario(data, where=str(p))


def _one_line(text: str, limit: int = 200) -> str:
    text = " ".join(text.split())
    return text if len(text) <= limit else text[:limit] + "..."
