"""Trust-region SCA on the trajectory, and the outer loops of Algorithm 1 shared by P2 and P10.

* :func:`trust_region` -- the paper's inner loop with fixed beams (P7 -> P8.l, or P10);
* :func:`fixed_beam_loop` -- the paper's Algorithm 1 literally (``acceptance="fixed-beams"``):
  inner loop, then the per-slot problems re-solved at the new trajectory;
* :func:`reoptimising_loop` -- the default (``acceptance="reoptimised"``): one model step per
  iteration judged on the per-slot problems re-solved at the trial.

The per-slot problem is a parameter of every loop (the beams P3 for P2, the sensing covariance
P9 for P10), so both planners run the same code. See the package docstring for the rules.
"""

from __future__ import annotations

import dataclasses
import logging
import time

import numpy as np

from ...model.scenario import Scenario
from .gradients import (slot_min_normalised_gain, slot_objective_and_grad, slot_objectives,
                        slot_sensing_ok)
from .subproblems import limits_hold, p8_trial, p10_trial

log = logging.getLogger(__name__)

#: Outer iterations of Algorithm 1 (beams + trajectory) at most ...
MAX_OUTER = 30
#: ... stopping when one raises the objective by less than this (relative).
OUTER_RTOL = 1e-4
#: Initial trust-region radius psi^(0), as a fraction of V_max dt (per slot, per outer round).
TR_INIT_FRAC = 0.5
#: The inner loop stops when every radius is below this fraction of V_max dt (varsigma-hat).
TR_MIN_FRAC = 1e-3
#: Re-optimised acceptance, per slot: a move that improved by less than TR_SHRINK_RATIO of
#: the model's prediction shrinks the radius like a losing move; one that gained more than
#: TR_GROW_RATIO of it on the boundary doubles the radius (at most back to the initial one).
TR_SHRINK_RATIO = 0.25
TR_GROW_RATIO = 0.75
#: Re-optimised acceptance: the stationarity measure of the current point is the model's best
#: predicted gain at the current radii (the P8.l optimum: mean over slots of grad . step, in
#: bps/Hz); the loop stops when it is below OUTER_RTOL (relative) or every radius is at its floor.
#: At most this many P8.l solves per trajectory step.
MAX_INNER = 60


@dataclasses.dataclass(frozen=True, eq=False)
class TrajectoryStep:
    """Result of the fixed-beam trust-region SCA on the trajectory (inner loop of Algorithm 1).

    values : true objective (mean over slots) at the start and after every accepted step;
        strictly increasing by construction.
    radii : (N,) final trust-region radii [m]
    """

    q: np.ndarray
    values: tuple
    accepted: int
    rejected: int
    solves: int
    radii: np.ndarray
    seconds: float



def _shrink(psi: np.ndarray, bad: np.ndarray, length: np.ndarray, rmin: float) -> None:
    """Halve the radii of the ``bad`` slots (below their last trial step), freeze tiny ones."""
    psi[bad] = np.minimum(psi[bad], np.maximum(length[bad], rmin / 4)) / 2.0
    psi[psi < rmin] = 0.0


