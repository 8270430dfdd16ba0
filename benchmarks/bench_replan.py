"""Re-planning the rest of a flight (issue 18, item 4): solve time vs the reference job, predicted gain.

For each row: the plan (``isac-mission plan`` into ``--plans DIR/<row>``, reused when there), the
state at the middle of the horizon perturbed to ``--behind`` metres behind the plan (the vehicle is
where the plan was a moment ago, with the plan's velocity of then: a tracking lag), and
:func:`isac_mission.planning.replan.replan_rest` from it with ``--budget`` seconds and
``--workers`` processes: wall time (first call after the flight-start preparation
:func:`~isac_mission.planning.replan.prepare` = cold, then warm; the preparation is timed apart,
as ``fly --replan`` runs it before take-off, and the plan beams
:func:`~isac_mission.planning.replan.plan_beams` the start warm-starts from, ``--no-anchors``: not),
the same ``--between`` seconds later (the rest's instants between the plan's, as a re-plan in
flight mostly is: no rest point keeps its plan beams unsolved), its stages (rejoin SOCP, the start's beams,
the trust-region rounds), trust-region rounds, predicted rate of the re-planned rest vs continuing the plan from that state (the
rejoin trajectory with re-optimised beams) and vs the plan's own rest. The reference job is
``benchmarks/baseline_sca.py`` at one location of paper.toml (480, 520), timed in the same run
(before the rows, and again after them with ``--baseline-twice``). Goal: re-plan of the remaining
half of paper.toml's horizon <= 0.1 x the reference job, on 2 cores.

    python benchmarks/bench_replan.py [--rows paper_px4,paper,quick_px4] [--behind 15] [--budget 2]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
BIN = Path(sys.executable).parent

ROWS = {"paper_px4": "missions/paper_px4.toml", "paper": "missions/paper.toml",
        "quick_px4": "missions/quick_px4.toml"}


def ensure_plan(row: str, plans: Path, workers: int) -> Path:
    out = plans / row
    if not (out / "solution.npz").exists():
        subprocess.run([str(BIN / "isac-mission"), "plan", str(ROOT / ROWS[row]), "--out", str(out),
                        "--workers", str(workers)], check=True)
    return out


def perturbed_state(flown, time_s: float, behind_m: float) -> tuple[np.ndarray, np.ndarray, float]:
    """(position, velocity, lag [s]) of a vehicle ``behind_m`` behind the plan along its path at
    flown time ``time_s``: the plan's position ``lag`` seconds earlier, with the plan's velocity
    now (a steady tracking lag)."""
    t = time_s + flown.offset_s
    here = flown.position([t])[0]
    lags = np.linspace(0.0, t, 2001)
    pts = flown.position(t - lags)
    d = np.linalg.norm(pts - here, axis=1)
    k = int(np.argmax(d >= behind_m)) if np.any(d >= behind_m) else len(lags) - 1
    lag = float(lags[k])
    h = 0.05
    vel = (flown.position([t + h])[0] - flown.position([t - h])[0]) / (2 * h)
    return pts[k], vel, lag


def converged_rates(r, workers: int) -> dict:
    """Untimed check of where the gain comes from: the beams re-optimised to convergence (P6 at
    the planner's tolerance) at the re-planned and at the rejoin ("continue") trajectory."""
    from isac_mission.planning.trajectory import beam_round, slot_objectives
    out = {}
    for key, s in (("replan_converged_rate", r.solution), ("continue_converged_rate", r.continued)):
        b = beam_round(s.scenario, s.q, "isac" if s.gamma > 0 else "comm-only", workers=workers,
                       warm=(s.w, s.Rs), description="converged beams")
        out[key] = float(slot_objectives(s.scenario, s.q, b.w, b.R)[1:].mean())
    out["converged_gain"] = out["replan_converged_rate"] - out["continue_converged_rate"]
    return out


def stages(run: dict) -> str:
    st = run.get("stages_s") or {}
    return " / ".join(f"{st.get(k, 0.0):.2f}" for k in ("rejoin", "start", "rounds"))


def reference_job() -> float:
    from baseline_sca import baseline_sca
    from isac_mission import load_scenario
    sc = load_scenario(ROOT / "missions" / "paper.toml")
    t0 = time.perf_counter()
    baseline_sca(sc, (480.0, 520.0))
    return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", default="paper_px4,paper,quick_px4")
    ap.add_argument("--plans", default=str(ROOT / "out" / "bench_replan"))
    ap.add_argument("--behind", type=float, default=15.0, help="metres behind the plan")
    ap.add_argument("--budget", type=float, default=None,
                    help="re-plan time budget [s] (default: --budget-frac x the reference job)")
    ap.add_argument("--budget-frac", type=float, default=0.08,
                    help="budget as a fraction of the reference job timed in this run")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--baseline-twice", action="store_true")
    ap.add_argument("--step-slots", default="1",
                    help="plan slots per step of the rest, comma-separated (e.g. 1,2)")
    ap.add_argument("--no-prepare", action="store_true",
                    help="skip the flight-start preparation (the problems compile in the first call)")
    ap.add_argument("--between", type=float, default=0.37,
                    help="also re-plan this many seconds after the middle (rest instants between "
                         "the plan's, as in flight; 0: not)")
    ap.add_argument("--no-anchors", action="store_true",
                    help="start from the flown beams in force, not from plan_beams (as before)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "bench_replan.json"))
    args = ap.parse_args(argv)
    from common import load, provenance
    from isac_mission.planning.replan import FlownPlan, plan_beams, prepare, replan_rest
    from isac_mission.solution import Solution

    plans = Path(args.plans)
    plans.mkdir(parents=True, exist_ok=True)
    rows = [r.strip() for r in args.rows.split(",") if r.strip()]
    steps = [int(k) for k in args.step_slots.split(",") if k.strip()]
    dirs = {r: ensure_plan(r, plans, args.workers) for r in rows}
    rec: dict = {"provenance": provenance(), "cores": os.cpu_count(),
                 "workers": args.workers, "behind_m": args.behind, "load_start": load(), "rows": []}
    ref = [reference_job()]
    budget = args.budget if args.budget is not None else args.budget_frac * ref[0]
    rec["budget_s"] = budget
    print(f"reference job (baseline_sca, paper.toml at (480, 520)): {ref[0]:.1f} s, load {load()}; "
          f"re-plan budget {budget:.2f} s")
    for row in rows:
        sol = Solution.load(dirs[row])
        flown = FlownPlan.of(sol)
        t_half = 0.5 * flown.end_s - flown.offset_s          # the middle, on the flown clock
        prep_s = prepare(sol, workers=args.workers) if not args.no_prepare else 0.0
        t0 = time.perf_counter()
        anchors = None if args.no_anchors else plan_beams(sol, workers=args.workers)
        anchors_s = time.perf_counter() - t0
        print(f"{row}: flight-start preparation {prep_s:.2f} s + plan beams {anchors_s:.2f} s"
              f"{'' if anchors is None else f' ({len(anchors.times_s)} points)'}, load {load()}",
              flush=True)
        runs = []
        kinds = [("cold", args.behind, 0.0), ("warm", args.behind + 2.0, 0.0)]
        if args.between:
            kinds.append((f"+{args.between:g} s", args.behind, float(args.between)))
        calls = [(f"{label}, step {k}" if len(steps) > 1 else label, behind, k, dt)
                 for k in steps for label, behind, dt in
                 [("first" if (k != steps[0] and lb == "cold") else lb, b, d) for lb, b, d in kinds]]
        for label, behind, k, dt in calls:
            p, v, lag = perturbed_state(flown, t_half + dt, behind)
            t0 = time.perf_counter()
            r = replan_rest(sol, t_half + dt, p, v, budget_s=budget, workers=args.workers,
                            step_slots=k, anchors=anchors)
            wall = time.perf_counter() - t0
            conv = converged_rates(r, args.workers) if r.solution is not None else {}
            rp_diag = (r.solution.diagnostics.get("replan", {}) if r.solution is not None
                       else {})
            runs.append({"call": label, "step_slots": k, "behind_m": behind, "lag_s": lag,
                         "time_after_middle_s": dt,
                         "wall_s": wall,
                         "load": load(), **r.as_dict(), **conv,
                         "start_solved": rp_diag.get("start_solved"),
                         "start_reused": rp_diag.get("start_reused"),
                         "rest_steps": None if r.solution is None else r.solution.N - 1})
            print(f"{row} {label}: {behind:g} m behind (lag {lag:.2f} s), {r.status} in {wall:.2f} s, "
                  f"{r.rounds} rounds{' (budget)' if r.budget_hit else ''}; rest "
                  f"{r.predicted_rate:.4f} vs continue {r.continue_rate:.4f} vs plan "
                  f"{r.plan_rate:.4f} bps/Hz; start solved {rp_diag.get('start_solved')}, "
                  f"reused {rp_diag.get('start_reused')} slots; {r.reason}", flush=True)
        rec["rows"].append({"row": row, "scenario": ROWS[row], "prepare_s": prep_s,
                            "plan_beams_s": anchors_s, "anchors": anchors is not None,
                            "runs": runs})
    if args.baseline_twice:
        ref.append(reference_job())
        print(f"reference job again: {ref[-1]:.1f} s, load {load()}")
    rec["reference_s"] = ref
    ref_s = float(np.mean(ref))
    for row in rec["rows"]:
        for run in row["runs"]:
            run["ratio_to_reference"] = run["wall_s"] / ref_s
    rec["load_end"] = load()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(rec, indent=2, default=float))
    print("\n| row | call | behind [m] | status | wall [s] | / reference | rejoin / start / rounds [s] "
          "| start solved / reused | rounds | rest [bps/Hz] "
          "| continue | continue, plan's beams | plan's rest | gain vs continue | gain, converged beams |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for row in rec["rows"]:
        for run in row["runs"]:
            print(f"| {row['row']} | {run['call']} | {run['behind_m']:g} | {run['status']} | "
                  f"{run['wall_s']:.2f} | {run['ratio_to_reference']:.3f} | {stages(run)}"
                  f" | {run.get('start_solved')} / {run.get('start_reused')} | {run['rounds']}"
                  f"{' (budget)' if run['budget_hit'] else ''} | {run['predicted_rate']:.4f} | "
                  f"{run['continue_rate']:.4f} | {run['continue_plan_beams_rate']:.4f} | "
                  f"{run['plan_rate']:.4f} | {run['predicted_gain']:+.4f} | "
                  f"{run.get('converged_gain', float('nan')):+.4f} |")
    print(f"\nreference job {', '.join(f'{x:.1f}' for x in ref)} s; budget {budget:.2f} s; "
          f"load {rec['load_start']} .. "
          f"{rec['load_end']}; {rec['provenance']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
