"""Re-planning in flight in PX4 mission mode (``isac-mission fly DIR --replan`` without
``--offboard``): the re-planned rest is compiled into mission items and uploaded while flying.

:class:`MissionReplanLoop` is a :class:`~isac_mission.flight.replan_loop.ReplanLoop` (same
trigger, cadence, budget, timeout and events) fed by the mission monitor's telemetry
(:meth:`on_sample`, :meth:`on_item_reached`) and applied by its ``on_tick`` hook
(:meth:`on_tick`, in the thread that owns the MAVLink connection):

* **Plan clock.** It starts at the MISSION_ITEM_REACHED of the waypoint at q[0] (as the
  recorder's); the vehicle's state is its telemetry position and velocity in the scenario's
  local frame.
* **Compile (worker thread).** An "improved" rest (:func:`~isac_mission.planning.replan.
  replan_rest`, planned at the plan's acceleration ``plan_accel_mps2`` = 0.85 A / sqrt 2 as the
  plan itself: PX4 flies it per axis at MPC_ACC_HOR = A / sqrt 2) is compiled as ``plan``
  compiles a plan for PX4's mission mode (:func:`~isac_mission.flight.compiler.compile_path`,
  the same steps and MPC_ACC_HOR): its flyable path from now (leaving with the current
  velocity, :func:`~isac_mission.planning.replan.flight_positions`), stop waypoints, straight
  runs merged with the plan's own tolerance, acceptance radii from PX4's corner law, each leg's
  DO_CHANGE_SPEED and each stop's hold fitted in :mod:`px4_model` with the MPC_JERK_AUTO and
  MPC_XY_VEL_MAX the vehicle was set to for the plan (``mission.params``; parameters are not
  changed in flight). The model flies the rest from its first point at the vehicle's velocity
  (PX4's FlightTaskAuto keeps its smoothing state through a mission update:
  :func:`px4_model.fly`).
* **Upload (flight thread).** At the next telemetry tick the *target* is the first waypoint of
  the rest that the rest's clock has not passed ``lead`` seconds from now (``lead`` = the upload
  time at the measured simulation rate); the list goes up with the DO_CHANGE_SPEED of the
  target's leg flagged ``current = 1`` right before the target. PX4 v1.15+
  (``MavlinkMissionManager`` takes the seq of an item flagged current; ``MissionBase::
  updateMavlinkMission`` / ``onMissionUpdate`` in navigator/mission_base.cpp) then makes the
  flagged item current, resets the position triplet and, staying in AUTO.MISSION, runs the
  speed item and flies straight from where the vehicle is to the target, then the rest. An
  autopilot that ignores the flag keeps the old index (constrained to the new list): when
  MISSION_CURRENT does not show the flagged item (or the target) within
  :data:`CURRENT_WAIT_S`, MAV_CMD_DO_SET_MISSION_CURRENT sets it. The read-back is skipped in
  flight (the beams switch waits for the upload).
* **Beams.** From the telemetry time of the accepted upload the re-plan's beams are in force
  (the recording: :meth:`FlightRecorder.log_replan_beams`, point k of the rest while round(
  (plan_t - t_r) / its slot_s) = k, t_r the plan clock of the state it was planned from).
* **Failures.** A compile that fails, a rest whose path at now is more than ``max_jump_m`` from
  the vehicle ("stale"), no waypoint left ahead, an upload refused or timed out (the vehicle
  keeps the mission it flies, as the mission protocol guarantees) or a set-current refused:
  each is an event (console, ``flight.rrd``'s ``replan/...``) and the flight goes on; nothing
  here raises into the flight (a Ctrl-C does, to make the vehicle safe).
"""

from __future__ import annotations

import logging
import math
import threading
import time

import numpy as np
import pymap3d

from ..errors import LinkError
from ..model import vehicle
from ..planning import replan as rp
from . import compiler
from .link import MAV, FlightInterrupted
from .mission import SPEED_TYPE_GROUND, MissionItem
from .replan_loop import ReplanLoop, _Active

log = logging.getLogger(__name__)

#: In mission mode the vehicle flies straight to the target from wherever it is; the beams
#: switch assumes it is near the re-planned path: applied only within this distance [m].
MISSION_MAX_JUMP_M = 10.0
#: Wall time assumed for the in-flight upload when choosing the target waypoint [s].
UPLOAD_WALL_S = 0.5
#: Wait this long [s, wall] for MISSION_CURRENT to show the flagged item before setting it.
CURRENT_WAIT_S = 1.0


