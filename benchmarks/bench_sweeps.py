"""Full parameter sweeps on paper.toml (the paper's Figs 2, 3, 10, 11) with wall times.

Runs :func:`isac_mission.analysis.sweep.run_sweep` for each requested (kind, mode) on the local process
pool, then copies the figures and the CSV to ``benchmarks/figures/`` as
``<scenario>_<kind>_<mode>_<figure>.png`` / ``..._sweep.csv`` and prints a Markdown table
(wall time, planner runs, rows, infeasible rows, load average) for ``benchmarks/RESULTS.md``.

Point files go to ``--out`` (default ``out/bench-sweeps/<scenario>-<kind>-<mode>``, not
committed), so an interrupted benchmark resumes where it stopped; the wall time reported is that
of the run that finished (``--fresh`` deletes the point files first, for a clean timing).

``--paper-settings`` applies the paper's per-figure settings on top of the scenario, and says
so: mobile gamma sweep (Fig. 10) with M = 16, mobile antennas sweep (Fig. 11) with
Gamma = -60 dB; hover sweeps use the scenario as it is (Fig. 3: M = 12, section VI default).

    .venv/bin/python benchmarks/bench_sweeps.py --modes hover                      # Figs 2, 3 + M
    .venv/bin/python benchmarks/bench_sweeps.py --modes mobile --paper-settings \\
        --gamma-values -70,-60,-50,-45,-43,-40 --antenna-values 8,12,16   # a reduced mobile run
    .venv/bin/python benchmarks/bench_sweeps.py --one-point mobile        # time one point first
    .venv/bin/python benchmarks/bench_sweeps.py --quick     # quick.toml, hover, 3 values, ~1 min
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from isac_mission import load_scenario  # noqa: E402
from isac_mission.analysis import sweep as sw  # noqa: E402

FIGURES = ROOT / "benchmarks" / "figures"


def code_version() -> str:
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                              capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "isac_mission"], cwd=ROOT,
                               capture_output=True, text=True, timeout=10).stdout.split("\n")
        dirty = [line[3:] for line in dirty if line.strip()]
    except (OSError, subprocess.SubprocessError):
        return "git unavailable"
    return f"commit {head}" + (f", modified: {', '.join(dirty)}" if dirty else ", clean")


def paper_settings(sc, kind: str, mode: str):
    """The scenario with the paper's setting for (kind, mode), and a note of what changed."""
    fig, field, value = sw.PAPER_SETTINGS[(kind, mode)]
    if fig is None or mode == "hover":
        return sc, ""
    if field == "antennas" and sc.antennas != value:
        return sc.replace(antennas=int(value)), f"{fig}: M = {value} (scenario has {sc.antennas})"
    if field == "gamma_db" and sc.gamma_db != value:
        return sc.replace(gamma_db=float(value)), f"{fig}: Gamma = {value:g} dB (scenario has {sc.gamma_db:g} dB)"
    return sc, ""


def one_point(sc, mode: str, workers: int) -> None:
    """Time every design at the scenario's own point, planner with ``workers`` processes."""
    for d in sw.DEFAULT_DESIGNS[mode]:
        t = time.perf_counter()
        r = sw.solve_point({"scenario": sc, "mode": mode, "design": d, "method": "fast",
                            "workers": workers})
        row = r["row"]
        print(f"{mode} {d:<14} {r['status']:<10} rate {row['avg_weighted_sum_rate']:.4f} "
              f"iterations {row['iterations']} wall {time.perf_counter() - t:.1f} s "
              f"{row['reason'][:120]}", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(ROOT / "missions" / "paper.toml"))
    ap.add_argument("--kinds", default="gamma,antennas")
    ap.add_argument("--modes", default="hover")
    ap.add_argument("--gamma-values", default=None, help="default: the CLI defaults")
    ap.add_argument("--antenna-values", default=None, help="default: the CLI defaults")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--out", default=None)
    ap.add_argument("--paper-settings", action="store_true")
    ap.add_argument("--fresh", action="store_true", help="delete existing point files first")
    ap.add_argument("--no-copy", action="store_true", help="do not copy to benchmarks/figures")
    ap.add_argument("--one-point", choices=sw.MODES, default=None)
    ap.add_argument("--no-continuation", action="store_true",
                    help="skip the continuation pass (rows as the point files hold them)")
    ap.add_argument("--no-comm-only", action="store_true",
                    help="mobile sweeps without the comm-only design (planned by default)")
    ap.add_argument("--quick", action="store_true",
                    help="quick.toml, hover, gamma -45,-40,-37 and antennas 4,6,8; no copies")
    args = ap.parse_args(argv)
    if args.quick:
        args.scenario = str(ROOT / "missions" / "quick.toml")
        args.modes = "hover"
        args.gamma_values = args.gamma_values or "-45,-40,-37"
        args.antenna_values = args.antenna_values or "4,6,8"
        args.no_copy = True
    print(f"# bench_sweeps: {code_version()}, {os.cpu_count()} cores", flush=True)

    sc0 = load_scenario(args.scenario)
    if args.one_point:
        sc, note = paper_settings(sc0, "gamma", args.one_point) if args.paper_settings else (sc0, "")
        print(f"# one point of {sc.name} ({note or 'scenario as given'})", flush=True)
        one_point(sc, args.one_point, args.workers or 1)
        return 0

    table = []
    for mode in args.modes.split(","):
        for kind in args.kinds.split(","):
            sc, note = paper_settings(sc0, kind, mode) if args.paper_settings else (sc0, "")
            text = args.gamma_values if kind == "gamma" else args.antenna_values
            values = sw.parse_values(kind, text)
            out = Path(args.out or ROOT / "out" / "bench-sweeps") / f"{sc0.name}-{kind}-{mode}"
            if args.fresh and out.exists():
                shutil.rmtree(out)
            load0 = os.getloadavg()[0]
            t = time.perf_counter()
            designs = sw.DEFAULT_DESIGNS[mode]
            if args.no_comm_only:
                designs = tuple(d for d in designs if d != "comm-only")
            res = sw.run_sweep(sc, kind, values, mode=mode, out_dir=out, workers=args.workers,
                               designs=designs, continuation=not args.no_continuation)
            wall = time.perf_counter() - t
            load1 = os.getloadavg()[0]
            print(f"## {sc0.name} {kind} {mode} {note}", flush=True)
            for line in res.lines():
                print(line, flush=True)
            if not args.no_copy:
                FIGURES.mkdir(parents=True, exist_ok=True)
                for p in res.figure_paths:
                    shutil.copy2(p, FIGURES / f"{sc0.name}_{kind}_{mode}_{p.name}")
                shutil.copy2(res.csv_path, FIGURES / f"{sc0.name}_{kind}_{mode}_sweep.csv")
            table.append(dict(scenario=sc0.name, kind=kind, mode=mode, note=note,
                              values=",".join(sw.value_token(kind, v) for v in values),
                              wall_s=round(wall, 1), plans=res.plans_run, rows=len(res.rows),
                              reused=len(res.reused), failed=len(res.failed),
                              load=f"{load0:.1f}/{load1:.1f}", workers=args.workers or "all"))
    print("\n| scenario | kind | mode | values | settings | planner runs | rows | reused | "
          "infeasible | wall [s] | workers | load before/after |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in table:
        print(f"| {r['scenario']} | {r['kind']} | {r['mode']} | {r['values']} | "
              f"{r['note'] or 'as given'} | {r['plans']} | {r['rows']} | {r['reused']} | "
              f"{r['failed']} | {r['wall_s']} | {r['workers']} | {r['load']} |")
    print(json.dumps(table))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
