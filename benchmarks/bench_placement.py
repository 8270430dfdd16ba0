"""P1 (quasi-stationary UAV): wall time and optima of ``plan_hover``.

Runs, each ``--repeat`` times (median wall time reported, load average recorded):

* quick.toml and paper.toml (search area and step of the scenario files = docs/design.md) with
  ``method="fast"`` on ``--workers`` processes (2 = the machine);
* quick.toml with ``method="sdr"`` (the paper's SCA + SDR per location) and with
  ``exhaustive=True`` (every point of the step grid), to compare the objective;
* quick.toml with one worker, to show the parallel speed-up.

    .venv/bin/python benchmarks/bench_placement.py            # ~10 min at low load
    .venv/bin/python benchmarks/bench_placement.py --quick    # quick.toml only, one run each
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
os.environ.setdefault("ISAC_NO_PROGRESS", "1")

from common import cpu_s, load, provenance  # noqa: E402
from isac_mission import load_scenario, plan_hover  # noqa: E402


def case(label: str, sc, repeat: int, **kw) -> dict:
    times, cpus, sol, loads = [], [], None, []
    for _ in range(repeat):
        loads.append(load())
        c0 = cpu_s()
        t0 = time.perf_counter()
        sol = plan_hover(sc, "isac", **kw)
        times.append(time.perf_counter() - t0)
        cpus.append(cpu_s() - c0)
    x = sol.extra
    res = {"label": label, "scenario": sc.name, "kw": {k: v for k, v in kw.items()},
           "times_s": times, "median_s": statistics.median(times), "loads": loads,
           "cpu_s": cpus, "median_cpu_s": statistics.median(cpus),
           "load_after": load(), "objective": float(sol.avg_weighted_sum_rate),
           "q": sol.q[0].tolist(), "optima_m": x["optima_m"],
           "optima_objective": x["optima_objective"], "evaluated": x["locations_evaluated"],
           "coarse_step_m": x["coarse_step_m"], "iterations": sol.iterations,
           "grid": f"x {sc.search_x_m.tolist()} y {sc.search_y_m.tolist()} step {sc.search_step_m}"}
    print(f"{label}: median {res['median_s']:.1f} s of {[round(t, 1) for t in times]} "
          f"(CPU {res['median_cpu_s']:.1f} s) "
          f"(load {loads[0]} .. {res['load_after']}), objective {res['objective']:.4f}, "
          f"{res['evaluated']} locations, optima {optima_text(res)}", flush=True)
    return res


def optima_text(r: dict) -> str:
    return ", ".join(f"({p[0]:.0f}, {p[1]:.0f}) {v:.6f}"
                     for p, v in zip(r["optima_m"], r["optima_objective"]))


def table(results: list[dict]) -> str:
    out = ["| run | wall time [s] (median) | runs [s] | CPU [s] (median, all processes) | "
           "load at start (1/5/15) | locations evaluated | objective [bps/Hz] | "
           "optima (x, y) [m]: objective |",
           "| --- | ---: | --- | ---: | --- | ---: | ---: | --- |"]
    for r in results:
        out.append(f"| {r['label']} | {r['median_s']:.1f} | "
                   f"{', '.join(f'{t:.1f}' for t in r['times_s'])} | {r['median_cpu_s']:.1f} | "
                   f"{r['loads'][0]} | "
                   f"{r['evaluated']} | {r['objective']:.6f} | {optima_text(r)} |")
    return "\n".join(out)


def mirror_check(r: dict, centre_x: float = 500.0) -> str:
    opt = np.array(r["optima_m"])
    if len(opt) < 2:
        return f"{r['label']}: only one optimum reported ({optima_text(r)})"
    m = opt.copy()
    m[:, 0] = 2 * centre_x - m[:, 0]
    dist = max(np.min(np.linalg.norm(opt - p, axis=1)) for p in m)
    vals = r["optima_objective"]
    return (f"{r['label']}: {len(opt)} optima, mirror images about x = {centre_x:.0f} m "
            f"{'all present' if dist < 1e-6 else f'off by up to {dist:.1f} m'}, objectives "
            f"differ by {100 * (max(vals) - min(vals)) / max(vals):.3f} %")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="P1 search benchmark")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="quick.toml only, one run each")
    ap.add_argument("--paper-only", action="store_true", help="only the paper.toml run")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    rep = 1 if args.quick else args.repeat
    quick = load_scenario(ROOT / "missions" / "quick.toml")
    paper = load_scenario(ROOT / "missions" / "paper.toml")
    print(f"# bench_placement: {os.cpu_count()} cores, workers={args.workers}, load {load()}",
          flush=True)
    print(f"# {provenance()}", flush=True)
    w = args.workers
    res = [] if args.paper_only else [
           case(f"quick.toml fast, {w} workers", quick, rep, method="fast", workers=w),
           case("quick.toml fast, 1 worker", quick, rep, method="fast", workers=1),
           case(f"quick.toml fast exhaustive, {w} workers", quick, rep, method="fast",
                workers=w, exhaustive=True),
           case(f"quick.toml sdr, {w} workers", quick, 1, method="sdr", workers=w)]
    if not args.quick:
        res.append(case(f"paper.toml fast, {w} workers", paper, rep, method="fast", workers=w))
    print()
    print(table(res))
    print()
    for r in res:
        print("- " + mirror_check(r))
    ex = next((r for r in res if r["kw"].get("exhaustive")), None)
    for r in res if ex is not None else ():
        if r is not ex and r["scenario"] == "quick":
            print(f"- {r['label']} vs exhaustive: objective "
                  f"{100 * (r['objective'] - ex['objective']) / ex['objective']:+.4f} %, "
                  f"{ex['evaluated'] / r['evaluated']:.1f}x fewer locations, "
                  f"{ex['median_s'] / r['median_s']:.1f}x faster")
    if args.json:
        args.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
