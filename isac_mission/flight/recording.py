"""Rerun recordings of plans (``plan.rrd``) and flights (``flight.rrd``), and reading them back.

Writing
-------
Each recording is its own explicit :class:`rerun.RecordingStream` (application id
``isac-mission``, a fresh recording id) with a file sink; the global recording is never touched,
so several recordings can be written in one process. ``log_time`` is disabled: the only
timelines are ours.

:func:`record_plan` (timeline ``slot``, sequence 0..N-1; ``iteration`` for the solver)

==========================================  =============================================================
entity                                      content
==========================================  =============================================================
``world``                                   static ViewCoordinates RIGHT_HAND_Z_UP (x east, y north, z up, m)
``world/users``                             static Points3D at z = 0, labels ``user k``
``world/sensing_points``                    static Points3D at z = 0, labels ``m j``
``world/sensing_area``                      static LineStrips3D, the red rectangle (if the scenario has one)
``world/uav/trajectory``                    static LineStrips3D, planned path at altitude H
``world/uav/endpoints``                     static Points3D, start and end at H
``world/uav/planned``                       Points3D per slot (q[n], H)
``world/links``                             LineStrips3D per slot, UAV -> each user labelled with its rate
``world/beampattern``                       ground heat map: static Mesh3D geometry (grid at z = -0.5 m) +
                                            per-slot ``vertex_colors`` (viridis over [max - 40 dB, max]);
                                            per-slot AnyValues ``gain_db`` (float32, row-major (ny, nx),
                                            row i = ``grid_y_m[i]``) and static AnyValues ``grid_x_m``,
                                            ``grid_y_m``, ``color_range_db``
``rates/user_{k}``                          Scalars per slot [bps/Hz]
``rates/sum``                               Scalars per slot, sum_k alpha_k r_k [bps/Hz]
``beampattern/point_{j}/gain_db``           Scalars per slot, 10 log10 a^H G a
``beampattern/point_{j}/threshold_db``      Scalars per slot, 10 log10 Gamma d^2; **not logged** where the
                                            threshold is 0 (comm-only, Gamma = 0): no constraint, no series
``power/total_w``                           Scalars per slot, transmit power [W]
``solver/objective``                        Scalars on timeline ``iteration`` (history[i] at i = 0, 1, ...)
``scenario``                                static TextDocument: the TOML text if given, else JSON
``summary``                                 static TextDocument: JSON ``{"kind": "plan", design, mode, ...}``
==========================================  =============================================================

:class:`FlightRecorder` (timeline ``flight_time``, a duration = the telemetry ``time_s``):
static ``world/users``, ``world/sensing_points``, ``world/sensing_area``, ``world/uav/trajectory``,
``world/beampattern`` geometry; per telemetry sample ``world/uav/flown`` (Points3D),
``world/uav/trail`` (growing LineStrips3D), ``world/uav/vehicle`` (Transform3D with the attitude,
child ``body`` = static FLU axes arrows), ``world/uav/planned`` (the planned position at that time),
``mission/current_item``, ``mission/slot``, ``tracking/error_m``, ``telemetry/ground_speed_mps``,
``rates/user_{k}``, ``rates/sum``, ``beampattern/point_{j}/gain_db``, ``threshold_db``;
``world/beampattern`` colours + ``gain_db`` whenever the slot changes; ``mission/item_reached``
(Scalars, the seq) and ``mission/events`` (TextLog) from :meth:`FlightRecorder.log_item_reached`.

Flight evaluation: the *plan clock* starts at the mission start: the first sample within
``start_radius_m`` (horizontal) of q[0] and within ``max(2 m, 0.05 H)`` of the altitude H, unless
set with ``mission_start_s=``, by reaching mission item ``start_item_seq=`` (the waypoint at q[0],
reported through :meth:`FlightRecorder.log_item_reached`) or with
:meth:`FlightRecorder.mark_mission_start`; whichever comes first wins, except that with
``start_item_seq`` the proximity rule is off (the vehicle passes near q[0] while still climbing,
a fraction of a second before the autopilot reports the waypoint). The slot used at plan
time t is the slot whose planned instant n * slot_s is nearest, ``clip(floor(t / slot_s + 1/2), 0,
N - 1)`` (slot 0 before the start); its *planned* beams w[n], R_s[n] are evaluated with
:mod:`channel` at the flown horizontal position and the flown altitude (``rel_alt_m``, at least
1 m; ``use_flown_altitude=False`` uses H). The planned position at time t is q linearly
interpolated between the instants n * slot_s (q[0] before the start, q[N-1] after the end); the
tracking error is the horizontal distance to it.

Reading
-------
:func:`read_rrd` loads a file with rerun's own reader (``rerun.chunk.RrdReader``) into a
:class:`RecordingData` (entities, timelines, scalar series, any component); :func:`summarize`
and :func:`review_text` build the ``isac-mission review`` text from it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
import threading
import uuid
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ..model import channel
from ..analysis.plots import heatmap_grid, to_db
from ..solution import Solution

APPLICATION_ID = "isac-mission"
PLAN_TIMELINE = "slot"
FLIGHT_TIMELINE = "flight_time"
ITERATION_TIMELINE = "iteration"
#: z of the ground heat map mesh [m], slightly below the users / sensing points at z = 0.
HEATMAP_Z_M = -0.5
HEATMAP_RANGE_DB = 40.0
#: Length of the vehicle's body axes arrows [m].
BODY_AXES_M = 15.0

_USER_RGB = (194, 24, 91)
_SENSING_RGB = (230, 30, 30)
_UAV_RGB = (0, 170, 0)
_FLOWN_RGB = (30, 120, 255)


@runtime_checkable
class TelemetryLike(Protocol):
    """What :class:`FlightRecorder` needs from a telemetry sample (``link.TelemetrySample``).

    ``time_s`` [s] on any monotonic clock; geodetic position (WGS84 degrees) and altitude
    relative to home [m]; attitude [rad] (aerospace roll/pitch/yaw, yaw from north, clockwise);
    the current mission item; velocity [m/s] (only the horizontal magnitude is used).
    """

    @property
    def time_s(self) -> float: ...
    @property
    def lat_deg(self) -> float: ...
    @property
    def lon_deg(self) -> float: ...
    @property
    def rel_alt_m(self) -> float: ...
    @property
    def roll_rad(self) -> float: ...
    @property
    def pitch_rad(self) -> float: ...
    @property
    def yaw_rad(self) -> float: ...
    @property
    def current_seq(self) -> int: ...
    @property
    def vx_mps(self) -> float: ...
    @property
    def vy_mps(self) -> float: ...
    @property
    def vz_mps(self) -> float: ...


# ============================================================================== helpers
def _new_stream(path: str | Path, blueprint: Any | None) -> rr.RecordingStream:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4())
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    rec.save(p, default_blueprint=blueprint)
    return rec


def _close_stream(rec: rr.RecordingStream) -> None:
    """Flush everything and finalize the file (footer written) before returning."""
    rec.flush()
    rec.disconnect()


def _db(x: np.ndarray) -> np.ndarray:
    """10 log10(x); x <= 0 -> -inf (callers do not log those)."""
    x = np.asarray(x, dtype=float)
    with np.errstate(divide="ignore"):
        return np.where(x > 0, 10.0 * np.log10(np.where(x > 0, x, 1.0)), -np.inf)


def _blueprint(kind: str) -> rrb.Blueprint:
    timeline = PLAN_TIMELINE if kind == "plan" else FLIGHT_TIMELINE
    series = [rrb.TimeSeriesView(origin="rates", name="rates [bps/Hz]"),
              rrb.TimeSeriesView(origin="beampattern", name="beampattern gain / threshold [dB]")]
    if kind == "plan":
        series.append(rrb.TimeSeriesView(origin="solver", name="solver objective"))
        extra = [rrb.TextDocumentView(origin="scenario", name="scenario")]
    else:
        series.append(rrb.TimeSeriesView(origin="tracking", name="tracking error [m]"))
        extra = [rrb.TimeSeriesView(origin="mission", name="mission item / slot")]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="world (x east, y north, z up)"),
            rrb.Vertical(*series, *extra),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=timeline),
        collapse_panels=False,
    )


def _viridis(values_db: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """RGBA uint8 colours of ``values_db`` on viridis over [lo, hi]."""
    from matplotlib import colormaps

    t = np.clip((np.asarray(values_db, float) - lo) / max(hi - lo, 1e-9), 0.0, 1.0)
    return (colormaps["viridis"](t) * 255).astype(np.uint8)


def _grid_mesh(xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (row-major over (ny, nx)) and triangle indices of a ground grid mesh."""
    gx, gy = np.meshgrid(xs, ys)
    verts = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, HEATMAP_Z_M)])
    nx, ny = len(xs), len(ys)
    i = np.arange(ny - 1)[:, None] * nx + np.arange(nx - 1)[None, :]
    i = i.ravel()
    tris = np.concatenate([np.column_stack([i, i + 1, i + nx]),
                           np.column_stack([i + 1, i + nx + 1, i + nx])])
    return verts.astype(np.float32), tris.astype(np.uint32)


