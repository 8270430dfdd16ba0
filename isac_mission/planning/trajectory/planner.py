"""Mobile UAV (P2): trajectory and beams over N slots (paper section V, Algorithm 1).

Designs (all return the same :class:`Solution` schema, ``mode="mobile"``, N = ``sc.slots``)
-----------------------------------------------------------------------------------------
``isac``           Algorithm 1: alternate (a) the beams of every slot (P6 = N independent P3
                   problems, solved across processes, each warm-started from the previous
                   round's beams of the same slot) and (b) the trust-region SCA on the
                   trajectory (P7 -> P8.l), until the average weighted sum rate stops rising.
``comm-only``      Algorithm 1 with Gamma = 0 (no sensing constraint).
``straight``       SF benchmark: constant speed from start to end, beams by P6.
``fly-hover-fly``  FHF benchmark: at V_max to the P1 hover point (``plan_hover(sc, "isac")``),
                   hover, at V_max to the end; beams by P6. When the hover point cannot be
                   reached and left in time, the UAV hovers at the furthest point of the
                   segment start -> hover point from which the end is still reachable.
``sensing-only``   P10: maximise the average over slots of min_j a^H R_s a / d^2 with R_s only:
                   alternate per-slot P9 (:class:`slots.FullPowerSensing`) and a
                   trust-region step on the linearised per-slot minimum (epigraph variables);
                   trials are judged with P9 re-solved at them (or, ``acceptance=
                   "fixed-beams"``, with the current R_s).
                   ``Solution.gamma`` is the achieved min over slots and points of gain / d^2,
                   so the stored thresholds gamma d^2 hold.

Feasibility (FP2, section III-B)
--------------------------------
Before Algorithm 1 (Gamma > 0): both endpoints are checked (:func:`require_feasible_endpoints`),
the Gamma_max map is built once per plan call (``gamma_map=`` reuses one) on the search-grid
points some trajectory can visit (|p - start| + |p - end| <= (N - 1) V_max dt, under an acceleration
limit <= the longest rest-to-rest flight D_max(N - 1), :func:`feasibility.passable_at_rest_ends`;
the others cannot matter), and a shortest-hop path from start to end through Q^h with steps <= V_max dt is
searched; when it does not fit, the straight flight and then FHF toward the P1 point are
witnesses if every slot of theirs is in Q^h (:func:`feasibility.reachability`, the computation
``check`` runs too). No witness within N - 1 steps ->
:class:`InfeasibleProblem` with the hop count needed vs available and the shortest duration
that has a witness. When V_max dt is shorter than the grid step the grid cannot express a step, so the path
is searched with edges of k V_max dt (k the smallest integer reaching one grid step) and each
edge is split into k steps whose points are checked one by one (conservative hop count).

Initial trajectory (Algorithm 1, line 1)
----------------------------------------
The best, by the objective with cold beams (the benchmarks' own values), of: as in the paper,
fly-hover-fly toward the P1 hover point of the design; the straight flight; ``extra_starts``
(:func:`initial.start_candidates`, :func:`initial.best_start`), a candidate outside the feasible
set blended toward a feasible one. So ISAC >= max(FHF, SF) by construction. When a slot of FHF is
outside the feasible set (Gamma_max(q[n]) < Gamma, checked at every slot), the shortest feasible
grid path is used in its place: start -> hover point -> end if that fits into N - 1 steps (hovering
there), else the shortest-hop path start -> end hovering at its node nearest the hover point.
Every slot position is then a grid point of Q^h (or start/end), steps are <= V_max dt, the
endpoints exact; the extra slots are spent hovering. With ``max_accel_mps2`` the FHF and SF
trajectories are the accelerate-cruise-brake profiles and the route is flown rest to rest per
straight leg (:mod:`.initial`), so the start meets the acceleration limit too. ``init=``
overrides this (see :func:`plan_mobile`).

Trajectory step (P8.l)
----------------------
The rates are linearised in the "A" form of eq. 23, r_k = log2 e_k - log2 f_k with
e_k = sum_i |a^H w_i|^2 + a^H R_s a + (sigma^2 / beta) d^2(q, u_k) and f_k = e_k - |a^H w_k|^2;
their gradients use :func:`channel.rank_one_form_and_grad` / :func:`channel.quadratic_form_and_grad`
(eqs 30, 31, 36; the gradient of d^2 is 2 (q - u_k), eq. 29 drops the 2). The sensing constraints
are linearised as in eq. 34 with the exact convex right side Gamma (H^2 + ||q - m_j||^2). The
convex problem (built once per shape with cvxpy Parameters, DPP) is written in the displacement
delta = q - q^l, with speed (13), endpoints (11, 12) and one trust-region radius per slot (37);
solved with Clarabel, status checked. The objective and the sensing constraints are separable
over slots, only the speed constraints couple them, so a rejected trial halves the radius of the
slots that lost (below the length of their last move) rather than all radii; a radius below
``TR_MIN_FRAC * V_max dt`` freezes its slot. Radii start at ``TR_INIT_FRAC * V_max dt``.

Acceptance (``acceptance=``)
----------------------------
``"fixed-beams"`` -- the paper's Algorithm 1 literally. The inner loop accepts a trial when the
true P7 objective with the *current* beams increases and their true sensing constraints hold at
every slot (recomputed with :mod:`channel`: the linearisation of a non-concave gain is not a lower
bound, so this check keeps the iterates feasible); it ends when every radius is frozen; then the
beams are re-optimised warm-started from the current ones. An accepted trajectory keeps the
previous beams feasible, so the outer objective cannot decrease (checked; a round that would
lower it is discarded).

``"reoptimised"`` (default) -- the same model, with the trial judged on the objective with the
beams *re-optimised* at it (P3 per moved slot, warm-started from that slot's beams). Why: with
fixed beams, P7 is sharply peaked at q^l because the optimised beams null the inter-user
interference, and moving the UAV by a centimetre shifts the steering phases off the nulls. On
paper.toml (M = 12) a 0.1 m move along the P7 gradient *loses* 0.07 bps/Hz at a slot where the
linear model predicts +0.04, and 1 m loses 5 bps/Hz; the fixed-beam inner loop then shrinks its
radius to ~1 cm and Algorithm 1 stops at the initial trajectory. The value with re-optimised
beams, V_n(q) = max_w P3(q), is smooth, and by the envelope theorem its gradient is the
fixed-beam gradient of eqs 27-31 plus, where sensing constraints are active, their multipliers'
term sum_j lambda_j d(a_j^H G a_j - Gamma d_j^2)/dq (``gradients.sensing_multiplier_grad``; the
multipliers come from the beam solver). Since
per-slot optima make the objective separable, every slot that improved keeps its move (a
speed-feasible subset of them, dropped greedily by smallest gain) unless the whole trial gains
more. Radii follow the usual trust-region ratio test per slot (rho = true / predicted gain): a
slot that lost, or gained less than ``TR_SHRINK_RATIO`` of the prediction, halves its radius; one
that gained more than ``TR_GROW_RATIO`` of it with the move on the boundary doubles it, at most
back to the initial radius (the paper only halves). The sensing rows linearise the full-power
sensing-only beampattern (P9 at q^l), a first-order model of staying inside Q^h (Gamma_max(q) >= min_j zeta_full,j / d_j^2); a slot whose
trial position has Gamma_max < Gamma counts as lost. The objective only increases (checked).
Stops only with a certificate: every radius frozen at its floor, or the model's best predicted
gain at the current radii below ``outer_rtol`` (relative; ``extra.stationarity`` in summary.json).

Constants: TR_INIT_FRAC = 0.5 (psi^(0) = V_max dt / 2, 15 m on paper.toml), TR_MIN_FRAC = 1e-3
(varsigma-hat = 3 cm there), OUTER_RTOL = 1e-4 (varsigma-bar, relative), MAX_OUTER = 30,
TR_SHRINK_RATIO = 0.25, TR_GROW_RATIO = 0.75, MAX_INNER = 60 (fixed-beam inner
loop). On paper.toml Algorithm 1 stops after 9 outer iterations (cf. ~12 in the paper's Fig. 5).

Beams per slot are solved across processes (:func:`beam_round`); identical problems (hovering
slots with identical warm starts) are solved once. Results do not depend on the worker count.
"""

