"""Re-planning in flight (``isac-mission fly --offboard --replan``): a worker thread that re-plans
the rest of the plan while the flight goes on, and the hook that switches the streamed trajectory
(mission mode: :mod:`.replan_mission`, the same loop with an in-flight upload).

:class:`ReplanLoop` is the ``replan=`` hook of :func:`~isac_mission.flight.offboard.fly_offboard`:

* the flight loop calls :meth:`ReplanLoop.setpoint` with the plan clock and the vehicle's local
  position and velocity at every telemetry sample; it returns the set-point of the trajectory in
  force (the plan, or the last applied re-plan) and hands the state to the worker;
* the worker thread checks every ``check_period_s`` (wall clock) whether to re-plan: at the
  ``cadence_s`` (plan clock), or when the predicted delivered rate of the rest -- the plan's
  beams along the trajectory that rejoins the plan from this state within the acceleration
  limit (:func:`~isac_mission.planning.replan.continue_prediction`) -- falls more than
  ``threshold`` (relative) below the plan's own rate over the same instants; then it runs
  :func:`~isac_mission.planning.replan.replan_rest` (time budget ``budget_s``) in a second
  thread and waits at most ``timeout_s`` for it;
* an "improved" re-plan is applied by the flight loop at the next sample: the stream switches to
  the re-planned rest on its own clock (from the instant whose state it was planned for),
  unless the set-point would jump more than ``max_jump_m`` from the vehicle (the re-plan came
  back too late: "stale", not applied);
* a re-plan that fails, raises or times out is logged and the flight continues on the
  trajectory in force. Nothing here ever raises into the flight loop.

Every decision is an event (:func:`~isac_mission.flight.recording.replan.replan_event`) in
:attr:`ReplanLoop.events` and, with a recorder, in ``flight.rrd`` (``replan/...``).
Re-plans are at least ``min_gap_s`` of plan time apart (default two plan slots).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import logging
import math
import threading
import time
import types
from typing import Callable

import numpy as np
import pymap3d

from ..planning import replan as rp
from .offboard import OffboardPlan
from .recording.replan import log_replan, replan_event

log = logging.getLogger(__name__)

#: Default trigger: the predicted rate of the rest this far (relative) below the plan's.
DEFAULT_THRESHOLD = 0.02
#: A re-plan is applied only if the switched set-point is this close to the vehicle [m].
MAX_JUMP_M = 5.0
#: Points per slot of the streamed re-planned trajectory (its flyable smooth path).
STREAM_SUB_SLOTS = 8


@dataclasses.dataclass
class _Active:
    plan: OffboardPlan          # in the vehicle's LOCAL_NED
    offset_s: float             # plan clock at its t = 0
    solution: object            # the Solution it flies (for the next re-plan)


def rest_beam_schedule(plan, rest, tau_r: float, window_slots: float = 3.0):
    """The beams in force along a re-planned rest: a schedule at ``plan``'s spacing along the
    rest's flyable path (:func:`~isac_mission.planning.replan.flight_positions`, its clock 0 =
    plan clock ``tau_r``), each point with ``plan``'s schedule beams of the schedule point
    nearest to it in space among those within ``window_slots`` optimiser slots of its time.

    Why not the re-plan's own beams: they are per optimiser slot (P3 at the slot points, held
    for a whole slot), and held beams are sharp: on quick_px4 in 8 m/s wind they left a worst
    sensing margin of -2.6 dB where the schedule's beams kept -0.02 dB on the same track; a
    dense re-optimised schedule costs ~0.05 s per point (hundreds of points) in flight. The
    rest rejoins the plan's path, so the nearest schedule point is a few metres away at most
    and its beams (optimal there, sensing held over its segment) are what a transmitter that
    knows the re-planned path would use. Returns an object with ``w``, ``Rs``, ``slot_s``,
    ``N``, ``q`` (the path points)."""
    dt = float(plan.slot_s)
    dur = (rest.N - 1) * float(rest.slot_s)
    n = int(math.floor(dur / dt + 1e-9)) + 1
    s = np.arange(n) * dt
    t, pos = rp.flight_positions(rest, max(int(math.ceil(float(rest.slot_s) / dt)), 1))
    path = np.column_stack([np.interp(s, t, pos[:, 0]), np.interp(s, t, pos[:, 1])])
    q = np.asarray(plan.q, dtype=float)
    ti = np.arange(q.shape[0]) * dt
    win = window_slots * rp.FlownPlan.of(plan).dt
    d2 = ((path[:, None, :] - q[None, :, :]) ** 2).sum(-1)
    d2[np.abs(ti[None, :] - (tau_r + s)[:, None]) > win] = np.inf
    idx = np.argmin(d2, axis=1)
    idx[~np.isfinite(d2[np.arange(n), idx])] = q.shape[0] - 1     # past the plan's end
    return types.SimpleNamespace(w=np.asarray(plan.w)[idx], Rs=np.asarray(plan.Rs)[idx],
                                 slot_s=dt, N=n, q=path, index=idx)


class ReplanLoop:
    """Re-planning in flight for :func:`~isac_mission.flight.offboard.fly_offboard` (module doc).
    The rest is planned for :attr:`flight_mode` (:func:`~isac_mission.planning.replan.
    rest_accel_for`: offboard, the vehicle's acceleration norm).

    ``replan_fn`` is :func:`~isac_mission.planning.replan.replan_rest` (a parameter so that a
    test can make it slow or failing); ``recorder`` a :class:`FlightRecorder` or None;
    ``say`` prints a line.
    """

    def __init__(self, sol, *, threshold: float | None = DEFAULT_THRESHOLD,
                 cadence_s: float | None = None, budget_s: float = rp.BUDGET_S,
                 timeout_s: float | None = None, check_period_s: float = 0.25,
                 workers: int | None = None, max_jump_m: float = MAX_JUMP_M,
                 min_gap_s: float | None = None, recorder=None,
                 say: Callable[[str], None] | None = None,
                 replan_fn: Callable = rp.replan_rest) -> None:
        if threshold is None and cadence_s is None:
            raise ValueError("re-planning needs a threshold or a cadence")
        self.sol = sol
        self.threshold = threshold
        self.cadence_s = cadence_s
        self.budget_s = float(budget_s)
        self.timeout_s = 2.0 * float(budget_s) + 5.0 if timeout_s is None else float(timeout_s)
        self.check_period_s = float(check_period_s)
        self.workers = workers
        self.max_jump_m = float(max_jump_m)
        flown = rp.FlownPlan.of(sol)
        self.min_gap_s = 2.0 * flown.dt if min_gap_s is None else float(min_gap_s)
        self.recorder = recorder
        self.say = say or (lambda text: None)
        self.replan_fn = replan_fn
        self.events: list[dict] = []
        self._lock = threading.Lock()
        self._latest: tuple | None = None
        self._pending: tuple | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="replan")
        self._active: _Active | None = None
        self._home = None
        self._t0 = 0.0
        self._last_tau = -math.inf
        # Before the flight: every convex problem of a re-plan built once here and in the beam
        # workers, forked now, before the flight's threads exist (fork-safe); a re-plan in
        # flight then only sets Parameters and re-solves (rp.prepare)
        self.prepare_s = rp.prepare(sol, workers=workers, flight_mode=self.flight_mode)
        # ... and the plan's beams converged at its own path (the start of a re-plan of the
        # plan warm-starts from them: rp.plan_beams); a failure only costs speed
        t = time.perf_counter()
        self.anchors = None
        if getattr(sol, "mode", None) == "mobile":
            try:
                self.anchors = rp.plan_beams(sol, workers=workers)
            except Exception as exc:
                log.warning("plan beams for re-planning not built: %s", exc)
        self.prepare_s += time.perf_counter() - t

    #: How the rest is flown (its acceleration limit): :func:`rp.rest_accel_for`.
    flight_mode = "offboard"

    # ----------------------------------------------------------------- the hook
    def start(self, plan: OffboardPlan, home, t0_s: float = 0.0) -> None:
        """The plan clock starts (``t0_s``: the autopilot time of tau = 0)."""
        self._home = tuple(float(x) for x in home)
        self._t0 = float(t0_s)
        self._active = _Active(plan, 0.0, self.sol)
        self._thread = threading.Thread(target=self._run, name="replan-loop", daemon=True)
        self._thread.start()

    def setpoint(self, tau: float, ned, vel_ned):
        """(position, velocity, acceleration) NED at plan clock ``tau``; hands the state over."""
        ned = np.asarray(ned, dtype=float).copy()
        vel = np.asarray(vel_ned, dtype=float).copy()
        with self._lock:
            self._latest = (float(tau), ned, vel)
            pending, self._pending = self._pending, None
        if pending is not None:
            self._decide(tau, ned, pending)
        a = self._active
        return a.plan.at(tau - a.offset_s)

    @property
    def end_s(self) -> float:
        """Plan clock at which the trajectory in force ends (a late re-plan ends later)."""
        a = self._active
        return a.offset_s + a.plan.duration_s

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(1.0)
        self._pool.shutdown(wait=False, cancel_futures=True)

    # ----------------------------------------------------------------- frames
    def _local(self, ned: np.ndarray, vel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """LOCAL_NED around home -> the scenario's local east / north (and velocity)."""
        lat, lon, h = pymap3d.ned2geodetic(ned[0], ned[1], 0.0, *self._home)
        o = np.asarray(self.sol.origin, dtype=float)
        e, n, _ = pymap3d.geodetic2enu(lat, lon, h, o[0], o[1], o[2])
        return np.array([float(e), float(n)]), np.array([vel[1], vel[0]], dtype=float)

    def _offboard_plan(self, res, vel_ned: np.ndarray) -> OffboardPlan:
        t, pos = rp.flight_positions(res.solution, STREAM_SUB_SLOTS)
        shim = types.SimpleNamespace(q=pos, origin=self.sol.origin, altitude_m=self.sol.altitude_m,
                                     slot_s=float(t[1] - t[0]) if len(t) > 1 else 1.0)
        plan = OffboardPlan.from_solution(shim, self._home)
        vel = plan.vel_ned.copy()
        vel[0, :2] = vel_ned[:2]            # it leaves with the vehicle's velocity, not at rest
        return dataclasses.replace(plan, vel_ned=vel)

    def _prepare(self, res, vel_ned: np.ndarray, tau: float, reason: str) -> tuple:
        """What the flight loop applies for an improved re-plan (here: the streamed rest)."""
        return (res, self._offboard_plan(res, vel_ned), tau, reason)

    # ----------------------------------------------------------------- events
    def _event(self, tau: float, reason: str, res, applied: bool, note: str = "",
               rest_q=None) -> None:
        ev = replan_event(self._t0 + tau, reason, res, applied, note)
        ev["plan_clock_s"] = float(tau)
        self.events.append(ev)
        self.say(f"re-plan at t = {tau:.1f} s ({reason}): {ev.get('status')}, "
                 f"{'applied' if applied else 'not applied'}"
                 f"{': ' + note if note else ''}")
        if self.recorder is not None:
            try:
                log_replan(self.recorder, ev, rest_q)
            except Exception as exc:         # a recording problem never stops the flight
                log.warning("could not record a re-plan: %s", exc)

    def _decide(self, tau: float, ned: np.ndarray, pending: tuple) -> None:
        """Apply a finished re-plan at the flight loop's sample (or say why not)."""
        res, plan, tau_r, reason = pending
        p, _, _ = plan.at(tau - tau_r)
        jump = float(np.linalg.norm(p[:2] - ned[:2]))
        if jump > self.max_jump_m:
            self._event(tau, reason, res, False, f"stale: the set-point would jump {jump:.1f} m "
                        f"(> {self.max_jump_m:g} m)")
            return
        self._active = _Active(plan, tau_r, res.solution)
        self._beams_switch(tau, res.solution, tau_r)
        self._event(tau, reason, res, True, f"planned for t = {tau_r:.1f} s, set-point "
                    f"{jump:.1f} m from the vehicle", rest_q=res.solution.q)

    def _beams_switch(self, tau: float, rest, tau_r: float) -> None:
        """The re-plan's beams (:func:`rest_beam_schedule`) are in force from plan clock ``tau``
        on (in the recording)."""
        if self.recorder is None:
            return
        try:
            self.recorder.log_replan_beams(self._t0 + tau, rest_beam_schedule(self.sol, rest, tau_r),
                                           tau_r)
        except Exception as exc:              # a recording problem never stops the flight
            log.warning("could not record the re-plan's beams: %s", exc)

    # ----------------------------------------------------------------- the worker
    def _trigger(self, tau: float, p: np.ndarray, v: np.ndarray, a: _Active) -> str | None:
        if tau - self._last_tau < self.min_gap_s:
            return None
        if self.cadence_s is not None and tau - max(self._last_tau, 0.0) >= self.cadence_s:
            return f"cadence {self.cadence_s:g} s"
        if self.threshold is None:
            return None
        pred, plan_rate = rp.continue_prediction(a.solution, tau - a.offset_s, p, v,
                                                 flight_mode=self.flight_mode)
        if not (math.isfinite(plan_rate) and plan_rate > 0):
            return None
        short = 1.0 - pred / plan_rate if math.isfinite(pred) else 1.0
        if short > self.threshold:
            return (f"predicted rest {pred:.4g} bps/Hz, {100 * short:.1f} % below the plan's "
                    f"{plan_rate:.4g}")
        return None

    def _run(self) -> None:
        while not self._stop.wait(self.check_period_s):
            try:
                self._check()
            except Exception as exc:          # never into the flight: log and go on
                log.warning("re-plan check failed: %s", exc)

    def _check(self) -> None:
        with self._lock:
            st = self._latest
        if st is None or self._pending is not None:
            return
        tau, ned, vel = st
        a = self._active
        p, v = self._local(ned, vel)
        reason = self._trigger(tau, p, v, a)
        if reason is None:
            return
        self._last_tau = tau
        fut = self._pool.submit(self.replan_fn, a.solution, tau - a.offset_s, p, v,
                                budget_s=self.budget_s, workers=self.workers,
                                flight_mode=self.flight_mode,
                                anchors=self.anchors if a.solution is self.sol else None)
        t_wall = time.perf_counter()
        try:
            res = fut.result(timeout=self.timeout_s)
        except concurrent.futures.TimeoutError:
            self._event(tau, reason, None, False, f"timeout: no result within "
                        f"{self.timeout_s:g} s; flying on")
            return
        except Exception as exc:
            self._event(tau, reason, None, False, f"failed: {type(exc).__name__}: "
                        f"{str(exc).splitlines()[0] if str(exc) else ''}; flying on")
            return
        if res.improved:
            try:
                pending = self._prepare(res, vel, tau, reason)
            except Exception as exc:          # e.g. the rest cannot be compiled: fly on
                self._event(tau, reason, res, False, f"not applied: {type(exc).__name__}: "
                            f"{str(exc).splitlines()[0] if str(exc) else ''}; flying on")
                return
            with self._lock:
                self._pending = pending
        else:
            self._event(tau, reason, res, False, f"{res.reason} ({time.perf_counter() - t_wall:.2f} s)")
