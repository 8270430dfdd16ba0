"""Beams for a segment of the path: P3 with the rate averaged over L positions.

A beam schedule holds one beam set over an interval in which the UAV moves; beams optimised
at one position null the inter-user interference there and the rate falls off around it
(benchmarks/RESULTS.md, issue 13). The *segment problem* chooses one beam set for L positions
p_1..p_L of the interval (the quadrature points of its time average):

    max_{w, R_s}  (1 / L) sum_l sum_k alpha_k r_k(p_l; w, R_s)          (eqs 7-8 at each p_l)
    s.t.          a(p_l, m_j)^H G a(p_l, m_j) >= Gamma d^2(p_l, m_j)     for all l, j (eq. 10a)
                  sum_k ||w_k||^2 + tr R_s <= P_max                      (eq. 2)

It is P3 with K L rate terms and J L sensing rows, solved by the same SCA (eqs 19-21: each
term's interference log linearised) in the fast method's coordinates
(:class:`fast.GramProgram` with rate rows (l, k) served by beam k, weight alpha_k / L). The
sensing rows are those of :func:`schedule.segment_scenario` (virtual targets at the same
distances: with the vertical ULA the steering vector depends on the distance only, eq. 5).
L = 1 is P3 itself.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from ..conic import RETRY_FIRST_ATTEMPTS
from ..errors import SolverFailed
from ..model import channel, trigpoly
from ..model.scenario import Scenario
from .fast import FastMethod, GramProgram, _factor
from .location import THRESHOLD_MARGIN, BeamResult, _initial_point, _repair, location_data
from .sca import SCA_MAX_ITER, SCA_RTOL, _sca, optimize_beams
from .sensing import infeasible_here, min_sensing_power

log = logging.getLogger(__name__)


def segment_channels(sc: Scenario, positions_m: np.ndarray) -> np.ndarray:
    """Scaled user channels g_k(p_l) = h_k(p_l) sqrt(P_max) / sigma, (L, K, M)."""
    p = np.asarray(positions_m, dtype=float).reshape(-1, 2)
    return sc.channel.user_channels(p) * math.sqrt(sc.max_power_w / sc.noise_w)


def segment_objective(g: np.ndarray, alpha: np.ndarray, w: np.ndarray, R: np.ndarray) -> float:
    """(1 / L) sum_l sum_k alpha_k r_k(p_l) [bps/Hz] for scaled channels g (L, K, M) and beams."""
    return float(np.mean(channel.rates(g, w, R, 1.0) @ alpha))


class SegmentGram(GramProgram):
    """:class:`GramProgram` with the K L rate rows of the segment problem."""

    def __init__(self, sc: Scenario, ld, positions_m: np.ndarray, active_set: bool,
                 R_full: np.ndarray | None, attempts: tuple[dict, ...] | None = None) -> None:
        super().__init__(sc, ld, active_set, R_full, attempts)
        p = np.asarray(positions_m, dtype=float).reshape(-1, 2)
        L, K, M = p.shape[0], self.K, self.M
        g = segment_channels(sc, p)                                   # (L, K, M)
        om = trigpoly.phase(channel.cos_aod(p, sc.users_m, sc.altitude_m),
                            sc.spacing_wavelengths)                   # (L, K)
        kappa = np.sum(np.abs(g) ** 2, axis=-1) / M                   # g^H X g = kappa P_X(w)
        self.Bu = kappa.reshape(-1, 1) * trigpoly.basis(om.reshape(-1), M)     # rows (l, k)
        self.owner = np.tile(np.arange(K), L)
        self.weight = np.tile(ld.alpha, L) / L
        self.g = g


class SegmentFastMethod(FastMethod):
    """The fast method on the segment problem (the SCA driver's interface, :mod:`sca`)."""

    name = "fast-segment"
    fallback = None

    def __init__(self, sc: Scenario, ld, positions_m: np.ndarray, R_full: np.ndarray | None,
                 active_set: bool = True, attempts: tuple[dict, ...] | None = None) -> None:
        super().__init__(sc, ld, R_full, active_set,
                         prog=SegmentGram(sc, ld, positions_m, active_set, R_full, attempts))

    def finish(self, Th: np.ndarray, value: float,
               steps: int) -> tuple[np.ndarray, np.ndarray, float]:
        """Spectral factors of the last iterate, repaired and re-evaluated from the vectors."""
        if steps == 0 and self.initial is None:
            return (*self.start_beams, value)
        total = float(Th[:, 0].sum())
        xs = np.array([_factor(t, self.prog.M, total) for t in Th])
        fixed = _repair(self.ld, xs[:-1], np.outer(xs[-1], xs[-1].conj()), self.R_full)
        if fixed is None:
            raise SolverFailed(f"the spectral factors at q={self.ld.q} violate a constraint")
        val = segment_objective(self.prog.g, self.ld.alpha, *fixed)
        if val < value - 1e-6 * max(1.0, abs(value)):
            raise SolverFailed(f"spectral factors at q={self.ld.q} lose objective: "
                               f"{value:.9g} -> {val:.9g}")
        return (*fixed, val)


class SensingCache:
    """The last full-power sensing covariance (P9 at P_max, scaled units) solved along a chain
    of nearby beam sets (:func:`optimize_segment_beams`). The sets' rows are the same targets
    seen from positions metres apart; where Gamma_max is above Gamma there, P9 of one set
    meets the next set's rows too, and any full-power covariance that meets them serves the
    repairs (eq. 10a holds for the mixture, :func:`location._repair`)."""

    def __init__(self) -> None:
        self.R_full: np.ndarray | None = None

    def meets(self, ld) -> bool:
        """Whether the covariance meets every sensing row of ``ld`` with the solver's margin."""
        if self.R_full is None or not ld.sensing:
            return False
        gains = channel.quadratic_forms(ld.a, self.R_full)
        return bool(np.all(gains >= ld.t * (1.0 + THRESHOLD_MARGIN)))


def optimize_segment_beams(sc: Scenario, center_m, positions_m, *, design: str = "isac",
                           warm: tuple[np.ndarray, np.ndarray] | None = None,
                           sensing_positions_m=None, rtol: float = SCA_RTOL,
                           max_iter: int = SCA_MAX_ITER,
                           sensing_cache: SensingCache | None = None,
                           step_attempts: tuple[dict, ...] | None = None,
                           linearise_warm: bool = False) -> BeamResult:
    """One beam set for a segment: the average weighted sum rate over ``positions_m`` (L, 2)
    [m] maximised subject to the sensing constraint at ``sensing_positions_m`` (default the same
    positions) and the power budget (module docstring).

    ``design``: "isac" (Gamma of the scenario) or "comm-only" (Gamma = 0). ``warm`` (w, R) in
    physical units, used when it is at least as good as the cold start. The result's
    ``objective`` is the segment average [bps/Hz]; ``q`` is ``center_m``. If the segment
    problem fails numerically, P3 at ``center_m`` is solved instead (``method`` says which).

    ``sensing_cache`` (:class:`SensingCache`, carried along a chain of nearby beam sets): with a
    ``warm`` start, its full-power sensing covariance, if it meets this set's sensing rows, is
    the one the starts and iterates are repaired with, in place of P9 on this set's rows (a
    conic solve) and the cold start built from it; the result's ``gamma_max`` is then NaN (not
    solved). Otherwise P9 is solved as without and the cache keeps its covariance.

    ``step_attempts``: the conic solver's settings for the SCA steps (:func:`conic.solve_checked`;
    None: by the scenario, :func:`location.solver_attempts`; P9 and the P3 fallback keep theirs).

    ``linearise_warm``: when ``warm`` misses this set's sensing rows, the first SCA step is
    linearised at ``warm`` as it is rather than at its repair
    (:meth:`fast.FastMethod.linearised_start`; counted in ``iterations``); that step's
    result starts the SCA if it beats the repaired start. Default off: as before.
    """
    from .schedule import segment_scenario

    if design not in ("isac", "comm-only"):
        raise ValueError(f"design must be 'isac' or 'comm-only', not {design!r}")
    t0 = time.perf_counter()
    q = np.asarray(center_m, dtype=float).reshape(2)
    pts = np.asarray(positions_m, dtype=float).reshape(-1, 2)
    spos = pts if sensing_positions_m is None else np.asarray(sensing_positions_m,
                                                                 float).reshape(-1, 2)
    gamma = 0.0 if design == "comm-only" else sc.gamma
    P = sc.max_power_w
    ssc = segment_scenario(sc, q, spos) if gamma > 0 else sc
    R_min = R_full = None
    gamma_max = math.inf
    ld = location_data(ssc, q, gamma)
    reused = (gamma > 0 and warm is not None and sensing_cache is not None
              and sensing_cache.meets(ld))
    if reused:
        R_full, gamma_max = sensing_cache.R_full, math.nan
    elif gamma > 0:
        # its rows nearly repeat (the same points from nearby positions): the solver's
        # first settings rarely reach optimal there (conic.RETRY_FIRST_ATTEMPTS)
        sensing = min_sensing_power(ssc, q, "fast", attempts=RETRY_FIRST_ATTEMPTS)
        gamma_max = sensing.gamma_max
        if gamma > gamma_max:
            raise infeasible_here(ssc, sensing, gamma)
        R_min = gamma * sensing.R_unit / P
        R_full = sensing.full_power()
        if sensing_cache is not None:
            sensing_cache.R_full = R_full
    g = segment_channels(sc, pts)
    best = -math.inf
    if not reused:
        fixed = _repair(ld, *_initial_point(ld, R_min), R_full)
        if fixed is None:
            raise SolverFailed(f"could not build a feasible starting point at q={q}")
        w, R = fixed
        best = segment_objective(g, ld.alpha, w, R)
    if warm is not None:
        f2 = _repair(ld, np.asarray(warm[0]) / math.sqrt(P), np.asarray(warm[1]) / P, R_full)
        if f2 is not None:
            v2 = segment_objective(g, ld.alpha, *f2)
            if v2 >= best:
                (w, R), best = f2, v2
        elif reused:            # cannot happen (R_full meets every row): solved as without
            return optimize_segment_beams(sc, center_m, positions_m, design=design, warm=warm,
                                          sensing_positions_m=sensing_positions_m, rtol=rtol,
                                          max_iter=max_iter, step_attempts=step_attempts)
    meth = SegmentFastMethod(sc if gamma <= 0 else ssc, ld, pts, R_full,
                             attempts=step_attempts)
    lin = meth.linearised_warm_start(warm, P, best) if linearise_warm else 0
    try:
        w, R, best, history, status, converged, it = _sca(meth, w, R, rtol, max_iter, q)
        it += lin
    except SolverFailed as exc:
        # Robustness over optimality: the point's own P3 (with its sdr fallback) on the
        # segment's sensing rows; its beams are feasible for the segment.
        log.info("segment problem failed at q=%s (%s); solving P3 there", q, exc)
        r = optimize_beams(ssc, q, design=design, warm=warm, rtol=rtol, max_iter=max_iter)
        val = segment_objective(g, ld.alpha, r.w / math.sqrt(P), r.R / P)
        return BeamResult(q=q, w=r.w, R=r.R, objective=val, history=r.history,
                          iterations=r.iterations, converged=r.converged, status=r.status,
                          method=r.method, design=design, gamma=gamma, gamma_max=gamma_max,
                          solve_s=time.perf_counter() - t0)
    return BeamResult(q=q, w=w * math.sqrt(P), R=R * P, objective=best, history=tuple(history),
                      iterations=it, converged=converged, status=status, method=meth.name,
                      design=design, gamma=gamma, gamma_max=gamma_max,
                      solve_s=time.perf_counter() - t0)