def _ground_gains(sol: Solution, n: int, pts: np.ndarray, q: np.ndarray, H: float) -> np.ndarray:
    a = sol.scenario.channel.at_altitude(H).steering(q, pts)
    return channel.beampattern_gains(a, sol.w[n], sol.Rs[n])


def evaluate_at(sol: Solution, n: int, position_m: Iterable[float],
                altitude_m: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rates (K,), gains (J,), thresholds (J,)) of slot ``n``'s planned beams with the UAV at
    horizontal ``position_m`` and ``altitude_m`` (default H): :meth:`Solution.evaluate`."""
    q = np.asarray(list(position_m), dtype=float)[:2]
    return sol.evaluate(q, sol.w[n], sol.Rs[n], altitude_m)


class _Heatmap:
    """The ground grid of a recording, its mesh and colour scale."""

    def __init__(self, sol: Solution, extent_m: Any, step_m: float | None) -> None:
        self.sol = sol
        self.xs, self.ys = heatmap_grid(sol, extent_m, step_m)
        gx, gy = np.meshgrid(self.xs, self.ys)
        self.pts = np.column_stack([gx.ravel(), gy.ravel()])
        # one colour scale for the whole recording: the planned slots' maximum
        top = max(float(np.max(to_db(_ground_gains(sol, n, self.pts, sol.q[n], sol.altitude_m))))
                  for n in range(sol.N))
        self.hi = top
        self.lo = top - HEATMAP_RANGE_DB

    def log_static(self, rec: rr.RecordingStream) -> None:
        verts, tris = _grid_mesh(self.xs, self.ys)
        rec.log("world/beampattern", rr.Mesh3D(vertex_positions=verts, triangle_indices=tris),
                rr.AnyValues(grid_x_m=self.xs.astype(np.float64), grid_y_m=self.ys.astype(np.float64),
                             color_range_db=np.array([self.lo, self.hi])),
                static=True)

    def log_frame(self, rec: rr.RecordingStream, n: int, q: np.ndarray, H: float) -> None:
        gdb = to_db(_ground_gains(self.sol, n, self.pts, q, H))
        rec.log("world/beampattern",
                rr.Mesh3D.from_fields(vertex_colors=_viridis(gdb, self.lo, self.hi)),
                rr.AnyValues(gain_db=gdb.astype(np.float32)))


def _log_scene(rec: rr.RecordingStream, sol: Solution) -> None:
    """Static layout: axes, users, sensing points and area, planned trajectory."""
    H = sol.altitude_m
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    users = np.column_stack([sol.users, np.zeros(sol.K)])
    rec.log("world/users", rr.Points3D(users, labels=[f"user {k}" for k in range(sol.K)],
                                       colors=_USER_RGB, radii=4.0), static=True)
    if sol.J:
        tg = np.column_stack([sol.targets, np.zeros(sol.J)])
        rec.log("world/sensing_points", rr.Points3D(tg, labels=[f"m {j}" for j in range(sol.J)],
                                                    colors=_SENSING_RGB, radii=2.5), static=True)
    if sol.scenario.sensing_area_m is not None:
        (x0, x1), (y0, y1) = sol.scenario.sensing_area_m
        rect = [[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0], [x0, y0, 0.0]]
        rec.log("world/sensing_area", rr.LineStrips3D([rect], colors=_SENSING_RGB, radii=1.0),
                static=True)
    path3 = np.column_stack([sol.q, np.full(sol.N, H)])
    rec.log("world/uav/trajectory", rr.LineStrips3D([path3], colors=(20, 20, 20), radii=1.0,
                                                    labels=[f"{sol.design} ({sol.mode})"]),
            static=True)
    ends = np.array([[*sol.start_m, H], [*sol.end_m, H]], dtype=float)
    rec.log("world/uav/endpoints", rr.Points3D(ends, labels=["start", "end"], colors=(0, 0, 0),
                                               radii=3.0), static=True)


def _summary_doc(sol: Solution, kind: str, **extra: Any) -> str:
    s = sol.summary()
    s.pop("scenario", None)
    return json.dumps({"kind": kind, **s, "slots": sol.N, "slot_s": sol.slot_s, **extra},
                      indent=2, sort_keys=True, default=str)


# ============================================================================== plan
def record_plan(solution: Solution, path: str | Path, *, scenario_text: str | None = None,
                heatmap_extent_m: Any = None, heatmap_step_m: float | None = None,
                blueprint: bool = True) -> Path:
    """Write ``solution`` as a rerun recording at ``path`` (e.g. ``DIR/plan.rrd``).

    Parameters
    ----------
    scenario_text : the scenario TOML text for the ``scenario`` document (else JSON of
        ``solution.scenario``).
    heatmap_extent_m : ``((x0, x1), (y0, y1))`` [m] of the ground heat map; default the
        scenario's search area (else the layout's bounding box + 100 m).
    heatmap_step_m : grid step [m]; default: at most 100 cells along the longer side.
    blueprint : store a default viewer layout (3D view + time series) in the file.

    Returns the path. See the module docstring for the entities.
    """
    sol = solution
    rec = _new_stream(path, _blueprint("plan") if blueprint else None)
    try:
        _log_scene(rec, sol)
        text = scenario_text if scenario_text is not None else json.dumps(
            sol.scenario.to_dict(), indent=2, sort_keys=True, default=str)
        rec.log("scenario", rr.TextDocument(text, media_type=rr.MediaType.TEXT), static=True)
        rec.log("summary", rr.TextDocument(_summary_doc(sol, "plan"), media_type=rr.MediaType.TEXT),
                static=True)

        slots = rr.TimeColumn(PLAN_TIMELINE, sequence=np.arange(sol.N))
        for k in range(sol.K):
            rec.log(f"rates/user_{k}", rr.SeriesLines(names=f"user {k}"), static=True)
            rec.send_columns(f"rates/user_{k}", indexes=[slots],
                             columns=rr.Scalars.columns(scalars=sol.rates[:, k]))
        rec.log("rates/sum", rr.SeriesLines(names="weighted sum", widths=2.5), static=True)
        rec.send_columns("rates/sum", indexes=[slots],
                         columns=rr.Scalars.columns(scalars=sol.weighted_sum_rates))
        rec.send_columns("power/total_w", indexes=[slots],
                         columns=rr.Scalars.columns(scalars=sol.power_w))
        gdb, tdb = _db(sol.gains), _db(sol.thresholds)
        for j in range(sol.J):
            base = f"beampattern/point_{j}"
            rec.log(f"{base}/gain_db", rr.SeriesLines(names=f"gain m{j}"), static=True)
            ok = np.isfinite(gdb[:, j])
            if ok.any():
                rec.send_columns(f"{base}/gain_db",
                                 indexes=[rr.TimeColumn(PLAN_TIMELINE, sequence=np.flatnonzero(ok))],
                                 columns=rr.Scalars.columns(scalars=gdb[ok, j]))
            ok = np.isfinite(tdb[:, j])
            if ok.any():
                rec.log(f"{base}/threshold_db", rr.SeriesLines(names=f"threshold m{j}",
                                                               colors=(255, 80, 80)), static=True)
                rec.send_columns(f"{base}/threshold_db",
                                 indexes=[rr.TimeColumn(PLAN_TIMELINE, sequence=np.flatnonzero(ok))],
                                 columns=rr.Scalars.columns(scalars=tdb[ok, j]))
        if len(sol.history):
            rec.send_columns("solver/objective",
                             indexes=[rr.TimeColumn(ITERATION_TIMELINE,
                                                    sequence=np.arange(len(sol.history)))],
                             columns=rr.Scalars.columns(scalars=np.asarray(sol.history, float)))

        heat = _Heatmap(sol, heatmap_extent_m, heatmap_step_m)
        heat.log_static(rec)
        H = sol.altitude_m
        for n in range(sol.N):
            rec.set_time(PLAN_TIMELINE, sequence=n)
            uav = [sol.q[n, 0], sol.q[n, 1], H]
            rec.log("world/uav/planned", rr.Points3D([uav], labels=[f"slot {n}"], colors=_UAV_RGB,
                                                     radii=5.0))
            strips = [[uav, [u[0], u[1], 0.0]] for u in sol.users]
            rec.log("world/links", rr.LineStrips3D(
                strips, labels=[f"{r:.2f}" for r in sol.rates[n]], colors=_USER_RGB,
                radii=np.clip(0.2 + 0.3 * sol.rates[n], 0.2, 3.0)))
            heat.log_frame(rec, n, sol.q[n], H)
    finally:
        _close_stream(rec)
    return Path(path)


# ============================================================================== flight
@dataclasses.dataclass(frozen=True)
class FlightPoint:
    """What :meth:`FlightRecorder.log_sample` logged for one telemetry sample."""

    time_s: float
    position_m: np.ndarray        # (3,) east, north, up [m] from the origin
    slot: int
    plan_time_s: float | None     # time since mission start (None before it)
    planned_m: np.ndarray         # (2,) planned horizontal position at this time
    tracking_error_m: float
    rates: np.ndarray             # (K,) bps/Hz
    sum_rate: float               # sum_k alpha_k r_k
    gains: np.ndarray             # (J,) linear
    thresholds: np.ndarray        # (J,) linear Gamma d^2


def attitude_quaternion_xyzw(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Quaternion (x, y, z, w) rotating the body FLU frame into the world ENU frame.

    ``roll``, ``pitch``, ``yaw`` [rad] are the aerospace (MAVLink ATTITUDE) angles: body FRD
    relative to NED, yaw from north clockwise.
    """
    from scipy.spatial.transform import Rotation

    r_ned_frd = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
    enu_ned = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    frd_flu = np.diag([1.0, -1.0, -1.0])
    return Rotation.from_matrix(enu_ned @ r_ned_frd @ frd_flu).as_quat()


