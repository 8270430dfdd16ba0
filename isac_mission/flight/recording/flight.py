"""``flight.rrd``: telemetry of a flight against its plan (timeline ``flight_time``).

Beams in force: the schedule's (point round(plan_t / slot_s)) unless online beams
(:class:`~isac_mission.beams.online.OnlineBeams`, given as ``beams``) have come into force; every
change of the beams in force is logged on ``beams/in_force`` (the beams themselves and where
they come from, :meth:`FlightRecorder.log_beams`), per sample ``beams/online`` (1 = online beams
in force, 0 = the schedule's) and late ticks / failed solves on ``beams/events``.  An applied
re-plan (:meth:`FlightRecorder.log_replan_beams`) puts the re-planned rest's beams in force in
place of the schedule's (its point k while round((plan_t - offset) / its slot_s) = k), logged
on ``replan/beams``; online beams, when in force, still take precedence.  The live
``rates/*`` and ``beampattern/*`` series use the beams in force at the estimate; the review
(:mod:`analysis.flown`) re-evaluates them at the true position.
"""

from __future__ import annotations

import dataclasses
import json
import math
import threading
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from ...outputs import atomic_path
from ...solution import Solution
from ...analysis.delivered import beams_in_force
from .common import (BODY_AXES_M, FLIGHT_TIMELINE, TelemetryLike, _FLOWN_RGB, _Heatmap, _UAV_RGB,
                     _blueprint, _close_stream, _db, _log_scene, _new_stream,
                     _summary_doc, evaluate_at)


