"""Re-planning the rest of a flight from the vehicle's current state (issue 18, item 4).

In flight the vehicle is rarely where the plan is (wind, tracking lag). :func:`replan_rest`
plans the remaining slots of the current plan again from the current plan time, position and
velocity, with the same dynamics-aware P2 (Algorithm 1, re-optimised acceptance) on a shorter
horizon, warm-started from the current plan, under a time budget.

The remaining horizon
---------------------
Let the plan (sparse, N slots of dt) be at plan time t (slot instants n dt) and R = (N - 1) dt - t
the time left. The rest is m = round(R / (k dt)) steps of dt' = R / m (so it ends when the plan
ends; k = ``step_slots`` plan slots per step, :data:`STEP_SLOTS`),
points q'[0..m] at t + i dt', with

* q'[0] = p, the vehicle's position now, and q'[m] = q^F (eq. 12);
* speed ||q'[k+1] - q'[k]|| <= V_max dt' (eq. 13);
* with ``max_accel_mps2``, ||v'[k] - v'[k-1]|| <= A dt' for k = 0 .. m with v'[-1] = v, the
  vehicle's velocity now (in place of the plan's rest at departure), and the rest at the end
  v'[m] = 0 (:mod:`~isac_mission.model.dynamics`): :class:`AccelerationFromState`. A is the
  vehicle's ``max_accel_mps2`` offboard and the plan's ``plan_accel_mps2`` (0.85 A / sqrt 2) in
  PX4's mission mode, which flies the rest through its per-axis smoothing (:func:`rest_accel_for`);
* the sensing constraints (14a) at every slot (beams by P3 per slot, as in P6).

When the end cannot be reached on time from this state, the rest takes up to MAX_LATE_STEPS more
plan slots (as a mission would arrive late).

Start (warm start): the *rejoin* trajectory -- the feasible trajectory closest to the plan
(min sum_k ||q'[k] - q_plan(t + k dt')||, one small SOCP): the first steps rejoin the plan within
the acceleration limit from the current state, then it follows the plan. Its beams are P3 per
inner slot to the planner's tolerance, warm-started from the plan's beams in force at that time
or, with the :func:`plan_beams` made before the flight, from the beams converged at the nearest
point of the plan's path: a rest point on such a point (the rejoined part of the rest when its
instants fall on the plan's) keeps them without a solve, so the start costs only the slots the
rejoin moves (slot 0 and the end never move and keep the plan's beams). "Continuing the current plan" is
this trajectory with these beams; the re-plan improves on it with Algorithm 1's trust-region
steps (P8.l, re-optimised acceptance, :func:`trust_region.reoptimising_loop`; the trial beams
capped at BEAM_ITERS warm SCA iterations per slot), so the re-planned rest is never worse than
continuing (the loop only accepts improvements; checked).

Budget: before each trust-region round, the elapsed time plus the last round's duration (the
first: the start's, scaled by the iteration count) is compared with ``budget_s``; when it would
not fit, the loop ends with the best iterate so far (feasible by construction). The start always
runs. Objectives are the mean over the future slots k = 1 .. m of the weighted sum rate (eq. 8)
[bps/Hz]; the slot at "now" is the same in every candidate.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import Any

import cvxpy as cp
import numpy as np

from ..analysis import delivered
from ..conic import solve_checked
from ..errors import InfeasibleProblem, SolverFailed
from ..model import dynamics, vehicle
from ..model.scenario import Scenario
from ..solution import Solution
from .trajectory import gradients
from .trajectory.gradients import (sensing_multiplier_grad, slot_objective_and_grad,
                                   slot_objectives, slot_sensing_ok)
from ..beams import min_sensing_power, optimize_beams
from ..parallel import default_workers, pmap
from .trajectory.slots import BEAM_RTOL, BeamRound, FullPowerSensing, _key, assemble_round
from .trajectory.subproblems import p8_trial
from .trajectory.trust_region import reoptimising_loop

#: Default time budget of one re-plan [s] (the loop returns its best iterate when it runs out).
BUDGET_S = 2.0
#: SCA iterations per slot beam solve in a trust-region round of a re-plan (warm-started from the
#: slot's current beams; one step is ~0.03 s on paper.toml at M = 12 on an idle core). One step
#: under-estimates a trial's gain (its beams are not converged), so the loop accepts less than
#: it could, never more: on paper_px4 the trajectories so accepted gain more with converged
#: beams than predicted (benchmarks/RESULTS.md, fourth session).
BEAM_ITERS = 1
#: Plan slots per step of the rest: every beam solve of the start and of a round is one step, so
#: 2 halves a re-plan's work (paper_px4: the start alone at one slot per step filled 0.1 x the
#: reference job at load 3, no round fitted); the rest's rate and sensing are then held at every
#: other plan instant. Falls back to one slot when fewer than MIN_STEPS steps would be left.
STEP_SLOTS = 2
#: Initial trust-region radius of a re-plan, as a fraction of the step's largest displacement
#: V dt' (the planner's TR_INIT_FRAC is 0.5): the start is the converged plan rejoined, and on
#: paper_px4 a first trial at 0.5 V dt' (20 m) was always rejected, one at 5 m accepted.
TR_INIT_FRAC = 0.125
#: ... and for the start (the rejoin trajectory: "continue"), to the planner's tolerance.
START_BEAM_ITERS = 50
#: Points per plan slot of the plan beams (:func:`plan_beams`): the plan's instants and the
#: midpoints between them, so that a rest instant that falls between plan instants (a re-plan
#: in flight starts at any time) is at most a quarter slot from the nearest one.
ANCHOR_POINTS_PER_SLOT = 2
#: A rest point this close to a plan-beams point [m] is moved onto it and keeps its converged
#: beams without a solve (the rejoin trajectory meets the plan to solver round-off, ~1e-10 m,
#: wherever it has rejoined it; REJOIN_MARGIN leaves room for the move in the limits).
ANCHOR_SNAP_M = 1e-6
#: Fewest steps a re-plan is made for (a shorter rest is flown as planned).
MIN_STEPS = 3
#: At most this many plan slots late when the end cannot be reached on time from the state.
MAX_LATE_STEPS = 3
#: Relative tightening of the rejoin trajectory's speed / acceleration bounds, so that solver
#: round-off never shows up as a violation of the exact checks (CHECK_RTOL = 1e-9).
REJOIN_MARGIN = 1e-5
#: Statuses of :class:`ReplanResult`: a re-plan is worth applying only when "improved".
STATUSES = ("improved", "no gain", "too late", "infeasible", "failed")


# ---------------------------------------------------------------------------------------------
# The acceleration limit with the current velocity instead of the rest at departure
# ---------------------------------------------------------------------------------------------

class AccelerationFromState(vehicle.AccelerationLimit):
    """||v[n] - v[n-1]|| <= A dt for n = 0 .. N-1 with v[-1] = ``v0_mps`` (the vehicle's velocity
    now) and v[N-1] = 0 (rest at the end): ||(D2 q)[n] - c[n]|| <= A dt^2 with c[0] = v0 dt.

    Compiled like :class:`vehicle.AccelerationLimit` (same cvxpy form, its ``base`` Parameter
    = D2 q^l - c), so the convex trajectory step is unchanged.
    """

    def __init__(self, max_accel_mps2: float, slot_s: float, v0_mps) -> None:
        super().__init__(max_accel_mps2, slot_s)
        self.v0_mps = np.asarray(v0_mps, dtype=float).reshape(2)

    def _shifted(self, q: np.ndarray) -> np.ndarray:
        q = np.atleast_2d(np.asarray(q, dtype=float))
        d2 = dynamics.second_difference_matrix(q.shape[0]) @ q
        d2[0] -= self.v0_mps * self.slot_s
        return d2

    def second_differences_m(self, q: np.ndarray) -> np.ndarray:   # type: ignore[override]
        q = np.atleast_2d(np.asarray(q, dtype=float))
        if q.shape[0] < 2:
            return np.zeros(q.shape[0])
        return np.linalg.norm(self._shifted(q), axis=1)

    def violations(self, q: np.ndarray, rtol: float) -> list[str]:
        a = self.second_differences_m(q) / self.slot_s ** 2
        return [f"point {n}: acceleration {a[n]:.6g} m/s^2 > max_accel_mps2 "
                f"{self.max_accel_mps2:g}" for n in np.flatnonzero(
                    a > self.max_accel_mps2 * (1 + rtol))]

    def set_parameters(self, params: dict, q: np.ndarray) -> None:
        d2 = self._shifted(q)
        params["base"].value = d2
        params["amax"].value = max(self.max_d2_m * (1.0 - vehicle.ACCEL_MARGIN),
                                   float(np.linalg.norm(d2, axis=1).max()))


@dataclasses.dataclass(frozen=True, eq=False)
class RestScenario(Scenario):
    """The scenario of the remaining horizon: ``start_m`` = the position now, the slots of the
    rest, and the vehicle's velocity now as the state the first step leaves from.

    ``rest_accel_mps2``: the acceleration-norm limit the rest is planned with (None: the
    vehicle's ``max_accel_mps2``, :func:`rest_accel_for`)."""

    initial_velocity_mps: tuple = (0.0, 0.0)
    rest_accel_mps2: float | None = None

    @property
    def rest_accel(self) -> float | None:
        """The acceleration-norm limit of the rest [m/s^2] (None: kinematic)."""
        if self.max_accel_mps2 is None:
            return None
        return self.max_accel_mps2 if self.rest_accel_mps2 is None else self.rest_accel_mps2

    @functools.cached_property
    def vehicle_limits(self) -> tuple:
        if self.rest_accel is None:
            return (vehicle.SpeedLimit(self.max_speed_mps, self.slot_s),)
        return (vehicle.SpeedLimit(self.max_speed_mps, self.slot_s),
                AccelerationFromState(self.rest_accel, self.slot_s,
                                      self.initial_velocity_mps))


def rest_accel_for(sc: Scenario, flight_mode: str) -> float | None:
    """The acceleration-norm limit a rest is planned with [m/s^2] for ``flight_mode``:

    * ``"mission"``: :attr:`Scenario.plan_accel_mps2` (0.85 A / sqrt 2), as the plan itself: PX4
      flies the uploaded rest through FlightTaskAuto's per-axis smoothing at MPC_ACC_HOR =
      A / sqrt(2) (:data:`vehicle.PX4_AXIS_FACTOR`), so a rest at A would be flown late;
    * ``"offboard"``: the vehicle's A. An offboard set-point (position, velocity and
      acceleration feed-forward) goes straight to mc_pos_control's PositionControl: no flight
      task smooths it, the velocity is capped as a norm (MPC_XY_VEL_MAX, ControlMath::
      constrainXY) and the acceleration only through the tilt limit (ControlMath::limitTilt,
      MPC_TILTMAX_AIR); MPC_ACC_HOR is not applied, per axis or otherwise.
    """
    if flight_mode == "mission":
        return sc.plan_accel_mps2
    if flight_mode == "offboard":
        return sc.max_accel_mps2
    raise ValueError(f"flight_mode: 'mission' or 'offboard', got {flight_mode!r}")


def rest_scenario(sc: Scenario, position_m, velocity_mps, steps: int,
                  remaining_s: float, accel_mps2: float | None = None) -> RestScenario:
    """The :class:`RestScenario` of ``steps`` steps over ``remaining_s`` from ``position_m``,
    planned at the acceleration-norm limit ``accel_mps2`` (None: ``sc.max_accel_mps2``)."""
    dt = float(remaining_s) / int(steps)
    base = sc.replace(slots=int(steps) + 1, duration_s=dt * (int(steps) + 1))
    fields = {f.name: getattr(base, f.name) for f in dataclasses.fields(Scenario)}
    fields["start_m"] = np.asarray(position_m, dtype=float).reshape(2).copy()
    return RestScenario(**fields, initial_velocity_mps=tuple(
        float(x) for x in np.asarray(velocity_mps, dtype=float).reshape(2)),
        rest_accel_mps2=None if accel_mps2 is None else float(accel_mps2))


# ---------------------------------------------------------------------------------------------
# The plan being flown
# ---------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True, eq=False)
class FlownPlan:
    """The solution being flown on its own clock (``sol.q[i]`` at ``i sol.slot_s``) and its
    sparse optimiser plan (``q`` at ``n dt``); ``offset_s`` = sparse time - flown time."""

    sol: Solution
    q: np.ndarray
    dt: float
    offset_s: float

    @classmethod
    def of(cls, sol: Solution) -> "FlownPlan":
        d = sol.diagnostics
        if "plan_q" in d:                       # a beam schedule (beams.schedule.with_schedule)
            return cls(sol, np.asarray(d["plan_q"], dtype=float), float(d["plan_slot_s"]),
                       float(d.get("plan_time_offset_s", -0.5 * float(d["plan_slot_s"]))))
        return cls(sol, np.asarray(sol.q, dtype=float), float(sol.slot_s), 0.0)

    @property
    def end_s(self) -> float:
        """Sparse plan time of the last slot, (N - 1) dt."""
        return (self.q.shape[0] - 1) * self.dt

    def position(self, t_s) -> np.ndarray:
        """The sparse plan's positions at sparse times ``t_s`` (linear, held at the ends)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        tn = np.arange(self.q.shape[0]) * self.dt
        return np.column_stack([np.interp(t, tn, self.q[:, 0]), np.interp(t, tn, self.q[:, 1])])

    def beams_index(self, t_s) -> np.ndarray:
        """Index of the flown solution's beams in force at sparse times ``t_s``."""
        return delivered.beams_in_force(self.sol, np.asarray(t_s, dtype=float) - self.offset_s)


# ---------------------------------------------------------------------------------------------
# Rejoin trajectory (the warm start and the "continue" baseline)
# ---------------------------------------------------------------------------------------------

@functools.lru_cache(maxsize=None)
def _rejoin_problem(n_points: int, accel: bool):
    """min sum_k ||q[k] - target[k]|| s.t. q[0] = p, q[-1] = end, speed, acceleration (DPP)."""
    q = cp.Variable((n_points, 2), name="q")
    par = {"target": cp.Parameter((n_points, 2), name="target"),
           "p0": cp.Parameter(2, name="p0"), "end": cp.Parameter(2, name="end"),
           "vstep": cp.Parameter(nonneg=True, name="vstep")}
    cons = [q[0] == par["p0"], q[n_points - 1] == par["end"],
            cp.norm(q[1:] - q[:-1], 2, axis=1) <= par["vstep"]]
    if accel:
        par["v0dt"] = cp.Parameter(2, name="v0dt")
        par["amax"] = cp.Parameter(nonneg=True, name="amax")
        d2 = dynamics.second_difference_matrix(n_points) @ q
        cons += [cp.norm(d2[0] - par["v0dt"], 2) <= par["amax"],
                 cp.norm(d2[1:], 2, axis=1) <= par["amax"]]
    prob = cp.Problem(cp.Minimize(cp.sum(cp.norm(q[1:] - par["target"][1:], 2, axis=1))), cons)
    return prob, q, par


def rejoin_trajectory(sub: RestScenario, target_m: np.ndarray) -> np.ndarray:
    """The trajectory of ``sub`` closest to ``target_m`` (the plan at the rest's instants).

    Raises InfeasibleProblem when no trajectory meets the limits from this state (e.g. the end
    is out of reach at the acceleration limit).
    """
    n = sub.slots
    accel = sub.rest_accel is not None
    prob, q, par = _rejoin_problem(n, accel)
    par["target"].value = np.asarray(target_m, dtype=float)
    par["p0"].value = sub.start_m
    par["end"].value = sub.end_m
    par["vstep"].value = sub.max_step_m * (1 - REJOIN_MARGIN)
    if accel:
        par["v0dt"].value = np.asarray(sub.initial_velocity_mps) * sub.slot_s
        par["amax"].value = sub.rest_accel * sub.slot_s ** 2 * (1 - REJOIN_MARGIN)
    try:
        solve_checked(prob, "rejoin trajectory")
    except SolverFailed as exc:
        raise InfeasibleProblem(f"no trajectory from the current state meets the vehicle "
                                f"limits over the rest ({exc})") from None
    out = np.asarray(q.value, dtype=float).copy()
    out[0], out[-1] = sub.start_m, sub.end_m
    bad = [m for lim in sub.vehicle_limits for m in lim.violations(out, vehicle.CHECK_RTOL)]
    if bad:
        raise InfeasibleProblem(f"rejoin trajectory breaks a vehicle limit: {bad[0]}")
    return out


def _rejoin(flown: "FlownPlan", sc: Scenario, p: np.ndarray, v: np.ndarray, m: int, dt2: float,
            t_now: float, accel_mps2: float | None = None, late_step_s: float | None = None):
    """(rest scenario, its sparse times, rejoin trajectory, slots late). When the end cannot be
    reached on time from this state, the rest arrives up to MAX_LATE_STEPS steps of
    ``late_step_s`` (default one plan slot) late (as a mission would) rather than not at all."""
    late = 0
    while True:
        times = t_now + np.arange(m + 1) * dt2
        sub = rest_scenario(sc, p, v, m, m * dt2, accel_mps2)
        try:
            return sub, times, rejoin_trajectory(sub, flown.position(times)), late
        except InfeasibleProblem:
            if late >= MAX_LATE_STEPS:
                raise
            late += 1
            m, dt2 = m + 1, flown.dt if late_step_s is None else float(late_step_s)


def _anchored_start(anchors: PlanBeams, sub: RestScenario, q0: np.ndarray, warm: tuple,
                    full: FullPowerSensing | None):
    """(rejoin points, warm beams (w, R, sensing_dual), reuse mask) of the start from the plan
    beams: each rest point takes the converged beams of the nearest plan-beams point; a point
    within ANCHOR_SNAP_M of it is moved onto it (so that its beams are exactly P3's there,
    sensing included) and keeps them without a solve, with the
    full-power sensing covariance seeding ``full``. The move is undone if it would break a
    vehicle limit (it cannot within REJOIN_MARGIN; checked)."""
    idx, dist = anchors.nearest(q0)
    have = idx >= 0
    have[0] = False             # now: outside the reported rates, as in every candidate
    w, R = np.array(warm[0], dtype=complex), np.array(warm[1], dtype=complex)
    lam = np.zeros((len(q0), anchors.sensing_dual.shape[1]))
    w[have], R[have], lam[have] = (anchors.w[idx[have]], anchors.R[idx[have]],
                                   anchors.sensing_dual[idx[have]])
    snap = have & (dist <= ANCHOR_SNAP_M)
    snap[-1] = False            # the end point q^F is exact
    q = q0.copy()
    q[snap] = anchors.q[idx[snap]]
    if any(lim.violations(q, vehicle.CHECK_RTOL) for lim in sub.vehicle_limits):
        q, snap = q0, np.zeros(len(q0), bool)
    if full is not None and anchors.full is not None:
        for n in np.flatnonzero(snap):
            full.cache[_key(q[n], None)] = anchors.full[idx[n]]
    return q, (w, R, lam), snap


def continue_prediction(plan: Solution, time_s: float, position_m, velocity_mps,
                        flight_mode: str = "offboard") -> tuple[float, float]:
    """(rate of continuing the plan from this state, the plan's own rate) over the rest
    [bps/Hz]: the rejoin trajectory flown with the plan's beams in force at each instant, vs the
    plan at its own positions. (nan, nan) when too little is left; (-inf, plan) when no
    trajectory from this state meets the limits (at :func:`rest_accel_for` ``flight_mode``).
    Cheap (one small SOCP): the trigger."""
    accel_mps2 = rest_accel_for(plan.scenario, flight_mode)
    flown = FlownPlan.of(plan)
    rest = rest_instants(flown, time_s)
    if rest is None:
        return math.nan, math.nan
    m, dt2, t_now = rest
    plan_rate = float(plan_rest_rate(flown, t_now + np.arange(1, m + 1) * dt2).mean())
    p = np.asarray(position_m, dtype=float).reshape(2)
    v = np.asarray(velocity_mps, dtype=float).reshape(2)
    try:
        sub, times, q0, _ = _rejoin(flown, plan.scenario, p, v, m, dt2, t_now, accel_mps2)
    except InfeasibleProblem:
        return -math.inf, plan_rate
    idx = flown.beams_index(times[1:])
    return float(delivered.evaluate(plan, idx, q0[1:])[0].mean()), plan_rate


# ---------------------------------------------------------------------------------------------
# Per-slot beams with a capped number of SCA iterations (P6 for the re-plan)
# ---------------------------------------------------------------------------------------------

def _slot_beams_capped(item, sc: Scenario, method: str, design: str, max_iter: int,
                       rtol: float = BEAM_RTOL):
    """P3 at one slot, warm-started, at most ``max_iter`` SCA iterations (as slots._slot_beams)."""
    q, warm = item
    full = None
    try:
        sens = None
        if sc.gamma > 0:
            # the sensing SDP here, once: P3 needs it, and its full-power covariance is the
            # sensing row of the next trajectory step (FullPowerSensing), so it goes back too
            sens = min_sensing_power(sc, q, method)
            full = sens.full_power(sc.max_power_w)
        r = optimize_beams(sc, q, method=method, design=design, warm=warm, rtol=rtol,
                           max_iter=max_iter, sensing=sens)
    except (InfeasibleProblem, SolverFailed) as exc:
        return None, None, 0, type(exc).__name__, None, full
    return r.w, r.R, r.iterations, r.status, r.sensing_dual, full


def capped_beam_round(sc: Scenario, q: np.ndarray, design: str, warm: tuple, *,
                      only: np.ndarray | None = None, method: str = "fast",
                      workers: int | None = None, max_iter: int = 2,
                      full: FullPowerSensing | None = None, rtol: float = BEAM_RTOL) -> BeamRound:
    """P6 at ``q`` warm-started from ``warm`` = (w, R[, sensing_dual]) per slot, each slot capped
    at ``max_iter`` SCA iterations (the warm beams are the plan's or the previous round's, a
    few steps track them), across processes; slots outside ``only`` keep ``warm``. A slot whose
    problem is infeasible (Gamma_max(q) < Gamma) or fails keeps its warm beams and is marked not
    feasible. The full-power sensing covariances computed on the way seed ``full``'s cache."""
    t0 = time.perf_counter()
    N = q.shape[0]
    todo = np.ones(N, bool) if only is None else np.asarray(only, bool)
    idx = np.flatnonzero(todo)
    fn = functools.partial(_slot_beams_capped, sc=sc, method=method, design=design,
                           max_iter=int(max_iter), rtol=float(rtol))
    res = pmap(fn, [(q[n], (warm[0][n], warm[1][n])) for n in idx], workers=workers,
               description="re-plan beams") if idx.size else []
    if full is not None:
        for n, r in zip(idx, res):
            if r[5] is not None:
                full.cache[_key(q[n], None)] = r[5]
    return assemble_round(sc, N, warm, ((n, r[:5]) for n, r in zip(idx, res)),
                          solved=int(idx.size), t0=t0)


# ---------------------------------------------------------------------------------------------
# The plan's beams converged at its own positions (the start's warm start, built before flight)
# ---------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True, eq=False)
class PlanBeams:
    """P3 beams converged (START_BEAM_ITERS, the planner's tolerance) at points of the sparse
    plan's path: ``times_s`` (P,) sparse plan times, ``q`` (P, 2) the plan's positions there,
    ``w``, ``R``, ``sensing_dual`` the beams and sensing multipliers, ``full`` (P, M, M) the
    full-power sensing covariances (P9) or None without sensing, ``ok`` (P,) the solve
    succeeded; ``iter_s`` the mean wall time of one SCA iteration of a slot here [s].

    Why: a flown plan is a beam schedule (segment beams along the predicted PX4 flight, a
    different problem at positions 0.4-2.7 m off the plan's on paper_px4), so warm-started from
    it, the start's P3 took 3-10 SCA iterations per slot even where the rejoin trajectory is
    the plan; from these, a slot on the plan needs no solve and a moved one starts from the
    converged beams of the nearest plan point."""

    plan: Solution
    plan_slot_s: float
    times_s: np.ndarray
    q: np.ndarray
    w: np.ndarray
    R: np.ndarray
    sensing_dual: np.ndarray
    full: np.ndarray | None
    ok: np.ndarray
    gamma: float
    iter_s: float

    def nearest(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(index of the plan-beams point nearest to each of ``q`` (n, 2), -1 when none is
        usable; the distance [m], inf for -1). Nearest in space, at any plan time: P3 depends
        on the position only (a vehicle behind the plan is nearest to where the plan was)."""
        q = np.asarray(q, dtype=float).reshape(-1, 2)
        d = np.linalg.norm(q[:, None, :] - self.q[None, :, :], axis=-1)
        d[:, ~self.ok] = np.inf
        idx = np.argmin(d, axis=1)
        dist = d[np.arange(len(q)), idx]
        idx[~np.isfinite(dist)] = -1
        return idx, dist


def plan_beams(plan: Solution, *, workers: int | None = None, method: str = "fast",
               points_per_slot: int = ANCHOR_POINTS_PER_SLOT) -> PlanBeams:
    """:class:`PlanBeams` of ``plan`` at ``points_per_slot`` points per sparse slot (its instants
    and the points between them on its path), each P3 warm-started from the flown beams in
    force there, as the start does, across ``workers`` processes (before the flight)."""
    t0 = time.perf_counter()
    flown = FlownPlan.of(plan)
    P = max(int(points_per_slot), 1)
    times = np.arange((flown.q.shape[0] - 1) * P + 1) * (flown.dt / P)
    q = flown.position(times)
    idx = flown.beams_index(times)
    idx[-1] = plan.N - 1
    gamma = plan.gamma if plan.design != "comm-only" else 0.0
    design = "comm-only" if gamma <= 0 else "isac"
    sc = plan.scenario if gamma == plan.scenario.gamma else plan.scenario.replace(gamma=gamma)
    fn = functools.partial(_slot_beams_capped, sc=sc, method=method, design=design,
                           max_iter=START_BEAM_ITERS)
    res = pmap(fn, [(q[n], (plan.w[i], plan.Rs[i])) for n, i in enumerate(idx)],
               workers=workers, description="plan beams")
    n = len(times)
    w = np.array(plan.w[idx], dtype=complex)
    R = np.array(plan.Rs[idx], dtype=complex)
    lam = np.zeros((n, sc.J))
    full = np.zeros((n, sc.M, sc.M), complex) if gamma > 0 else None
    ok = np.zeros(n, bool)
    its = 0
    for k, r in enumerate(res):
        if r[0] is None:
            continue
        w[k], R[k], its = r[0], r[1], its + int(r[2])
        if r[4] is not None:
            lam[k] = r[4]
        if full is not None:
            if r[5] is None:
                continue
            full[k] = r[5]
        ok[k] = True
    # ... and only where the beams meet sensing exactly (a reused slot is not re-checked by P3)
    if gamma > 0:
        ok &= slot_sensing_ok(sc, q, w, R, gamma)
    nw = default_workers() if workers is None else max(1, int(workers))
    iter_s = (time.perf_counter() - t0) * min(nw, n) / max(its, 1)
    return PlanBeams(plan, flown.dt, times, q, w, R, lam, full, ok, gamma, iter_s)


# ---------------------------------------------------------------------------------------------
# Built before the flight
# ---------------------------------------------------------------------------------------------

def _warm_slot(item, sc: Scenario, method: str, design: str) -> int:
    """One slot's sensing and beam problems solved once in this process (cvxpy compiles each
    problem at its first solve and keeps it: :func:`prepare`)."""
    q, warm = item
    try:
        r = _slot_beams_capped((q, warm), sc, method, design, START_BEAM_ITERS)
    except Exception:               # a warm-up only: the re-plan reports its own failures
        return -1
    return int(r[2])


def prepare(plan: Solution, *, workers: int | None = None, method: str = "fast",
            flight_mode: str = "offboard") -> float:
    """Build, before the flight, every convex problem a re-plan of ``plan`` solves, so that a
    re-plan in flight only sets Parameters (DPP) and re-solves (returns the wall time [s]).

    In this process: the rejoin SOCP and the trust-region step (P8.l) for every rest length a
    re-plan can meet (MIN_STEPS .. N - 1 steps, + MAX_LATE_STEPS late), each solved once on a
    trivial instance (cvxpy compiles a problem at its first solve; the parameters differ per
    re-plan, the structure does not). In each of the ``workers`` kept pool processes (forked
    now if they are not up, after the builds above, so they inherit them) and here: the slot
    sensing problem and the beam problems (P3, fast method, each active-set size met) by one
    converged warm solve at plan points. The pool stays up for the flight
    (:mod:`~isac_mission.parallel`)."""
    t0 = time.perf_counter()
    if plan.mode != "mobile":
        return 0.0
    sc = plan.scenario
    flown = FlownPlan.of(plan)
    accel = rest_accel_for(sc, flight_mode)
    gamma = plan.gamma if plan.design != "comm-only" else 0.0
    design = "comm-only" if gamma <= 0 else "isac"
    end = np.asarray(sc.end_m, dtype=float)
    N = flown.q.shape[0]
    for m in range(MIN_STEPS, N + MAX_LATE_STEPS):
        sub = rest_scenario(sc, end, (0.0, 0.0), m, m * flown.dt, accel)
        if gamma != sub.gamma:
            sub = sub.replace(gamma=gamma)
        q = np.repeat(end[None, :], m + 1, axis=0)
        try:
            rejoin_trajectory(sub, q)
            sb = None
            if gamma > 0:
                sb = (np.zeros((m + 1, sc.K, sc.M), complex),
                      np.repeat(np.asarray(plan.Rs[-1:]), m + 1, axis=0))
            p8_trial(sub, q, np.ones((m + 1, 2)), np.zeros(m + 1), gamma, sb)
        except (InfeasibleProblem, SolverFailed):     # a warm-up only
            pass
    n = default_workers() if workers is None else max(1, int(workers))
    ks = np.linspace(0, plan.N - 1, max(2 * n, 2)).round().astype(int)
    items = [(np.asarray(plan.q[k], dtype=float), (plan.w[k], plan.Rs[k])) for k in ks]
    fn = functools.partial(_warm_slot, sc=sc if gamma == sc.gamma else sc.replace(gamma=gamma),
                           method=method, design=design)
    fn(items[0])                      # here too: a round with one slot runs in this process
    if n > 1:
        pmap(fn, items, workers=n, description="re-plan warm-up")
    return time.perf_counter() - t0


# ---------------------------------------------------------------------------------------------
# The re-plan
# ---------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True, eq=False)
class ReplanResult:
    """Outcome of :func:`replan_rest`.

    status : one of :data:`STATUSES`; only "improved" is worth applying
    reason : one line (why it failed, or how the loop stopped)
    plan_time_s : the flown solution's clock at "now" (where the rest starts)
    solution : the re-planned rest (``mode="mobile"``, points at ``k slot_s`` after now,
        q[0] = the position now), None unless status is "improved" or "no gain"
    continued : the rejoin trajectory with its beams ("continue the current plan"), or None
    predicted_rate, continue_rate : mean weighted sum rate over the future slots [bps/Hz]
    plan_rate : the plan's own rate over the same instants at its own positions and beams
    continue_plan_beams_rate : the rejoin trajectory flown with the plan's beams in force (what
        continuing delivers without re-optimising any beam)
    predicted_gain : predicted_rate - continue_rate [bps/Hz] (>= 0)
    solve_s : wall time of the call [s]; rounds : trust-region rounds; budget_hit : the loop
        ended on the time budget; stages_s : wall time per stage [s] ("rejoin": the rejoin SOCP,
        "start": the beams at it, "rounds": the trust-region loop)
    """

    status: str
    reason: str
    plan_time_s: float
    solution: Solution | None = None
    continued: Solution | None = None
    predicted_rate: float = math.nan
    continue_rate: float = math.nan
    plan_rate: float = math.nan
    continue_plan_beams_rate: float = math.nan
    predicted_gain: float = 0.0
    solve_s: float = 0.0
    stages_s: dict = dataclasses.field(default_factory=dict)
    rounds: int = 0
    budget_hit: bool = False

    @property
    def improved(self) -> bool:
        return self.status == "improved"

    def as_dict(self) -> dict[str, Any]:
        return {"status": self.status, "reason": self.reason, "plan_time_s": self.plan_time_s,
                "predicted_rate": self.predicted_rate, "continue_rate": self.continue_rate,
                "plan_rate": self.plan_rate,
                "continue_plan_beams_rate": self.continue_plan_beams_rate,
                "predicted_gain": self.predicted_gain,
                "solve_s": self.solve_s, "rounds": self.rounds, "budget_hit": self.budget_hit,
                "stages_s": dict(self.stages_s)}


def rest_instants(flown: FlownPlan, time_s: float, step_slots: int = 1
                  ) -> tuple[int, float, float] | None:
    """(steps m, step dt', sparse time now) of the rest at flown time ``time_s``, each step about
    ``step_slots`` plan slots (one slot when that leaves fewer than :data:`MIN_STEPS` steps);
    None when fewer than :data:`MIN_STEPS` plan slots are left."""
    t = float(time_s) + flown.offset_s
    remaining = flown.end_s - t
    for k in dict.fromkeys((max(int(step_slots), 1), 1)):
        m = int(round(remaining / (k * flown.dt))) if remaining > 0 else 0
        if m >= MIN_STEPS:
            return m, remaining / m, t
    return None


def plan_rest_rate(flown: FlownPlan, times_s: np.ndarray) -> np.ndarray:
    """The plan's weighted sum rate at sparse times ``times_s`` (its positions, its beams)."""
    return delivered.evaluate(flown.sol, flown.beams_index(times_s), flown.position(times_s))[0]


def replan_rest(plan: Solution, time_s: float, position_m, velocity_mps, *,
                budget_s: float = BUDGET_S, method: str = "fast", workers: int | None = None,
                max_rounds: int = 30, min_gain: float = 0.0,
                beam_iters: int = BEAM_ITERS, flight_mode: str = "offboard",
                step_slots: int = STEP_SLOTS, radius_m: float | None = None,
                anchors: PlanBeams | None = None) -> ReplanResult:
    """Re-plan the rest of ``plan`` from the state now (module docstring). Never raises for a
    problem of the re-plan itself: failures come back as a status.

    time_s : the flown solution's clock now (``plan.q[i]`` is at ``i plan.slot_s``: the offboard
        plan clock and the recording's plan clock)
    position_m, velocity_mps : horizontal state now, (2,) in the scenario's local frame (east,
        north) [m], [m/s]
    budget_s : time budget [s]; the best iterate is returned when it runs out
    min_gain : a re-plan gaining no more than this [bps/Hz] is "no gain"
    beam_iters : SCA iterations per slot and round (every solve warm-starts from the plan's or
        the last round's beams; the same cap for "continue" and the re-plan)
    flight_mode : "offboard" (the rest at the vehicle's acceleration norm A) or "mission" (at
        the plan's 0.85 A / sqrt 2, as PX4's mission mode flies it): :func:`rest_accel_for`
    step_slots : plan slots per step of the rest (:func:`rest_instants`, :data:`STEP_SLOTS`)
    radius_m : initial trust-region radius [m] (default :data:`TR_INIT_FRAC` x V dt')
    anchors : :func:`plan_beams` of ``plan`` (made before the flight): the start's beams warm
        from the converged beams of the nearest plan point instead of the flown beams in force,
        and a rest point on a plan point (within :data:`ANCHOR_SNAP_M`) keeps them unsolved;
        ignored when made for another plan
    """
    t0 = time.perf_counter()
    deadline = t0 + float(budget_s)
    p = np.asarray(position_m, dtype=float).reshape(2)
    v = np.asarray(velocity_mps, dtype=float).reshape(2)

    stages: dict = {}

    def stage(name: str, since: float) -> float:
        now = time.perf_counter()
        stages[name] = now - since
        return now

    def done(status: str, reason: str, **kw) -> ReplanResult:
        return ReplanResult(status=status, reason=reason, plan_time_s=float(time_s),
                            solve_s=time.perf_counter() - t0, stages_s=stages, **kw)

    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and math.isfinite(time_s)):
        return done("failed", "the vehicle state is not finite")
    if plan.mode != "mobile":
        return done("failed", "only a mobile plan can be re-planned")
    accel_mps2 = rest_accel_for(plan.scenario, flight_mode)
    flown = FlownPlan.of(plan)
    rest = rest_instants(flown, time_s, step_slots)
    if rest is None:
        return done("too late", f"fewer than {MIN_STEPS} slots left")
    m, dt2, t_now = rest
    times = t_now + np.arange(m + 1) * dt2
    sc = plan.scenario
    try:
        plan_rate = float(plan_rest_rate(flown, times[1:]).mean())
        sub, times, q0, late = _rejoin(flown, sc, p, v, m, dt2, t_now, accel_mps2,
                                       late_step_s=dt2 if dt2 > 1.5 * flown.dt else None)
        t_start = stage("rejoin", t0)
        m, dt2 = sub.slots - 1, sub.slot_s
        warm_idx = flown.beams_index(times)
        warm_idx[-1] = plan.N - 1        # the flown solution's last point is exactly the end
        cont_plan_beams = float(delivered.evaluate(plan, warm_idx[1:], q0[1:])[0].mean())
        warm = (plan.w[warm_idx], plan.Rs[warm_idx])
        gamma = plan.gamma if plan.design != "comm-only" else 0.0
        design = "comm-only" if gamma <= 0 else "isac"
        subd = sub if gamma == sub.gamma else sub.replace(gamma=gamma)
        full = FullPowerSensing(subd, method) if gamma > 0 else None
        if anchors is not None and (anchors.plan is not plan or anchors.gamma != gamma):
            anchors = None
        reuse = np.zeros(m + 1, bool)
        if anchors is not None:
            q0, warm, reuse = _anchored_start(anchors, sub, q0, warm, full)
        # the start's beams to the planner's tolerance: a trial's few warm steps are then judged
        # against converged values (else a capped trial "gains" the start's missing iterations)
        # Slots 0 (now) and m (the end) never move: their values are the same constant in
        # every candidate, so they keep the plan's beams (slot 0 is outside the reported rates)
        inner = np.zeros(m + 1, bool)
        inner[1:m] = True
        # ... unless the plan's last beams miss sensing at the end point: a plan saved as its
        # predicted PX4 flight ends short of q^F (braking), and its last beams held at q^F
        # missed the threshold by 0.01-0.04 dB, which made every re-plan "infeasible"
        if gamma > 0 and not slot_sensing_ok(subd, q0[m:], warm[0][m:], warm[1][m:], gamma)[0]:
            inner[m] = True
        reuse[[0, m]] = False
        b = capped_beam_round(subd, q0, design, warm, only=inner & ~reuse, method=method,
                              workers=workers, max_iter=START_BEAM_ITERS, full=full)
        if not np.all(b.feasible[1:m]):
            bad = np.flatnonzero(~b.feasible[1:m]) + 1
            return done("infeasible", f"the rejoin trajectory leaves the sensing-feasible set "
                        f"at rest slots {bad.tolist()}", plan_rate=plan_rate)
        ok = slot_sensing_ok(subd, q0, b.w, b.R, gamma)
        if not np.all(ok[1:]):
            return done("infeasible", "beams at the rejoin trajectory miss the sensing "
                        "threshold", plan_rate=plan_rate)
        values = slot_objectives(subd, q0, b.w, b.R)
        t_loop = stage("start", t_start)
        cont_rate = float(values[1:].mean())
        continued = Solution.build(subd, q0, b.w, b.R, design=plan.design, mode="mobile",
                                   gamma=gamma, diagnostics={"replan": "rejoin"})
        # a trial round re-solves the moved slots at BEAM_ITERS iterations: estimate its cost
        # from the start's round by the iteration count
        its0 = b.iterations[b.iterations > 0]
        frac = min(1.0, beam_iters / max(float(its0.mean()) if its0.size else 1.0, 1.0))
        round_s = b.seconds * frac
        if anchors is not None:
            # a start that solved few slots (or none) says little of a round that moves all
            # the inner slots: at least beam_iters iterations per slot, spread over the workers
            nw = default_workers() if workers is None else max(1, int(workers))
            round_s = max(round_s, anchors.iter_s * beam_iters * math.ceil((m - 1) / nw))
        state = {"round_s": round_s, "budget_hit": False, "rounds": 0,
                 "start_solved": int(b.solved), "start_reused": int(reuse.sum())}

        def solve_trial(ql, st, psi):
            now = time.perf_counter()
            if now + state["round_s"] > deadline:       # the next round would not fit
                state["budget_hit"] = True
                return ql.copy(), np.zeros(len(ql))
            state["rounds"] += 1
            _, g = slot_objective_and_grad(subd, ql, st[0], st[1])
            if gradients.MULTIPLIER_GRADIENT and gamma > 0:
                g = g + sensing_multiplier_grad(subd, ql, *st, gamma)
            sb = (np.zeros((len(ql), subd.K, subd.M), complex), full(ql)) if full else None
            qt = p8_trial(subd, ql, g, psi, gamma, sb)
            state["t_trial"] = now
            return qt, np.einsum("nx,nx->n", g, qt - ql)

        def reoptimise(qt, moved, st):
            br = capped_beam_round(subd, qt, design, st, only=moved, method=method,
                                   workers=workers, max_iter=beam_iters, full=full)
            state["round_s"] = time.perf_counter() - state["t_trial"]
            return (br.w, br.R, br.sensing_dual), slot_objectives(subd, qt, br.w, br.R), \
                br.feasible

        res = reoptimising_loop(subd, q0, (b.w, b.R, b.sensing_dual), values, solve_trial,
                                reoptimise, max_outer=int(max_rounds), outer_rtol=1e-4,
                                what="re-plan", radius0=TR_INIT_FRAC * subd.max_step_m
                                if radius_m is None else float(radius_m))
        stage("rounds", t_loop)
    except (InfeasibleProblem, SolverFailed, ValueError) as exc:   # ScenarioError is one
        return done("infeasible" if isinstance(exc, InfeasibleProblem) else "failed",
                    str(exc).splitlines()[0] if str(exc) else type(exc).__name__,
                    plan_rate=locals().get("plan_rate", math.nan))
    q, (w, R, _) = res.q, res.state
    vals = slot_objectives(subd, q, w, R)
    rate = float(vals[1:].mean())
    if rate < cont_rate:        # cannot happen: the loop only accepts improvements
        raise AssertionError(f"re-plan lowered the objective {cont_rate} -> {rate}")
    stopped = "time budget" if state["budget_hit"] else res.stopped
    sol = Solution.build(subd, q, w, R, design=plan.design, mode="mobile", gamma=gamma,
                         iterations=len(res.history) - 1, history=res.history,
                         solve_s=time.perf_counter() - t0,
                         diagnostics={"replan": {"plan_time_s": float(time_s),
                                                 "sparse_time_s": t_now, "steps": m,
                                                 "slot_s": dt2, "stopped": stopped,
                                                 "late_steps": late,
                                                 "step_slots": int(step_slots),
                                                 "start_solved": state["start_solved"],
                                                 "start_reused": state["start_reused"],
                                                 "velocity_mps": v.tolist()}})
    gain = rate - cont_rate
    status = "improved" if gain > float(min_gain) else "no gain"
    why = f"{len(res.history) - 1} rounds; {stopped}" + (f"; ends {late} slot(s) late" if late
                                                          else "")
    return done(status, why,
                solution=sol, continued=continued, predicted_rate=rate,
                continue_rate=cont_rate, plan_rate=plan_rate, predicted_gain=gain,
                continue_plan_beams_rate=cont_plan_beams,
                rounds=state["rounds"], budget_hit=state["budget_hit"])


def flight_positions(result_solution: Solution, sub_slots: int) -> tuple[np.ndarray, np.ndarray]:
    """The flyable path of a re-planned rest, sampled ``sub_slots`` times per slot from now:
    (times (m S + 1,) [s] after now, positions (m S + 1, 2) [m]).

    The one-slot moving average of :func:`dynamics.smooth_positions` with the virtual point
    q[-1] = q[0] - v dt' (the velocity now), so the path leaves with the vehicle's velocity
    ramped toward the first step's, and ends at rest at q^F; exact at the last point.
    """
    sc = result_solution.scenario
    v0 = np.asarray(getattr(sc, "initial_velocity_mps", (0.0, 0.0)), dtype=float)
    q = np.asarray(result_solution.q, dtype=float)
    dt = float(result_solution.slot_s)
    ext = np.vstack([q[:1] - v0 * dt, q])
    S = max(int(sub_slots), 1)
    t = np.arange((q.shape[0] - 1) * S + 1) * (dt / S)
    pos = dynamics.smooth_positions(ext, dt, t + dt)
    pos[-1] = q[-1]
    return t, pos
