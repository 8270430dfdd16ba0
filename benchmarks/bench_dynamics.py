"""Dynamics and beam schedules (issue 13): what a plan delivers in continuous time.

For each scenario (quick.toml, paper.toml) the current mobile ISAC plan (``plan_mobile``,
kinematic model) is evaluated along its own trajectory (:mod:`isac_mission.analysis.delivered`: positions
linearly interpolated, the beams of point n in force while round(t / dt) = n), then dense beam
schedules (:func:`isac_mission.beams.schedule.dense_schedule`) with S sub-slots per slot:

* ``smooth``: points on the flyable moving-average trajectory, beams re-optimised per point;
* ``smooth+seg L``: the same with the sensing constraint imposed at L positions of the interval
  in which each point's beams are in force.

Reported per row: the schedule's sample average, the continuous-time rate along its own path and
their ratio, the ratio to the plan's reported rate, the worst sensing margin over time, the share
of time more than 0.5 dB short, the acceleration the path uses, and the schedule's wall time as a
ratio to a reference job timed in the same run (``benchmarks/baseline_sca.py`` at one paper.toml
location, run at the start and at the end; their mean is the reference).

    .venv/bin/python benchmarks/bench_dynamics.py                   # both scenarios
    .venv/bin/python benchmarks/bench_dynamics.py --plans out/dyn   # reuse saved plans
    .venv/bin/python benchmarks/bench_dynamics.py --quick           # quick.toml, S <= 8

Raw records go to ``benchmarks/results/bench_dynamics.json``; the markdown table to stdout.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
os.environ.setdefault("ISAC_NO_PROGRESS", "1")

from baseline_sca import baseline_sca  # noqa: E402
from common import cpu_s, load, provenance  # noqa: E402
from isac_mission import Solution, load_scenario  # noqa: E402
from isac_mission.analysis import delivered as dl  # noqa: E402
from isac_mission.beams.schedule import dense_schedule  # noqa: E402
from isac_mission.planning.trajectory import plan_mobile  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "bench_dynamics.json"
#: The reference job's location (paper.toml, feasible, between the users and the sensing area).
REFERENCE_Q = (500.0, 500.0)


def reference_s() -> float:
    sc = load_scenario(ROOT / "missions" / "paper.toml")
    t = time.perf_counter()
    baseline_sca(sc, REFERENCE_Q, retry=True)
    return time.perf_counter() - t


def row(label: str, S: int, sched: Solution, plan_rate: float, seconds: float) -> dict:
    d = dl.along_plan(sched)
    return {"row": label, "S": S, "points": sched.N, "sample_avg": d.sample_avg_rate,
            "continuous": d.avg_weighted_sum_rate, "ratio": d.rate_ratio,
            "ratio_to_plan": d.avg_weighted_sum_rate / plan_rate,
            "worst_margin_db": d.worst_margin_db, "short_0p5db": d.time_fraction_short(0.5),
            "max_accel_mps2": d.motion.max_accel_mps2, "max_speed_mps": d.motion.max_speed_mps,
            "seconds": seconds, "violations": len(sched.violations())}


def run_scenario(name: str, subs: list[int], seg_subs: list[int], seg_points: int,
                 workers: int, plans: Path | None) -> dict:
    sc = load_scenario(ROOT / "missions" / f"{name}.toml")
    saved = plans / f"{name}_isac" if plans else None
    t = time.perf_counter()
    if saved and (saved / "solution.npz").exists():
        plan, plan_s = Solution.load(saved), None
    else:
        plan = plan_mobile(sc, workers=workers)
        plan_s = time.perf_counter() - t
    rate = plan.avg_weighted_sum_rate
    rows = [row("plan, slot beams held", 0, plan, rate, 0.0)]
    for S in subs:
        t = time.perf_counter()
        ds = dense_schedule(sc, plan, S, workers=workers)
        rows.append(row("smooth", S, ds, rate, time.perf_counter() - t))
        print(name, rows[-1], flush=True)
    for S in seg_subs:
        t = time.perf_counter()
        ds = dense_schedule(sc, plan, S, segment_points=seg_points, workers=workers)
        rows.append(row(f"smooth+seg {seg_points}", S, ds, rate, time.perf_counter() - t))
        print(name, rows[-1], flush=True)
    return {"plan_rate": rate, "plan_s": plan_s, "slots": plan.N, "slot_s": plan.slot_s,
            "rows": rows}


def table(res: dict) -> str:
    ref = res["reference_s"]
    out = [f"{res['provenance']}; load before/after {res['load_before']} / {res['load_after']}; "
           f"{res['workers']} workers; reference job (baseline_sca at paper.toml "
           f"{tuple(REFERENCE_Q)}) {res['reference_runs'][0]:.1f} s / "
           f"{res['reference_runs'][1]:.1f} s (start / end), mean {ref:.1f} s.", ""]
    for name, r in res["scenarios"].items():
        out.append(f"**{name}.toml** (N = {r['slots']}, slot {r['slot_s']:g} s): plan reports "
                   f"{r['plan_rate']:.3f} bps/Hz" + (f", planned in {r['plan_s']:.0f} s"
                                                     if r.get("plan_s") else "") + ".")
        out.append("")
        out.append("| schedule | S | points | sample avg | continuous | ratio | vs plan | "
                   "worst margin [dB] | time > 0.5 dB short | max accel [m/s^2] | time [s] | "
                   "time / ref |")
        out.append("|---|---|---|---|---|---|---|---|---|---|---|---|")
        for x in r["rows"]:
            out.append(f"| {x['row']} | {x['S'] or '-'} | {x['points']} | {x['sample_avg']:.3f} | "
                       f"{x['continuous']:.3f} | {100 * x['ratio']:.2f} % | "
                       f"{100 * x['ratio_to_plan']:.2f} % | {x['worst_margin_db']:+.2f} | "
                       f"{100 * x['short_0p5db']:.1f} % | {x['max_accel_mps2']:.1f} | "
                       f"{x['seconds']:.1f} | {x['seconds'] / ref:.2f} |")
        out.append("")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--plans", type=Path, default=None,
                    help="directory with saved {quick,paper}_isac plans to reuse")
    ap.add_argument("--quick", action="store_true", help="quick.toml only, S <= 8")
    ap.add_argument("--seg-points", type=int, default=3)
    args = ap.parse_args()
    res = {"provenance": provenance(), "load_before": load(), "workers": args.workers}
    c0 = cpu_s()
    runs = [reference_s()]
    jobs = {"quick": ([1, 2, 4, 8, 12, 16], [1, 2, 4])}
    if args.quick:
        jobs = {"quick": ([1, 2, 4, 8], [1])}
    else:
        jobs["paper"] = ([1, 2, 4, 8, 12, 16, 32], [1, 2, 4])
    res["scenarios"] = {name: run_scenario(name, subs, seg, args.seg_points, args.workers,
                                           args.plans)
                        for name, (subs, seg) in jobs.items()}
    runs.append(reference_s())
    res.update(reference_runs=runs, reference_s=sum(runs) / len(runs), load_after=load(),
               cpu_s=cpu_s() - c0)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(res, indent=2) + "\n")
    print(table(res))


if __name__ == "__main__":
    main()
