"""Flights on the PX4-like mock (issue 14): planned vs delivered for kinematic and dynamics-aware plans.

For each scenario row: plan once with ``isac-mission plan`` into ``--plans DIR/<row>`` (reused when
``solution.npz`` is there; the mission files are rewritten from it with the current mapping), start
``python -m sitl_mock`` with PX4 default parameters at ``--speedup``, fly with the real console
script ``isac-mission upload --start --record`` (which sets and verifies ``mission.params`` for a
dynamics-aware plan) and review the recording with ``analysis.flown.review_flight``: delivered =
time average over the plan window of the weighted sum rate at the flown position with the beams in
force. Writes ``benchmarks/results/bench_flight.json``.

    python benchmarks/bench_flight.py [--rows quick_kin,quick_dyn,...] [--plans out/bench] [--speedup 10]

Wind rows (issue 18), ``--wind 8,5,0 --seeds 1 --modes mission,offboard,online,robust``: the
dynamics-aware quick_px4 and paper_px4 plans (``--rows`` from quick_dyn, paper_px4_dyn) flown with
``isac-mission fly`` on sitl-mock with steady wind W m/s (from north), 3 m/s Gauss-Markov gusts and
0.5 m GPS noise, seeded; climb and landing are made faster (outside the plan window) to save
time. Modes: ``mission`` (fly = upload --start), ``mission_online`` (the same with --beams online), ``offboard`` (fly --offboard, the schedule's
beams), ``online`` (fly --offboard --beams online), ``robust`` (the same with --robust-m
``--robust-m``), ``replan`` (fly --offboard --replan --beams online), ``replan_cadence`` (the
same with ``--replan-cadence`` 4 s, env ``BENCH_REPLAN_CADENCE_S``) and ``mission_replan``
(fly --replan in mission mode: the rest uploaded in flight; env ``BENCH_REPLAN_OPTS``, default
``--replan-budget 2``). Delivered and
margin are evaluated at the *true* position (TRUE_NED); for online rows also the schedule's beams
on the same track (the paired gain of the online beams). Writes
``benchmarks/results/bench_flight_wind.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
BIN = Path(sys.executable).parent

#: row -> (scenario file, description); the kinematic variant of paper_px4 is generated.
ROWS = {
    "quick_kin": ("missions/quick.toml", "quick.toml, kinematic (V 30 m/s)"),
    "quick_dyn": ("missions/quick_px4.toml", "quick_px4.toml (V 20, A 3), dynamics-aware"),
    "paper_kin": ("missions/paper.toml", "paper.toml, kinematic (V 30 m/s)"),
    "paper_px4_kin": ("paper_px4_kinematic.toml", "paper_px4.toml without max_accel_mps2, kinematic"),
    "paper_px4_dyn": ("missions/paper_px4.toml", "paper_px4.toml (V 20, A 3), dynamics-aware"),
    "quick_rob05": ("quick_dyn", "quick_px4.toml, beams robust to 0.5 m (plan --robust-m 0.5)"),
    "paper_px4_rob05": ("paper_px4_dyn", "paper_px4.toml, beams robust to 0.5 m (plan --robust-m 0.5)"),
}
#: Robust rows: the base row's plan with robust_schedule(sigma) (what ``plan --robust-m`` saves).
ROBUST_ROWS = {"quick_rob05": 0.5, "paper_px4_rob05": 0.5}


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def scenario_path(row: str, plans: Path) -> Path:
    src = ROWS[row][0]
    if src == "paper_px4_kinematic.toml":
        p = plans / src
        text = (ROOT / "missions/paper_px4.toml").read_text()
        text = "\n".join(ln for ln in text.splitlines() if not ln.startswith("max_accel_mps2"))
        p.write_text(text.replace('name = "paper_px4"', 'name = "paper_px4_kinematic"') + "\n")
        return p
    return ROOT / src


def ensure_plan(row: str, plans: Path, workers: int | None) -> tuple[Path, float | None]:
    """The plan folder of ``row``; plans it if needed. Returns (folder, planning wall time)."""
    from isac_mission.cli import write_plan_outputs
    from isac_mission.flight.compiler import prepare
    from isac_mission.solution import Solution
    d = plans / row
    if row in ROBUST_ROWS and not (d / "solution.npz").is_file():
        from isac_mission.beams.robust import robust_schedule
        base, _ = ensure_plan(ROWS[row][0], plans, workers)
        t0 = time.perf_counter()
        rs = robust_schedule(Solution.load(base), ROBUST_ROWS[row], workers=workers)
        write_plan_outputs(rs, rs.scenario, d, scenario_text=None, compiled=None)
        return d, time.perf_counter() - t0
    if (d / "solution.npz").is_file():
        # the current mapping / compiler (a dynamics-aware plan becomes its predicted flight)
        sol, compiled = prepare(Solution.load(d), workers=workers)
        write_plan_outputs(sol, sol.scenario, d, scenario_text=None, compiled=compiled)
        return d, None
    cmd = [str(BIN / "isac-mission"), "plan", str(scenario_path(row, plans)), "--out", str(d)]
    if workers:
        cmd += ["--workers", str(workers)]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True)
    return d, time.perf_counter() - t0


def _run_on_mock(mock_cmd: list, cmd: list, log_path: Path):
    """Run the ground-station ``cmd`` against a fresh sitl-mock started with ``mock_cmd`` (its
    output to ``log_path``), stopped after; returns (CompletedProcess, wall time of cmd [s])."""
    with open(log_path, "w") as log:
        mock = subprocess.Popen(mock_cmd, stdout=log, stderr=subprocess.STDOUT)
        try:
            t0 = time.perf_counter()
            up = subprocess.run(cmd, capture_output=True, text=True)
            return up, time.perf_counter() - t0
        finally:
            mock.terminate()
            mock.wait(10)


def fly(d: Path, speedup: float) -> dict:
    """Fly ``d/mission.plan`` on a fresh sitl-mock (PX4 defaults) and review the recording."""
    from isac_mission.analysis.flown import review_flight
    from isac_mission.solution import Solution
    plan = json.loads((d / "mission.plan").read_text())
    lat, lon, alt = plan["mission"]["plannedHomePosition"]
    port = _free_port()
    rrd = d / "flight.rrd"
    rrd.unlink(missing_ok=True)
    up, wall = _run_on_mock(
        [sys.executable, "-m", "sitl_mock", "--connect", f"udpin:127.0.0.1:{port}",
         f"--home={lat},{lon},{alt}", "--speedup", str(speedup)],
        [str(BIN / "isac-mission"), "upload", str(d / "mission.plan"), "--connect",
         f"udpout:127.0.0.1:{port}", "--start", "--record", str(rrd)],
        d / "sitl-mock.log")
    if up.returncode != 0:
        raise RuntimeError(f"upload of {d} failed ({up.returncode}): {up.stderr[-2000:]}")
    sol = Solution.load(d)
    r = review_flight(sol, rrd)
    out = {"planned": r.planned, "delivered": r.delivered, "ratio": r.ratio,
           "worst_margin_db": r.worst_margin_db, "max_slot_error_m": r.max_slot_error_m,
           "median_slot_error_m": r.median_slot_error_m, "flight_wall_s": wall,
           "params_set": (d / "mission.params").is_file(),
           "max_accel_mps2": sol.max_accel_mps2}
    if sol.max_accel_mps2 is not None:
        from isac_mission.flight.compiler import compile_mission
        c = compile_mission(sol)
        opt = sol.diagnostics.get("optimiser_avg_weighted_sum_rate")
        if opt is not None:                   # the plan is its predicted flight
            out.update(optimiser_planned=float(opt), delivered_vs_optimiser=r.delivered / float(opt))
        out.update(predicted=c.prediction.delivered, predicted_ratio=c.prediction.ratio,
                   predicted_margin_db=c.prediction.worst_margin_db, waypoints=len(c.waypoints),
                   tolerance_m=c.tolerance_m, params=c.params)
    return out


#: Wind rows: gusts [m/s], GPS noise [m] and the mock's climb/landing speed-ups (outside the plan).
WIND_GUST_MPS = 3.0
WIND_GPS_NOISE_M = 0.5
FAST_CLIMB = ["MPC_Z_VEL_MAX_UP=8", "MPC_Z_V_AUTO_UP=8", "MPC_Z_VEL_MAX_DN=4", "MPC_Z_V_AUTO_DN=4",
              "MPC_LAND_SPEED=3"]
MODES = ("mission", "mission_online", "mission_nearest", "mission_replan", "offboard", "nearest",
         "online", "robust", "replan", "replan_cadence")


#: ``mission_replan``: fly --replan in mission mode (env BENCH_REPLAN_OPTS overrides these).
REPLAN_OPTS = os.environ.get("BENCH_REPLAN_OPTS", "--replan-budget 2").split()
#: ``replan_cadence``: ``replan`` that also re-plans every this many seconds of plan time (the
#: default trigger, 2 % below the plan, rarely fires offboard; env BENCH_REPLAN_CADENCE_S).
REPLAN_CADENCE_S = float(os.environ.get("BENCH_REPLAN_CADENCE_S", "4"))


def fly_wind(d: Path, mode: str, wind_mps: float, seed: int, speedup: float, *,
             beams_rate_hz: float, robust_m: float) -> dict:
    """One wind row: fly ``d`` with ``isac-mission fly`` in ``mode`` and review at the truth."""
    from isac_mission.analysis.flown import review_flight
    from isac_mission.solution import Solution
    plan = json.loads((d / "mission.plan").read_text())
    lat, lon, alt = plan["mission"]["plannedHomePosition"]
    port = _free_port()
    rrd = d / f"flight_{mode}_w{wind_mps:g}_s{seed}.rrd"
    rrd.unlink(missing_ok=True)
    mock_cmd = [sys.executable, "-m", "sitl_mock", "--connect", f"udpin:127.0.0.1:{port}",
                f"--home={lat},{lon},{alt}", "--speedup", str(speedup), "--seed", str(seed),
                "--wind-mps", str(wind_mps), "--gust-mps", str(WIND_GUST_MPS),
                "--gps-noise-m", str(WIND_GPS_NOISE_M)]
    for p in FAST_CLIMB:
        mock_cmd += ["--param", p]
    cmd = [str(BIN / "isac-mission"), "fly", str(d), "--connect", f"udpout:127.0.0.1:{port}",
           "--record", str(rrd)]
    if mode in ("replan", "replan_cadence"):
        cmd += ["--offboard", "--replan", "--beams", "online", "--beams-rate-hz", str(beams_rate_hz)]
        if mode == "replan_cadence":
            cmd += ["--replan-cadence", f"{REPLAN_CADENCE_S:g}"]
    elif mode == "mission_replan":
        cmd += ["--replan", *REPLAN_OPTS]
    elif not mode.startswith("mission"):
        cmd += ["--offboard", "--rate-hz", "50"]
    if mode in ("online", "robust", "mission_online"):
        cmd += ["--beams", "online", "--beams-rate-hz", str(beams_rate_hz)]
    if mode in ("nearest", "mission_nearest"):
        cmd += ["--beams", "nearest"]
    if mode == "robust":
        cmd += ["--robust-m", str(robust_m)]
    up, wall = _run_on_mock(mock_cmd, cmd, rrd.with_suffix(".mock.log"))
    if up.returncode != 0:
        raise RuntimeError(f"fly {mode} of {d} failed ({up.returncode}): {up.stderr[-2000:]}")
    sol = Solution.load(d)
    r = review_flight(sol, rrd)
    est = review_flight(sol, rrd, use_truth=False)
    online = next((ln for ln in up.stderr.splitlines()
                   if ln.startswith(("online beams:", "beams by position:"))), None)
    replans = next((ln for ln in up.stderr.splitlines() if ln.startswith("re-plans:")), None)
    nominal = float(sol.diagnostics.get("nominal_avg_weighted_sum_rate", r.planned))
    return {"mode": mode, "wind_mps": wind_mps, "seed": seed, "planned": r.planned,
            "nominal_planned": nominal, "ratio_vs_nominal": r.delivered / nominal,
            "robust_sigma_m": sol.diagnostics.get("robust_sigma_m"),
            "delivered": r.delivered, "ratio": r.ratio, "worst_margin_db": r.worst_margin_db,
            "position_source": r.position_source, "beams_source": r.beams_source,
            "schedule_beams_delivered": r.delivered_schedule,
            "schedule_beams_ratio": r.delivered_schedule / r.planned,
            "schedule_beams_worst_margin_db": r.worst_margin_schedule_db,
            "online_updates": r.online_updates, "online_summary": online,
            "replans_applied": r.replans_applied, "replan_summary": replans,
            "replan_opts": " ".join(REPLAN_OPTS) if mode == "mission_replan" else None,
            "delivered_at_estimate": est.delivered, "margin_at_estimate_db": est.worst_margin_db,
            "max_slot_error_m": r.max_slot_error_m, "median_slot_error_m": r.median_slot_error_m,
            "flight_wall_s": wall, "beams_rate_hz": beams_rate_hz,
            "robust_m": robust_m if mode == "robust" else 0.0}


def main_wind(args) -> None:
    from benchmarks.common import load, provenance
    out = args.out if args.out.name != "bench_flight.json" else args.out.with_name("bench_flight_wind.json")
    results = json.loads(out.read_text()) if out.is_file() else {}
    folders: dict = {}
    for wind in (float(w) for w in args.wind.split(",")):
        for seed in (int(x) for x in args.seeds.split(",")):
            for row in args.rows.split(","):
                if row not in folders:           # mission files rewritten once per run
                    folders[row] = ensure_plan(row, args.plans, args.workers)[0]
                d = folders[row]
                for mode in args.modes.split(","):
                    key = f"{row}/w{wind:g}/s{seed}/{mode}"
                    if key in results and not args.redo:
                        continue
                    try:
                        r = fly_wind(d, mode, wind, seed, args.speedup, beams_rate_hz=args.beams_rate_hz,
                                     robust_m=args.robust_m)
                    except RuntimeError as exc:
                        print(f"{key}: {exc}", flush=True)
                        continue
                    r.update(row=row, speedup=args.speedup, load=load(), provenance=provenance())
                    results[key] = r
                    print(f"{key:34s} delivered/planned {100 * r['ratio']:5.1f} %  "
                          f"(/ nominal plan {100 * r['ratio_vs_nominal']:5.1f} %)  worst margin "
                          f"{r['worst_margin_db']:+6.2f} dB  (schedule beams same track "
                          f"{100 * r['schedule_beams_ratio']:5.1f} %, {r['schedule_beams_worst_margin_db']:+.2f} dB)"
                          f"  slot error max {r['max_slot_error_m']:.1f} m", flush=True)
                    out.write_text(json.dumps(results, indent=2, default=float) + "\n")


def wind_table(results: dict) -> str:
    """Markdown: one line per plan row, wind and mode; per seed delivered/planned, worst margin
    and slot-time error max, then the mean / minimum over the seeds."""
    groups: dict = {}
    for key, r in results.items():
        row, w, s, mode = key.split("/")
        groups.setdefault((row, float(w[1:]), mode), []).append((int(s[1:]), r))
    lines = ["| plan | wind m/s | mode | per seed: delivered / planned, worst margin, slot error max, "
             "[schedule by time on the same track] | mean delivered / planned | worst margin (all seeds) "
             "| load |", "|---|---|---|---|---|---|---|"]
    for (row, w, mode), rs in sorted(groups.items(), key=lambda x: (x[0][0], -x[0][1], MODES.index(x[0][2]))):
        rs.sort()
        cells = []
        for seed, r in rs:
            c = f"s{seed}: {100 * r['ratio']:.1f} %, {r['worst_margin_db']:+.2f} dB, {r['max_slot_error_m']:.1f} m"
            if r.get("beams_source", "schedule") != "schedule":
                c += f" [{100 * r['schedule_beams_ratio']:.1f} %, {r['schedule_beams_worst_margin_db']:+.2f} dB]"
            cells.append(c)
        mean = np.mean([r["ratio"] for _, r in rs])
        worst = min(r["worst_margin_db"] for _, r in rs)
        loads = ", ".join(r["load"].split("/")[0] for _, r in rs)
        lines.append(f"| {row} | {w:g} | {mode} | {'; '.join(cells)} | {100 * mean:.1f} % | {worst:+.2f} dB | {loads} |")
    return "\n".join(lines)


def main() -> None:
    from benchmarks.common import load, provenance
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", default=",".join(ROWS))
    ap.add_argument("--plans", type=Path, default=ROOT / "out" / "bench")
    ap.add_argument("--speedup", type=float, default=10.0)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks/results/bench_flight.json")
    ap.add_argument("--wind", default=None, help="wind rows: steady wind speeds [m/s], e.g. 8,5,0")
    ap.add_argument("--seeds", default="1")
    ap.add_argument("--modes", default="mission,offboard,online,robust")
    ap.add_argument("--beams-rate-hz", type=float, default=2.0)
    ap.add_argument("--robust-m", type=float, default=0.7)
    ap.add_argument("--redo", action="store_true", help="fly rows already in the results again")
    ap.add_argument("--table", action="store_true", help="print the wind results as a table and exit")
    args = ap.parse_args()
    if args.table:
        out = args.out if args.out.name != "bench_flight.json" else args.out.with_name("bench_flight_wind.json")
        print(wind_table(json.loads(out.read_text())))
        return
    args.plans.mkdir(parents=True, exist_ok=True)
    if args.wind is not None:
        if args.rows == ",".join(ROWS):
            args.rows = "quick_dyn,paper_px4_dyn"
        main_wind(args)
        return
    results = json.loads(args.out.read_text()) if args.out.is_file() else {}
    for row in args.rows.split(","):
        d, plan_s = ensure_plan(row, args.plans, args.workers)
        r = fly(d, args.speedup)
        r.update(row=row, scenario=ROWS[row][1], planning_wall_s=plan_s, speedup=args.speedup,
                 load=load(), provenance=provenance())
        results[row] = r
        print(f"{row:14s} planned {r['planned']:.3f}  delivered {r['delivered']:.3f} "
              f"({100 * r['ratio']:.1f} %)  worst margin {r['worst_margin_db']:+.2f} dB  "
              f"slot error max {r['max_slot_error_m']:.1f} m"
              + (f"  [predicted {100 * r['predicted_ratio']:.1f} %]" if "predicted_ratio" in r else "")
              + (f"  [optimiser's schedule {r['optimiser_planned']:.3f}: delivered "
                 f"{100 * r['delivered_vs_optimiser']:.1f} % of it]" if "optimiser_planned" in r else ""),
              flush=True)
        args.out.write_text(json.dumps(results, indent=2, default=float) + "\n")


if __name__ == "__main__":
    os.environ.setdefault("MAVLINK20", "1")
    main()
