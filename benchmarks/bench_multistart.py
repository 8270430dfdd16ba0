"""Local-optimum rate of the per-location SCA against the number of cold starts (issue 16).

50 random feasible locations of missions/paper.toml (seed 0). At each, the SCA runs from every
start of :func:`isac_mission.beams.location.initial_points` (6: all users served, the strongest
1 / 2 / K/2 / K-1 users served, the full-power sensing covariance carved into beams) to the full
tolerance. The reference is the best of these. With n starts the method keeps the best of the
first n (it ranks them at START_RTOL; the SCA is deterministic, so the full-tolerance run from
the best-ranked start is the continuation of the ranked one). A location counts as a local
optimum for n when that value is more than 1e-3 (relative) below the reference.

    .venv/bin/python benchmarks/bench_multistart.py [--locations 50] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

import isac_mission as im
from isac_mission.beams import min_sensing_power
from isac_mission.beams import sca
from isac_mission.beams.location import _repair, initial_points, location_data

ROOT = Path(__file__).resolve().parents[1]
STARTS = 6


def run_location(q):
    sc = im.load_scenario(ROOT / "missions/paper.toml")
    sens = min_sensing_power(sc, q)
    if sens.gamma_max < sc.gamma:
        return None
    ld = location_data(sc, q, sc.gamma)
    R_min = sc.gamma * sens.R_unit / sc.max_power_w
    R_full = sens.full_power()
    vals, secs = [], []
    for w0, R0 in initial_points(ld, R_min, R_full, STARTS):
        t0 = time.perf_counter()
        f0 = _repair(ld, w0, R0, R_full)
        m = sca._method("fast", sc, ld, R_full, True)
        try:
            _, _, v, *_ = sca._sca(m, *f0, sca.SCA_RTOL, sca.SCA_MAX_ITER, np.asarray(q))
        except im.SolverFailed:
            v = -np.inf
        vals.append(float(v))
        secs.append(time.perf_counter() - t0)
    return {"q": list(map(float, q)), "values": vals, "seconds": secs}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--locations", type=int, default=50)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    sc = im.load_scenario(ROOT / "missions/paper.toml")
    rng = np.random.default_rng(0)
    out = []
    qs = np.column_stack([rng.uniform(*sc.search_x_m, 6 * args.locations),
                          rng.uniform(*sc.search_y_m, 6 * args.locations)])
    # screen feasibility first (one SDP each), so the workers only solve feasible locations
    qs = [q for q in qs if min_sensing_power(sc, q).gamma_max >= sc.gamma][:args.locations]
    partial = ROOT / "benchmarks/results/bench_multistart.partial.json"
    with ProcessPoolExecutor(args.workers) as pool:
        for r in pool.map(run_location, qs):
            if r is not None:
                out.append(r)
                partial.write_text(json.dumps(out) + "\n")
    report(out)


def report(out: list) -> None:
    V = np.array([r["values"] for r in out])
    ref = V.max(axis=1)
    lines = ["| starts | local optima (of %d) | worst loss | mean SCA time per location [s] |"
             % len(out), "|---|---|---|---|"]
    T = np.array([r["seconds"] for r in out])
    table = []
    for n in range(1, STARTS + 1):
        best = V[:, :n].max(axis=1)
        loss = (ref - best) / ref
        local = int(np.sum(loss > 1e-3))
        table.append({"starts": n, "local_optima": local, "worst_loss": float(loss.max()),
                      "mean_s": float(T[:, :n].sum(axis=1).mean())})
        lines.append(f"| {n} | {local} | {100 * loss.max():.2f} % | {T[:, :n].sum(axis=1).mean():.2f} |")
    res = ROOT / "benchmarks/results/bench_multistart.json"
    res.write_text(json.dumps({"locations": out, "table": table}, indent=1) + "\n")
    print("\n".join(lines))
    wins = np.bincount(V.argmax(axis=1), minlength=STARTS)
    print("best start index counts:", wins.tolist())


if __name__ == "__main__":
    import sys
    if sys.argv[1:2] == ["--report"]:     # the table from a partial run
        report(json.loads((ROOT / "benchmarks/results/bench_multistart.partial.json").read_text()))
    else:
        main()