def compile_rest(rest, *, tolerance_m: float, jerk: float, vel_max: float,
                 acc_hor: float | None = None):
    """(mission, waypoints, model flight, (t, path)) of a re-planned rest (module doc,
    "Compile"): :func:`compiler.compile_path`, as the plan, with the MPC_ACC_HOR ``acc_hor``
    (default max_accel_mps2 / sqrt 2), MPC_JERK_AUTO and MPC_XY_VEL_MAX the vehicle flies."""
    steps = max(int(math.ceil(float(rest.slot_s) / compiler.PATH_STEP_S)), 1)
    t, pos = rp.flight_positions(rest, steps)
    v0 = getattr(rest.scenario, "initial_velocity_mps", None)
    mission, wps, flight = compiler.compile_path(rest, t, pos, float(tolerance_m), end="land",
                                                 jerk=float(jerk), vel_max=float(vel_max),
                                                 acc_hor=acc_hor, initial_velocity_mps=v0)
    return mission, wps, flight, (t, pos)


def upload_items(mission, wps, target: int) -> tuple[list[MissionItem], int]:
    """The items to upload with waypoint ``target`` (index into ``wps``) next: a DO_CHANGE_SPEED
    with the target leg's cruise right before it, flagged ``current = 1``. Returns (items, seq
    of the flagged item)."""
    items = list(mission.items)
    wp_seqs = [it.seq for it in items if it.command == MAV.MAV_CMD_NAV_WAYPOINT]
    j = wp_seqs[target]
    speed = MissionItem(seq=j, frame=MAV.MAV_FRAME_MISSION, command=MAV.MAV_CMD_DO_CHANGE_SPEED,
                        param1=float(SPEED_TYPE_GROUND), param2=round(wps[target].cruise_mps, 3),
                        param3=-1.0, param4=0.0, current=1)
    if items[j - 1].command == MAV.MAV_CMD_DO_CHANGE_SPEED:
        items[j - 1] = items[j - 1].replace(current=1)
        return items, j - 1
    out = items[:j] + [speed] + [it.replace(seq=it.seq + 1) for it in items[j:]]
    return out, j