#: Shortest telemetry time between two frames of the ground beampattern map [s].
HEAT_MIN_INTERVAL_S = 0.5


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
                 blueprint: bool = True, beams: Any = None) -> None:
        self.path = Path(path)
        self.beams = beams            # OnlineBeams or None (the schedule's beams)
        self._in_force = None         # the online BeamsInForce in force, None = the schedule's
        self._replan = None           # (rest Solution, plan clock of its t = 0) of the last applied re-plan
        self._pending: list = []      # (telemetry time, BeamsInForce) scheduled by beams.ahead()
        self.solution = solution
        self.start_radius_m = float(start_radius_m)
        self.use_flown_altitude = bool(use_flown_altitude)
        self.trail_min_step_m = float(trail_min_step_m)
        self._t0 = None if mission_start_s is None else float(mission_start_s)
        self.start_item_seq = None if start_item_seq is None else int(start_item_seq)
        self._lock = threading.Lock()
        self._trail: list[list[float]] = []
        self._last_heat_slot: int | None = None
        self._last_heat_t = -math.inf
        self._closed = False
        self.samples = 0
        self._origin = tuple(float(v) for v in np.asarray(solution.origin, dtype=float)[:3])
        # written under a temporary name beside ``path``, renamed there by close()
        self._file = atomic_path(self.path)
        tmp = self._file.__enter__()
        try:
            self._rec = _new_stream(tmp, _blueprint("flight") if blueprint else None)
        except BaseException as exc:
            self._file.__exit__(type(exc), exc, exc.__traceback__)
            raise
        try:
            self._log_static(heatmap_extent_m, heatmap_step_m)
        except BaseException as exc:
            _close_stream(self._rec)
            self._file.__exit__(type(exc), exc, exc.__traceback__)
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
        b = self.beams
        mode = "schedule: the plan's beams by plan time" if b is None else b.kind
        rec.log("beams/mode", rr.TextDocument(mode, media_type=rr.MediaType.TEXT), static=True)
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
            self._flush_pending(t)
            if self.beams is not None and plan_t is not None \
                    and plan_t <= (sol.N - 0.5) * sol.slot_s:       # to the end of the window
                # telemetry velocity is NED: (east, north) = (vy, vx)
                new = self.beams.step(plan_t, pos[:2], (float(sample.vy_mps), float(sample.vx_mps)))
                self._drain_beam_events(t)
                if new is not None:
                    self._log_beams_locked(t, new)
                # switches until the next sample, at the schedule's own pace (cancelled by it)
                ahead = getattr(self.beams, "ahead", None)
                if ahead is not None:
                    self._pending = [(t + b.applied_at_s - plan_t, b) for b in ahead(plan_t)]
            if self._in_force is None and self._replan is not None and plan_t is not None:
                rest, off = self._replan
                k = int(beams_in_force(rest, plan_t - off))
                rates, gains, thr = sol.evaluate(pos[:2], rest.w[k], rest.Rs[k], alt)
            elif self._in_force is None:
                rates, gains, thr = evaluate_at(sol, n, pos[:2], alt)
            else:
                rates, gains, thr = sol.evaluate(pos[:2], self._in_force.w, self._in_force.R, alt)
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
            if self.beams is not None:
                rec.log("beams/online", rr.Scalars(float(self._in_force is not None)))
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
            # the ground map costs a grid evaluation: at most one per HEAT_MIN_INTERVAL_S (a dense
            # schedule changes point several times a second)
            if n != self._last_heat_slot and t - self._last_heat_t >= HEAT_MIN_INTERVAL_S:
                self._heat.log_frame(rec, n, pos[:2], alt)
                self._last_heat_slot, self._last_heat_t = n, t
            self.samples += 1
            return FlightPoint(time_s=t, position_m=pos, slot=n, plan_time_s=plan_t,
                               planned_m=planned, tracking_error_m=err, rates=rates,
                               sum_rate=sum_rate, gains=gains, thresholds=thr)

    def log_beams(self, time_s: float, beams) -> None:
        """Log that ``beams`` (a :class:`~isac_mission.beams.online.BeamsInForce`) are in force
        from telemetry time ``time_s`` on."""
        with self._lock:
            if self._closed:
                raise RuntimeError("FlightRecorder is closed")
            self._log_beams_locked(float(time_s), beams)

    def _log_beams_locked(self, t: float, b) -> None:
        self._in_force = b if b.source != "schedule" else None    # "online" or "nearest"
        rec = self._rec
        rec.set_time(FLIGHT_TIMELINE, duration=t)
        w, R = np.asarray(b.w, complex), np.asarray(b.R, complex)
        rec.log("beams/in_force", rr.AnyValues(
            w_re=w.real.ravel(), w_im=w.imag.ravel(), R_re=R.real.ravel(), R_im=R.imag.ravel(),
            shape=np.array([w.shape[0], w.shape[1]], dtype=np.int64),
            source=b.source, applied_at_plan_s=float(b.applied_at_s),
            solved_for_plan_s=float("nan") if b.solved_for_s is None else float(b.solved_for_s),
            solve_s=float(b.solve_s), center_m=np.asarray(b.center_m, float).ravel(),
            warm_index=int(b.index)))
        rec.log("beams/solve_s", rr.Scalars(float(b.solve_s)))

    def log_replan_beams(self, time_s: float, rest, offset_s: float) -> None:
        """An applied re-plan: from telemetry time ``time_s`` on, the beams of ``rest`` (the
        beams along the re-planned rest, :func:`~isac_mission.flight.replan_loop.
        rest_beam_schedule`: ``w``, ``Rs``, ``slot_s``, ``N``) are in force in place of the
        schedule's, point k while round((plan_t - ``offset_s``) / rest.slot_s) = k
        (``offset_s``: the plan clock at the rest's t = 0, the state it was planned from).
        Logged on ``replan/beams`` (AnyValues: w, R, shape, slot_s, offset_s)."""
        with self._lock:
            if self._closed:
                raise RuntimeError("FlightRecorder is closed")
            self._replan = (rest, float(offset_s))
            w, R = np.asarray(rest.w, complex), np.asarray(rest.Rs, complex)
            rec = self._rec
            rec.set_time(FLIGHT_TIMELINE, duration=float(time_s))
            rec.log("replan/beams", rr.AnyValues(
                w_re=w.real.ravel(), w_im=w.imag.ravel(), R_re=R.real.ravel(), R_im=R.imag.ravel(),
                shape=np.array(w.shape, dtype=np.int64), slot_s=float(rest.slot_s),
                offset_s=float(offset_s), points=int(w.shape[0])))

    def _flush_pending(self, t: float | None) -> None:
        """Put the scheduled switches before telemetry time ``t`` in force (all for None), in
        order; drop the rest (a newer sample decides from here)."""
        for tb, b in self._pending:
            if t is not None and tb >= t:
                break
            self._log_beams_locked(tb, b)
            self.beams.commit(b)
        self._pending = []

    def _drain_beam_events(self, t: float) -> None:
        ev = self.beams.events
        if ev:
            self._rec.set_time(FLIGHT_TIMELINE, duration=t)
            for _, text in ev:
                self._rec.log("beams/events", rr.TextLog(text))
            ev.clear()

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

    def log_truth_from_tlog(self, tlog: str | Path) -> int:
        """Log the simulator's ground truth found in a ``.tlog`` of this flight: sitl-mock's
        mock-only DEBUG_VECT ``TRUE_NED`` (north, east, down from home [m], autopilot time
        ``time_usec``), placed with the log's HOME_POSITION, as ``world/uav/true_position`` and
        ``tracking/true_error_m`` (true horizontal distance to the plan at the plan clock;
        ``tracking/error_m`` uses the vehicle's *estimate*).  Returns the number of points (0
        for a real vehicle, which sends no truth)."""
        import pymap3d
        from pymavlink import mavutil

        log = mavutil.mavlink_connection(str(tlog))
        home, truth = None, []
        try:
            while (m := log.recv_match(type=["HOME_POSITION", "DEBUG_VECT"])) is not None:
                if m.get_type() == "HOME_POSITION" and home is None:
                    home = (m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000.0)
                elif m.get_type() == "DEBUG_VECT" and m.name == "TRUE_NED":
                    truth.append((m.time_usec / 1e6, m.x, m.y, m.z))
        finally:
            log.close()
        if home is None or not truth:
            return 0
        arr = np.array(truth, dtype=float)
        lat, lon, _ = pymap3d.ned2geodetic(arr[:, 1], arr[:, 2], np.zeros(len(arr)), *home)
        with self._lock:
            if self._closed:
                raise RuntimeError("FlightRecorder is closed")
            for (t, _, _, d), la, lo in zip(arr, np.atleast_1d(lat), np.atleast_1d(lon)):
                pos = self.to_local(float(la), float(lo), -float(d))
                self._rec.set_time(FLIGHT_TIMELINE, duration=float(t))
                self._rec.log("world/uav/true_position", rr.Points3D([pos], colors=(255, 255, 255), radii=3.0,
                                                                     labels=["true (simulator)"]))
                if self._t0 is not None:
                    _, planned = self._slot_and_planned(float(t) - self._t0)
                    self._rec.log("tracking/true_error_m",
                                  rr.Scalars(float(math.hypot(pos[0] - planned[0], pos[1] - planned[1]))))
        return len(arr)

    def close(self) -> None:
        """Flush and finalize the file, then rename it to ``path`` (idempotent). An interrupted
        flight is still renamed: what was flown up to the interrupt is a complete recording."""
        with self._lock:
            if not self._closed:
                self._closed = True
                try:
                    self._flush_pending(None)
                    _close_stream(self._rec)
                except BaseException as exc:
                    self._file.__exit__(type(exc), exc, exc.__traceback__)
                    raise
                self._file.__exit__(None, None, None)

    def __enter__(self) -> "FlightRecorder":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
