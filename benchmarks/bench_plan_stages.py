"""A dynamics-aware plan's stages after the optimiser, two ways, on one optimiser plan (issue 13).

``plan`` solves the beam schedule along the predicted PX4 flight only, from the optimiser's
slot beams (``compiler.prepare(plan)``); before the fifth session it solved the schedule along
the optimiser's own path first and re-timed it to the flight (``compiler.prepare(with_schedule
(plan))``, still what ``prepare`` does with a schedule). The optimiser's plan is computed once
(``plan_mobile(..., sub_slots=0)``, cached in ``--cache``) and each way runs on it in this
process with ``--workers`` pool workers; wall and CPU time (this process and the pool workers,
``common.cpu_s``), the planned rate, the continuous-time rate along the predicted flight and the
worst sensing margin, the mission chosen. Timed under whatever load there is: compare the ways
within one run (they alternate as given by ``--ways``).

    python benchmarks/bench_plan_stages.py --scenario paper_px4 [--ways from-slots,re-timed]
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
os.environ.setdefault("ISAC_NO_PROGRESS", "1")

from common import cpu_s, load, provenance  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper_px4")
    ap.add_argument("--ways", default="from-slots,re-timed")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cache", type=Path, default=None,
                    help="pickle of the optimiser plan (default out/bench/<scenario>_plan.pkl)")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    from isac_mission import parallel
    from isac_mission.beams.schedule import with_schedule
    from isac_mission.flight import compiler
    from isac_mission.model.scenario import load_scenario
    from isac_mission.planning.trajectory import plan_mobile

    cache = args.cache or ROOT / "out" / "bench" / f"{args.scenario}_plan.pkl"
    if cache.exists():
        plan = pickle.loads(cache.read_bytes())
    else:
        sc = load_scenario(ROOT / "missions" / f"{args.scenario}.toml")
        plan = plan_mobile(sc, "isac", method="fast", workers=args.workers, sub_slots=0)
        cache.parent.mkdir(parents=True, exist_ok=True)
        cache.write_bytes(pickle.dumps(plan))
    parallel.pmap(abs, range(args.workers), workers=args.workers)    # the pool up first
    rows = []
    for way in args.ways.split(","):
        c0, t0 = cpu_s(), time.perf_counter()
        if way == "re-timed":
            flown, c = compiler.prepare(with_schedule(plan, method="fast", workers=args.workers),
                                        workers=args.workers)
        elif way == "from-slots":
            flown, c = compiler.prepare(plan, workers=args.workers)
        else:
            raise SystemExit(f"--ways: from-slots or re-timed, not {way!r}")
        p = c.prediction
        row = {"way": way, "wall_s": time.perf_counter() - t0, "cpu_s": cpu_s() - c0,
               "planned": flown.avg_weighted_sum_rate, "continuous": p.delivered,
               "ratio": p.ratio, "worst_margin_db": p.worst_margin_db,
               "optimiser_slot_average": plan.avg_weighted_sum_rate,
               "reported_against": flown.diagnostics["optimiser_avg_weighted_sum_rate"],
               "tolerance_m": c.tolerance_m, "jerk": c.params["MPC_JERK_AUTO"],
               "waypoints": len(c.waypoints), "timing": flown.diagnostics.get("plan_timing"),
               "load": load()}
        rows.append(row)
        print(json.dumps(row), flush=True)
    out = args.out or ROOT / "benchmarks" / "results" / f"bench_plan_stages_{args.scenario}.json"
    out.write_text(json.dumps({"provenance": provenance(), "scenario": args.scenario,
                               "workers": args.workers, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
