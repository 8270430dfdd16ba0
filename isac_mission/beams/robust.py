"""Beams robust to a stated position uncertainty: the rate averaged over the error disk.

In flight the vehicle is not where the schedule's beams were optimised: tracking error in wind
and the GNSS error of the estimate put it a metre or so off, and the beams are sharp (they null
the inter-user interference at one point; benchmarks/RESULTS.md, issue 18). For a horizontal
position error e ~ N(0, sigma^2 I) the quantity to maximise is the *expected* weighted sum rate
E_e[sum_k alpha_k r_k(q + e)] (eqs 7-8), with the sensing constraint (10a) at every point of the
error set. The expectation is replaced by a cubature rule with equal weights (what the segment
problem of :mod:`segment` maximises: the mean over its positions):

    q, and q + rho (cos phi_i, sin phi_i), phi_i = 2 pi i / n, i = 0..n-1,
    rho = sigma sqrt(2 (n + 1) / n)

which matches the error's mean and covariance (E|e|^2 = 2 sigma^2: n / (n + 1) rho^2 = 2
sigma^2) and, by the ring's symmetry, every odd moment; :func:`expected_rate` checks it against
a Monte Carlo average. Each beam set of a schedule is then the segment problem over the rule's
points around each of the positions it is in force at, warm-started from the schedule's own
beams there (a robust schedule has the same points and clock as the nominal one). Its nominal
rate (at the planned points) is lower than the nominal schedule's: the planned rate drops, the
delivered one is what it buys (measured in benchmarks/diag_wind_loss.py).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time

import numpy as np

from ..parallel import pmap
from ..solution import Solution
from .segment import optimize_segment_beams

#: Points on the cubature ring (plus the centre).
RING_POINTS = 6
#: Consecutive beam sets merged into one robust set (:func:`robust_schedule`): on paper_px4
#: (points 1.1 m apart) pairs halve the solves and delivered 96.8-97.5 % of the nominal plan on
#: recorded wind-8 tracks (benchmarks/RESULTS.md, issue 18, third session).
ROBUST_BLOCK = 2


def error_offsets(sigma_m: float, n: int = RING_POINTS) -> np.ndarray:
    """(n + 1, 2) offsets [m]: the centre and the ring of radius sigma sqrt(2 (n + 1) / n)."""
    if not (math.isfinite(sigma_m) and sigma_m >= 0):
        raise ValueError(f"sigma_m must be >= 0, not {sigma_m!r}")
    if sigma_m == 0:
        return np.zeros((1, 2))
    rho = sigma_m * math.sqrt(2.0 * (n + 1) / n)
    phi = 2.0 * np.pi * np.arange(int(n)) / int(n)
    return np.vstack([np.zeros((1, 2)), rho * np.column_stack([np.cos(phi), np.sin(phi)])])


def expected_rate(sol, w, R, center_m, sigma_m: float, *, draws: int = 0,
                  seed: int = 0) -> float:
    """E[weighted sum rate] of beams (w, R) at ``center_m`` + e, e ~ N(0, sigma^2 I): by the
    cubature rule (``draws`` = 0) or by a Monte Carlo average of ``draws`` errors."""
    from ..analysis.delivered import evaluate
    from ..analysis.flown import _WithBeams

    c = np.asarray(center_m, float).reshape(1, 2)
    if draws:
        pts = c + np.random.default_rng(seed).normal(0.0, sigma_m, (int(draws), 2))
    else:
        pts = c + error_offsets(sigma_m)
    rate, _ = evaluate(_WithBeams(sol, np.asarray(w)[None], np.asarray(R)[None]),
                       np.zeros(len(pts), int), pts)
    return float(rate.mean())


def beam_groups(sol) -> list[np.ndarray]:
    """Runs of consecutive schedule points that hold the same beams (one beam set each)."""
    w = np.asarray(sol.w)
    same = np.array([np.array_equal(w[i], w[i - 1]) for i in range(1, len(w))], dtype=bool)
    starts = np.flatnonzero(np.concatenate([[True], ~same]))
    ends = np.concatenate([starts[1:], [len(w)]])
    return [np.arange(a, b) for a, b in zip(starts, ends)]


def _solve_group(item, sc, sigma_m: float, max_iter: int, rtol: float):
    points, warm = item
    c = points[len(points) // 2]
    pts = (points[:, None, :] + error_offsets(sigma_m)[None]).reshape(-1, 2)
    r = optimize_segment_beams(sc, c, pts, warm=warm, sensing_positions_m=pts,
                               max_iter=max_iter, rtol=rtol)
    return r.w, r.R


def robust_schedule(sol: Solution, sigma_m: float, *, block: int = ROBUST_BLOCK, workers: int | None = None,
                    max_iter: int = 50, rtol: float = 1e-4) -> Solution:
    """``sol`` (a beam schedule) with every beam set replaced by the robust one for a per-axis
    position error of ``sigma_m`` [m] (module docstring); same points, clock and trajectory.
    ``diagnostics["robust_sigma_m"]`` records sigma, ``nominal_avg_weighted_sum_rate`` the
    nominal schedule's rate. ``block`` > 1 merges that many consecutive beam sets into one
    (their points all in its average): fewer solves where the points are closer than the error."""
    t0 = time.perf_counter()
    runs = beam_groups(sol)
    b = max(1, int(block))
    groups = [np.concatenate(runs[i:i + b]) for i in range(0, len(runs), b)]
    q = np.asarray(sol.q, float)
    items = [(q[g], (sol.w[g[0]], sol.Rs[g[0]])) for g in groups]
    parts = pmap(functools.partial(_solve_group, sc=sol.scenario, sigma_m=float(sigma_m),
                                   max_iter=int(max_iter), rtol=float(rtol)),
                 items, workers=workers, description="robust beams")
    w = np.array(sol.w, copy=True)
    R = np.array(sol.Rs, copy=True)
    for g, (wg, Rg) in zip(groups, parts):
        w[g], R[g] = wg, Rg
    diag = dict(sol.diagnostics)
    diag.update(robust_sigma_m=float(sigma_m), robust_block=b,
                nominal_avg_weighted_sum_rate=float(sol.avg_weighted_sum_rate),
                robust_s=time.perf_counter() - t0)
    out = dataclasses.replace(sol, w=w, Rs=R, diagnostics=diag)
    rates, gains, thresholds = out.recompute()
    return dataclasses.replace(out, rates=rates, gains=gains, thresholds=thresholds,
                               solve_s=sol.solve_s + time.perf_counter() - t0)
