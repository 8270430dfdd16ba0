"""Scenario files (TOML, schema in docs/design.md) -> validated :class:`Scenario`.

This is the only place where dB values become linear: everything downstream works in watts,
linear gains and metres. Local coordinates: x = east, y = north [m], origin at ``[origin]``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import sys
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from ..errors import ScenarioError
from . import channel, vehicle

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

#: Margin [m] around users, targets, start and end when ``[search]`` is absent.
DEFAULT_SEARCH_MARGIN_M = 100.0
DEFAULT_SEARCH_STEP_M = 20.0


Pair = Annotated[list[float], Field(min_length=2, max_length=2)]
IntPair = Annotated[list[int], Field(min_length=2, max_length=2)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class _Range(_Strict):
    x: Pair
    y: Pair

    @model_validator(mode="after")
    def _ordered(self) -> "_Range":
        for name in ("x", "y"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi)) or hi < lo:
                raise ValueError(f"{name} must be [min, max] with min <= max")
        return self


class _Origin(_Strict):
    lat_deg: float = Field(ge=-90.0, le=90.0)
    lon_deg: float = Field(ge=-180.0, le=180.0)
    alt_amsl_m: float = 0.0


class _Radio(_Strict):
    antennas: int = Field(ge=1)
    spacing_wavelengths: float = Field(gt=0.0)
    max_power_w: float = Field(gt=0.0)
    ref_gain_db: float
    noise_dbm: float
    gamma_db: float


class _Uav(_Strict):
    altitude_m: float = Field(gt=0.0)
    max_speed_mps: float = Field(gt=0.0)
    start_m: Pair
    end_m: Pair
    duration_s: float = Field(gt=0.0)
    slots: int = Field(ge=1)
    #: Optional acceleration limit [m/s^2]; absent = the paper's kinematic model (speed only).
    max_accel_mps2: float | None = Field(default=None, gt=0.0, allow_inf_nan=False)


class _User(_Strict):
    position_m: Pair
    weight: float = Field(default=1.0, ge=0.0)


class _Sensing(_Strict):
    area_m: _Range | None = None
    grid: IntPair | None = None
    points_m: list[Pair] | None = None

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
        return self


class _Search(_Strict):
    area_m: _Range
    step_m: float = Field(default=DEFAULT_SEARCH_STEP_M, gt=0.0)


class _ScenarioFile(_Strict):
    name: str = Field(min_length=1)
    origin: _Origin
    radio: _Radio
    uav: _Uav
    users: list[_User] = Field(min_length=1)
    sensing: _Sensing
    search: _Search | None = None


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
        acceleration with rest at both ends when ``max_accel_mps2`` is set)."""
        return vehicle.limits(self.max_speed_mps, self.slot_s, self.max_accel_mps2)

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
        return dataclasses.replace(self, source=source, **changes)

    def to_dict(self) -> dict:
        """The scenario as the TOML tables it came from (dB values as in the file)."""
        return to_jsonable(self.source)


def _axis(bounds: np.ndarray, step: float) -> np.ndarray:
    lo, hi = float(bounds[0]), float(bounds[1])
    n = int(math.floor((hi - lo) / step + 1e-9)) + 1
    return lo + step * np.arange(n)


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


def db_to_linear(db: float) -> float:
    """10^(dB/10); ``-inf`` -> 0."""
    return 0.0 if db == -math.inf else 10.0 ** (db / 10.0)


def dbm_to_watt(dbm: float) -> float:
    """dBm -> W."""
    return db_to_linear(dbm) * 1e-3


def _field_name(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "<file>"


_MESSAGES = {
    "greater_than_equal": "must be >= {ge}",
    "greater_than": "must be > {gt}",
    "less_than_equal": "must be <= {le}",
    "less_than": "must be < {lt}",
    "extra_forbidden": "unknown key (check the spelling against docs/design.md)",
    "missing": "required field is missing",
    "int_type": "must be an integer",
    "float_type": "must be a number",
    "finite_number": "must be a finite number",
    "string_type": "must be a string",
    "too_short": "must have at least {min_length} entries",
    "list_type": "must be a list",
    "model_type": "must be a table",
    "model_attributes_type": "must be a table",
    "dict_type": "must be a table",
}


def _format_errors(err: ValidationError) -> str:
    lines = []
    for e in err.errors():
        loc = tuple(p for p in e["loc"] if not (isinstance(p, str) and p.startswith(("function-", "tagged-"))))
        template = _MESSAGES.get(e["type"])
        ctx = e.get("ctx") or {}
        if template is not None:
            try:
                msg = template.format(**ctx)
            except (KeyError, IndexError):
                msg = template
        else:
            msg = e["msg"].removeprefix("Value error, ")
        if e["type"] in ("too_long", "too_short") and (ctx.get("max_length") == 2 or ctx.get("min_length") == 2):
            msg = "must be a pair [a, b]"
        lines.append(f"{_field_name(loc)}: {msg}")
    return "; ".join(lines)


def parse_scenario(data: dict, *, where: str = "scenario") -> Scenario:
    """Validate a scenario given as parsed TOML tables.

    Raises
    ------
    ScenarioError
        naming the offending field, e.g. ``radio.antennas: must be >= 1``.
    """
    try:
        f = _ScenarioFile.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(f"{where}: {_format_errors(err)}") from None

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

    for arr, label in ((users, "users"), (targets, "sensing"), (start, "uav.start_m"), (end, "uav.end_m")):
        if not np.all(np.isfinite(arr)):
            raise ScenarioError(f"{where}: {label}: coordinates must be finite numbers")

    area = None if s.area_m is None else ((float(s.area_m.x[0]), float(s.area_m.x[1])),
                                          (float(s.area_m.y[0]), float(s.area_m.y[1])))
    r = f.radio
    return Scenario(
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


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file.

    Raises
    ------
    ScenarioError
        file missing, not TOML, or a field invalid (the message names it).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot read scenario file ({exc.strerror or exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{p}: not valid TOML: {exc}") from None
    return parse_scenario(data, where=str(p))
