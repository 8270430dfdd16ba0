"""Beams for every instant: a dense schedule of re-optimised beams along a planned trajectory.

With beams fixed over a slot the rate is peaked at the slot position (the beams null the
inter-user interference there) while the UAV moves up to V_max dt within the slot, so the
delivered rate (:mod:`delivered`) falls short of the slot samples and the sensing margin dips.
:func:`dense_schedule` re-optimises the beams S times per slot along the path:

* grid: t_i = -dt/2 + i dt / S on the plan's clock, i = 0 .. N S (N S + 1 points), i.e. the
  plan's window [-dt/2, (N - 1/2) dt] from its first to its last instant. The schedule keeps
  its own clock (instant i at i dt / S, the motion starts at its first instant) and its slot
  dt / S, so the file conventions of a plan apply to it unchanged;
  ``extra["plan_time_offset_s"]`` = -dt/2 is where its 0 falls on the plan's clock;
* positions: ``path="smooth"`` samples the flyable trajectory s(t) of
  :func:`dynamics.smooth_positions` (at rest at q[0] at the first point and at q[N-1] at the
  last; its steps meet the plan's speed and acceleration at the dense slot), ``"linear"`` the
  linear interpolation of the plan (S even contains every plan instant);
* beams: :func:`beamforming.optimize_beams` at every point, warm-started from the neighbour
  toward the plan instant of the same slot (each slot's chain starts from the plan's beams),
  slots in parallel (:func:`parallel.pmap`);
* ``segment_points`` = L > 0 also imposes the sensing constraint at L positions of the path
  spread over the interval in which each point's beams are in force (both ends included): the
  sensing rows are those of virtual targets at the same distances (with a ULA the steering
  vector depends on the distance only, eq. 5), so the problem is P3 with J L rows;
* ``rate_points`` = L > 1 (odd; the default of :func:`with_schedule`): the beams change S times
  per slot but the schedule stores S L points per slot (slot dt / (S L)), every group of L
  consecutive points holding one beam set chosen by the *segment problem*
  (:mod:`segment`: the average rate over the group's points, sensing at those points and at
  both ends of the group's interval). The stored sample average is then the midpoint rule of
  the continuous-time average over each beam's interval, and the beams maximise exactly it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time

import numpy as np

from ..model import dynamics
from .sca import SCA_MAX_ITER, SCA_RTOL, optimize_beams
from .location import resolve_method
from .segment import optimize_segment_beams
from ..parallel import pmap
from ..model.scenario import Scenario
from ..solution import Solution


def dense_times_s(slots: int, slot_s: float, sub_slots: int) -> np.ndarray:
    """t_i = -dt/2 + i dt / S, i = 0 .. N S (the module docstring)."""
    S = int(sub_slots)
    if S < 1:
        raise ValueError(f"sub_slots must be >= 1, not {sub_slots!r}")
    return -0.5 * slot_s + np.arange(slots * S + 1) * (slot_s / S)


def dense_positions(plan: Solution, sub_slots: int, path: str = "smooth") -> np.ndarray:
    """Positions of the dense schedule (N S + 1, 2) [m] on the grid of :func:`dense_times_s`."""
    t = dense_times_s(plan.N, plan.slot_s, sub_slots)
    if path == "smooth":
        q = dynamics.smooth_positions(plan.q, plan.slot_s, t)
        q[0], q[-1] = plan.q[0], plan.q[-1]           # exact: s is at rest there (round-off)
        return q
    if path == "linear":
        tn = np.arange(plan.N) * plan.slot_s
        return np.column_stack([np.interp(t, tn, plan.q[:, 0]), np.interp(t, tn, plan.q[:, 1])])
    raise ValueError(f"path must be 'smooth' or 'linear', not {path!r}")


def segment_scenario(sc: Scenario, center_m: np.ndarray, positions_m: np.ndarray) -> Scenario:
    """``sc`` with the sensing rows of every target seen from every one of ``positions_m``.

    Virtual target (l, j) lies east of ``center_m`` at the horizontal distance of m_j from
    position l, so a(center, virtual) = a(q_l, m_j) and Gamma d^2 is the same (eqs 4, 5, 10a).
    """
    c = np.asarray(center_m, dtype=float).reshape(2)
    p = np.asarray(positions_m, dtype=float).reshape(-1, 2)
    dist = np.linalg.norm(p[:, None, :] - sc.targets_m[None], axis=-1).reshape(-1)
    virt = c + dist[:, None] * np.array([1.0, 0.0])
    return sc.replace(targets_m=virt)


def beam_set_rows(times_s: np.ndarray, positions_m: np.ndarray, at, L: int, point_dt_s: float,
                  sensing: bool) -> tuple[np.ndarray, list, list | None]:
    """Beam sets of ``L`` consecutive points (point i in set floor(i / L + 1/2), so set b is
    centred on point b L): ``beam_of`` (P,) int, each set's positions (its rate rows) and, with
    ``sensing``, its sensing positions: the set's points and both ends of its interval
    (``at(times (k,) [s]) -> (k, 2) [m]`` interpolates the path)."""
    beam_of = np.floor(np.arange(len(times_s)) / L + 0.5).astype(int)
    groups = [np.flatnonzero(beam_of == b) for b in range(int(beam_of[-1]) + 1)]
    rates = [positions_m[j] for j in groups]
    if not sensing:
        return beam_of, rates, None
    segments = []
    for j in groups:
        ends = at(np.array([times_s[j[0]] - 0.5 * point_dt_s, times_s[j[-1]] + 0.5 * point_dt_s]))
        segments.append(np.vstack([ends[:1], positions_m[j], ends[1:]]))
    return beam_of, rates, segments


def interval_positions(times_s: np.ndarray, at, point_dt_s: float, points: int) -> np.ndarray:
    """(P, points, 2) [m]: ``points`` positions spread over the interval in which each point's
    beams are in force (times_s +- point_dt_s / 2; one point: the point itself)."""
    frac = np.linspace(-0.5, 0.5, int(points)) if points > 1 else np.zeros(1)
    return at(times_s[:, None] + frac[None, :] * point_dt_s)


def slot_chains(times_s: np.ndarray, slot_s: float, slots: int):
    """The beam sets of each plan slot, for chains warm-started from that slot's beams: yields
    (n, idx, c) per slot n that holds a set, ``idx`` the indices of its sets (ascending) among
    ``times_s`` (plan clock [s]) and ``c`` the position in ``idx`` of the set nearest the slot
    instant n * slot_s, where a chain starts (forward from c, backward from c - 1)."""
    t = np.asarray(times_s, dtype=float)
    slot_of = np.clip(np.floor(t / slot_s + 0.5).astype(int), 0, slots - 1)
    for n in range(slots):
        idx = np.flatnonzero(slot_of == n)
        if idx.size:
            yield n, idx, int(np.argmin(np.abs(t[idx] - n * slot_s)))


def _chain(item, sc: Scenario, method: str, design: str, max_iter: int, rtol: float = SCA_RTOL):
    """Beams along one slot's points, from the plan instant outward, each warm from the last.

    ``rates`` None: P3 at each point (on the segment's sensing rows when ``segments``);
    else the segment problem (:mod:`segment`) on the rate positions ``rates[i]`` (L, 2).
    """
    points, order, warm0, segments, rates = item

    def solve(i, warm):
        if rates is not None:
            r = optimize_segment_beams(sc, points[i], rates[i], design=design, warm=warm,
                                       sensing_positions_m=None if segments is None
                                       else segments[i], max_iter=max_iter, rtol=rtol)
        else:
            s = sc if segments is None else segment_scenario(sc, points[i], segments[i])
            r = optimize_beams(s, points[i], method=method, design=design, warm=warm,
                               max_iter=max_iter, rtol=rtol)
        return r.w, r.R

    return walk_chains(order, warm0, solve)


def walk_chains(order, warm0, solve) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Beams along chains of beam sets (:func:`slot_chains`): each branch of ``order`` (lists of
    set indices) starts from ``warm0`` (w, R) and every next set from the last set's beams;
    ``solve(i, warm)`` -> set i's (w, R). Returns {i: (w, R)} in the order solved."""
    out: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for branch in order:
        warm = warm0
        for i in branch:
            out[i] = warm = solve(i, warm)
    return out


def dense_schedule(sc: Scenario, plan: Solution, sub_slots: int, *, path: str = "smooth",
                   segment_points: int = 0, rate_points: int = 1, method: str = "fast",
                   workers: int | None = None, max_iter: int = SCA_MAX_ITER,
                   rtol: float = SCA_RTOL) -> Solution:
    """The dense beam schedule of ``plan`` (module docstring): a Solution of N S' + 1 points at
    slot dt / S' (its own clock: point i at i dt / S'), S' = S ``rate_points``.

    ``rate_points`` = L (odd) > 1: one beam set per *segment* of L consecutive points (the
    beams change S times per slot), chosen by the segment problem (:mod:`segment`: the average
    rate over the segment's L points, which are the midpoints of L equal parts of the interval
    in which the beams are in force, so the schedule's sample average is the midpoint rule of
    its continuous-time average); the sensing constraint holds at those points and at both
    ends of the interval. The Solution holds every point with the beams in force there.
    ``segment_points`` (L = 1 only) adds sensing rows at that many positions of each point's
    interval. ``max_iter`` caps the SCA iterations per beam set.
    """
    S = int(sub_slots)
    L = int(rate_points)
    if L < 1 or L % 2 == 0:
        raise ValueError(f"rate_points must be an odd integer >= 1, not {rate_points!r}")
    dt = plan.slot_s
    SL = S * L
    q_all = dense_positions(plan, SL, path)          # every stored point (N S L + 1)
    P_all = q_all.shape[0]
    beam_of = np.clip(np.floor(np.arange(P_all) / L + 0.5).astype(int), 0, plan.N * S)
    t = dense_times_s(plan.N, dt, S)                 # beam points: stored points i L
    q = q_all[::L]
    P = q.shape[0]
    tp = -0.5 * dt + np.arange(P_all) * (dt / SL)    # stored points' plan times
    tq = np.concatenate([[tp[0] - dt / SL], tp, [tp[-1] + dt / SL]])
    qq = np.vstack([q_all[:1], q_all, q_all[-1:]])   # held outside the schedule

    def at(ts):
        return np.stack([np.interp(ts, tq, qq[:, 0]), np.interp(ts, tq, qq[:, 1])], axis=-1)

    segments = rates = None
    if L > 1:
        _, rates, segments = beam_set_rows(tp, q_all, at, L, dt / SL, plan.gamma > 0)
    elif segment_points > 0:
        segments = interval_positions(t, at, dt / S, segment_points)
    items = []
    for n, idx, c in slot_chains(t, dt, plan.N):
        fwd = [int(i) for i in idx[c:]]
        back = [int(i) for i in idx[:c][::-1]]
        items.append((q, [fwd, back], (plan.w[n], plan.Rs[n]), segments, rates))
    design = plan.design if plan.design in ("isac", "comm-only", "sensing-only") else "isac"
    if rates is not None and design not in ("isac", "comm-only"):
        raise ValueError(f"rate_points > 1 needs an isac or comm-only plan, not {design!r}")
    parts = pmap(functools.partial(_chain, sc=sc, method=method, design=design,
                                   max_iter=int(max_iter), rtol=float(rtol)), items,
                 workers=workers, description="beam schedule")
    beams = {i: wr for part in parts for i, wr in part.items()}
    w = np.stack([beams[i][0] for i in range(P)])[beam_of]
    R = np.stack([beams[i][1] for i in range(P)])[beam_of]
    extra = dict(plan.diagnostics)
    extra.update(plan_time_offset_s=-0.5 * dt, sub_slots=SL, beam_sub_slots=S, rate_points=L,
                 plan_slot_s=dt, schedule_path=path, segment_points=int(segment_points),
                 schedule_max_iter=int(max_iter))
    return Solution.build(sc, q_all, w, R, design=plan.design, mode=plan.mode, gamma=plan.gamma,
                          slot_s=dt / SL, iterations=plan.iterations, history=plan.history,
                          feasible=plan.feasible, diagnostics=extra)


#: Dynamics-aware plans (``[uav] max_accel_mps2`` set): the schedule's beam segments, S = ceil
#: (longest plan step / SCHEDULE_SPACING_M) per slot (at most MAX_SUB_SLOTS), each chosen by the
#: segment problem over RATE_POINTS positions. benchmarks/RESULTS.md ("Dynamics and beam
#: schedules", third phase) measured the choice: with 3 rate points and segments of <= 3.5 m
#: (S = 6 on paper_px4) the schedule delivers what per-point beams at 2.5 m (S = 8) deliver, at
#: the same cost, and its reported average is within 0.1 % of the continuous-time rate (per-point
#: beams: 1.7 % above it).
SCHEDULE_SPACING_M = 3.5
MAX_SUB_SLOTS = 16
RATE_POINTS = 3
#: Per-point schedules (``rate_points=1``): sensing rows at this many positions of each interval.
SEGMENT_POINTS = 3
#: The schedule's SCA stops at this relative gain (P3's own SCA_RTOL is 1e-5): every beam set
#: starts from its neighbour's, 3.5 m away. Measured on paper_px4 (RESULTS.md, third phase):
#: the continuous-time rate moves by -0.007 %, the schedule's time by -47 %.
SCHEDULE_RTOL = 1e-3


def auto_sub_slots(plan: Solution, spacing_m: float = SCHEDULE_SPACING_M,
                   max_sub_slots: int = MAX_SUB_SLOTS) -> int:
    """S for ``plan``: ceil(longest step / ``spacing_m``), in [1, ``max_sub_slots``]."""
    if plan.N < 2:
        return 1
    step = float(np.linalg.norm(np.diff(plan.q, axis=0), axis=1).max())
    return int(min(max(math.ceil(step / spacing_m - 1e-9), 1), max_sub_slots))


def with_schedule(plan: Solution, sub_slots: int | None = None, *, method: str = "fast",
                  workers: int | None = None, rate_points: int = RATE_POINTS,
                  segment_points: int = SEGMENT_POINTS, rtol: float = SCHEDULE_RTOL) -> Solution:
    """The Solution that is flown: the dense schedule of ``plan`` (:func:`dense_schedule` on the
    smooth path): ``sub_slots`` = S beam sets per slot (default :func:`auto_sub_slots`), each
    the segment problem over ``rate_points`` points (stored, N S L + 1 points at dt / (S L)),
    with the sensing constraint on every beam's segment; the optimiser's sparse trajectory is
    kept as ``diagnostics["plan_q"]`` (``plan_q`` in solution.npz; the mission's waypoints) and
    its sample average as ``plan_avg_weighted_sum_rate``. ``rate_points=1``: beams per point
    (P3), sensing rows at ``segment_points`` positions of each interval. ``rtol``: the SCA
    tolerance of every beam set.

    ``avg_weighted_sum_rate`` of the result is the schedule's own sample average.
    """
    t0 = time.perf_counter()
    S, L, seg = schedule_shape(plan, sub_slots, method=method, rate_points=rate_points,
                               segment_points=segment_points)
    sched = dense_schedule(plan.scenario, plan, S, segment_points=seg, rate_points=L,
                           method=method, workers=workers, rtol=rtol)
    diag = dict(sched.diagnostics)
    diag.update(plan_q=plan.q.tolist(), plan_avg_weighted_sum_rate=plan.avg_weighted_sum_rate,
                schedule_s=time.perf_counter() - t0)
    return dataclasses.replace(sched, diagnostics=diag,
                               solve_s=plan.solve_s + time.perf_counter() - t0)


def schedule_shape(plan: Solution, sub_slots: int | None = None, *, method: str = "fast",
                   rate_points: int = RATE_POINTS,
                   segment_points: int = SEGMENT_POINTS) -> tuple[int, int, int]:
    """(S, L, segment points) of :func:`with_schedule`'s schedule of ``plan``: S beam sets per
    slot (default :func:`auto_sub_slots`), L rate points per set (1 where the segment problem
    does not apply: other designs, methods other than fast), sensing rows per interval."""
    S = auto_sub_slots(plan) if sub_slots is None else int(sub_slots)
    L = int(rate_points)
    if (plan.design not in ("isac", "comm-only", "straight", "fly-hover-fly")
            or resolve_method(method, plan.scenario.M) != "fast"):
        L = 1        # the segment problem is the fast method's (M x M Gram cones)
    seg = 0 if plan.gamma <= 0 or L > 1 else int(segment_points)
    return S, L, seg


def schedule_frame(plan: Solution, sub_slots: int | None = None, *, method: str = "fast",
                   rate_points: int = RATE_POINTS,
                   segment_points: int = SEGMENT_POINTS) -> Solution:
    """The points, clock and diagnostics of :func:`with_schedule`'s schedule of ``plan`` without
    solving its beams: each point holds the beams of the plan slot it falls in. For what needs
    the schedule's grid but not its beams (flight/compiler: a mission compiled from
    ``plan_q`` and the beams solved along the predicted flight instead,
    :func:`flight.compiler.prepare`); its rate is the slot beams' along the path, not a
    schedule's."""
    S, L, seg = schedule_shape(plan, sub_slots, method=method, rate_points=rate_points,
                               segment_points=segment_points)
    dt, SL = plan.slot_s, S * L
    q = dense_positions(plan, SL, "smooth")
    tp = -0.5 * dt + np.arange(q.shape[0]) * (dt / SL)
    slot = np.clip(np.floor(tp / dt + 0.5).astype(int), 0, plan.N - 1)
    extra = dict(plan.diagnostics)
    extra.update(plan_time_offset_s=-0.5 * dt, sub_slots=SL, beam_sub_slots=S, rate_points=L,
                 plan_slot_s=dt, schedule_path="smooth", segment_points=seg,
                 plan_q=plan.q.tolist(), plan_avg_weighted_sum_rate=plan.avg_weighted_sum_rate)
    return Solution.build(plan.scenario, q, plan.w[slot], plan.Rs[slot], design=plan.design,
                          mode=plan.mode, gamma=plan.gamma, slot_s=dt / SL,
                          iterations=plan.iterations, history=plan.history,
                          solve_s=plan.solve_s, feasible=plan.feasible, diagnostics=extra)


def mission_solution(sol: Solution) -> Solution:
    """The sparse plan behind a schedule (``plan_q`` at ``plan_slot_s``) for the mission's
    waypoints; beams from the schedule points nearest the plan instants. Returns ``sol`` itself
    when it is no schedule."""
    d = sol.diagnostics
    if "plan_q" not in d:
        return sol
    q = np.asarray(d["plan_q"], dtype=float)
    S, dt = int(d["sub_slots"]), float(d["plan_slot_s"])
    # plan instant n dt is at schedule index n S + S / 2 (schedule clock starts at -dt / 2)
    idx = np.clip(np.arange(q.shape[0]) * S + S // 2, 0, sol.N - 1)
    return Solution.build(sol.scenario, q, sol.w[idx], sol.Rs[idx], design=sol.design,
                          mode=sol.mode, gamma=sol.gamma, slot_s=dt, iterations=sol.iterations,
                          history=sol.history, solve_s=sol.solve_s, feasible=sol.feasible,
                          diagnostics={k: v for k, v in d.items() if k != "plan_q"})
