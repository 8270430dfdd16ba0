"""Local-optimum rate of the per-location SCA against the number of cold starts (issue 16).

Random feasible locations of missions/paper.toml (seed 0). At each, every start of
:func:`isac_mission.beams.location.initial_points` (in its order: all users served, the
strongest 1 / 2 / K/2 / K-1 users served, the full-power sensing covariance carved into beams;
the first ``--starts`` of them) is run as :func:`isac_mission.beams.sca.optimize_beams` runs it
with ``starts=n``: the SCA to START_RTOL (ranking), then continued from there to the full
tolerance SCA_RTOL. With n starts the method continues the best-ranked of the first n, so its
value and cost are read off the same runs: value = full-tolerance value of the best-ranked
start among the first n; cost = the n ranking runs + that start's continuation (n = 1 is the
first start ranked and continued: the SCA's iterates are those of one run to SCA_RTOL, at the
price of one more method set-up). The reference is
the best full-tolerance value over all starts run; a location counts as a local optimum for n
when its value is more than 1e-3 (relative) below the reference.

The reference job (``benchmarks/baseline_sca.py`` at its default location) is timed in the same
run, before and after, so the times can be read as ratios under the same load.

The cost side: ``--plan-timing 1,2,3`` times the paper.toml mobile ISAC plan from scratch (P1
hover search, Gamma_max map, Algorithm 1; 2 workers) with ``beams.sca.DEFAULT_STARTS`` set to
each value (one fresh process per value; the pool workers are forked from it), between two
reference jobs, recording wall, CPU (process + workers) and load.

    nice -n 10 .venv/bin/python benchmarks/bench_multistart.py [--locations 50] [--starts 3] [--workers 2]
    .venv/bin/python benchmarks/bench_multistart.py --report     # the table of a partial run
    nice -n 10 .venv/bin/python benchmarks/bench_multistart.py --plan-timing 1,2,3
"""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

import isac_mission as im
from isac_mission.beams import min_sensing_power
from isac_mission.beams import sca
from isac_mission.beams.location import _repair, initial_points, location_data

ROOT = Path(__file__).resolve().parents[1]
PARTIAL = ROOT / "benchmarks/results/bench_multistart.partial.json"
RESULT = ROOT / "benchmarks/results/bench_multistart.json"
LOCAL_RTOL = 1e-3


def _run(m, f0, rtol, q):
    t0 = time.perf_counter()
    try:
        w, R, v, *_ = sca._sca(m, *f0, rtol, sca.SCA_MAX_ITER, np.asarray(q))
    except im.SolverFailed:
        return None, -np.inf, time.perf_counter() - t0
    return (w, R), float(v), time.perf_counter() - t0


def run_location(args):
    q, starts = args
    sc = im.load_scenario(ROOT / "missions/paper.toml")
    sens = min_sensing_power(sc, q)
    if sens.gamma_max < sc.gamma:
        return None
    ld = location_data(sc, q, sc.gamma)
    R_min = sc.gamma * sens.R_unit / sc.max_power_w
    R_full = sens.full_power()
    rec = {"q": list(map(float, q)), "rank_values": [], "rank_s": [], "full_values": [],
           "continue_s": []}
    for i, (w0, R0) in enumerate(initial_points(ld, R_min, R_full, starts)):
        f0 = _repair(ld, w0, R0, R_full)
        if f0 is None:
            rec["rank_values"].append(-np.inf)
            rec["rank_s"].append(0.0)
            rec["full_values"].append(-np.inf)
            rec["continue_s"].append(0.0)
            continue
        x, v, s = _run(sca._method("fast", sc, ld, R_full, True), f0,
                       max(sca.SCA_RTOL, sca.START_RTOL), q)
        rec["rank_values"].append(v)
        rec["rank_s"].append(s)
        if x is None:
            rec["full_values"].append(-np.inf)
            rec["continue_s"].append(0.0)
            continue
        _, vf, sf = _run(sca._method("fast", sc, ld, R_full, True), x, sca.SCA_RTOL, q)
        rec["full_values"].append(vf)
        rec["continue_s"].append(sf)
    return rec


def reference_job() -> float:
    """Wall time of benchmarks/baseline_sca.py's solve at its default location (same load)."""
    import subprocess
    import sys
    t0 = time.perf_counter()
    subprocess.run([sys.executable, str(ROOT / "benchmarks/baseline_sca.py")], check=True,
                   capture_output=True)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--locations", type=int, default=50)
    ap.add_argument("--starts", type=int, default=6)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    sc = im.load_scenario(ROOT / "missions/paper.toml")
    rng = np.random.default_rng(0)
    qs = np.column_stack([rng.uniform(*sc.search_x_m, 6 * args.locations),
                          rng.uniform(*sc.search_y_m, 6 * args.locations)])
    # screen feasibility first (one SDP each), so the workers only solve feasible locations
    qs = [q for q in qs if min_sensing_power(sc, q).gamma_max >= sc.gamma][:args.locations]
    meta = {"starts": args.starts, "load_before": os.getloadavg(),
            "reference_s_before": reference_job(), "locations": []}
    with ProcessPoolExecutor(args.workers) as pool:
        for r in pool.map(run_location, [(q, args.starts) for q in qs]):
            if r is not None:
                meta["locations"].append(r)
                PARTIAL.write_text(json.dumps(meta) + "\n")
    meta["reference_s_after"] = reference_job()
    meta["load_after"] = os.getloadavg()
    PARTIAL.write_text(json.dumps(meta) + "\n")
    report(meta)