class FlightRecorder:
    """Record a flight of ``solution`` from telemetry samples to ``path`` (e.g. ``flight.rrd``).

    Use as a context manager, or call :meth:`close`. Thread-safe (one lock around each call).
    See the module docstring for the entities, the plan clock and the slot choice.
    """

    def __init__(self, path: str | Path, solution: Solution, *,
                 mission_start_s: float | None = None, start_item_seq: int | None = None,
                 start_radius_m: float = 5.0,
                 use_flown_altitude: bool = True, trail_min_step_m: float = 0.5,
                 heatmap_extent_m: Any = None, heatmap_step_m: float | None = None,
                 blueprint: bool = True) -> None:
        self.path = Path(path)
        self.solution = solution
        self.start_radius_m = float(start_radius_m)
        self.use_flown_altitude = bool(use_flown_altitude)
        self.trail_min_step_m = float(trail_min_step_m)
        self._t0 = None if mission_start_s is None else float(mission_start_s)
        self.start_item_seq = None if start_item_seq is None else int(start_item_seq)
        self._lock = threading.Lock()
        self._trail: list[list[float]] = []
        self._last_heat_slot: int | None = None
        self._closed = False
        self.samples = 0
        self._origin = tuple(float(v) for v in np.asarray(solution.origin, dtype=float)[:3])
        self._rec = _new_stream(self.path, _blueprint("flight") if blueprint else None)
        try:
            self._log_static(heatmap_extent_m, heatmap_step_m)
        except BaseException:
            _close_stream(self._rec)
            raise

    # -------------------------------------------------------------- setup
    def _log_static(self, extent: Any, step: float | None) -> None:
        sol, rec = self.solution, self._rec
        _log_scene(rec, sol)
        rec.log("summary", rr.TextDocument(_summary_doc(sol, "flight", origin=list(self._origin)),
                                           media_type=rr.MediaType.TEXT), static=True)
        rec.log("scenario", rr.TextDocument(json.dumps(sol.scenario.to_dict(), indent=2, sort_keys=True,
                                                       default=str),
                                            media_type=rr.MediaType.TEXT), static=True)
        L = BODY_AXES_M
        rec.log("world/uav/vehicle/body",
                rr.Arrows3D(vectors=[[L, 0, 0], [0, L, 0], [0, 0, L]],
                            colors=[(255, 0, 0), (0, 200, 0), (0, 0, 255)],
                            labels=["forward", "left", "up"]), static=True)
        for k in range(sol.K):
            rec.log(f"rates/user_{k}", rr.SeriesLines(names=f"user {k}"), static=True)
        rec.log("rates/sum", rr.SeriesLines(names="weighted sum", widths=2.5), static=True)
        self._heat = _Heatmap(sol, extent, step)
        self._heat.log_static(rec)

    # -------------------------------------------------------------- plan clock
    @property
    def mission_start_s(self) -> float | None:
        """Telemetry time of the mission start (None until detected or set)."""
        return self._t0

    def mark_mission_start(self, time_s: float) -> None:
        """Start the plan clock at ``time_s`` (overrides the automatic detection)."""
        with self._lock:
            self._t0 = float(time_s)

    def _slot_and_planned(self, plan_t: float | None) -> tuple[int, np.ndarray]:
        sol = self.solution
        if plan_t is None:
            return 0, sol.q[0].copy()
        n = int(np.clip(math.floor(plan_t / sol.slot_s + 0.5), 0, sol.N - 1))
        if sol.N == 1:
            return 0, sol.q[0].copy()
        tn = np.arange(sol.N) * sol.slot_s
        planned = np.array([np.interp(plan_t, tn, sol.q[:, 0]), np.interp(plan_t, tn, sol.q[:, 1])])
        return n, planned

    def to_local(self, lat_deg: float, lon_deg: float, rel_alt_m: float) -> np.ndarray:
        """Geodetic -> (east, north, rel_alt) [m]: pymap3d ``geodetic2enu`` around the origin."""
        import pymap3d

        lat0, lon0, h0 = self._origin
        e, n, _ = pymap3d.geodetic2enu(float(lat_deg), float(lon_deg), h0 + float(rel_alt_m),
                                       lat0, lon0, h0)
        # z is the altitude relative to home, as in the mission (no earth-curvature drop)
        return np.array([float(e), float(n), float(rel_alt_m)])

    # -------------------------------------------------------------- logging
    def log_sample(self, sample: TelemetryLike) -> FlightPoint:
        """Log one telemetry sample; returns what was logged."""
        sol = self.solution
        with self._lock:
            if self._closed:
                raise RuntimeError("FlightRecorder is closed")
            rec = self._rec
            t = float(sample.time_s)
            pos = self.to_local(sample.lat_deg, sample.lon_deg, sample.rel_alt_m)
            H = sol.altitude_m
            if self._t0 is None and self.start_item_seq is None:
                near = math.hypot(pos[0] - sol.q[0, 0], pos[1] - sol.q[0, 1]) <= self.start_radius_m
                level = abs(float(sample.rel_alt_m) - H) <= max(2.0, 0.05 * H)
                if near and level:
                    self._t0 = t
            plan_t = None if self._t0 is None else t - self._t0
            n, planned = self._slot_and_planned(plan_t)
            alt = max(float(sample.rel_alt_m), 1.0) if self.use_flown_altitude else H
            rates, gains, thr = evaluate_at(sol, n, pos[:2], alt)
            err = float(math.hypot(pos[0] - planned[0], pos[1] - planned[1]))
            sum_rate = float(rates @ sol.alpha)

            rec.set_time(FLIGHT_TIMELINE, duration=t)
            rec.log("world/uav/flown", rr.Points3D([pos], colors=_FLOWN_RGB, radii=4.0))
            if not self._trail or np.hypot(*(pos[:2] - np.asarray(self._trail[-1][:2]))) \
                    >= self.trail_min_step_m or abs(pos[2] - self._trail[-1][2]) >= self.trail_min_step_m:
                self._trail.append([float(v) for v in pos])
            if len(self._trail) >= 2:
                rec.log("world/uav/trail", rr.LineStrips3D([self._trail], colors=_FLOWN_RGB,
                                                           radii=0.8))
            quat = attitude_quaternion_xyzw(float(sample.roll_rad), float(sample.pitch_rad),
                                            float(sample.yaw_rad))
            rec.log("world/uav/vehicle", rr.Transform3D(translation=pos,
                                                        quaternion=rr.Quaternion(xyzw=quat)))
            rec.log("world/uav/planned", rr.Points3D([[planned[0], planned[1], H]],
                                                     labels=[f"slot {n}"], colors=_UAV_RGB,
                                                     radii=5.0))
            rec.log("mission/current_item", rr.Scalars(float(sample.current_seq)))
            rec.log("mission/slot", rr.Scalars(float(n)))
            if plan_t is not None:
                rec.log("mission/plan_time_s", rr.Scalars(float(plan_t)))
            rec.log("tracking/error_m", rr.Scalars(err))
            rec.log("telemetry/ground_speed_mps",
                    rr.Scalars(float(math.hypot(sample.vx_mps, sample.vy_mps))))
            for k in range(sol.K):
                rec.log(f"rates/user_{k}", rr.Scalars(float(rates[k])))
            rec.log("rates/sum", rr.Scalars(sum_rate))
            gdb, tdb = _db(gains), _db(thr)
            for j in range(sol.J):
                if np.isfinite(gdb[j]):
                    rec.log(f"beampattern/point_{j}/gain_db", rr.Scalars(float(gdb[j])))
                if np.isfinite(tdb[j]):
                    rec.log(f"beampattern/point_{j}/threshold_db", rr.Scalars(float(tdb[j])))
            if n != self._last_heat_slot:
                self._heat.log_frame(rec, n, pos[:2], alt)
                self._last_heat_slot = n
            self.samples += 1
            return FlightPoint(time_s=t, position_m=pos, slot=n, plan_time_s=plan_t,
                               planned_m=planned, tracking_error_m=err, rates=rates,
                               sum_rate=sum_rate, gains=gains, thresholds=thr)

    def log_item_reached(self, seq: int, time_s: float) -> None:
        """Log MISSION_ITEM_REACHED ``seq`` at telemetry time ``time_s``.

        If ``start_item_seq`` was given and the plan clock has not started, reaching that item
        (the waypoint at q[0]) starts it at ``time_s``.
        """
        with self._lock:
            if self._closed:
                raise RuntimeError("FlightRecorder is closed")
            if self._t0 is None and self.start_item_seq is not None and int(seq) == self.start_item_seq:
                self._t0 = float(time_s)
            self._rec.set_time(FLIGHT_TIMELINE, duration=float(time_s))
            self._rec.log("mission/item_reached", rr.Scalars(float(seq)))
            self._rec.log("mission/events", rr.TextLog(f"mission item {int(seq)} reached"))

    def close(self) -> None:
        """Flush and finalize the file (idempotent)."""
        with self._lock:
            if not self._closed:
                self._closed = True
                _close_stream(self._rec)

    def __enter__(self) -> "FlightRecorder":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# ============================================================================== reading
