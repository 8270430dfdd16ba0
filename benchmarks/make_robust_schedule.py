"""Write a robust copy of a plan folder (issue 18): the schedule's beams replaced by
:func:`beams.robust.robust_schedule` for a per-axis position error ``--sigma`` [m].

    python benchmarks/make_robust_schedule.py out/bench/paper_px4_dyn out/bench/paper_px4_robust05 --sigma 0.5

The new folder is a full plan folder (``isac-mission fly`` flies it; same trajectory, mission and
parameters); its ``summary.json`` reports the robust schedule's own (nominal) rate, and
``diagnostics.nominal_avg_weighted_sum_rate`` the nominal schedule's.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    from isac_mission.beams.robust import robust_schedule
    from isac_mission.cli import write_plan_outputs
    from isac_mission.flight.compiler import prepare
    from isac_mission.solution import Solution
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("plan", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--sigma", type=float, default=0.5)
    ap.add_argument("--block", type=int, default=1)
    ap.add_argument("--workers", type=int, default=None)
    args = ap.parse_args()
    t0 = time.perf_counter()
    sol = Solution.load(args.plan)
    rs = robust_schedule(sol, args.sigma, block=args.block, workers=args.workers)
    print(f"robust schedule sigma {args.sigma:g} m, block {args.block}: nominal rate "
          f"{rs.avg_weighted_sum_rate:.4f} vs {sol.avg_weighted_sum_rate:.4f} bps/Hz "
          f"({100 * rs.avg_weighted_sum_rate / sol.avg_weighted_sum_rate:.2f} %), "
          f"{time.perf_counter() - t0:.0f} s", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    rs, compiled = prepare(rs, workers=args.workers)
    write_plan_outputs(rs, rs.scenario, args.out, scenario_text=None, compiled=compiled)


if __name__ == "__main__":
    main()
