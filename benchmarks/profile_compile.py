"""Profile of a PX4 plan's mission compile stage: the 16 candidates of ``compile_mission``.

Plans the scenario as ``isac-mission plan`` does for a dynamics-aware one (plan_mobile without a
schedule; the plan is cached in a pickle, ``--cache``, since it takes ~20 s), builds the schedule
frame as ``compiler.prepare`` does and runs ``compiler._fit_candidate`` for every (tolerance,
jerk) choice of ``compile_mission`` in this one process:

* ``--repeats N``: CPU seconds (time.process_time) of the 16 candidates, N times;
* ``--profile``: one pass under cProfile, the top functions by own time;
* ``--dump FILE``: every candidate's waypoints, parameters, mission items and predicted flight
  arrays pickled, to compare two versions of the code bit for bit (``--compare FILE``).

    python benchmarks/profile_compile.py [missions/paper_px4.toml] [--workers 2] [--repeats 3]
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import os
import pickle
import pstats
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
os.environ.setdefault("ISAC_NO_PROGRESS", "1")

from common import load, provenance  # noqa: E402

from isac_mission.flight import compiler  # noqa: E402


def _plan(scenario: str, workers: int, cache: Path):
    if cache.exists():
        with open(cache, "rb") as fh:
            return pickle.load(fh)
    from isac_mission.model.scenario import load_scenario
    from isac_mission.planning.trajectory import plan_mobile
    sol = plan_mobile(load_scenario(scenario), "isac", workers=workers, sub_slots=0)
    with open(cache, "wb") as fh:
        pickle.dump(sol, fh)
    return sol


def _choices() -> list[tuple]:
    # the order of compile_mission
    return [(tol, jerk) for jerk in compiler.JERKS for tol in compiler.STRAIGHT_TOLS_M]


def _run(frame) -> list[tuple]:
    return [compiler._fit_candidate(c, frame, "land") for c in _choices()]


def _snapshot(fits: list[tuple]) -> list[dict]:
    out = []
    for wps, params, mission, flight, tol in fits:
        out.append({"waypoints": [dataclasses.astuple(w) for w in wps], "params": dict(params),
                    "mission": repr(mission), "tol": tol,
                    "flight": {f.name: np.asarray(getattr(flight, f.name))
                               for f in dataclasses.fields(flight)}})
    return out


def _compare(a: list[dict], b: list[dict]) -> list[str]:
    diffs = []
    for i, (x, y) in enumerate(zip(a, b)):
        for key in ("waypoints", "params", "mission", "tol"):
            if x[key] != y[key]:
                diffs.append(f"candidate {i}: {key} differ")
        for name, arr in x["flight"].items():
            if not np.array_equal(arr, y["flight"][name], equal_nan=True):
                diffs.append(f"candidate {i}: flight.{name} differ")
    if len(a) != len(b):
        diffs.append(f"{len(a)} vs {len(b)} candidates")
    return diffs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scenario", nargs="?", default=str(ROOT / "missions" / "paper_px4.toml"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cache", default="/tmp/profile_compile_plan.pkl")
    ap.add_argument("--repeats", type=int, default=0)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--top", type=int, default=30)
    ap.add_argument("--dump")
    ap.add_argument("--compare")
    args = ap.parse_args()
    from isac_mission.beams import schedule

    sol = _plan(args.scenario, args.workers, Path(args.cache))
    frame = schedule.schedule_frame(sol, None, method="fast")     # as compiler.prepare
    print(f"{Path(args.scenario).name}: {provenance()}; load {load()}")
    fits = _run(frame)                   # warm-up (imports, caches)
    for r in range(args.repeats):
        c0 = time.process_time()
        _run(frame)
        cpu = time.process_time() - c0
        print(f"16 candidates: {cpu:.3f} CPU s (repeat {r + 1}; load {load()})")
    if args.profile:
        pr = cProfile.Profile()
        pr.enable()
        _run(frame)
        pr.disable()
        pstats.Stats(pr).sort_stats("tottime").print_stats(args.top)
    snap = _snapshot(fits)
    if args.dump:
        with open(args.dump, "wb") as fh:
            pickle.dump(snap, fh)
    if args.compare:
        with open(args.compare, "rb") as fh:
            ref = pickle.load(fh)
        diffs = _compare(ref, snap)
        print("bit-identical to", args.compare if not diffs else "\n".join(diffs))


if __name__ == "__main__":
    main()
