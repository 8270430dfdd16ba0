"""Plan time of what the user runs: ``isac-mission plan`` end to end (issues 13 and 16).

Each row runs the ``plan`` command in a subprocess (``--workers`` processes) on one scenario and
reports its wall time, its CPU time (the command and its pool workers), the stages it records
in ``summary.json`` (``extra.timing``: Gamma_max map, P1 hover point, beam rounds, trajectory
steps; ``schedule_s``: the beam schedule along the optimiser's path, which a PX4 plan solves
only when tied mission candidates need it for their ranking; ``plan_timing``: the PX4 mission
compile and the beams solved along the predicted flight) and the lines it prints (rate, beam schedule, PX4 prediction). The
reference job (``benchmarks/baseline_sca.py`` at one paper.toml location, as in
``bench_dynamics.py``) is timed at the start and at the end of the run; plan time is reported as
its ratio to their mean, with the load average.

Scenarios: ``paper`` (missions/paper.toml, kinematic: issue 16's <= 60 s), ``paper_px4``
(missions/paper_px4.toml) and ``paper_a3`` (paper.toml with ``max_accel_mps2 = 3``, written to a
temporary file): issue 13's <= 2.0 x the reference. A command that exits non-zero is recorded
with its exit code and last line (paper_a3 exits 2: its 30 m/s exceeds PX4's MPC_XY_VEL_MAX).

    python benchmarks/bench_plan_time.py [--scenarios paper,paper_px4,paper_a3] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
os.environ.setdefault("ISAC_NO_PROGRESS", "1")

from bench_dynamics import reference_s  # noqa: E402
from common import load, provenance  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "bench_plan_time.json"


def scenario_file(name: str, tmp: Path) -> Path:
    if name == "paper_a3":
        text = (ROOT / "missions" / "paper.toml").read_text()
        text = text.replace('name = "paper"', 'name = "paper_a3"')
        text = re.sub(r"(max_speed_mps = [^\n]*\n)", r"\1max_accel_mps2 = 3.0\n", text, count=1)
        p = tmp / "paper_a3.toml"
        p.write_text(text)
        return p
    return ROOT / "missions" / f"{name}.toml"


def run_plan(name: str, workers: int, tmp: Path) -> dict:
    out = tmp / name
    cmd = [sys.executable, "-m", "isac_mission.cli", "plan", str(scenario_file(name, tmp)),
           "--out", str(out), "--workers", str(workers)]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:       # e.g. exit 2: a limit PX4 cannot be set to (recorded, not fatal)
        return {"scenario": name, "wall_s": wall, "exit": proc.returncode,
                "error": proc.stderr.strip().splitlines()[-1:], "rate": None, "px4_line": None,
                "cpu_s": (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)}
    extra = json.loads((out / "summary.json").read_text()).get("extra", {})
    timing = extra.get("timing", {})
    pt = extra.get("plan_timing", {})
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    rate = re.search(r"average weighted sum rate ([0-9.]+)", proc.stderr)
    return {
        "scenario": name, "wall_s": wall,
        "cpu_s": (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime),
        "gamma_map_s": timing.get("gamma_map_s"), "hover_s": timing.get("hover_s"),
        "init_s": timing.get("init_s"), "beams_s": sum(timing.get("beams_s", []) or [0.0]),
        "trajectory_s": sum(timing.get("trajectory_s", []) or [0.0]),
        "schedule_s": extra.get("schedule_s"), "compile_s": pt.get("compile_s"),
        "retime_s": pt.get("retime_s"), "outer_iterations": len(extra.get("outer_history", [])) - 1,
        "rate": float(rate.group(1)) if rate else None,
        "px4_line": next((ln for ln in lines if "PX4 mission mode" in ln), None),
        "lines": lines,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="paper_px4,paper")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    res: dict = {"provenance": provenance(), "workers": args.workers, "load_before": load()}
    runs = [reference_s()]
    print("reference", runs, flush=True)
    rows = []
    with tempfile.TemporaryDirectory() as td:
        for name in args.scenarios.split(","):
            r = run_plan(name, args.workers, Path(td))
            r["load"] = load()
            rows.append(r)
            print(json.dumps({k: v for k, v in r.items() if k != "lines"}), flush=True)
    runs.append(reference_s())
    ref = sum(runs) / len(runs)
    for r in rows:
        r["ratio"] = r["wall_s"] / ref
    res.update(reference_runs=runs, reference_s=ref, rows=rows, load_after=load())
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=1))
    print(f"reference {runs[0]:.1f} / {runs[1]:.1f} s, load {res['load_before']} -> {res['load_after']}")
    print("| scenario | wall s | CPU s | / reference | Gamma map | P1 | beams | trajectory | "
          "schedule | compile | re-timed beams | rate |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")

    def f(x):
        return "-" if x is None else f"{x:.1f}"

    for r in rows:
        if r.get("exit"):
            print(f"| {r['scenario']} | exit {r['exit']} after {r['wall_s']:.1f} s: {r['error']} |")
            continue
        print(f"| {r['scenario']} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | {r['ratio']:.2f} | "
              f"{f(r['gamma_map_s'])} | {f(r['hover_s'])} | {f(r['beams_s'])} | "
              f"{f(r['trajectory_s'])} | {f(r['schedule_s'])} | {f(r['compile_s'])} | "
              f"{f(r['retime_s'])} | {r['rate']} |")
    for r in rows:
        if r["px4_line"]:
            print(f"{r['scenario']}: {r['px4_line']}")


if __name__ == "__main__":
    main()
