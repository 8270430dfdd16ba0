"""P2 (Algorithm 1) on paper.toml with a large array (issue 17): wall time vs the reference job.

The reference job (``baseline_sca.py`` at paper.toml's first random location, M = 12, the seed of
bench_beamforming.py) is timed first, in the same process; then ``plan_mobile`` on paper.toml
with ``radio.antennas = --antennas`` (default 32) and ``--method`` (default auto, i.e. columns
from M = 24), from scratch (Gamma_max map, P1 hover point, Algorithm 1) or from ``--hover X,Y``.
Goal of issue 17: P2 at M = 32 <= 4 x the reference job. Load is recorded before and after.

    .venv/bin/python benchmarks/bench_large_mobile.py --json benchmarks/results/bench_large_mobile.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for p in (str(ROOT), str(ROOT / "benchmarks")):
    if p not in sys.path:
        sys.path.insert(0, p)
os.environ.setdefault("ISAC_NO_PROGRESS", "1")

from isac_mission import load_scenario  # noqa: E402
from isac_mission.planning.trajectory import plan_mobile  # noqa: E402

from baseline_sca import baseline_sca  # noqa: E402
from bench_beamforming import SEED, draw_locations  # noqa: E402
from common import cpu_s, load, provenance  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--antennas", type=int, default=32)
    ap.add_argument("--method", default="auto")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--hover", help="X,Y [m]: start Algorithm 1 from this hover point")
    ap.add_argument("--no-reference", action="store_true", help="skip the reference job")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    sc0 = load_scenario(ROOT / "missions" / "paper.toml")
    print(f"# bench_large_mobile: {os.cpu_count()} cores, load {load()}; {provenance()}",
          flush=True)
    res: dict = {"antennas": args.antennas, "method": args.method, "workers": args.workers,
                 "load_start": load()}
    if not args.no_reference:
        q_ref = draw_locations(sc0, 1, SEED)[0][0]
        t0 = time.perf_counter()
        ref = baseline_sca(sc0, q_ref, retry=True)
        res.update(ref_s=time.perf_counter() - t0, ref_q=q_ref.tolist(), ref_iter=ref.iterations)
        print(f"reference job: baseline_sca at q=({q_ref[0]:.1f}, {q_ref[1]:.1f}) M={sc0.M} "
              f"{res['ref_s']:.1f} s ({ref.iterations} it); load {load()}", flush=True)
    sc = sc0.replace(antennas=args.antennas)
    init = None if args.hover is None else np.array([float(v) for v in args.hover.split(",")])
    c0, lb = cpu_s(), load()
    t0 = time.perf_counter()
    sol = plan_mobile(sc, "isac", method=args.method, workers=args.workers, init=init)
    res.update(plan_s=time.perf_counter() - t0, plan_cpu_s=cpu_s() - c0, load_before=lb,
               load_after=load(), objective=sol.avg_weighted_sum_rate,
               iterations=sol.iterations, hover_point_m=sol.extra.get("init", {}).get(
                   "hover_point_m"), history=list(sol.history), stopped=sol.extra.get("stopped"))
    # Where the time went (the planner's own timers): Gamma_max map, P1, beams, trajectory.
    tm = sol.extra.get("timing", {})
    res["phases_s"] = {k: (float(sum(v)) if isinstance(v, list) else float(v))
                       for k, v in tm.items()}
    res["beam_rounds"] = len(tm.get("beams_s", []))
    print("phases [s]: " + ", ".join(f"{k} {v:.1f}" for k, v in res["phases_s"].items())
          + f"; {res['beam_rounds']} beam rounds; stopped: {res['stopped']}", flush=True)
    line = (f"plan_mobile paper.toml M={args.antennas} method={args.method}: "
            f"{res['plan_s']:.1f} s wall, {res['plan_cpu_s']:.1f} s CPU, objective "
            f"{res['objective']:.5f} bps/Hz, {sol.iterations} iterations; load {lb} -> "
            f"{res['load_after']}")
    if "ref_s" in res:
        line += f"; {res['plan_s'] / res['ref_s']:.2f} x the reference job (goal <= 4)"
    print(line, flush=True)
    if args.json:
        args.json.write_text(json.dumps(res, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