class MissionReplanLoop(ReplanLoop):
    """Re-planning in mission mode (module doc). ``start_item_seq``: the mission seq of the
    waypoint at q[0] (its MISSION_ITEM_REACHED starts the plan clock); the other options are
    :class:`ReplanLoop`'s. The rest is planned at the plan's acceleration (``flight_mode``
    "mission") and compiled with the MPC_ACC_HOR the vehicle was set to."""

    flight_mode = "mission"

    def __init__(self, sol, *, start_item_seq: int, max_jump_m: float = MISSION_MAX_JUMP_M,
                 **kw) -> None:
        super().__init__(sol, max_jump_m=max_jump_m, **kw)
        d = sol.diagnostics
        mp = d.get("mission_params") or {}
        self.jerk = float(mp.get("MPC_JERK_AUTO", compiler.PX4_JERK_AUTO))
        self.vel_max = float(mp.get("MPC_XY_VEL_MAX", min(float(sol.max_speed_mps),
                                                          compiler.PX4_RANGES["MPC_XY_VEL_MAX"][1])))
        self.acc_hor = float(mp.get("MPC_ACC_HOR", vehicle.px4_acc_hor_mps2(sol.max_accel_mps2)))
        self.tolerance_m = float(d.get("mission_tolerance_m", compiler.STRAIGHT_TOLS_M[1]))
        self.start_item_seq = int(start_item_seq)
        self._origin = tuple(float(v) for v in np.asarray(sol.origin, dtype=float)[:3])
        self._sample_time: float | None = None      # telemetry time of the latest sample
        self._rate: tuple | None = None              # (wall, telemetry) of the first sample
        self._rate_now: tuple | None = None
        self.uploads = 0

    # ----------------------------------------------------------------- telemetry hooks
    def on_item_reached(self, seq: int, time_s: float) -> None:
        if self._thread is None and int(seq) == self.start_item_seq:
            self._t0 = float(time_s)
            self._active = _Active(None, 0.0, self.sol)
            self._thread = threading.Thread(target=self._run, name="replan-loop", daemon=True)
            self._thread.start()

    def on_sample(self, sample) -> None:
        """A TelemetrySample: the state (local east/north, m and m/s) at the plan clock."""
        t = float(sample.time_s)
        self._sample_time = t
        now = time.monotonic()
        if self._rate is None:
            self._rate = (now, t)
        self._rate_now = (now, t)
        if self._thread is None:
            return
        lat0, lon0, h0 = self._origin
        e, n, _ = pymap3d.geodetic2enu(float(sample.lat_deg), float(sample.lon_deg), h0,
                                       lat0, lon0, h0)
        p = np.array([float(e), float(n)])
        v = np.array([float(sample.vy_mps), float(sample.vx_mps)])   # NED -> east, north
        with self._lock:
            self._latest = (t - self._t0, p, v)

    def _local(self, p, v):       # the state is already local (east, north)
        return p, v

    def _trigger(self, tau: float, p: np.ndarray, v: np.ndarray, a: _Active) -> str | None:
        # the mission flies on (to its landing) after the plan: no "too late" every cadence
        if rp.rest_instants(rp.FlownPlan.of(a.solution), tau - a.offset_s) is None:
            return None
        return super()._trigger(tau, p, v, a)

    def _sim_rate(self) -> float:
        """Telemetry seconds per wall second so far (a mock's speed-up; 1 for a real vehicle)."""
        if self._rate is None or self._rate_now is None:
            return 1.0
        dw = self._rate_now[0] - self._rate[0]
        return max((self._rate_now[1] - self._rate[1]) / dw, 1.0) if dw > 1.0 else 1.0

    # ----------------------------------------------------------------- worker side
    def _prepare(self, res, vel, tau: float, reason: str) -> tuple:
        compiled = compile_rest(res.solution, tolerance_m=self.tolerance_m, jerk=self.jerk,
                                vel_max=self.vel_max, acc_hor=self.acc_hor)
        return (res, compiled, tau, reason)

    # ----------------------------------------------------------------- flight thread
    def on_tick(self, client, state) -> None:
        """``MavlinkClient.monitor``'s hook: upload a compiled re-plan (module doc)."""
        with self._lock:
            pending, self._pending = self._pending, None
            latest = self._latest
        if pending is None or latest is None:
            return
        try:
            self._apply(client, state, pending, latest)
        except (KeyboardInterrupt, FlightInterrupted):
            raise
        except Exception as exc:                # never into the flight
            res, _, tau_r, reason = pending
            self._event(latest[0], reason, res, False, f"not applied: {type(exc).__name__}: "
                        f"{str(exc).splitlines()[0] if str(exc) else ''}; flying on")

    def _apply(self, client, state, pending, latest) -> None:
        res, (mission, wps, _flight, (t_path, pos_path)), tau_r, reason = pending
        tau, p, _ = latest
        s_now = tau - tau_r                                   # the rest's clock now
        here = np.array([np.interp(s_now, t_path, pos_path[:, 0]),
                         np.interp(s_now, t_path, pos_path[:, 1])])
        jump = float(np.linalg.norm(here - p))
        if jump > self.max_jump_m:
            self._event(tau, reason, res, False, f"stale: the vehicle is {jump:.1f} m from the "
                        f"re-planned path now (> {self.max_jump_m:g} m)")
            return
        lead = UPLOAD_WALL_S * self._sim_rate()
        ahead = [k for k in range(1, len(wps)) if wps[k].plan_time_s >= s_now + lead]
        if not ahead:
            self._event(tau, reason, res, False, "too late: no waypoint of the rest left ahead")
            return
        target = ahead[0]
        items, flagged = upload_items(mission, wps, target)
        try:
            client.upload(items)
        except LinkError as exc:
            self._event(tau, reason, res, False, f"upload failed: {exc}; the vehicle keeps its "
                        f"mission, flying on")
            return
        self.uploads += 1
        t_switch = self._sample_time if self._sample_time is not None else self._t0 + tau
        tau_switch = t_switch - self._t0
        state.n_items = len(items)          # the mission's numbering changed
        state.reached.clear()
        state.mission_complete = False
        self._active = _Active(None, tau_r, res.solution)
        self._beams_switch(tau_switch, res.solution, tau_r)
        note = self._confirm_current(client, state, flagged)
        self._event(tau_switch, reason, res, True,
                    f"uploaded {len(items)} items in flight, current {flagged} (waypoint "
                    f"{target} of the rest, due at t = {tau_r + wps[target].plan_time_s:.1f} s); "
                    f"{note}; planned for t = {tau_r:.1f} s, vehicle {jump:.1f} m from the "
                    f"re-planned path", rest_q=res.solution.q)

    def _confirm_current(self, client, state, flagged: int) -> str:
        """MISSION_CURRENT showing the flagged item or the one after (a DO item runs at once),
        else MAV_CMD_DO_SET_MISSION_CURRENT (an autopilot that ignored the upload's flag)."""
        msg = client.recv(["MISSION_CURRENT"], CURRENT_WAIT_S)
        if msg is not None:
            state.current_seq = int(msg.seq)
            if int(msg.seq) in (flagged, flagged + 1):
                return f"MISSION_CURRENT {int(msg.seq)}"
        try:
            r = client.command(MAV.MAV_CMD_DO_SET_MISSION_CURRENT, flagged)
        except LinkError as exc:
            return f"set current {flagged} unanswered ({exc})"
        from .link import command_result_name
        got = "none" if msg is None else str(int(msg.seq))
        return (f"MISSION_CURRENT {got}: DO_SET_MISSION_CURRENT {flagged} "
                f"{command_result_name(r).removeprefix('MAV_RESULT_').lower()}")
