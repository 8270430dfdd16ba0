"""Finer schedules (S = 20) for the dynamics-aware plans saved by ``bench_dynamics.py --out DIR``.

    .venv/bin/python benchmarks/bench_dynamics_finer.py DIR paper paper_px4

Raw records: ``benchmarks/results/bench_dynamics_finer.json``.
"""
import json, sys, time
from pathlib import Path
import isac_mission as im
from isac_mission.analysis import delivered as dl
from isac_mission.beams.schedule import mission_solution, with_schedule
out = {}
for name in sys.argv[2:]:
    sched = im.Solution.load(Path(sys.argv[1]) / f"{name}_dyn")
    plan = mission_solution(sched)
    for S in (20,):
        t = time.perf_counter()
        s2 = with_schedule(plan, S, workers=2)
        sec = time.perf_counter() - t
        d = dl.along_plan(s2)
        out[f"{name} S={S}"] = dict(points=s2.N, reported=s2.avg_weighted_sum_rate,
                                    continuous=d.avg_weighted_sum_rate, ratio=d.rate_ratio,
                                    worst_margin_db=d.worst_margin_db, schedule_s=sec,
                                    violations=len(s2.violations()))
        print(name, S, out[f"{name} S={S}"], flush=True)
(Path(__file__).resolve().parent / "results" / "bench_dynamics_finer.json").write_text(
    json.dumps(out, indent=2) + "\n")