@dataclasses.dataclass(frozen=True)
class Series:
    """One scalar series: ``times`` on ``timeline`` (int for sequences, float seconds for
    durations / timestamps; empty timeline name for static data) and ``values``."""

    timeline: str
    times: np.ndarray
    values: np.ndarray


class RecordingData:
    """An ``.rrd`` file read back with ``rerun.chunk.RrdReader`` (all chunks in memory).

    ``entities`` are the entity paths without the leading ``/`` (``world/users``, ...), rerun's
    own ``__properties`` excluded.
    """

    def __init__(self, path: str | Path) -> None:
        from rerun.chunk import RrdReader

        self.path = Path(path)
        reader = RrdReader(self.path)
        recs = reader.recordings()
        if not recs:
            raise ValueError(f"{self.path}: no recording in this file")
        self.application_id = recs[0].application_id
        self.recording_id = recs[0].recording_id
        # the first recording store is read (the file may also hold a blueprint store)
        # entity -> list of (timelines {name: np.ndarray}, components {name: list of row values})
        self._rows: dict[str, list[tuple[dict[str, np.ndarray], dict[str, list]]]] = {}
        for chunk in reader.stream():
            entity = chunk.entity_path.lstrip("/")
            if entity.startswith("__"):
                continue
            batch = chunk.to_record_batch()
            times: dict[str, np.ndarray] = {}
            comps: dict[str, list] = {}
            for i, field in enumerate(batch.schema):
                meta = field.metadata or {}
                kind = meta.get(b"rerun:kind", b"").decode()
                col = batch.column(i)
                if kind == "index":
                    times[meta.get(b"rerun:index_name", field.name.encode()).decode()] = _index_values(col)
                elif kind == "data":
                    comps[meta.get(b"rerun:component", field.name.encode()).decode()] = col.to_pylist()
            self._rows.setdefault(entity, []).append((times, comps))

    @property
    def entities(self) -> list[str]:
        return sorted(self._rows)

    @property
    def timelines(self) -> list[str]:
        return sorted({t for chunks in self._rows.values() for times, _ in chunks for t in times})

    def components(self, entity: str) -> list[str]:
        return sorted({c for _, comps in self._rows.get(entity.lstrip("/"), []) for c in comps})

    def component(self, entity: str, component: str,
                  timeline: str | None = None) -> list[tuple[Any, Any]]:
        """All rows of ``component`` (e.g. ``"Points3D:positions"``, ``"Scalars:scalars"``,
        ``"gain_db"`` for AnyValues) on ``entity`` as ``(time, value)`` sorted by time.

        ``time`` is on ``timeline`` (default: the entity's first timeline, else None = static);
        ``value`` is the row's list of component instances (python lists). Null rows (other
        components logged alone) are skipped.
        """
        out = []
        for times, comps in self._rows.get(entity.lstrip("/"), []):
            if component not in comps:
                continue
            tl = timeline if timeline is not None else (sorted(times)[0] if times else None)
            if tl is not None and tl not in times:
                continue
            tv = times[tl] if tl is not None else [None] * len(comps[component])
            out += [(t, v) for t, v in zip(tv, comps[component]) if v is not None]
        if out and out[0][0] is not None:
            out.sort(key=lambda tv: tv[0])
        return out

    def static(self, entity: str, component: str) -> Any:
        """The last static value of ``component`` on ``entity`` (None if absent)."""
        vals = [v for times, comps in self._rows.get(entity.lstrip("/"), []) if not times
                for v in comps.get(component, []) if v is not None]
        return vals[-1] if vals else None

    def text(self, entity: str) -> str | None:
        """A static TextDocument's text."""
        v = self.static(entity, "TextDocument:text")
        return v[0] if v else None

    def scalars(self, entity: str, timeline: str | None = None) -> Series:
        """The Scalars series of ``entity`` (first scalar of each row), sorted by time."""
        rows = self.component(entity, "Scalars:scalars", timeline)
        if timeline is None:
            for times, comps in self._rows.get(entity.lstrip("/"), []):
                if "Scalars:scalars" in comps and times:
                    timeline = sorted(times)[0]
                    break
        t = np.array([r[0] for r in rows]) if rows else np.array([])
        v = np.array([r[1][0] if r[1] else np.nan for r in rows], dtype=float)
        return Series(timeline or "", t, v)

    def scalar_entities(self, prefix: str = "") -> list[str]:
        return [e for e in self.entities if e.startswith(prefix)
                and "Scalars:scalars" in self.components(e)]