from __future__ import annotations

import functools
import time
from typing import Any

import numpy as np

from ...beams import METHODS, Method
from ...beams.sensing import shared_solves
from ...errors import InfeasibleProblem
from ...model import dynamics, vehicle
from ...model.scenario import Scenario
from ...parallel import default_workers
from ...solution import Solution
from ..feasibility import (GammaMap, db, gamma_max_map, plan_gamma_map,
                           reachable_mask, require_feasible_endpoints, require_feasible_slots,
                           require_reachable)
from ..feasibility import require_reachable_fp2
from ..placement import plan_hover
from . import gradients
from .gradients import (normalised_gains_and_grad, sensing_multiplier_grad,
                        slot_min_normalised_gain, slot_objective_and_grad, slot_objectives,
                        slot_sensing_ok)
from .initial import (Start, best_start, choose_hover_point, fly_hover_fly_trajectory,
                      start_candidates, straight_trajectory, with_feasible)
from .slots import FullPowerSensing, PrefetchedRound, beam_round, neighbour_walks
from .subproblems import p8_trial, p10_trial
from .trust_region import (MAX_OUTER, OUTER_RTOL, TR_INIT_FRAC, TR_MIN_FRAC, fixed_beam_loop,
                           reoptimising_loop, sensing_trajectory_step, trajectory_step)

