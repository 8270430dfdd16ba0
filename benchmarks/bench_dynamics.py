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

    .venv/bin/python benchmarks/bench_dynamics.py --s-table                   # S table
    .venv/bin/python benchmarks/bench_dynamics.py --s-table --plans out/dyn   # reuse plans
    .venv/bin/python benchmarks/bench_dynamics.py --s-table --quick           # quick, S <= 8

Raw records go to ``benchmarks/results/bench_dynamics.json``; the markdown table to stdout.

Without ``--s-table`` (the default) it measures what was built: for quick.toml, paper.toml and
paper_px4.toml (V_max 20 m/s, max_accel_mps2 = 3) the kinematic plan (``max_accel_mps2`` unset,
slot beams held) and the dynamics-aware plan (``max_accel_mps2`` = 3 m/s^2, PX4's MPC_ACC_HOR
default, with its beam schedule, ``plan_mobile``'s default in that mode): planned (reported)
rate, continuous-time rate along the plan's own trajectory, worst margin, acceleration used,
plan time / reference job. Raw records: ``benchmarks/results/bench_dynamics_integration.json``.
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


OUT_INTEGRATION = ROOT / "benchmarks" / "results" / "bench_dynamics_integration.json"
#: The dynamics-aware rows' acceleration limit where the scenario has none (PX4 MPC_ACC_HOR).
ACCEL_MPS2 = 3.0


def integration_row(label: str, sol: Solution, seconds: float, ref: float) -> dict:
    d = dl.along_plan(sol)
    from isac_mission.model import dynamics
    m = dynamics.measure(sol.q, sol.slot_s)
    return {"row": label, "points": sol.N, "slot_s": sol.slot_s,
            "sub_slots": sol.diagnostics.get("sub_slots"),
            "beam_sub_slots": sol.diagnostics.get("beam_sub_slots", sol.diagnostics.get("sub_slots")),
            "rate_points": sol.diagnostics.get("rate_points", 1 if "plan_q" in sol.diagnostics
                                               else None),
            "hover_s": sol.diagnostics.get("timing", {}).get("hover_s"),
            "reported": sol.avg_weighted_sum_rate, "continuous": d.avg_weighted_sum_rate,
            "ratio": d.rate_ratio, "worst_margin_db": d.worst_margin_db,
            "short_0p5db": d.time_fraction_short(0.5), "max_accel_mps2": m.max_accel_mps2,
            "max_speed_mps": m.max_speed_mps, "seconds": seconds, "time_per_ref": seconds / ref,
            "optimiser_rate": sol.diagnostics.get("plan_avg_weighted_sum_rate"),
            "schedule_s": sol.diagnostics.get("schedule_s"),
            "violations": len(sol.violations())}


def integration(workers: int, out_dir: Path | None, scenarios=("quick", "paper", "paper_px4"),
                kinematic: bool = True, out_json: Path = OUT_INTEGRATION) -> None:
    res = {"provenance": provenance(), "load_before": load(), "workers": workers}
    c0 = cpu_s()
    runs = [reference_s()]
    print("reference", runs, flush=True)
    res["scenarios"] = {}
    for name in scenarios:
        sc = load_scenario(ROOT / "missions" / f"{name}.toml")
        rows = []
        plans = [("kinematic plan, slot beams held", sc.replace(max_accel_mps2=None))]
        plans = plans if kinematic else []
        plans.append((f"dynamics-aware plan (A = {sc.max_accel_mps2 or ACCEL_MPS2:g}), "
                      "beam schedule",
                      sc if sc.max_accel_mps2 else sc.replace(max_accel_mps2=ACCEL_MPS2)))
        for label, scx in plans:
            t = time.perf_counter()
            sol = plan_mobile(scx, workers=workers)
            sec = time.perf_counter() - t
            if out_dir is not None:
                sol.save(out_dir / f"{name}_{'dyn' if scx.max_accel_mps2 else 'kin'}")
            rows.append(integration_row(label, sol, sec, runs[0]))
            print(name, rows[-1], flush=True)
        res["scenarios"][name] = {"slots": sc.slots, "slot_s": sc.slot_s,
                                  "max_speed_mps": sc.max_speed_mps, "rows": rows}
    runs.append(reference_s())
    ref = sum(runs) / len(runs)
    for r in res["scenarios"].values():
        for x in r["rows"]:
            x["time_per_ref"] = x["seconds"] / ref
    res.update(reference_runs=runs, reference_s=ref, load_after=load(), cpu_s=cpu_s() - c0)
    out_json.parent.mkdir(parents=True, exist_ok=True)
    out_json.write_text(json.dumps(res, indent=2) + "\n")
    print(integration_table(res))


def integration_table(res: dict) -> str:
    ref = res["reference_s"]
    out = [f"{res['provenance']}; load before/after {res['load_before']} / {res['load_after']}; "
           f"{res['workers']} workers; reference job (baseline_sca at paper.toml "
           f"{tuple(REFERENCE_Q)}) {res['reference_runs'][0]:.1f} s / "
           f"{res['reference_runs'][1]:.1f} s (start / end), mean {ref:.1f} s.", "",
           "| scenario | plan | points (beam sets per slot x rate points) | reported | "
           "continuous | ratio | optimiser's slot average | continuous / optimiser | worst margin "
           "[dB] | time > 0.5 dB short | max accel [m/s^2] | max speed [m/s] | P1 [s] | "
           "schedule [s] | plan time [s] | time / ref | violations |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in res["scenarios"].items():
        for x in r["rows"]:
            bs = x.get("beam_sub_slots") or x["sub_slots"]
            pts = f"{x['points']}" + (f" ({bs} x {x.get('rate_points') or 1})" if bs else "")
            opt = x.get("optimiser_rate")
            fmt = (lambda v, f: "-" if v is None else format(v, f))
            vs_opt = "-" if opt is None else f"{100 * x['continuous'] / opt:.2f} %"
            out.append(f"| {name} | {x['row']} | {pts} | {x['reported']:.3f} | "
                       f"{x['continuous']:.3f} | {100 * x['ratio']:.2f} % | {fmt(opt, '.3f')} | "
                       f"{vs_opt} | "
                       f"{x['worst_margin_db']:+.2f} | {100 * x['short_0p5db']:.1f} % | "
                       f"{x['max_accel_mps2']:.1f} | {x['max_speed_mps']:.1f} | "
                       f"{fmt(x.get('hover_s'), '.0f')} | {fmt(x.get('schedule_s'), '.0f')} | "
                       f"{x['seconds']:.0f} | {x['seconds'] / ref:.2f} | {x['violations']} |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--plans", type=Path, default=None,
                    help="directory with saved {quick,paper}_isac plans to reuse")
    ap.add_argument("--quick", action="store_true", help="quick.toml only, S <= 8")
    ap.add_argument("--seg-points", type=int, default=3)
    ap.add_argument("--s-table", action="store_true",
                    help="the first phase's S table instead of the integration rows")
    ap.add_argument("--out", type=Path, default=None, help="integration: save the plans here")
    ap.add_argument("--scenarios", default="quick,paper,paper_px4",
                    help="integration: comma-separated missions/*.toml names")
    ap.add_argument("--no-kinematic", action="store_true",
                    help="integration: only the dynamics-aware rows")
    ap.add_argument("--json", type=Path, default=OUT_INTEGRATION,
                    help="integration: raw records file")
    args = ap.parse_args()
    if not args.s_table:
        integration(args.workers, args.out, tuple(args.scenarios.split(",")),
                    not args.no_kinematic, args.json)
        return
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