def table(meta: dict) -> list[dict]:
    locs = meta["locations"]
    S = min(len(r["full_values"]) for r in locs)
    full = np.array([r["full_values"][:S] for r in locs])
    rank = np.array([r["rank_values"][:S] for r in locs])
    rank_s = np.array([r["rank_s"][:S] for r in locs])
    cont_s = np.array([r["continue_s"][:S] for r in locs])
    ref = full.max(axis=1)
    one_s = rank_s[:, 0] + cont_s[:, 0]
    idx = np.arange(len(locs))
    rows = []
    for n in range(1, S + 1):
        pick = rank[:, :n].argmax(axis=1)
        val = full[idx, pick]
        cost = rank_s[:, :n].sum(axis=1) + cont_s[idx, pick]
        loss = (ref - val) / ref
        rows.append({"starts": n, "locations": len(locs),
                     "local_optima": int(np.sum(loss > LOCAL_RTOL)),
                     "worst_loss": float(loss.max()), "mean_loss": float(loss.mean()),
                     "mean_s": float(cost.mean()), "median_s": float(np.median(cost)),
                     "cost_vs_one_start": float(cost.sum() / one_s.sum())})
    return rows


def report(meta: dict) -> None:
    rows = table(meta)
    ref_s = [meta.get("reference_s_before"), meta.get("reference_s_after")]
    ref_txt = ", ".join(f"{s:.1f}" for s in ref_s if s is not None)
    lines = [f"reference job (baseline_sca.py) [s]: {ref_txt}; load before "
             f"{meta.get('load_before')}, after {meta.get('load_after')}",
             "| starts | local optima (of %d) | worst loss | mean loss | mean time per location "
             "[s] | / one start | / reference job |" % rows[0]["locations"],
             "|---|---|---|---|---|---|---|"]
    ref0 = meta.get("reference_s_before")
    for r in rows:
        lines.append(f"| {r['starts']} | {r['local_optima']} | {100 * r['worst_loss']:.2f} % | "
                     f"{100 * r['mean_loss']:.3f} % | {r['mean_s']:.2f} | "
                     f"{r['cost_vs_one_start']:.2f} | "
                     + (f"{r['mean_s'] / ref0:.3f}" if ref0 else "-") + " |")
    full = np.array([r["full_values"][:len(rows)] for r in meta["locations"]])
    lines.append("best start index counts: "
                 + str(np.bincount(full.argmax(axis=1), minlength=len(rows)).tolist()))
    RESULT.write_text(json.dumps({**meta, "table": rows}, indent=1) + "\n")
    print("\n".join(lines))


_PLAN = """
import json, os, sys, time
sys.path.insert(0, {bench!r})
os.environ["ISAC_NO_PROGRESS"] = "1"
from common import cpu_s
import isac_mission as im
from isac_mission.beams import sca
sca.DEFAULT_STARTS = {starts}
sc = im.load_scenario({scenario!r})
load0 = os.getloadavg()
t0, c0 = time.perf_counter(), cpu_s()
sol = im.plan_mobile(sc, "isac", workers={workers})
t = sol.extra["timing"]
print(json.dumps({{"starts": {starts}, "wall_s": time.perf_counter() - t0, "cpu_s": cpu_s() - c0,
                  "load_before": load0, "load_after": os.getloadavg(),
                  "objective": sol.avg_weighted_sum_rate, "hover_s": t["hover_s"],
                  "init": sol.extra["init"].get("candidates"), "stopped": sol.extra["stopped"],
                  "outer_iterations": sol.iterations, "violations": len(sol.violations())}}))
"""


def plan_timing(values: list[int], workers: int) -> None:
    import subprocess
    import sys
    out = {"reference_s_before": reference_job(), "load_start": os.getloadavg(), "plans": []}
    for n in values:
        code = _PLAN.format(bench=str(ROOT / "benchmarks"), starts=n, workers=workers,
                            scenario=str(ROOT / "missions/paper.toml"))
        r = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                           text=True)
        out["plans"].append(json.loads(r.stdout.strip().splitlines()[-1]))
        print(out["plans"][-1], flush=True)
    out["reference_s_after"] = reference_job()
    out["load_end"] = os.getloadavg()
    ref = 0.5 * (out["reference_s_before"] + out["reference_s_after"])
    print(f"reference job [s]: {out['reference_s_before']:.1f} / {out['reference_s_after']:.1f}")
    print("| DEFAULT_STARTS | wall [s] | / reference job | CPU [s] | P1 hover [s] | objective "
          "[bps/Hz] | load before / after |")
    print("|---|---|---|---|---|---|---|")
    for p in out["plans"]:
        print(f"| {p['starts']} | {p['wall_s']:.1f} | {p['wall_s'] / ref:.3f} | {p['cpu_s']:.1f} "
              f"| {p['hover_s']:.1f} | {p['objective']:.4f} | {p['load_before'][0]:.1f} / "
              f"{p['load_after'][0]:.1f} |")
    (ROOT / "benchmarks/results/bench_multistart_plan.json").write_text(
        json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    import sys
    if sys.argv[1:2] == ["--plan-timing"]:
        plan_timing([int(v) for v in sys.argv[2].split(",")], 2)
    elif sys.argv[1:2] == ["--report"]:     # the table from a partial run
        report(json.loads(PARTIAL.read_text()))
    else:
        main()