def _index_values(col: Any) -> np.ndarray:
    import pyarrow as pa

    if pa.types.is_duration(col.type) or pa.types.is_timestamp(col.type):
        unit = col.type.unit
        per_s = {"s": 1.0, "ms": 1e3, "us": 1e6, "ns": 1e9}[unit]
        return col.cast(pa.int64()).to_numpy(zero_copy_only=False).astype(float) / per_s
    return col.to_numpy(zero_copy_only=False)


def read_rrd(path: str | Path) -> RecordingData:
    """Read an ``.rrd`` file written by this module (or any rerun 0.41 recording)."""
    return RecordingData(path)


def summarize(path: str | Path) -> dict:
    """Key numbers of a plan or flight recording.

    Keys: ``path``, ``kind`` ("plan" / "flight"), ``design``, ``mode``, ``entities``,
    ``timelines``, ``slots`` (plan: slots recorded; flight: distinct slots flown through),
    ``avg_sum_rate`` [bps/Hz] (mean of ``rates/sum`` over slots, or over telemetry samples),
    ``worst_margin_db`` (min over time and points of gain_db - threshold_db; None without
    thresholds), ``worst_margin_point``, ``worst_margin_time``, ``heatmap_frames``,
    ``objective`` (plan: the solver history); for flights also ``samples``, ``flight_time_s``
    (last - first sample time) and ``max_tracking_error_m``.
    """
    data = read_rrd(path)
    info: dict[str, Any] = {}
    doc = data.text("summary")
    if doc:
        try:
            info = json.loads(doc)
        except json.JSONDecodeError:
            info = {}
    kind = info.get("kind") or ("flight" if FLIGHT_TIMELINE in data.timelines else "plan")
    out: dict[str, Any] = {"path": str(path), "kind": kind, "design": info.get("design"),
                           "mode": info.get("mode"), "entities": data.entities,
                           "timelines": data.timelines}
    sums = data.scalars("rates/sum")
    out["avg_sum_rate"] = float(np.mean(sums.values)) if sums.values.size else None
    worst, worst_j, worst_t = math.inf, None, None
    for e in data.scalar_entities("beampattern/"):
        if not e.endswith("/threshold_db"):
            continue
        base = e[: -len("/threshold_db")]
        thr = data.scalars(e)
        gain = data.scalars(base + "/gain_db")
        g_at = dict(zip(gain.times.tolist(), gain.values.tolist()))
        for t, v in zip(thr.times.tolist(), thr.values.tolist()):
            if t in g_at and g_at[t] - v < worst:
                worst, worst_j, worst_t = g_at[t] - v, int(base.rsplit("_", 1)[1]), t
    out["worst_margin_db"] = None if worst_j is None else float(worst)
    out["worst_margin_point"] = worst_j
    out["worst_margin_time"] = worst_t
    out["heatmap_frames"] = len(data.component("world/beampattern", "Mesh3D:vertex_colors"))
    if kind == "flight":
        out["samples"] = int(sums.values.size)
        flown = data.component("world/uav/flown", "Points3D:positions", FLIGHT_TIMELINE)
        ft = [t for t, _ in flown]
        out["flight_time_s"] = float(ft[-1] - ft[0]) if ft else 0.0
        err = data.scalars("tracking/error_m")
        out["max_tracking_error_m"] = float(np.max(err.values)) if err.values.size else None
        slots = data.scalars("mission/slot")
        out["slots"] = int(np.unique(slots.values).size) if slots.values.size else 0
        # The planned mission window: plan clock in [0, N slot_s]; takeoff and landing excluded.
        out["planned_avg_sum_rate"] = info.get("avg_weighted_sum_rate")
        window = float(info.get("slots", 0)) * float(info.get("slot_s", 0.0))
        pt = data.scalars("mission/plan_time_s")
        in_window = {t for t, v in zip(pt.times.tolist(), np.ravel(pt.values).tolist())
                     if 0.0 <= v <= window}
        vals = [v for t, v in zip(sums.times.tolist(), np.ravel(sums.values).tolist())
                if t in in_window]
        out["mission_avg_sum_rate"] = float(np.mean(vals)) if vals else None
    else:
        out["slots"] = int(np.unique(sums.times).size) if sums.times.size else 0
        obj = data.scalars("solver/objective")
        out["objective"] = obj.values.tolist()
    return out