def trust_region(sc: Scenario, q0: np.ndarray, solve_trial, evaluate, what: str,
                  radius0: float | None = None, radius_min: float | None = None,
                  max_inner: int = MAX_INNER) -> TrajectoryStep:
    """Trust-region SCA with fixed beams (the paper's inner loop).

    ``solve_trial(q, psi)`` returns a trial trajectory; ``evaluate(q)`` the true per-slot
    objective (N,) and per-slot feasibility (N,) bool for the fixed beams.
    """
    t0 = time.perf_counter()
    N = q0.shape[0]
    V = sc.max_step_m
    r0 = TR_INIT_FRAC * V if radius0 is None else float(radius0)
    rmin = TR_MIN_FRAC * V if radius_min is None else float(radius_min)
    q = q0.copy()
    vals, ok = evaluate(q)
    if not np.all(ok):
        raise AssertionError(f"{what}: the starting trajectory violates its constraints at "
                             f"slots {np.flatnonzero(~ok).tolist()}")
    psi = np.full(N, r0)
    psi[0] = psi[-1] = 0.0
    history = [float(vals.mean())]
    accepted = rejected = solves = 0
    for _ in range(max_inner if N > 2 else 0):
        if psi.max() <= 0.0:
            break
        q_try = solve_trial(q, psi)
        solves += 1
        speed_ok = limits_hold(sc, q_try)
        vals_try, ok_try = evaluate(q_try)
        if speed_ok and np.all(ok_try) and vals_try.mean() > vals.mean():
            q, vals = q_try, vals_try
            history.append(float(vals.mean()))
            accepted += 1
            continue
        rejected += 1
        length = np.linalg.norm(q_try - q, axis=1)
        bad = (~ok_try) | (vals_try < vals)
        if not speed_ok or not np.any(bad[1:-1]):
            bad = np.ones(N, bool)
        bad[0] = bad[-1] = False
        _shrink(psi, bad, length, rmin)
    return TrajectoryStep(q=q, values=tuple(history), accepted=accepted, rejected=rejected,
                          solves=solves, radii=psi, seconds=time.perf_counter() - t0)


def trajectory_step(sc: Scenario, q: np.ndarray, w: np.ndarray, R: np.ndarray, gamma: float,
                    **kw) -> TrajectoryStep:
    """The paper's trust-region SCA on (P7) for fixed beams: (P8.l) solved repeatedly from ``q``.

    A trial is accepted when the true P7 objective with these beams increases and their true
    sensing constraints (threshold ``gamma``) hold at every slot. Keyword arguments go to the
    trust region (``radius0``, ``radius_min`` [m], ``max_inner``).
    """
    q = np.asarray(q, dtype=float)

    def solve_trial(ql, psi):
        _, g = slot_objective_and_grad(sc, ql, w, R)
        return p8_trial(sc, ql, g, psi, gamma, (w, R))

    def evaluate(qt):
        return slot_objectives(sc, qt, w, R), slot_sensing_ok(sc, qt, w, R, gamma)

    return trust_region(sc, q, solve_trial, evaluate, "P8.l", **kw)


def sensing_trajectory_step(sc: Scenario, q: np.ndarray, R: np.ndarray, **kw) -> TrajectoryStep:
    """Trust-region SCA on P10 for fixed sensing covariances R (N, M, M)."""
    q = np.asarray(q, dtype=float)

    def evaluate(qt):
        return slot_min_normalised_gain(sc, qt, R), np.ones(qt.shape[0], bool)

    return trust_region(sc, q, lambda ql, psi: p10_trial(sc, ql, R, psi), evaluate,
                         "P10 trajectory", **kw)


@dataclasses.dataclass(frozen=True)
class Stationarity:
    """The stopping certificate of the re-optimised loop (summary.json ``extra.stationarity``).

    model_gain : the model's best predicted gain at the final point and radii [objective units]
        (None when the loop ended without a model solve at the final point)
    tolerance : outer_rtol x |objective|, the bound model_gain had to meet
    radius_max_m : largest trust radius left; radius_floor_m : the floor (TR_MIN_FRAC V_max dt)
    certified : model_gain <= tolerance, or every radius at its floor
    """

    model_gain: float | None
    tolerance: float
    radius_max_m: float
    radius_floor_m: float
    certified: bool

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass
class OuterResult:
    q: np.ndarray
    state: tuple
    values: np.ndarray | None
    history: list
    log: list
    stopped: str
    stationarity: Stationarity | None = None


def _limit_feasible_subset(sc: Scenario, q: np.ndarray, q_try: np.ndarray, good: np.ndarray,
                           gain: np.ndarray) -> np.ndarray:
    """A subset of the ``good`` slots whose moves keep every vehicle limit (e.g. steps <= V_max dt).

    Slots outside the subset stay at ``q``. Greedy: while a limit fails on the mixed trajectory,
    drop the moved slot with the smaller gain among those of its first violation.
    """
    keep = good.copy()
    while keep.any():
        mix = np.where(keep[:, None], q_try, q)
        slots = next((v for v in (lim.first_violation(mix) for lim in sc.vehicle_limits)
                      if v is not None), None)
        if slots is None:
            break
        cands = [i for i in slots if keep[i]]
        keep[min(cands, key=gain.__getitem__)] = False
    return keep


