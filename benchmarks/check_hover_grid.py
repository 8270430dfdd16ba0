"""Issue 16's hover goal on sweep points: the reported hover rate is within 0.05 % of the best
point of a 1 m grid around the reported point.

For each hover point file given (``<sweep out>/points/<kind>=<value>_hover_<design>.json``; or a
mobile fly-hover-fly point, whose hover point is the ISAC P1 optimum: its P1 rate is then the
one evaluated at the reported point),
the P3 optimum (:func:`isac_mission.planning.placement.evaluate_location`, the point's design
and method) is evaluated at every point of a ``--step`` (1 m) grid of half-width ``--half``
(2 m) around the reported hover point, twice per grid point: cold (the planner's own start) and
warm-started from the reported beams (the point file's ``.npz``), keeping the better. The
point's own scenario is rebuilt from the file. Prints one line per point: the reported rate,
the best grid rate and where, and the relative excess of the grid's best over the reported rate
(goal: <= 0.05 %). A fly-hover-fly point's grid is restricted to the region a trajectory can
reach (``feasibility.reachable_mask``), where the mobile planner's P1 searches: there the
P1 optimum can lie on the region's edge, with better points just outside.

    .venv/bin/python benchmarks/check_hover_grid.py out/bench-sweeps/paper-gamma-hover/points/gamma=-43_hover_isac.json ...
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import isac_mission as im  # noqa: E402
from isac_mission.analysis import sweep as sw  # noqa: E402
from isac_mission.planning import placement  # noqa: E402
from isac_mission.planning.feasibility import reachable_mask  # noqa: E402

GOAL_RTOL = 5e-4


class _Skip(Exception):
    """A point file that has no hover point to check (an infeasible row)."""


def check_point(path: Path, half_m: float, step_m: float) -> dict:
    data = sw.read_point(path)
    if data is None:
        raise SystemExit(f"{path}: not a sweep point file")
    row = data["row"]
    fhf = row["mode"] == "mobile" and row["design"] == "fly-hover-fly"
    if not row["feasible"] or not (row["mode"] == "hover" or fhf):
        raise _Skip(f"{path}: not a feasible hover or fly-hover-fly point, skipped")
    sc = im.parse_scenario(data["scenario"])
    design = "isac" if fhf else row["design"]      # FHF hovers at the ISAC P1 optimum
    method = row["method"]
    q0 = np.array([row["x_m"], row["y_m"]], dtype=float)
    arrays = sw._read_npz(path.with_suffix(".npz"))
    warm = None
    if arrays is not None:
        n = int(np.argmin(np.linalg.norm(arrays["q"] - q0, axis=1))) if fhf else 0
        warm = (arrays["w"][n], arrays["Rs"][n])
    rate = None if fhf else float(row["avg_weighted_sum_rate"])
    # FHF's hover point is P1 over the region a trajectory can reach (the mobile planner's
    # search): grid points outside it are no candidates
    within = functools.partial(reachable_mask, sc) if fhf else None
    out = grid_check(sc, design, method, q0, rate, warm, half_m, step_m, within)
    out["point"] = path.stem
    return out


def grid_check(sc, design: str, method: str, q0: np.ndarray, rate: float | None, warm,
               half_m: float, step_m: float, within=None) -> dict:
    """Best of the ``step_m`` grid of half-width ``half_m`` about q0 (cold and from ``warm``)
    against ``rate`` (None: the better of cold and warm at q0); grid points where ``within``
    is False are left out."""
    offsets = np.arange(-half_m, half_m + 1e-9, step_m)
    best, best_q, n = -np.inf, None, 0
    for dx in offsets:
        for dy in offsets:
            q = q0 + [dx, dy]
            if within is not None and not within(q[None, :])[0]:
                continue
            n += 1
            rates = [placement.evaluate_location(sc, q, design, method).objective]
            if warm is not None:
                rates.append(placement.evaluate_location(sc, q, design, method,
                                                         warm=warm).objective)
            r = max(rates)
            if r > best:
                best, best_q = r, q
    if rate is None:     # the row's rate is the trajectory's; the P1 rate is the one at q0
        rate = max(placement.evaluate_location(sc, q0, design, method).objective,
                   placement.evaluate_location(sc, q0, design, method, warm=warm).objective
                   if warm is not None else -np.inf)
    excess = (best - rate) / rate
    return {"x_m": q0[0], "y_m": q0[1], "rate": rate, "grid_best": best,
            "grid_best_at_m": best_q.tolist(), "excess": excess, "met": excess <= GOAL_RTOL,
            "grid_points": n}


def plan_and_check(scenario: Path, antennas: int | None, gamma_db: float | None, reachable: bool,
                   half_m: float, step_m: float, workers: int) -> dict:
    """P1 planned here (as the hover sweep plans it, or with ``reachable`` as the mobile planner
    does for its fly-hover-fly start) and its reported point checked."""
    import time
    sc = im.load_scenario(scenario)
    if antennas is not None:
        sc = sc.replace(antennas=antennas)
    if gamma_db is not None:
        sc = sc.replace(gamma_db=gamma_db)
    t0 = time.perf_counter()
    sol = placement.plan_hover(sc, "isac", workers=workers,
                               within=functools.partial(reachable_mask, sc) if reachable else None)
    p1_s = time.perf_counter() - t0
    out = grid_check(sc, "isac", sol.extra.get("method", "fast"), sol.q[0],
                     sol.avg_weighted_sum_rate, (sol.w[0], sol.Rs[0]), half_m, step_m,
                     functools.partial(reachable_mask, sc) if reachable else None)
    out.update(point=f"{scenario.stem} M={sc.M} Gamma={gamma_db} dB"
               f"{' reachable' if reachable else ''}", p1_s=p1_s,
               polish_evaluations=sol.extra.get("polish_evaluations"),
               polish_final_step_m=sol.extra.get("polish_final_step_m"),
               optima=[list(p) for p in sol.hover_optima.points_m])
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("points", nargs="*", type=Path)
    ap.add_argument("--plan", type=Path, default=None, metavar="SCENARIO",
                    help="plan P1 of this scenario here (no point files) and check it")
    ap.add_argument("--antennas", default=None, help="with --plan: comma-separated M values")
    ap.add_argument("--gamma-db", default=None, help="with --plan: comma-separated Gammas [dB]")
    ap.add_argument("--reachable", action="store_true",
                    help="with --plan: P1 over the reachable region (the mobile FHF start)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--half", type=float, default=2.0, help="grid half-width [m]")
    ap.add_argument("--step", type=float, default=1.0, help="grid step [m]")
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = ap.parse_args(argv)
    out = []
    jobs = [functools.partial(check_point, p, args.half, args.step) for p in args.points]
    if args.plan is not None:
        ms = [int(v) for v in args.antennas.split(",")] if args.antennas else [None]
        gs = [float(v) for v in args.gamma_db.split(",")] if args.gamma_db else [None]
        jobs += [functools.partial(plan_and_check, args.plan, m, g, args.reachable, args.half,
                                   args.step, args.workers) for m in ms for g in gs]
    for job in jobs:
        try:
            r = job()
        except _Skip as exc:
            print(exc, flush=True)
            continue
        out.append(r)
        print(f"{r['point']}: reported ({r['x_m']:.3f}, {r['y_m']:.3f}) {r['rate']:.6f}; best of "
              f"{r['grid_points']} grid points {r['grid_best']:.6f} at "
              f"({r['grid_best_at_m'][0]:.3f}, {r['grid_best_at_m'][1]:.3f}); excess "
              f"{100 * r['excess']:+.4f} % ({'met' if r['met'] else 'NOT met'}: <= 0.05 %)",
              flush=True)
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
