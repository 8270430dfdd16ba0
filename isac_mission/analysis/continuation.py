"""Continuation along a sweep: each point also starts from its neighbour's solution.

Why: the planners find local optima, and two neighbouring points can land in different ones,
so a cold-started sweep can dip where the problem cannot (issue 16: mobile ISAC on paper.toml
at M = 14 below M = 12). Two monotonicity facts hold for the exact optima, and continuation
makes them hold for the reported values by construction:

* **M -> M + 2 (more antennas never hurt).** The steering vector of eq. 4 starts
  [1, e^{j phi}, ...], so the first M entries of an (M + 2)-antenna array see exactly what the
  M-antenna array sees. Beams padded with zeros (w -> [w, 0], R_s -> [[R_s, 0], [0, 0]]) give the
  same a^H w, the same rates, beampattern gains and power: feasible at M + 2 with the same
  objective (:func:`pad_beams`; a test recomputes it with the channel model).
* **Gamma -> a smaller Gamma (a looser constraint).** A solution feasible at Gamma is feasible
  at every smaller Gamma with the same rates, so the sweep over Gamma is continued from the
  largest Gamma downward.

For every swept point after the first (in that order), the neighbour's final solution (padded
for M) is the start of a second planner run (hover: the P3 SCA at the neighbour's hover point,
warm-started from its beams; mobile: Algorithm 1 with ``init=`` the neighbour's trajectory and
beams, and for ISAC the comm-only plan of the same M, made feasible, as a competing start); the
row keeps the better of the cold result, the continued result and the start
itself (a valid solution of this point). So the swept ISAC rate is non-decreasing in M and
non-increasing in Gamma.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from ..model.scenario import Scenario

#: Designs continued along a sweep: the optimised ones (the benchmarks are defined by their
#: trajectory: SF flies straight, FHF to the P1 point; sensing-only has no rate).
CONTINUED = {"hover": ("isac", "comm-only"), "mobile": ("isac", "comm-only")}


def pad_beams(w: np.ndarray, R: np.ndarray, antennas: int) -> tuple[np.ndarray, np.ndarray]:
    """Beams (..., K, M0), covariances (..., M0, M0) padded with zeros to ``antennas`` >= M0."""
    w = np.asarray(w, dtype=complex)
    R = np.asarray(R, dtype=complex)
    m0 = w.shape[-1]
    extra = int(antennas) - m0
    if extra < 0:
        raise ValueError(f"cannot pad {m0} antennas down to {antennas}")
    wp = np.concatenate([w, np.zeros(w.shape[:-1] + (extra,), complex)], axis=-1)
    Rp = np.zeros(R.shape[:-2] + (antennas, antennas), complex)
    Rp[..., :m0, :m0] = R
    return wp, Rp


def order(kind: str, values: list) -> list:
    """The continuation order: M ascending; Gamma descending (feasibility is kept)."""
    if kind == "antennas":
        return sorted(values)
    return sorted(values, key=lambda v: -float(v))


def _with_mirror_images(sc: Scenario, start, design: str, gamma: float):
    """A hover start with its mirror images as further optima (symmetric layouts): each image
    is evaluated, its rates recomputed at the mirror point from the optimum's beams with the
    mirrored users swapped (:func:`placement.mirror_images`), and kept when it meets every
    constraint with the same rate (to :data:`placement.OPTIMA_RTOL`)."""
    from ..planning import placement as pl
    from ..solution import HoverOptima, Solution

    axes = pl.mirror_axes(sc)
    if not axes:
        return start
    q = start.q[0].astype(float)
    objective = start.avg_weighted_sum_rate
    pts, objs = [tuple(q.tolist())], [objective]
    for p, warm in pl.mirror_images(sc, q, start.w[0], start.Rs[0], design, axes):
        if warm is None:
            continue
        img = Solution.build(sc, p[None], warm[0][None], warm[1][None], design=design,
                             mode="hover", gamma=gamma)
        if (not img.violations() and abs(img.avg_weighted_sum_rate - objective)
                <= pl.OPTIMA_RTOL * abs(objective)
                and all(np.linalg.norm(p - np.asarray(o)) > 1e-6 for o in pts)):
            pts.append(tuple(p.tolist()))
            objs.append(img.avg_weighted_sum_rate)
    if len(pts) == 1:
        return start
    return dataclasses.replace(start, hover_optima=HoverOptima(points_m=tuple(pts),
                                                               objectives=tuple(objs)))


def continued_solution(sc: Scenario, prev: dict, mode: str, design: str, method: str,
                       workers: int = 1, extra_starts: dict | None = None):
    """Plan ``design`` at the point scenario ``sc`` starting from the neighbour's solution
    ``prev`` ({"q", "w", "Rs"} arrays of a solution of the neighbouring point). Mobile:
    ``extra_starts`` {name: (N, 2) trajectory} compete with it as starts (the comm-only plan of
    the same M: at small Gamma ISAC should end where comm-only does).

    Returns (start Solution, continued Solution or None). The start is the neighbour's
    solution made a solution of ``sc`` (beams padded to sc.M), rates recomputed.
    """
    from ..errors import InfeasibleProblem, SolverFailed
    from ..solution import Solution

    q = np.asarray(prev["q"], dtype=float)
    w, R = pad_beams(prev["w"], prev["Rs"], sc.M)
    gamma = 0.0 if design == "comm-only" else sc.gamma
    start = Solution.build(sc, q, w, R, design=design, mode=mode, gamma=gamma,
                           diagnostics={"start": "neighbour"})
    if start.violations():
        return None, None
    if mode == "hover":
        start = _with_mirror_images(sc, start, design, gamma)
    try:
        if mode == "hover":
            from ..planning import placement as pl
            from ..solution import HoverOptima
            ev = pl.evaluate_location(sc, q[0], design, method, warm=(w[0], R[0]))
            if ev.beams is None:
                return start, None
            ev, _, step = pl._polish(ev, sc, design, method, sc.search_step_m / 2)
            optima = [ev]
            axes = pl.mirror_axes(sc)
            if axes:       # the mirror images too, as P1 reports them
                mirrors = [pl._evaluate_mirror(c, sc, design, method)
                           for c in pl.mirror_candidates(sc, [ev], axes)]
                optima = pl.with_mirror_optima(optima, mirrors, sc, design, method, axes)
            ev = optima[0]
            r = ev.beams
            sol = Solution.build(sc, ev.q[None], r.w[None], r.R[None], design=design,
                                 mode="hover", gamma=r.gamma, iterations=r.iterations,
                                 history=r.history, solve_s=r.solve_s,
                                 hover_optima=HoverOptima(
                                     points_m=tuple(tuple(o.q.tolist()) for o in optima),
                                     objectives=tuple(o.objective for o in optima)),
                                 diagnostics={"method": method, "start": "neighbour",
                                              "polish_final_step_m": step})
        else:
            from ..planning.trajectory import plan_mobile
            sol = plan_mobile(sc, design, method=method, workers=workers, init=start,
                              extra_starts=extra_starts)
    except (InfeasibleProblem, SolverFailed, ValueError, AssertionError):
        return start, None
    return start, sol


def better(a: float, b: float) -> bool:
    """a beats b by more than round-off (relative 1e-9)."""
    if not math.isfinite(b):
        return math.isfinite(a)
    return a > b + 1e-9 * max(1.0, abs(b))


def summarise(rows: list[dict[str, Any]], kind: str, design: str) -> list[float]:
    """The design's rates in continuation order (for monotonicity checks)."""
    mine = [r for r in rows if r["design"] == design and r["feasible"]]
    mine.sort(key=lambda r: r["value"] if kind == "antennas" else -float(r["value"]))
    return [float(r["avg_weighted_sum_rate"]) for r in mine]