def reoptimising_loop(sc: Scenario, q: np.ndarray, state: tuple, values: np.ndarray,
                       solve_trial, reoptimise, *, max_outer: int, outer_rtol: float,
                       what: str, radius0: float | None = None) -> OuterResult:
    """Algorithm 1 with the acceptance test on re-optimised beams (``acceptance="reoptimised"``).

    Each outer iteration: one trial trajectory from the convex model at (q, state)
    (``solve_trial(q, state, psi)`` -> (q_try, predicted per-slot gain)), then the per-slot
    problem re-solved at every slot that
    moved, warm-started from that slot's current solution (``reoptimise(q_try, moved, state)``
    -> (state_try, values_try, feasible)). The objective is separable over slots once the beams
    are per-slot optima, so the improved slots keep their moves (a speed-feasible
    subset of them, see :func:`_limit_feasible_subset`) unless the whole trial gains more;
    slots that lost (or became infeasible), or gained less than TR_SHRINK_RATIO of the
    prediction, halve their radius, and freeze below TR_MIN; slots that gained more than
    TR_GROW_RATIO of it on the boundary double it (at most to the initial radius, TR_INIT_FRAC
    x V or ``radius0`` [m] if smaller: a re-plan starts next to a converged plan).

    Stopping, with a certificate (:class:`Stationarity`): only when every radius is frozen (at
    its floor), or when the model's best predicted gain at the current point and radii (the
    P8.l optimum, mean over slots) is below ``outer_rtol`` x |objective| (first-order
    stationarity at that radius: no step inside the trust region is predicted to gain more),
    or, uncertified, after ``max_outer`` iterations. The measure is checked before the trial is
    re-optimised, so the certifying iteration costs one model solve, no beam round.
    """
    N = q.shape[0]
    V = sc.max_step_m
    rmin = TR_MIN_FRAC * V
    r0 = TR_INIT_FRAC * V if radius0 is None else min(float(radius0), TR_INIT_FRAC * V)
    psi = np.full(N, r0)
    psi[0] = psi[-1] = 0.0
    if N <= 2:
        psi[:] = 0.0
    history = [float(values.mean())]
    log_: list[dict] = []
    stopped = "max_outer"
    model_gain = None
    for it in range(1, max_outer + 1):
        if psi.max() <= 0.0:
            stopped = "trust region below threshold"
            break
        t0 = time.perf_counter()
        q_try, pred = solve_trial(q, state, psi)
        t1 = time.perf_counter()
        model_gain = float(np.sum(pred)) / N
        if model_gain <= outer_rtol * max(abs(float(values.mean())), 1e-300):
            stopped = "stationary"
            break
        length = np.linalg.norm(q_try - q, axis=1)
        moved = length > 1e-9
        state_try, v_try, feas = reoptimise(q_try, moved, state)
        t2 = time.perf_counter()
        v_try = np.where(moved & feas, v_try, np.where(moved, -np.inf, values))
        good = moved & (v_try > values)
        bad = moved & ~good
        entry = {"moved": int(moved.sum()), "improved": int(good.sum()), "worse": int(bad.sum()),
                 "infeasible": int((moved & ~feas).sum()), "radius_max_m": float(psi.max()),
                 "model_gain": model_gain, "model_s": t1 - t0, "reoptimise_s": t2 - t1}
        before = float(values.mean())
        # The true per-slot gain of the trial, taken before ``values`` moves to the kept slots
        # (afterwards a kept slot would show no gain and have its radius halved however well
        # the model predicted it).
        gain = v_try - values
        keep = _limit_feasible_subset(sc, q, q_try, good, gain)
        gain_keep = float(np.sum(gain[keep]))
        whole_ok = (np.all(np.isfinite(v_try)) and v_try.sum() > values.sum()
                    and limits_hold(sc, q_try))
        if whole_ok and v_try.sum() - values.sum() > gain_keep:
            pick = moved
            entry["accepted"] = "whole trial"
        elif keep.any():
            pick = keep
            entry["accepted"] = ("improved slots" if keep.sum() == good.sum()
                                 else f"{int(keep.sum())} of {int(good.sum())} improved slots")
        else:
            pick = np.zeros(N, bool)
            entry["accepted"] = "none"
        if pick.any():
            q = np.where(pick[:, None], q_try, q)
            q[0], q[-1] = sc.start_m, sc.end_m
            state = tuple(np.where(pick.reshape((N,) + (1,) * (a.ndim - 1)), b, a)
                          for a, b in zip(state, state_try))
            values = np.where(pick, v_try, values)
        # Radius update per slot (ratio of true to predicted gain): shrink where the model
        # failed (lost, or rho < TR_SHRINK_RATIO), regrow up to the initial radius where it was
        # good and the move reached the boundary.
        with np.errstate(divide="ignore", invalid="ignore"):
            rho = np.where(pred > 0, gain / np.where(pred > 0, pred, 1.0), 0.0)
        poor = good & (rho < TR_SHRINK_RATIO)
        grow = good & (rho > TR_GROW_RATIO) & (length >= 0.9 * psi)
        psi[grow] = np.minimum(2.0 * psi[grow], r0)
        _shrink(psi, bad | poor, length, rmin)
        entry["shrunk"] = int((bad | poor).sum())
        entry["grown"] = int(grow.sum())
        after = float(values.mean())
        if after < before:      # cannot happen: only improving slots / improving trials are taken
            raise AssertionError(f"{what}: outer objective decreased {before} -> {after}")
        history.append(after)
        entry["objective"] = after
        entry["actual_gain"] = after - before
        entry["predicted_gain"] = float(np.sum(pred[pick])) / N     # of the moves kept
        log_.append(entry)
        if pick.any():
            model_gain = None           # the measure belongs to the point before the move
    tol = outer_rtol * max(abs(float(values.mean())), 1e-300)
    floor = psi.max() <= 0.0
    cert = Stationarity(model_gain=model_gain, tolerance=tol,
                        radius_max_m=float(psi.max()), radius_floor_m=rmin,
                        certified=bool(floor or (model_gain is not None and model_gain <= tol)))
    return OuterResult(q=q, state=state, values=values, history=history, log=log_,
                       stopped=stopped, stationarity=cert)


