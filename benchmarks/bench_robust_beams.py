"""Robust vs nominal beams under a position error (issue 18, item 3): Monte Carlo at points of a plan.

At P points of a plan's beam schedule (evenly spread), beams are computed four ways:
``schedule`` (the plan's own, optimised at the planned point), ``nominal`` (online P3 at the
point, :func:`beams.online.solve_online` with no robust rows) and ``robust r`` (sensing rows on a
circle of radius r around it, r from ``--radii``). Each is evaluated (eqs 7-10) at the point plus
a Gaussian horizontal error of ``--sigma`` m per axis (``--draws`` draws, seeded): the mean
weighted sum rate relative to the nominal beams' rate at the point, the probability that some
sensing point is short (margin < 0 dB) and the 5th-percentile / worst margin. Writes
``benchmarks/results/bench_robust_beams.json``.

    python benchmarks/bench_robust_beams.py out/bench/paper_px4_dyn [--points 12] [--sigma 0.5]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    from benchmarks.common import load, provenance
    from isac_mission.analysis import delivered as dl
    from isac_mission.analysis.flown import _WithBeams
    from isac_mission.beams.online import OnlineJob, sensing_set, solve_online
    from isac_mission.solution import Solution
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("plan", type=Path)
    ap.add_argument("--points", type=int, default=12)
    ap.add_argument("--sigma", type=float, default=0.5, help="per-axis position error [m]")
    ap.add_argument("--radii", default="0.7,1.0")
    ap.add_argument("--draws", type=int, default=400)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks/results/bench_robust_beams.json")
    args = ap.parse_args()
    sol = Solution.load(args.plan)
    sc = sol.scenario
    rng = np.random.default_rng(args.seed)
    idx = np.unique(np.linspace(0, sol.N - 1, args.points).round().astype(int))
    radii = [float(r) for r in args.radii.split(",")]
    kinds = ["schedule", "nominal"] + [f"robust {r:g}" for r in radii]
    acc = {k: {"rate_rel": [], "short": [], "margins": [], "solve_s": []} for k in kinds}
    for i in idx:
        c = np.asarray(sol.q[i], float)
        warm = (sol.w[i], sol.Rs[i])
        beams = {"schedule": (sol.w[i], sol.Rs[i], 0.0)}
        nom = solve_online(sc, OnlineJob(c, c[None], warm))
        beams["nominal"] = (nom.w, nom.R, nom.solve_s)
        for r in radii:
            rb = solve_online(sc, OnlineJob(c, sensing_set(c, c[None], r), warm))
            beams[f"robust {r:g}"] = (rb.w, rb.R, rb.solve_s)
        ref_rate, _ = dl.evaluate(_WithBeams(sol, nom.w[None], nom.R[None]), np.zeros(1, int), c[None])
        err = rng.normal(0.0, args.sigma, (args.draws, 2))
        for k, (w, R, s) in beams.items():
            rate, margin = dl.evaluate(_WithBeams(sol, w[None], R[None]), np.zeros(args.draws, int), c + err)
            acc[k]["rate_rel"].append(float(rate.mean() / ref_rate[0]))
            acc[k]["short"].append(float(np.mean(margin < 0.0)))
            acc[k]["margins"].extend(margin.tolist())
            acc[k]["solve_s"].append(s)
    out = {"plan": str(args.plan), "points": idx.tolist(), "sigma_m": args.sigma, "draws": args.draws,
           "load": load(), "provenance": provenance(), "rows": {}}
    print(f"{args.plan}: {idx.size} points, {args.draws} draws of a {args.sigma:g} m per-axis error")
    print(f"{'beams':12s} {'mean rate / nominal at point':>30s} {'P(margin < 0)':>14s} "
          f"{'5th pct margin':>15s} {'worst':>8s} {'solve':>8s}")
    for k in kinds:
        m = np.asarray(acc[k]["margins"])
        row = {"rate_rel_mean": float(np.mean(acc[k]["rate_rel"])), "p_short": float(np.mean(acc[k]["short"])),
               "margin_p5_db": float(np.percentile(m, 5)), "margin_worst_db": float(m.min()),
               "solve_s_median": float(np.median(acc[k]["solve_s"]))}
        out["rows"][k] = row
        print(f"{k:12s} {100 * row['rate_rel_mean']:29.2f}% {100 * row['p_short']:13.1f}% "
              f"{row['margin_p5_db']:+14.2f}  {row['margin_worst_db']:+7.2f} {row['solve_s_median']:7.2f}s")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    t0 = time.perf_counter()
    main()
    print(f"({time.perf_counter() - t0:.0f} s)")
