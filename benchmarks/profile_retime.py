"""Profile of a PX4 plan's re-timed beams stage (issue 13): where its CPU goes and where it waits.

Plans the scenario as ``isac-mission plan`` does for a dynamics-aware one (plan_mobile without a
schedule), then runs ``flight.compiler.prepare`` with counters wrapped around the stage's pieces:
per phase (the walks from the optimiser's slots, ``_retime_slot``; the improve passes,
``_improve_walk``) the segment solves, their SCA steps (histogram), CPU per solve and per step,
how many reused the chain's sensing covariance; per pool map its wall time, the busy time of each
worker, the bytes pickled and the gap before the first task and after the last (pool overhead).
The counters are appended to a file by the worker processes (forked, so they inherit the
wrappers); timings are only meaningful as ratios in one run (shared machine: give the load).

    python benchmarks/profile_retime.py [missions/paper_px4.toml] [--workers 2]
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import pickle
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
os.environ.setdefault("ISAC_NO_PROGRESS", "1")

from common import load, provenance  # noqa: E402

import isac_mission as im  # noqa: E402
from isac_mission import parallel  # noqa: E402
from isac_mission.flight import compiler  # noqa: E402

_LOG = Path(tempfile.mkdtemp(prefix="profile_retime_")) / "events.jsonl"
_PHASE = {"now": "walk"}


def _record(**event) -> None:
    with open(_LOG, "a", encoding="utf-8") as fh:       # one line per event, any process
        fh.write(json.dumps(event) + "\n")


def _instrument() -> list[dict]:
    """Wrap the stage's functions (module attributes, looked up at call time); returns the list
    the pool-map wrapper fills in this process."""
    solve_at = compiler._solve_at

    def timed_solve_at(*args, **kw):
        c0 = time.process_time()
        r = solve_at(*args, **kw)
        _record(kind="solve", phase=_PHASE["now"], cpu=time.process_time() - c0,
                steps=None if r is None else int(r.iterations),
                reused=None if r is None else bool(r.gamma_max != r.gamma_max))   # NaN: reused
        return r

    compiler._solve_at = timed_solve_at

    def task(fn, phase):
        def wrapped(item, **kw):
            _PHASE["now"] = phase
            c0, t0 = time.process_time(), time.time()
            out = fn(item, **kw)
            _record(kind="task", phase=phase, pid=os.getpid(), t0=t0, t1=time.time(),
                    cpu=time.process_time() - c0, kept=len(out))
            return out
        # pickled by reference: the wrapper must be what the module attribute names
        wrapped.__module__, wrapped.__name__, wrapped.__qualname__ = (
            fn.__module__, fn.__name__, fn.__qualname__)
        return wrapped

    compiler._retime_slot = task(compiler._retime_slot, "walk")
    compiler._improve_walk = task(compiler._improve_walk, "improve")
    maps: list[dict] = []
    pmap = parallel.pmap

    def timed_pmap(fn, items, **kw):
        items = list(items)
        size = len(pickle.dumps(fn)) + sum(len(pickle.dumps(x)) for x in items)
        t0 = time.time()
        out = pmap(fn, items, **kw)
        maps.append(dict(description=kw.get("description"), items=len(items), t0=t0,
                         t1=time.time(), pickled_kB=size / 1e3))
        return out

    parallel.pmap = timed_pmap
    return maps


def report(maps: list[dict]) -> list[str]:
    events = [json.loads(line) for line in _LOG.read_text().splitlines()]
    lines = []
    for phase in ("walk", "improve"):
        s = [e for e in events if e["kind"] == "solve" and e["phase"] == phase]
        if not s:
            continue
        steps = [e["steps"] or 0 for e in s]
        cpu = sum(e["cpu"] for e in s)
        hist = sorted(collections.Counter(steps).items())
        lines.append(f"{phase}: {len(s)} segment solves, {sum(steps)} SCA steps ({sum(steps) / len(s):.1f}"
                     f" per solve; histogram {hist}), {cpu:.1f} CPU s = {1e3 * cpu / len(s):.0f} ms per "
                     f"solve, {1e3 * cpu / max(1, sum(steps)):.0f} ms per step; "
                     f"{sum(1 for e in s if e['reused'])} reused the chain's sensing covariance")
    tasks = [e for e in events if e["kind"] == "task"]
    for m in maps:
        mine = [t for t in tasks if m["t0"] - 1e-3 <= t["t0"] and t["t1"] <= m["t1"] + 1e-3]
        if not mine:
            continue
        busy = collections.defaultdict(float)
        for t in mine:
            busy[t["pid"]] += t["t1"] - t["t0"]
        lines.append(
            f"map {m['description']!r}: {m['items']} items, {m['t1'] - m['t0']:.2f} s wall, "
            f"busy per worker {sorted(round(v, 2) for v in busy.values())} s, longest item "
            f"{max(t['t1'] - t['t0'] for t in mine):.2f} s, kept {sum(t['kept'] for t in mine)}, "
            f"pickled {m['pickled_kB']:.0f} kB, first item after "
            f"{1e3 * (min(t['t0'] for t in mine) - m['t0']):.0f} ms, back "
            f"{1e3 * (m['t1'] - max(t['t1'] for t in mine)):.0f} ms after the last")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default=str(ROOT / "missions" / "paper_px4.toml"))
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    sc = im.load_scenario(args.scenario)
    if sc.max_accel_mps2 is None:
        sys.exit("not a dynamics-aware scenario (no [uav] max_accel_mps2): no re-timed beams")
    from isac_mission.planning.trajectory import plan_mobile
    print(f"# {provenance()}, {args.scenario}, {args.workers} workers, load {load()}", flush=True)
    # wrapped before the plan: its pool (kept alive for prepare) is forked with the wrappers
    maps = _instrument()
    t0 = time.perf_counter()
    sol = plan_mobile(sc, "isac", workers=args.workers, sub_slots=0)
    print(f"# optimiser's plan {time.perf_counter() - t0:.1f} s, load {load()}", flush=True)
    t0 = time.perf_counter()
    flown, compiled = compiler.prepare(sol, workers=args.workers)
    timing = flown.diagnostics["plan_timing"]
    print(f"prepare {time.perf_counter() - t0:.1f} s: "
          + ", ".join(f"{k} {v:.2f}" for k, v in timing.items()) + f"; load {load()}")
    for line in report(maps) + compiler.report_lines(compiled, flown):
        print(line)


if __name__ == "__main__":
    main()