def fixed_beam_loop(q: np.ndarray, state: tuple, value: float, step, reoptimise, *,
                    max_outer: int, outer_rtol: float, label: str,
                    log_radius: bool) -> OuterResult:
    """Algorithm 1 as in the paper (``acceptance="fixed-beams"``), for P2 and P10 alike.

    Each outer iteration runs the inner trust-region loop with the current per-slot solutions
    fixed (``step(q, state)`` -> :class:`TrajectoryStep`), then re-solves every slot at the new
    trajectory warm-started from them (``reoptimise(q_new, state)`` -> (state_new, value_new)).
    An accepted trajectory keeps the previous solutions feasible, so the objective cannot
    decrease in exact arithmetic; a round that would lower it is discarded. ``log`` holds one
    entry per inner loop (its objective values under ``label``).
    """
    history, steps_log, stopped = [float(value)], [], "max_outer"
    obj = history[0]
    for it in range(1, max_outer + 1):
        st = step(q, state)
        entry = {label: list(st.values), "accepted": st.accepted, "rejected": st.rejected,
                 "solves": st.solves}
        if log_radius:
            entry["radius_max_m"] = float(st.radii.max())
        steps_log.append(entry)
        if st.accepted == 0:
            stopped = "trajectory step made no progress"
            break
        state_new, new = reoptimise(st.q, state)
        if not new >= obj:
            log.warning("outer iteration %d lowered the objective %.12g -> %.12g; kept "
                        "the previous solution", it, obj, new)
            stopped = "objective would decrease"
            break
        gain = new - obj
        q, state, obj = st.q, state_new, new
        history.append(obj)
        if gain <= outer_rtol * max(abs(obj), 1e-12):
            stopped = "converged"
            break
    return OuterResult(q=q, state=state, values=None, history=history, log=steps_log,
                       stopped=stopped)
