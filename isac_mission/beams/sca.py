"""Transmit beamforming at one UAV location: problem (P3) and its benchmarks, by SCA.

One driver (:func:`optimize_beams`) runs the SCA for every method behind the
:class:`BeamMethod` interface (:class:`fast.FastMethod`, :class:`sdr.SdrMethod`,
:class:`columns.ColumnsMethod`); when the fast
method fails at a location (its first solve, or the final spectral factors), the location is
solved again by its ``fallback``, sdr. A new method is one class with that interface and one
entry in :data:`_METHODS`.

Methods
-------
``sdr``  (the paper's method, section IV)
    SCA on the lifted problem (P4): at each iteration the interference log-term is linearised
    (eqs 19-21), the rank constraint is dropped (SDR5.l, K + 1 PSD cones) and the rank-one
    solution of Prop. 1 (eqs 40-42) is rebuilt after every solve.
``fast`` (the default)
    The *same* SCA, solved in autocorrelation coordinates. With a ULA and LoS channels every
    functional of the problem (rates, beampattern gains, power) is a value of the beampattern
    polynomial P_X(w) = a(w)^H X a(w) or its constant term, so X enters only through its
    autocorrelation, and the PSD cone of each W_k and R_s can be replaced, exactly, by the cone
    of nonnegative trigonometric polynomials, which has a *real* Gram representation of size M
    (:mod:`trigpoly`). SDR5.l then has K + 1 real M x M cones instead of K + 1 real 2M x 2M
    embeddings of complex M x M matrices. The SCA iterates on the polynomials themselves (the
    solver's Gram matrices projected on the PSD cone), and the beams are their spectral
    factors (Fejer-Riesz), computed once at the end, which plays the role of Prop. 1's
    reconstruction; R_s comes out rank one. The iterates coincide with the sdr method's (tests
    check it), only cheaper. Beams with (almost) no power are left out of a solve (active set);
    a Lagrange-duality certificate, not a full solve, confirms that they could not gain.
``columns`` (large arrays, :class:`columns.ColumnsMethod`) and ``auto`` (fast below
    AUTO_COLUMNS_FROM_M antennas, columns from there; :func:`location.resolve_method`)
    The same SCA, each step solved by column generation over rank-one atoms: no M x M cone.

Designs: ``isac`` (Gamma of the scenario), ``comm-only`` (Gamma = 0), ``sensing-only`` (P9: R_s
only, max-min gain / d^2).

Numerics: everything is solved in scaled units: channels g_k = h_k sqrt(P_max) / sigma
(noise 1), beams w / sqrt(P_max), R_s / P_max (power budget 1), thresholds Gamma d^2 / P_max.
Every solver output is re-evaluated with :mod:`channel` from the beam vectors: constraints are
verified (a tiny repair toward the full-power sensing covariance absorbs solver tolerance, see
``_repair``) and a step is accepted only if the true objective does not decrease.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Protocol

import numpy as np

from ..errors import SolverFailed
from ..model.scenario import Scenario
from .columns import ColumnsMethod
from .fast import FastMethod
from .location import (BEAM_DESIGNS, METHODS, BeamResult, Design, LocationData, Method,
                       _initial_point, _repair, initial_points, location_data,
                       resolve_method, scaled_objective)
from .sdr import SdrMethod
from .sensing import SensingResult, infeasible_here, min_sensing_power

log = logging.getLogger(__name__)

#: Stop when an SCA iteration raises the weighted sum rate by less than this (relative).
SCA_RTOL = 1e-5
#: ... or after this many iterations.
SCA_MAX_ITER = 200
#: Cold starts per location (multi-start, :func:`location.initial_points`): each runs the SCA
#: to START_RTOL, the best is continued to the full tolerance. Warm-started solves use one
#: start. Chosen from benchmarks/RESULTS.md (bench_multistart.py, 50 random paper.toml
#: locations): one start is > 0.1 % below the best of three at 8 of 50 locations, two at 1, for
#: 2.1x the time per solve; on the paper.toml mobile plan 2 starts gave +0.001 % for +48 % CPU.
DEFAULT_STARTS = 1
#: Tolerance of the competing starts (ranking only).
START_RTOL = 1e-3


class BeamMethod(Protocol):
    """One SCA method at one location, as :func:`optimize_beams` drives it.

    The iterate ("state") is the method's own: beam vectors (sdr) or beampattern polynomials
    (fast). ``step`` is one convex solve (raises SolverFailed), ``repair`` makes a step exactly
    feasible (None if it cannot), ``objective`` is the true P3 value of a state.
    ``last_reduced`` says the last step left some beams out (active set); then
    ``stationary(tol)`` decides whether the point is converged or schedules a larger solve
    (``confirming`` while that is the full solve). ``finish`` returns the scaled beams
    (w, R, objective). ``fallback`` names the method that takes over when this one fails.
    """

    name: str
    fallback: str | None
    last_reduced: bool
    confirming: bool

    def start(self, w: np.ndarray, R: np.ndarray): ...

    def step(self, state): ...

    def repair(self, state): ...

    def objective(self, state) -> float: ...

    def stationary(self, tol: float) -> bool: ...

    def progressed(self) -> None: ...

    def finish(self, state, value: float, steps: int) -> tuple[np.ndarray, np.ndarray, float]: ...


def _method(name: str, sc: Scenario, ld: LocationData, R_full: np.ndarray | None,
            active_set: bool) -> BeamMethod:
    if name == "fast":
        return FastMethod(sc, ld, R_full, active_set)
    if name == "columns":
        return ColumnsMethod(sc, ld, R_full)
    return SdrMethod(ld, R_full)


def _sca(meth: BeamMethod, w: np.ndarray, R: np.ndarray, rtol: float, max_iter: int,
         q: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, list, str, bool, int]:
    # (the multipliers of the last solve stay on ``meth.sensing_dual``)
    """The SCA loop from the feasible scaled start (w, R): (w, R, objective, history, status,
    converged, iterations). Raises SolverFailed when the first solve or the final beams fail
    (the caller may fall back to another method)."""
    state = meth.start(w, R)
    best = meth.objective(state)
    history = [best]
    status, converged, it = "max_iterations", False, 0
    for it in range(1, max_iter + 1):
        try:
            new_state = meth.step(state)
        except SolverFailed as exc:
            if it == 1:
                raise
            if meth.confirming:
                status, converged = "converged", True      # the reduced problem was stationary
                break
            log.debug("iteration %d at q=%s: %s", it, q, exc)
            status = "stalled"
            break
        fixed = meth.repair(new_state)
        if fixed is None:
            log.debug("iteration %d at q=%s: could not repair the step", it, q)
            status = "stalled"
            break
        val = meth.objective(fixed)
        reduced = meth.last_reduced
        if val < best:
            log.debug("iteration %d at q=%s: objective %.9g < %.9g", it, q, val, best)
            # Near the optimum, solver tolerance and the feasibility repair can make the step
            # look a hair worse: keep the better point; within 10 x rtol that is convergence.
            converged = (best - val) <= 10 * rtol * max(1.0, abs(best))
            if converged and reduced:
                if meth.stationary(rtol * max(1.0, abs(best))):
                    status = "converged"
                    break
                continue
            status = "converged" if converged else "stalled"
            break
        gain = val - best
        state, best = fixed, val
        history.append(best)
        if gain <= rtol * max(1.0, abs(best)):
            if reduced:
                if meth.stationary(rtol * max(1.0, abs(best))):
                    status, converged = "converged", True
                    break
                continue
            status, converged = "converged", True
            break
        meth.progressed()
    w, R, best = meth.finish(state, best, len(history) - 1)
    return w, R, best, history, status, converged, it


def optimize_beams(sc: Scenario, q, *, method: Method = "fast", design: Design = "isac",
                   warm: tuple[np.ndarray, np.ndarray] | None = None,
                   sensing: SensingResult | None = None, rtol: float = SCA_RTOL,
                   max_iter: int = SCA_MAX_ITER, active_set: bool = True,
                   starts: int | None = None, linearise_warm: bool = False) -> BeamResult:
    """Solve (P3) at location ``q`` (2,) [m] for one design.

    Parameters
    ----------
    method : "fast" | "sdr" | "columns" | "auto" (resolved by :func:`location.resolve_method`)
    design : "isac" | "comm-only" | "sensing-only"
    warm : (w, R) in physical units from a neighbouring location or a previous round; used
        when it (repaired if needed) is at least as good as the cold start.
    sensing : a :func:`min_sensing_power` result at this ``q`` if already computed.
    active_set : fast method only: leave unpowered beams out of intermediate solves.
    starts : cold starts (multi-start; default :data:`DEFAULT_STARTS`) when ``warm`` is None:
        each runs to START_RTOL, the best one continues to ``rtol``.
    linearise_warm : fast method: when ``warm`` misses a sensing row here, the first SCA step
        is linearised at it as it is, not at its repair (:meth:`fast.FastMethod.linearised_start`,
        counted in ``iterations``); its result starts the SCA if it beats the repaired start.

    Raises
    ------
    InfeasibleProblem
        when Gamma exceeds Gamma_max(q); the message gives Gamma_max(q) in dB.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, not {method!r}")
    if design not in BEAM_DESIGNS:
        raise ValueError(f"design must be one of {BEAM_DESIGNS}, not {design!r}")
    method = resolve_method(method, sc.M)
    t0 = time.perf_counter()
    q = np.asarray(q, dtype=float).reshape(2)
    P = sc.max_power_w
    K, M = sc.K, sc.M
    gamma = 0.0 if design == "comm-only" else sc.gamma
    needs_sensing = design == "sensing-only" or gamma > 0
    if needs_sensing and (sensing is None or not np.allclose(sensing.q, q)):
        sensing = min_sensing_power(sc, q, method)
    gamma_max = sensing.gamma_max if sensing is not None else math.inf

    if design == "sensing-only":
        R = sensing.full_power(P)
        return BeamResult(q=q, w=np.zeros((K, M), complex), R=R, objective=sensing.gamma_max,
                          history=(sensing.gamma_max,), iterations=1, converged=True,
                          status="converged", method=method, design=design,
                          gamma=sensing.gamma_max, gamma_max=sensing.gamma_max,
                          solve_s=time.perf_counter() - t0)
    if gamma > 0 and gamma > gamma_max:
        raise infeasible_here(sc, sensing, gamma)

    ld = location_data(sc, q, gamma)
    R_min = R_full = None
    if ld.sensing:
        R_min = gamma * sensing.R_unit / P          # scaled: meets t exactly
        R_full = sensing.full_power()  # scaled, full power, gains >= t
    w, R = _initial_point(ld, R_min)
    fixed = _repair(ld, w, R, R_full)
    if fixed is None:
        raise SolverFailed(f"could not build a feasible starting point at q={q}")
    w, R = fixed
    best = scaled_objective(ld, w, R)     # to choose between the cold and the warm start
    n_starts = DEFAULT_STARTS if starts is None else int(starts)
    if warm is None and n_starts > 1:
        # Multi-start: every start to START_RTOL, the best continues below.
        top = -math.inf
        for w0, R0 in initial_points(ld, R_min, R_full, n_starts):
            f0 = _repair(ld, w0, R0, R_full)
            if f0 is None:
                continue
            m0 = _method(method, sc, ld, R_full, active_set)
            try:
                w1, R1, v1, *_ = _sca(m0, *f0, max(rtol, START_RTOL), max_iter, q)
            except SolverFailed:
                continue
            if v1 > top:
                top, (w, R), best = v1, (w1, R1), v1
    if warm is not None:
        ws, Rs_ = np.asarray(warm[0]) / math.sqrt(P), np.asarray(warm[1]) / P
        fixed = _repair(ld, ws, Rs_, R_full)
        if fixed is not None:
            val = scaled_objective(ld, *fixed)
            if val >= best:
                (w, R), best = fixed, val

    meth = _method(method, sc, ld, R_full, active_set)
    lin = (meth.linearised_warm_start(warm, P, best)
           if linearise_warm and isinstance(meth, FastMethod) else 0)
    try:
        w, R, best, history, status, converged, it = _sca(meth, w, R, rtol, max_iter, q)
        it += lin
    except SolverFailed as exc:
        if meth.fallback is None:
            raise
        # Robustness over speed: this location is solved by the fallback (reference) method.
        log.info("%s method failed at q=%s (%s); falling back to %s", meth.name, q, exc,
                 meth.fallback)
        meth = _method(meth.fallback, sc, ld, R_full, active_set)
        w, R, best, history, status, converged, it = _sca(meth, w, R, rtol, max_iter, q)
    dual = getattr(meth, "sensing_dual", None)
    return BeamResult(q=q, w=w * math.sqrt(P), R=R * P, objective=best, history=tuple(history),
                      iterations=it, converged=converged, status=status, method=meth.name,
                      design=design, gamma=gamma, gamma_max=gamma_max,
                      solve_s=time.perf_counter() - t0,
                      # scaled rows are (gain - Gamma d^2) / P_max: per W, divide by P_max
                      sensing_dual=None if dual is None else dual / P)
