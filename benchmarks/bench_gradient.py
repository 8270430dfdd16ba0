"""Predicted vs actual gain per accepted step of Algorithm 1 (re-optimised acceptance) on
paper.toml, with the fixed-beam gradient (envelope theorem without constraints) and with the
sensing multipliers' term added (issue 16). Writes benchmarks/results/bench_gradient.json and
prints a Markdown table.

    .venv/bin/python benchmarks/bench_gradient.py [--scenario missions/paper.toml] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import isac_mission as im
from isac_mission.planning.trajectory import gradients, plan_mobile

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default=str(ROOT / "missions/paper.toml"))
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    sc = im.load_scenario(args.scenario)
    hover = im.plan_hover(sc, "isac", workers=args.workers)      # shared by both runs
    out = {}
    for label, flag in (("fixed-beam gradient", False), ("with multipliers", True)):
        gradients.MULTIPLIER_GRADIENT = flag
        t0 = time.perf_counter()
        sol = plan_mobile(sc, "isac", workers=args.workers, init=hover)
        wall = time.perf_counter() - t0
        steps = [{"iteration": i + 1, "predicted": e.get("predicted_gain"),
                  "actual": e.get("actual_gain")}
                 for i, e in enumerate(sol.extra["outer_log"]) if e.get("actual_gain", 0) > 0]
        out[label] = {"rate": sol.avg_weighted_sum_rate, "iterations": sol.iterations,
                      "stopped": sol.extra["stopped"], "stationarity": sol.extra["stationarity"],
                      "wall_s": wall, "steps": steps}
    res = ROOT / "benchmarks/results/bench_gradient.json"
    res.write_text(json.dumps(out, indent=1) + "\n")
    for label, r in out.items():
        print(f"\n{label}: rate {r['rate']:.4f} bps/Hz, {r['iterations']} outer iterations, "
              f"stopped: {r['stopped']}, {r['wall_s']:.0f} s")
        print("| accepted step (iteration) | predicted gain | actual gain | actual / predicted |")
        print("|---|---|---|---|")
        for s in r["steps"]:
            ratio = s["actual"] / s["predicted"] if s["predicted"] else float("nan")
            print(f"| {s['iteration']} | {s['predicted']:.5f} | {s['actual']:.5f} | {ratio:.2f} |")


if __name__ == "__main__":
    main()