#: The designs of :func:`plan_mobile` (``--design`` in mobile mode).
MOBILE_DESIGNS = ("isac", "comm-only", "sensing-only", "straight", "fly-hover-fly")
#: How a trajectory step is accepted (``--acceptance``).
ACCEPTANCE = ("reoptimised", "fixed-beams")


#: Dynamics-aware start: P1's compass refinement from this many coarse points (one per worker;
#: plus any within 0.1 % of the best), not placement's default 4.
HOVER_CANDIDATES_DYN = 2


def reachable_at_rest(sc: Scenario, points: np.ndarray) -> np.ndarray:
    """Points p (P, 2) a trajectory can fly to from the start, stop at for one slot and leave
    to the end in time: min_steps(|p - start|) + 1 + min_steps(|end - p|) <= N - 1
    (:func:`dynamics.min_steps` under the acceleration limit); :func:`reachable_mask` without
    one."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    ok = reachable_mask(sc, pts)
    if sc.max_accel_mps2 is None:
        return ok
    lim = (sc.slot_s, sc.max_speed_mps, sc.plan_accel_mps2)
    d1 = np.linalg.norm(pts - sc.start_m, axis=1)
    d2 = np.linalg.norm(pts - sc.end_m, axis=1)
    steps = np.array([dynamics.min_steps(a, *lim) + 1 + dynamics.min_steps(b, *lim)
                      for a, b in zip(d1, d2)], dtype=int)
    return ok & (steps <= sc.slots - 1)


def _hover_point(sc: Scenario, design: str, method: Method, workers, init) -> tuple[np.ndarray, dict]:
    """The P1 hover point for the initial / FHF trajectory (from ``init`` when it gives one)."""
    if isinstance(init, Solution) and init.mode == "hover":
        return choose_hover_point(sc, init), {"hover_from": "init"}
    if init is not None and not isinstance(init, (str, Solution)):
        arr = np.asarray(init, dtype=float)
        if arr.shape == (2,):
            return arr, {"hover_from": "init"}
    t0 = time.perf_counter()
    # Only the region a trajectory can reach matters (and costs ~40 % of the area on paper.toml).
    # Under an acceleration limit only points the UAV can reach, stop at and leave in time
    # (reachable_at_rest, a far smaller region) can be the FHF start's hover point, and the
    # sub-grid polish of P1 is skipped: the trajectory optimiser moves the point anyway.
    # (benchmarks/RESULTS.md, issue 13 third phase: P1 was 83 % of the paper_px4 plan time.)
    if sc.max_accel_mps2 is None:
        hov = plan_hover(sc, design, method=method, workers=workers,
                         within=functools.partial(reachable_mask, sc))
    else:
        kw = dict(method=method, workers=workers, polish=False, candidates=HOVER_CANDIDATES_DYN)
        try:
            hov = plan_hover(sc, design, within=functools.partial(reachable_at_rest, sc), **kw)
        except InfeasibleProblem:      # no coarse point there: the kinematic region
            hov = plan_hover(sc, design, within=functools.partial(reachable_mask, sc), **kw)
    return choose_hover_point(sc, hov), {"hover_from": f"plan_hover({design})",
                                         "hover_s": time.perf_counter() - t0,
                                         "hover_optima_m": [list(p) for p in hov.hover_optima.points_m]
                                         if hov.hover_optima is not None else None}


def plan_hover_point(sc: Scenario, design: str, method: Method, workers) -> np.ndarray:
    """The P1 hover point the FHF benchmark and Algorithm 1 fly to (what ``check`` uses for
    the FHF witness of FP2)."""
    return _hover_point(sc, design, method, workers, None)[0]


def _explicit_init(sc: Scenario, init) -> tuple[np.ndarray, tuple | None] | None:
    """A full initial trajectory from ``init`` (mobile Solution or (N, 2) array), validated."""
    if isinstance(init, Solution) and init.mode == "mobile":
        if "plan_q" in init.diagnostics:     # a beam schedule: start from its optimiser slots
            from ...beams.schedule import mission_solution
            init = mission_solution(init)
        q, warm = init.q.astype(float), (init.w, init.Rs)
    elif init is not None and not isinstance(init, (str, Solution)):
        q = np.asarray(init, dtype=float)
        if q.shape == (2,):
            return None
        warm = None
    else:
        return None
    if q.shape != (sc.slots, 2):
        raise ValueError(f"init trajectory has shape {q.shape}, expected ({sc.slots}, 2)")
    if not (np.allclose(q[0], sc.start_m, atol=1e-6) and np.allclose(q[-1], sc.end_m, atol=1e-6)):
        raise ValueError("init trajectory must start at uav.start_m and end at uav.end_m")
    for lim in sc.vehicle_limits:
        bad = lim.violations(q, vehicle.CHECK_RTOL)
        if bad:
            raise ValueError(f"init trajectory breaks a vehicle limit: {bad[0]}")
    q = q.copy()
    q[0], q[-1] = sc.start_m, sc.end_m
    return q, warm


def plan_mobile(sc: Scenario, design: str = "isac", *, method: Method = "fast",
                workers: int | None = None, max_outer: int = MAX_OUTER,
                outer_rtol: float = OUTER_RTOL, init: Any = None,
                gamma_map: GammaMap | None = None,
                acceptance: str = "reoptimised", sub_slots: int | None = None,
                extra_starts: dict | None = None) -> Solution:
    """Plan a mobile UAV's trajectory and beams (P2 and its benchmarks), ``mode="mobile"``.

    Parameters
    ----------
    design : "isac" | "comm-only" | "sensing-only" | "straight" | "fly-hover-fly"
    method : beamforming method, "fast" (default) or "sdr" (same iterates, slower)
    workers : processes for the per-slot beams, the Gamma_max map and P1 (None: all cores)
    max_outer, outer_rtol : outer loop of Algorithm 1 (and of P10)
    init : None (the paper's start, see the module docstring); a hover Solution or a point
        (2,) to use as the hover point; a mobile Solution (its trajectory and beams) or an
        (N, 2) trajectory to start from (must meet the endpoints and the speed limit).
    gamma_map : a precomputed :func:`gamma_max_map` of this scenario (else computed once here)
    acceptance : how a trajectory step is accepted (isac, comm-only, sensing-only):
        ``"fixed-beams"`` is the paper's Algorithm 1 literally: the inner trust-region loop
        accepts a step when P7 with the *current* beams increases and their sensing constraints
        hold, then the beams are re-optimised. ``"reoptimised"`` (default) accepts a trial
        trajectory on the objective with the beams re-optimised at it (warm-started from the
        current ones); see the module docstring for why.
    sub_slots : beams for every instant (:func:`beams.schedule.with_schedule`): None (default)
        = the dense schedule when the scenario has ``max_accel_mps2`` (S chosen by
        :func:`beams.schedule.auto_sub_slots`), none in the kinematic mode; 0 = never; S >= 1 =
        always, S points per slot. The returned Solution is then the schedule (its q, beams and
        average at slot dt / S), the optimiser's trajectory in ``diagnostics["plan_q"]``.
        Sensing-only plans have no schedule (their covariances are P9 per point already).
    extra_starts : isac / comm-only: {name: (N, 2) trajectory or mobile Solution} competing
        with FHF and SF (or with an explicit ``init`` trajectory) as starts, e.g. the comm-only
        plan; each is made feasible (:func:`initial.start_candidates`), the best one by its
        cold beams (the given init: its warm beams) starts Algorithm 1.

    Raises
    ------
    InfeasibleProblem
        start or end violates Gamma (the message names the point and its Gamma_max), end not
        reachable inside the feasible set in N - 1 steps (the message gives the steps needed
        and the shortest feasible duration), or a benchmark trajectory crosses an infeasible
        slot.
    """
    if design not in MOBILE_DESIGNS:
        raise ValueError(f"design must be one of {MOBILE_DESIGNS}, not {design!r}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, not {method!r}")
    if acceptance not in ACCEPTANCE:
        raise ValueError(f"acceptance must be one of {ACCEPTANCE}, not {acceptance!r}")
    if sub_slots is not None and (int(sub_slots) != sub_slots or sub_slots < 0):
        raise ValueError(f"sub_slots must be None or an integer >= 0, not {sub_slots!r}")
    # A slot position's sensing SDP serves its feasibility check, its beams and its full-power
    # sensing rows: solved once per plan (same numbers, see sensing.shared_solves).
    with shared_solves():
        if design == "sensing-only":
            return _plan_sensing_only(sc, method=method, workers=workers, max_outer=max_outer,
                                      outer_rtol=outer_rtol, init=init, acceptance=acceptance)
        if design in ("straight", "fly-hover-fly"):
            sol = _plan_benchmark(sc, design, method=method, workers=workers, init=init)
        else:
            sol = _algorithm1(sc, design, method=method, workers=workers, max_outer=max_outer,
                              outer_rtol=outer_rtol, init=init, gamma_map=gamma_map,
                              acceptance=acceptance, extra_starts=extra_starts or {})
    if sub_slots == 0 or (sub_slots is None and sc.max_accel_mps2 is None):
        return sol
    from ...beams.schedule import with_schedule
    return with_schedule(sol, sub_slots, method=method, workers=workers)


def _plan_benchmark(sc: Scenario, design: str, *, method: Method, workers, init) -> Solution:
    t0 = time.perf_counter()
    timing: dict[str, float] = {}
    require_feasible_endpoints(sc, method)
    extra: dict[str, Any] = {"method": method}
    if design == "straight":
        q = straight_trajectory(sc)
    else:
        p, hinfo = _hover_point(sc, "isac", method, workers, init)
        timing["hover_s"] = hinfo.pop("hover_s", 0.0)
        q, info = fly_hover_fly_trajectory(sc, p)
        extra.update(hinfo, **info)
    require_feasible_slots(sc, q, method, design)
    b = beam_round(sc, q, "isac", method=method, workers=workers, description=f"{design} beams")
    timing["beams_s"] = b.seconds
    obj = float(slot_objectives(sc, q, b.w, b.R).mean())
    extra.update(timing=timing, beam_iterations=b.iterations.tolist(), beam_status=b.statuses)
    return Solution.build(sc, q, b.w, b.R, design=design, mode="mobile", gamma=sc.gamma,
                          iterations=1, history=[obj], solve_s=time.perf_counter() - t0,
                          feasible=True, diagnostics=extra)


def _algorithm1(sc: Scenario, design: str, *, method: Method, workers, max_outer: int,
                outer_rtol: float, init, gamma_map: GammaMap | None,
                acceptance: str, extra_starts: dict) -> Solution:
    t0 = time.perf_counter()
    gamma = sc.gamma if design == "isac" else 0.0
    scd = sc if design == "isac" else sc.replace(gamma=0.0)
    timing: dict[str, Any] = {"gamma_map_s": 0.0, "hover_s": 0.0, "fp2_s": 0.0}
    extra: dict[str, Any] = {"method": method, "acceptance": acceptance,
                             "outer_rtol": outer_rtol, "max_outer": max_outer,
                             "tr_init_m": TR_INIT_FRAC * sc.max_step_m,
                             "tr_min_m": TR_MIN_FRAC * sc.max_step_m}

    # -- dynamics-aware: the straight flight's cold round-0 beams (a candidate start that does
    # not depend on P1) are solved in the workers' idle time from now on, while this process
    # does FP2 and P1's single solves (the same results; kinematic plans do not do this)
    prefetch = None
    if (sc.max_accel_mps2 is not None and init is None and design in ("isac", "comm-only")
            and (default_workers() if workers is None else int(workers)) > 1):
        try:
            prefetch = PrefetchedRound(scd, straight_trajectory(scd), design, method=method,
                                       workers=workers)
        except InfeasibleProblem:
            prefetch = None
    try:
        return _algorithm1_from(sc, scd, design, gamma, method=method, workers=workers,
                                max_outer=max_outer, outer_rtol=outer_rtol, init=init,
                                gamma_map=gamma_map, acceptance=acceptance,
                                extra_starts=extra_starts, extra=extra, timing=timing, t0=t0,
                                prefetch=prefetch)
    finally:
        if prefetch is not None:
            prefetch.cancel()


def _algorithm1_from(sc: Scenario, scd: Scenario, design: str, gamma: float, *, method: Method,
                     workers, max_outer: int, outer_rtol: float, init, gamma_map, acceptance: str,
                     extra_starts: dict, extra: dict, timing: dict, t0: float,
                     prefetch) -> Solution:
    """:func:`_algorithm1` from FP2 on (``prefetch``: a :class:`slots.PrefetchedRound` of the
    straight flight or None)."""
    # -- feasibility (FP2): the computation of `check`; a benchmark trajectory is a witness too
    hover = functools.lru_cache(maxsize=None)(
        lambda: _hover_point(scd, design, method, workers, init))
    fp = None
    if gamma > 0:
        require_feasible_endpoints(sc, method)
        ts = time.perf_counter()
        pruned = False
        if gamma_map is not None:
            gm = gamma_map
        else:
            gm, pruned = plan_gamma_map(sc, method=method, workers=workers)
        timing["gamma_map_s"] = time.perf_counter() - ts
        extra["gamma_map_points"] = int(np.count_nonzero(gm.gamma_max)) if pruned else \
            int(gm.gamma_max.size)
        ts = time.perf_counter()
        full_map = functools.partial(gamma_max_map, sc, method=method, workers=workers)
        fp = require_reachable_fp2(sc, gm, method, hover_point=lambda: hover()[0],
                                   full_map=full_map if pruned else None)
        timing["fp2_s"] = time.perf_counter() - ts
        extra["fp2_hops_needed"] = fp.steps
        extra["fp2_witness"] = fp.witness
    else:
        require_reachable(sc)
    extra["fp2_hops_available"] = sc.slots - 1

    # -- initial trajectory: the best of FHF, SF and the given starts (each made feasible)
    ts = time.perf_counter()
    explicit = _explicit_init(sc, init)
    warm = None
    if explicit is not None:
        q, warm = explicit
        require_feasible_slots(scd, q, method, "init trajectory")
        starts, hinfo = [Start("given", q, {"method": "given"})], {}
        if extra_starts:
            starts = with_feasible(scd, starts, (), gamma, method, extra=[
                (n, np.asarray(getattr(t, "q", t), float)) for n, t in extra_starts.items()])
    else:
        p, hinfo = hover()
        hinfo = dict(hinfo)
        timing["hover_s"] = hinfo.pop("hover_s", 0.0)
        if prefetch is not None:
            prefetch.remember_done()
        starts = start_candidates(scd, p, gamma, method=method, fp2=fp,
                                  extra=[(n, np.asarray(getattr(t, "q", t), float))
                                         for n, t in dict(extra_starts).items()])
    timing["init_s"] = time.perf_counter() - ts - timing["hover_s"]

    # -- round 0: beams at the initial trajectory (at every candidate; the best one starts)
    if warm is not None and not np.all(slot_sensing_ok(sc, q, warm[0], warm[1], gamma)):
        warm = None
    k, b, cand_objs = best_start(scd, starts, design, method=method, workers=workers, warm=warm,
                                 prefetched=prefetch if warm is None else None)
    q = starts[k].q
    extra["init"] = {**hinfo, **starts[k].info}
    if len(starts) > 1:
        extra["init"]["candidates"] = [{"method": c.name, "objective": v}
                                       for c, v in zip(starts, cand_objs)]
    w, R = b.w, b.R
    timing["beams_s"] = [b.seconds]
    timing["trajectory_s"] = []
    values = slot_objectives(sc, q, w, R)
    history = [float(values.mean())]

    if acceptance == "fixed-beams":
        beam_its = [b.iterations.tolist()]

        def step(ql, state):
            st = trajectory_step(scd, ql, *state, gamma)
            timing["trajectory_s"].append(st.seconds)
            return st

        def reoptimise_all(qn, state):
            # Slots where Gamma_max(q) evaluates a hair below Gamma keep their warm beams,
            # which the accepted step verified feasible there.
            br = beam_round(scd, qn, design, method=method, workers=workers, warm=state,
                            description=f"P6 beams, round {len(beam_its)}")
            timing["beams_s"].append(br.seconds)
            beam_its.append(br.iterations.tolist())
            return (br.w, br.R), float(slot_objectives(sc, qn, br.w, br.R).mean())

        res = fixed_beam_loop(q, (w, R), history[0], step, reoptimise_all, max_outer=max_outer,
                              outer_rtol=outer_rtol, label="p7", log_radius=True)
        q, (w, R), history, stopped = res.q, res.state, res.history, res.stopped
        rounds = len(history) - 1
        extra.update(trajectory_steps=res.log, beam_iterations=beam_its,
                     steps_accepted=sum(s["accepted"] for s in res.log),
                     steps_rejected=sum(s["rejected"] for s in res.log))
    else:
        full = FullPowerSensing(sc, method) if gamma > 0 else None
        its_total = [int(b.iterations.sum())]
        solved = [b.solved]

        def solve_trial(ql, state, psi):
            ts_ = time.perf_counter()
            _, g = slot_objective_and_grad(sc, ql, state[0], state[1])
            if gradients.MULTIPLIER_GRADIENT and gamma > 0:   # gradient of the re-optimised value
                g = g + sensing_multiplier_grad(sc, ql, *state, gamma)
            sb = None
            if full is not None:
                sb = (np.zeros((len(ql), sc.K, sc.M), complex), full(ql))
            qt = p8_trial(scd, ql, g, psi, gamma, sb)
            timing["trajectory_s"].append(time.perf_counter() - ts_)
            return qt, np.einsum("nx,nx->n", g, qt - ql)

        def reoptimise(qt, moved, state):
            br = beam_round(scd, qt, design, method=method, workers=workers, warm=state,
                            only=moved, description="P6 beams at the trial trajectory")
            timing["beams_s"].append(br.seconds)
            its_total.append(int(br.iterations.sum()))
            solved.append(br.solved)
            return (br.w, br.R, br.sensing_dual), slot_objectives(sc, qt, br.w, br.R), br.feasible

        res = reoptimising_loop(sc, q, (w, R, b.sensing_dual), values, solve_trial, reoptimise,
                                 max_outer=max_outer, outer_rtol=outer_rtol, what="Algorithm 1")
        q, (w, R, _) = res.q, res.state
        history, stopped = list(res.history), res.stopped
        rounds = len(history) - 1
        if sc.max_accel_mps2 is not None:
            # dynamics-aware: slots left in a worse local optimum than a neighbour's are solved
            # again from its beams (the trajectory as it is; kinematic plans keep their floats)
            ts = time.perf_counter()
            w, R, changed = neighbour_walks(scd, q, w, R, design, method=method, workers=workers)
            timing["walks_s"] = time.perf_counter() - ts
            extra["slots_from_a_neighbour"] = len(changed)
            if changed:
                history.append(float(slot_objectives(sc, q, w, R).mean()))
        extra.update(outer_log=res.log, beam_iterations_per_round=its_total,
                     beam_problems_per_round=solved, stationarity=res.stationarity.as_dict())
    # the outer rounds' objectives; ``history`` (the Solution's) ends with the walks' if any
    extra.update(timing=timing, outer_history=history[:rounds + 1], stopped=stopped)
    return Solution.build(sc, q, w, R, design=design, mode="mobile", gamma=gamma,
                          iterations=rounds, history=history,
                          solve_s=time.perf_counter() - t0, feasible=True, diagnostics=extra)


def _plan_sensing_only(sc: Scenario, *, method: Method, workers, max_outer: int,
                       outer_rtol: float, init, acceptance: str) -> Solution:
    t0 = time.perf_counter()
    timing: dict[str, Any] = {"hover_s": 0.0, "p9_s": [], "trajectory_s": []}
    require_reachable(sc)
    explicit = _explicit_init(sc, init)
    if explicit is not None:
        q = explicit[0]
        init_info = {"method": "given"}
    else:
        p, hinfo = _hover_point(sc, "sensing-only", method, workers, init)
        timing["hover_s"] = hinfo.pop("hover_s", 0.0)
        q, info = fly_hover_fly_trajectory(sc, p)
        init_info = {**hinfo, **info, "method": "fly-hover-fly"}
    full = FullPowerSensing(sc, method)
    ts = time.perf_counter()
    R = full(q)
    timing["p9_s"].append(time.perf_counter() - ts)
    values = slot_min_normalised_gain(sc, q, R)
    history = [float(values.mean())]
    extra: dict[str, Any] = {"method": method, "acceptance": acceptance}
    if acceptance == "fixed-beams":
        def step(ql, state):
            st = sensing_trajectory_step(sc, ql, state[0])
            timing["trajectory_s"].append(st.seconds)
            return st

        def reoptimise_all(qn, state):
            ts_ = time.perf_counter()
            R_new = full(qn)
            timing["p9_s"].append(time.perf_counter() - ts_)
            return (R_new,), float(slot_min_normalised_gain(sc, qn, R_new).mean())

        res = fixed_beam_loop(q, (R,), history[0], step, reoptimise_all, max_outer=max_outer,
                              outer_rtol=outer_rtol, label="p10", log_radius=False)
        q, (R,), history, stopped = res.q, res.state, res.history, res.stopped
        extra["trajectory_steps"] = res.log
    else:
        def solve_trial(ql, state, psi):
            ts_ = time.perf_counter()
            qt = p10_trial(sc, ql, state[0], psi)
            timing["trajectory_s"].append(time.perf_counter() - ts_)
            f, gf = normalised_gains_and_grad(sc, ql, state[0])
            model = (f + np.einsum("njx,nx->nj", gf, qt - ql)).min(axis=1)
            return qt, model - f.min(axis=1)

        def reoptimise(qt, moved, state):
            ts_ = time.perf_counter()
            Rt = full(qt, only=moved, R_old=state[0])
            timing["p9_s"].append(time.perf_counter() - ts_)
            return (Rt,), slot_min_normalised_gain(sc, qt, Rt), np.ones(len(qt), bool)

        res = reoptimising_loop(sc, q, (R,), values, solve_trial, reoptimise,
                                 max_outer=max_outer, outer_rtol=outer_rtol, what="P10")
        q, (R,), history, stopped = res.q, res.state, res.history, res.stopped
        extra["outer_log"] = res.log
    w = np.zeros((sc.slots, sc.K, sc.M), complex)
    achieved = float(slot_min_normalised_gain(sc, q, R).min())
    extra.update(init=init_info, timing=timing, outer_history=history, stopped=stopped,
                 objective="mean over slots of min_j a^H R_s a / d^2 (P10)",
                 achieved_gamma_db=db(achieved))
    return Solution.build(sc, q, w, R, design="sensing-only", mode="mobile", gamma=achieved,
                          iterations=len(history) - 1, history=history,
                          solve_s=time.perf_counter() - t0, feasible=True, diagnostics=extra)