def review_text(path: str | Path) -> str:
    """The human summary printed by ``isac-mission review`` without a display."""
    s = summarize(path)
    head = f"{Path(path).name}: {s['kind']} recording"
    if s.get("design"):
        head += f" (design {s['design']}, mode {s['mode']})"
    lines = [head]
    if s["kind"] == "flight":
        lines.append(f"  telemetry samples:      {s['samples']}")
        lines.append(f"  flight time:            {s['flight_time_s']:.1f} s")
        lines.append(f"  slots:                  {s['slots']} flown through")
    else:
        lines.append(f"  slots:                  {s['slots']}")
    rate = s["avg_sum_rate"]
    if s["kind"] == "flight":
        m, p = s.get("mission_avg_sum_rate"), s.get("planned_avg_sum_rate")
        lines.append("  sum rate, plan window:  " + ("n/a" if m is None else f"{m:.3f} bps/Hz")
                     + ("" if p is None else f" flown vs {p:.3f} bps/Hz planned"))
        lines.append("  sum rate, all samples:  " + ("n/a" if rate is None else f"{rate:.3f} bps/Hz")
                     + " (takeoff and landing included)")
    else:
        lines.append("  average sum rate:       " + ("n/a" if rate is None else f"{rate:.3f} bps/Hz"))
    if s["worst_margin_db"] is None:
        lines.append("  worst sensing margin:   n/a (no sensing threshold)")
    else:
        where = "slot" if s["kind"] == "plan" else "t ="
        t = s["worst_margin_time"]
        ts = f"{t:.1f} s" if s["kind"] == "flight" else f"{t}"
        lines.append(f"  worst sensing margin:   {s['worst_margin_db']:+.2f} dB "
                     f"(point {s['worst_margin_point']}, {where} {ts})")
    if s["kind"] == "flight":
        e = s["max_tracking_error_m"]
        lines.append("  largest tracking error: " + ("n/a" if e is None else f"{e:.2f} m"))
    elif s.get("objective"):
        obj = s["objective"]
        lines.append(f"  solver:                 {len(obj)} iterations, final objective {obj[-1]:.4g}")
    return "\n".join(lines)


def open_viewer(path: str | Path) -> bool:
    """Open ``path`` in the rerun viewer if a display exists; False (nothing started) if not."""
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return False
    try:
        subprocess.Popen([sys.executable, "-m", "rerun_cli", str(path)],
                         stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, start_new_session=True)
    except OSError:
        return False
    return True
