"""Mobile UAV (P2, Algorithm 1): wall time, its split, and the benchmarks it is compared with.

Parts (``--part``, default all):

* ``paper``   paper.toml ISAC plan, ``method="fast"``, ``--workers`` processes (2 = the
              machine), from scratch: Gamma_max map, P1 hover point for the initial trajectory,
              beams per round, trajectory model solves. Then the FHF and SF benchmarks (FHF
              reuses the hover point) and the paper's literal Algorithm 1
              (``acceptance="fixed-beams"``) from the same start.
* ``scaling`` the same plan for N in {10, 25, 50, 100} slots with T = 25 s kept (V_max dt =
              75, 30, 15, 7.5 m); the P1 hover point is computed once and passed in (it does
              not depend on N), every plan builds its own Gamma_max map.
* ``sdr``     the paper.toml plan with ``method="sdr"`` (the paper's SCA + SDR per slot) from
              the same hover point; compared with the fast plan's objective. Long.
* ``quick``   (``--quick``) every design on quick.toml, from scratch, for a fast smoke run.

Wall times on the shared 2-core machine depend on its load (recorded before/after each run);
CPU time (this process + its pool workers) is reported next to them.

Results go to ``benchmarks/results/bench_mobile.json`` (merged per part) and a markdown table on
stdout; ``--results-md`` writes that table into benchmarks/RESULTS.md only if that file does
not exist yet.

    .venv/bin/python benchmarks/bench_mobile.py --part paper
    .venv/bin/python benchmarks/bench_mobile.py --part scaling
    .venv/bin/python benchmarks/bench_mobile.py --part sdr          # run in the background
    .venv/bin/python benchmarks/bench_mobile.py --quick             # quick.toml, ~1 min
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
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
os.environ.setdefault("ISAC_NO_PROGRESS", "1")

from common import cpu_s, load, provenance  # noqa: E402
from isac_mission import load_scenario  # noqa: E402
from isac_mission.planning.trajectory import plan_mobile  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "bench_mobile.json"


def split(sol) -> dict:
    t = sol.extra.get("timing", {})
    beams = t.get("beams_s", [])
    beams = beams if isinstance(beams, list) else [beams]
    traj = t.get("trajectory_s", [])
    solved = sol.extra.get("beam_problems_per_round") or []
    return {"total_s": sol.solve_s, "gamma_map_s": t.get("gamma_map_s", 0.0),
            "beam_problems": int(sum(solved)),
            "beam_problems_round0": int(solved[0]) if solved else 0,
            "hover_s": t.get("hover_s", 0.0), "init_s": t.get("init_s", 0.0),
            "fp2_s": t.get("fp2_s", 0.0), "beam_rounds": len(beams),
            "beams_s": float(sum(beams)), "beams_round0_s": float(beams[0]) if beams else 0.0,
            "trajectory_s": float(sum(traj)), "trajectory_solves": len(traj)}


def record(label: str, sol, t_wall: float, load_before: str, cpu: float) -> dict:
    r = {"label": label, "design": sol.design, "N": sol.N, "slot_s": sol.slot_s, "cpu_s": cpu,
         "objective": sol.avg_weighted_sum_rate, "history": list(sol.history),
         "iterations": sol.iterations, "stopped": sol.extra.get("stopped"),
         "wall_s": t_wall, "load_before": load_before, "load_after": load(),
         "provenance": provenance(),
         "violations": sol.violations(), **split(sol),
         "method": sol.extra.get("method"), "acceptance": sol.extra.get("acceptance"),
         "hover_point_m": (sol.extra.get("init") or {}).get("hover_point_m")
         or sol.extra.get("hover_point_m")}
    print(f"{label}: {t_wall:.1f} s, CPU {cpu:.1f} s (load {load_before} .. "
          f"{r['load_after']}), objective "
          f"{r['objective']:.4f} bps/Hz, {r['iterations']} outer iterations ({r['stopped']}); "
          f"map {r['gamma_map_s']:.1f} s, P1 {r['hover_s']:.1f} s, beams {r['beams_s']:.1f} s "
          f"in {r['beam_rounds']} rounds, trajectory {r['trajectory_s']:.2f} s"
          + (f"; VIOLATIONS {r['violations']}" if r["violations"] else ""), flush=True)
    return r


def run(label: str, sc, design: str, **kw) -> tuple[dict, object]:
    lb = load()
    c0 = cpu_s()
    t0 = time.perf_counter()
    sol = plan_mobile(sc, design, **kw)
    t = time.perf_counter() - t0
    r = record(label, sol, t, lb, cpu_s() - c0)
    r["workers"] = kw.get("workers")
    return r, sol


def part_quick(workers: int) -> dict:
    sc = load_scenario(ROOT / "missions" / "quick.toml")
    out = {}
    for design in ("isac", "comm-only", "sensing-only", "straight", "fly-hover-fly"):
        out[design], _ = run(f"quick {design}", sc, design, method="fast", workers=workers)
    return out


def part_paper(workers: int) -> dict:
    sc = load_scenario(ROOT / "missions" / "paper.toml")
    isac, sol = run("paper isac fast (from scratch)", sc, "isac", method="fast", workers=workers)
    hover = np.asarray(sol.extra["init"]["hover_point_m"])
    fhf, _ = run("paper fly-hover-fly", sc, "fly-hover-fly", method="fast", workers=workers,
                 init=hover)
    sf, _ = run("paper straight", sc, "straight", method="fast", workers=workers)
    lit, _ = run("paper isac fast, acceptance=fixed-beams (paper literal)", sc, "isac",
                 method="fast", workers=workers, init=hover, acceptance="fixed-beams")
    return {"isac": isac, "fly-hover-fly": fhf, "straight": sf, "isac_fixed_beams": lit,
            "hover_point_m": hover.tolist()}


def part_scaling(workers: int, hover: list | None) -> dict:
    sc = load_scenario(ROOT / "missions" / "paper.toml")
    if hover is None:
        from isac_mission import plan_hover
        from isac_mission.planning.trajectory import choose_hover_point
        hover = choose_hover_point(sc, plan_hover(sc, "isac", workers=workers)).tolist()
    rows = []
    for n in (10, 25, 50, 100):
        scn = sc.replace(slots=n)           # T = 25 s kept: V_max dt = 750 / n m
        r, _ = run(f"paper isac N={n} (T={scn.duration_s:g} s, V dt={scn.max_step_m:g} m)",
                   scn, "isac", method="fast", workers=workers, init=np.asarray(hover))
        rows.append(r)
    return {"rows": rows, "hover_point_m": hover}


def part_sdr(workers: int, hover: list | None, fast_objective: float | None) -> dict:
    sc = load_scenario(ROOT / "missions" / "paper.toml")
    if hover is None:
        raise SystemExit("run --part paper first (the sdr run reuses its hover point)")
    r, _ = run("paper isac sdr", sc, "isac", method="sdr", workers=workers,
               init=np.asarray(hover))
    if fast_objective is not None:
        r["relative_to_fast"] = (r["objective"] - fast_objective) / fast_objective
        print(f"sdr vs fast: {100 * r['relative_to_fast']:+.3f} %")
    return r


def warm_slot_line(r: dict) -> list[str]:
    """The per-problem time of the warm-started per-slot solves (rounds >= 1), if recorded."""
    if not (r.get("beam_problems") and r.get("workers")):
        return []
    n_warm = r["beam_problems"] - r["beam_problems_round0"]
    s_warm = r["beams_s"] - r["beams_round0_s"]
    return [f"* Per-slot beam problems warm-started from the previous round (rounds >= 1 and "
            f"trust-region trials): {n_warm} problems in {s_warm:.1f} s on {r['workers']} "
            f"workers, i.e. at most {s_warm * r['workers'] / max(1, n_warm):.3f} s per problem "
            f"(an upper bound: idle workers count); round 0 (cold): "
            f"{r['beam_problems_round0']} problems in {r['beams_round0_s']:.1f} s."]


def table(res: dict) -> str:
    lines = []
    p = res.get("paper")
    if p:
        i = p["isac"]
        lines += ["### Mobile UAV (P2): `plan_mobile` on paper.toml (K=8, M=12, J=18, N=25, T=25 s)",
                  "",
                  f"2 cores, `method=\"fast\"`, {i.get('provenance', 'commit not recorded')}; "
                  f"load average (1/5/15 min) before/after {i['load_before']} / "
                  f"{i['load_after']}.",
                  "",
                  "| run | wall [s] | CPU [s] | Gamma_max map [s] | P1 hover [s] | "
                  "beams [s] (rounds) | trajectory [s] (solves) | objective [bps/Hz] | outer it. |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for key in ("isac", "isac_fixed_beams", "fly-hover-fly", "straight"):
            r = p[key]
            lines.append(f"| {r['label']} | {r['wall_s']:.1f} | {r.get('cpu_s', 0):.1f} | "
                         f"{r['gamma_map_s']:.1f} | "
                         f"{r['hover_s']:.1f} | {r['beams_s']:.1f} ({r['beam_rounds']}) | "
                         f"{r['trajectory_s']:.2f} ({r['trajectory_solves']}) | "
                         f"{r['objective']:.4f} | {r['iterations']} |")
        lines.append("")
        lines.append("ISAC history: " + ", ".join(f"{x:.3f}" for x in i["history"]))
        lines.append("")
        lit = p["isac_fixed_beams"]
        lines += [
            f"* The plan from scratch spends {i['hover_s']:.0f} s of {i['wall_s']:.0f} s in the "
            f"P1 search for the initial hover point (`plan_hover`, the paper's start), "
            f"{i['gamma_map_s']:.0f} s in the Gamma_max map (grid points inside the reachable "
            f"ellipse only), {i['beams_s']:.0f} s in {i['beam_rounds']} rounds of per-slot "
            f"beams (round 0 cold: {i['beams_round0_s']:.0f} s) and {i['trajectory_s']:.1f} s "
            f"in the convex trajectory models. CPU time (all processes) is the less "
            f"load-dependent figure.",
            *warm_slot_line(i),
            f"* ISAC gains {100 * (i['objective'] / p['fly-hover-fly']['objective'] - 1):.2f} % "
            f"over FHF and {100 * (i['objective'] / p['straight']['objective'] - 1):.1f} % over "
            f"SF. The paper's literal Algorithm 1 (`acceptance=\"fixed-beams\"`) stops at its "
            f"start ({lit['stopped']}): with the beams fixed, P7 is peaked at the current "
            f"trajectory within centimetres (interference nulls), so no trust-region step is "
            f"accepted; the default judges trials with re-optimised beams.",
            ""]
    s = res.get("scaling")
    if s:
        lines += ["Time vs N (T = 25 s kept, so V_max dt = 750 / N m; the P1 hover point is "
                  "computed once and passed in, each plan builds its own Gamma_max map):", "",
                  "| N | V_max dt [m] | wall [s] | CPU [s] | map [s] | beams [s] (rounds) | "
                  "trajectory [s] (solves) | objective | outer it. |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for r in s["rows"]:
            lines.append(f"| {r['N']} | {750.0 / r['N']:g} | {r['wall_s']:.1f} | "
                         f"{r.get('cpu_s', 0):.1f} | "
                         f"{r['gamma_map_s']:.1f} | {r['beams_s']:.1f} ({r['beam_rounds']}) | "
                         f"{r['trajectory_s']:.2f} ({r['trajectory_solves']}) | "
                         f"{r['objective']:.4f} | {r['iterations']} |")
        lines.append("")
    d = res.get("sdr")
    if d:
        rel = d.get("relative_to_fast")
        lines += [f"`method=\"sdr\"` (same hover point, {d.get('workers', 2)} worker(s), load "
                  f"{d['load_before']} .. "
                  f"{d['load_after']}): {d['wall_s']:.0f} s wall, {d['cpu_s']:.0f} s CPU "
                  f"(map {d['gamma_map_s']:.0f} s, beams {d['beams_s']:.0f} s in "
                  f"{d['beam_rounds']} rounds), {d['iterations']} outer iterations, objective "
                  f"{d['objective']:.4f} bps/Hz"
                  + (f" ({100 * rel:+.3f} % vs fast)" if rel is not None else ""), ""]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=("all", "paper", "scaling", "sdr", "table"), default="all")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="quick.toml only (every design)")
    ap.add_argument("--results-md", action="store_true",
                    help="write the table into benchmarks/RESULTS.md if it does not exist")
    args = ap.parse_args()
    res = json.loads(OUT.read_text()) if OUT.exists() else {}
    hover = (res.get("paper") or {}).get("hover_point_m")
    if args.quick:
        res["quick"] = part_quick(args.workers)
        OUT.parent.mkdir(parents=True, exist_ok=True)
        OUT.write_text(json.dumps(res, indent=2) + "\n")
        return
    if args.part in ("all", "paper"):
        res["paper"] = part_paper(args.workers)
        hover = res["paper"]["hover_point_m"]
    if args.part in ("all", "scaling"):
        res["scaling"] = part_scaling(args.workers, hover)
    if args.part in ("all", "sdr"):
        fast = res["paper"]["isac"]["objective"] if res.get("paper") else None
        res["sdr"] = part_sdr(args.workers, hover, fast)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(res, indent=2) + "\n")
    md = table(res)
    print(md)
    if args.results_md:
        path = ROOT / "benchmarks" / "RESULTS.md"
        if path.exists():
            print(f"{path} exists: not touched (merge the table above by hand)")
        else:
            path.write_text("# Benchmark results\n\n" + md + "\n")


if __name__ == "__main__":
    main()
