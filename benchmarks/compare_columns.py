"""Columns vs fast (and sdr) on random paper.toml locations: objective gap and exact constraints.

For each M in ``--antennas`` (default 12, 20): ``--locations`` random feasible locations (the
seed of bench_beamforming.py); both methods from the same cold start; the columns beams'
power, gains and R_s PSD recomputed with channel.py; gap = (fast - columns) / fast in %
(negative = columns better). ``--sdr N`` also runs sdr on the first N locations.

    .venv/bin/python benchmarks/compare_columns.py --locations 50 --json benchmarks/results/compare_columns.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for p in (str(ROOT), str(ROOT / "benchmarks")):
    if p not in sys.path:
        sys.path.insert(0, p)
os.environ.setdefault("ISAC_NO_PROGRESS", "1")

from isac_mission import beams as bf, load_scenario  # noqa: E402
from isac_mission.model import channel as ch  # noqa: E402

from bench_beamforming import SEED, draw_locations  # noqa: E402
from common import load, provenance  # noqa: E402


def violations(sc, q, w, R) -> dict:
    a = ch.steering(q, sc.targets_m, sc.M, sc.spacing_wavelengths, sc.altitude_m)
    thr = ch.sensing_thresholds(q, sc.targets_m, sc.altitude_m, sc.gamma)
    g = ch.beampattern_gains(a, w, R)
    return {"power_excess_w": float(ch.transmit_power(w, R) - sc.max_power_w),
            "gain_shortfall_rel": float(np.max((thr - g) / thr)),
            "min_eig_rel": float(np.linalg.eigvalsh(R).min() / sc.max_power_w)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--antennas", default="12,20")
    ap.add_argument("--locations", type=int, default=50)
    ap.add_argument("--sdr", type=int, default=0)
    ap.add_argument("--sdr-max-m", type=int, default=12, help="sdr only up to this M (slow)")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--starts-if-worse", type=int, default=4,
                    help="re-run columns with this many starts (multi-start) where it ends "
                         "more than 0.5 %% below fast")
    ap.add_argument("--summary-of", type=Path,
                    help="only print the summary of a JSON written by an earlier (stopped) run")
    args = ap.parse_args(argv)
    if args.summary_of:
        summarise(json.loads(args.summary_of.read_text())["rows"])
        return 0
    sc0 = load_scenario(ROOT / "missions" / "paper.toml")
    print(f"# compare_columns: {os.cpu_count()} cores, load {load()}; {provenance()}", flush=True)
    rows = []
    for M in [int(x) for x in args.antennas.split(",")]:
        sc = sc0.replace(antennas=M)
        qs, _ = draw_locations(sc, args.locations, SEED)
        for i, q in enumerate(qs):
            t0 = time.perf_counter(); f = bf.optimize_beams(sc, q, method="fast")
            t1 = time.perf_counter(); c = bf.optimize_beams(sc, q, method="columns")
            t2 = time.perf_counter()
            row = {"M": M, "q": q.tolist(), "fast_obj": f.objective, "cols_obj": c.objective,
                   "fast_s": t1 - t0, "cols_s": t2 - t1, "fast_iter": f.iterations,
                   "cols_iter": c.iterations, "cols_status": c.status,
                   "gap_pct": 100 * (f.objective - c.objective) / f.objective,
                   **violations(sc, q, c.w, c.R)}
            if row["gap_pct"] > 0.5 and args.starts_if_worse > 1:
                t3 = time.perf_counter()
                c2 = bf.optimize_beams(sc, q, method="columns", starts=args.starts_if_worse)
                row.update(ms_obj=c2.objective, ms_s=time.perf_counter() - t3,
                           ms_gap_pct=100 * (f.objective - c2.objective) / f.objective,
                           **{f"ms_{k}": v for k, v in violations(sc, q, c2.w, c2.R).items()})
            if i < args.sdr and M <= args.sdr_max_m:
                s = bf.optimize_beams(sc, q, method="sdr")
                row.update(sdr_obj=s.objective,
                           sdr_gap_pct=100 * (s.objective - c.objective) / s.objective)
            rows.append(row)
            if args.json:      # after every row: a run stopped early keeps what it measured
                args.json.write_text(json.dumps({"rows": rows, "load_now": load()}, indent=1))
            print(f"M={M} {i + 1:2d} q=({q[0]:6.1f},{q[1]:6.1f}) fast {f.objective:.5f} "
                  f"{row['fast_s']:.1f}s/{f.iterations}it columns {c.objective:.5f} "
                  f"{row['cols_s']:.1f}s/{c.iterations}it {c.status} gap {row['gap_pct']:+.4f}%"
                  + (f" sdr gap {row['sdr_gap_pct']:+.4f}%" if "sdr_obj" in row else "")
                  + (f" multi-start gap {row['ms_gap_pct']:+.4f}%" if "ms_obj" in row else "")
                  + f" power+{row['power_excess_w']:.1e} gain-{row['gain_shortfall_rel']:.1e} "
                  f"eig {row['min_eig_rel']:.1e} load {load()}", flush=True)
    print()
    summarise(rows)
    if args.json:
        args.json.write_text(json.dumps({"rows": rows, "load_end": load()}, indent=1))
    return 0


def summarise(rows: list[dict]) -> None:
    for M in sorted({r["M"] for r in rows}):
        rs = [r for r in rows if r["M"] == M]
        gaps = [r["gap_pct"] for r in rs]
        print(f"M={M}: {len(rs)} locations, gap columns vs fast [%] min {min(gaps):+.4f} median "
              f"{statistics.median(gaps):+.4f} max {max(gaps):+.4f}; > 0.5 %: "
              f"{sum(g > 0.5 for g in gaps)}; worst power excess "
              f"{max(r['power_excess_w'] for r in rs):.1e} W, worst gain shortfall "
              f"{max(r['gain_shortfall_rel'] for r in rs):.1e} (relative), min eig(R_s)/P_max "
              f"{min(r['min_eig_rel'] for r in rs):.1e}; median time fast "
              f"{statistics.median(r['fast_s'] for r in rs):.2f} s, columns "
              f"{statistics.median(r['cols_s'] for r in rs):.2f} s")
        ms = [r for r in rs if "ms_gap_pct" in r]
        if ms:
            after = ", ".join(f"{r['ms_gap_pct']:+.4f}" for r in ms)
            print(f"  multi-start on {len(ms)}: gap after [%] {after}")
        sd = [r["sdr_gap_pct"] for r in rs if "sdr_gap_pct" in r]
        if sd:
            print(f"  vs sdr on {len(sd)}: gap [%] {', '.join(f'{g:+.4f}' for g in sd)}")


if __name__ == "__main__":
    raise SystemExit(main())
