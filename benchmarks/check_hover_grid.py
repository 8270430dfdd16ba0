"""Issue 16's hover goal on sweep points: the reported hover rate is within 0.05 % of the best
point of a 1 m grid around the reported point.

For each hover point file given (``<sweep out>/points/<kind>=<value>_hover_<design>.json``),
the P3 optimum (:func:`isac_mission.planning.placement.evaluate_location`, the point's design
and method) is evaluated at every point of a ``--step`` (1 m) grid of half-width ``--half``
(2 m) around the reported hover point, twice per grid point: cold (the planner's own start) and
warm-started from the reported beams (the point file's ``.npz``), keeping the better. The
point's own scenario is rebuilt from the file. Prints one line per point: the reported rate,
the best grid rate and where, and the relative excess of the grid's best over the reported rate
(goal: <= 0.05 %).

    .venv/bin/python benchmarks/check_hover_grid.py out/bench-sweeps/paper-gamma-hover/points/gamma=-43_hover_isac.json ...
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import isac_mission as im  # noqa: E402
from isac_mission.analysis import sweep as sw  # noqa: E402
from isac_mission.planning import placement  # noqa: E402

GOAL_RTOL = 5e-4


def check_point(path: Path, half_m: float, step_m: float) -> dict:
    data = sw.read_point(path)
    if data is None:
        raise SystemExit(f"{path}: not a sweep point file")
    row = data["row"]
    if row["mode"] != "hover" or not row["feasible"]:
        raise SystemExit(f"{path}: not a feasible hover point")
    sc = im.parse_scenario(data["scenario"])
    design = row["design"]
    method = row["method"]
    q0 = np.array([row["x_m"], row["y_m"]], dtype=float)
    arrays = sw._read_npz(path.with_suffix(".npz"))
    warm = (arrays["w"][0], arrays["Rs"][0]) if arrays is not None else None
    offsets = np.arange(-half_m, half_m + 1e-9, step_m)
    best, best_q = -np.inf, None
    for dx in offsets:
        for dy in offsets:
            q = q0 + [dx, dy]
            rates = [placement.evaluate_location(sc, q, design, method).objective]
            if warm is not None:
                rates.append(placement.evaluate_location(sc, q, design, method,
                                                         warm=warm).objective)
            r = max(rates)
            if r > best:
                best, best_q = r, q
    rate = float(row["avg_weighted_sum_rate"])
    excess = (best - rate) / rate
    return {"point": path.stem, "x_m": q0[0], "y_m": q0[1], "rate": rate, "grid_best": best,
            "grid_best_at_m": best_q.tolist(), "excess": excess, "met": excess <= GOAL_RTOL,
            "grid_points": len(offsets) ** 2}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("points", nargs="+", type=Path)
    ap.add_argument("--half", type=float, default=2.0, help="grid half-width [m]")
    ap.add_argument("--step", type=float, default=1.0, help="grid step [m]")
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = ap.parse_args(argv)
    out = []
    for p in args.points:
        r = check_point(p, args.half, args.step)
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
