"""Beamforming at one location (P3): fast vs SDR vs the straightforward baseline.

On ``--locations`` random feasible locations of paper.toml (fixed seed; drawn uniformly in the
search area, kept when Gamma_max(q) >= Gamma) it measures, in one run:

* objective gap of ``method="fast"`` against ``method="sdr"`` (the paper's SCA + SDR), in %,
  positive = fast lower;
* wall time per location of fast cold (own start), fast warm (warm-started from the fast
  solution at a feasible location 20 m away, solved untimed first), sdr, and the baseline
  (``benchmarks/baseline_sca.py``: problem rebuilt every iteration with cvxpy Hermitian
  variables) on the first ``--baseline`` locations only (it is slow). The baseline runs twice
  there: plain (Clarabel defaults, untimed: how often it fails) and timed with retries of a
  SolverError under the package's solver settings (so that it reaches the stopping rule);
* SCA iterations, and speed-up ratios between them.

Every timed call is a full ``optimize_beams`` call including its sensing SDP (min_sensing_power);
each cvxpy problem is built and compiled once before timing (lru-cached in the package). Fast
timings are repeated ``--repeat`` times per location and the median is kept; the load average is
recorded before and after.

    .venv/bin/python benchmarks/bench_beamforming.py                 # 50 locations, ~25 min
    .venv/bin/python benchmarks/bench_beamforming.py --quick         # 6 locations, ~2 min
    .venv/bin/python benchmarks/bench_beamforming.py --profile-only  # cProfile of the fast method
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import math
import os
import pstats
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

from isac_mission import load_scenario  # noqa: E402
from isac_mission import beams as bf  # noqa: E402

from baseline_sca import baseline_sca  # noqa: E402
from common import load, provenance  # noqa: E402

SEED = 20240607
WARM_DISTANCE_M = 20.0


def draw_locations(sc, n: int, seed: int = SEED) -> tuple[np.ndarray, int]:
    """n feasible locations (Gamma_max >= Gamma) and how many draws it took."""
    rng = np.random.default_rng(seed)
    lo = np.array([sc.search_x_m[0], sc.search_y_m[0]])
    hi = np.array([sc.search_x_m[1], sc.search_y_m[1]])
    out, draws = [], 0
    while len(out) < n:
        q = rng.uniform(lo, hi)
        draws += 1
        if bf.min_sensing_power(sc, q, "fast").gamma_max >= sc.gamma:
            out.append(q)
    return np.array(out), draws


def neighbour(sc, q: np.ndarray, rng, method: str = "fast") -> np.ndarray:
    """A feasible location WARM_DISTANCE_M from q inside the search area (Gamma_max by ``method``)."""
    lo = np.array([sc.search_x_m[0], sc.search_y_m[0]])
    hi = np.array([sc.search_x_m[1], sc.search_y_m[1]])
    for _ in range(50):
        phi = rng.uniform(0, 2 * np.pi)
        p = q + WARM_DISTANCE_M * np.array([math.cos(phi), math.sin(phi)])
        if np.all(p >= lo) and np.all(p <= hi) and \
                bf.min_sensing_power(sc, p, method).gamma_max >= sc.gamma:
            return p
    raise RuntimeError(f"no feasible neighbour of {q}")


def timed(fn, repeat: int):
    """(median wall time, median CPU time of this process, last result) of ``repeat`` calls.

    CPU time (user + system, all threads) is far less sensitive than wall time to the other
    processes on a shared machine; both are reported.
    """
    ts, cs, res = [], [], None
    for _ in range(repeat):
        c0, t0 = time.process_time(), time.perf_counter()
        res = fn()
        ts.append(time.perf_counter() - t0)
        cs.append(time.process_time() - c0)
    return statistics.median(ts), statistics.median(cs), res


def stats(xs) -> tuple[float, float, float]:
    xs = [x for x in xs if x is not None and np.isfinite(x)]
    if not xs:
        return (math.nan,) * 3
    return float(min(xs)), float(statistics.median(xs)), float(max(xs))


def run(sc, n: int, n_base: int, repeat: int, seed: int = SEED, n_unscaled: int = 0,
        log=print, sdr_from: dict | None = None) -> dict:
    t_all = time.perf_counter()
    load0 = load()
    qs, draws = draw_locations(sc, n, seed)
    log(f"# {n} feasible locations from {draws} draws (seed {seed}); load {load0}")
    # Build and compile every cached problem once (not timed).
    bf.optimize_beams(sc, qs[0], method="fast")
    if not sdr_from:
        bf.optimize_beams(sc, qs[0], method="sdr", max_iter=1)
    rng = np.random.default_rng(seed + 1)
    rows = []
    for i, q in enumerate(qs):
        row: dict = {"q": q.tolist(), "gamma_max_db": bf.min_sensing_power(sc, q).gamma_max_db,
                     "load_before": load()}
        t, c, r = timed(lambda: bf.optimize_beams(sc, q, method="fast"), repeat)
        row.update(fast_s=t, fast_cpu=c, fast_obj=r.objective, fast_iter=r.iterations, fast_status=r.status)
        p = neighbour(sc, q, rng)
        nb = bf.optimize_beams(sc, p, method="fast")
        t, c, r = timed(lambda: bf.optimize_beams(sc, q, method="fast", warm=(nb.w, nb.R)),
                        repeat)
        row.update(warm_from=p.tolist(), warm_s=t, warm_cpu=c, warm_obj=r.objective, warm_iter=r.iterations,
                   warm_status=r.status)
        prev = sdr_from.get((round(q[0], 6), round(q[1], 6))) if sdr_from else None
        if prev is not None:
            row.update({k: prev[k] for k in ("sdr_s", "sdr_cpu", "sdr_obj", "sdr_iter",
                                             "sdr_status")}, sdr_reused=True)
        else:
            t, c, r = timed(lambda: bf.optimize_beams(sc, q, method="sdr"), 1)
            row.update(sdr_s=t, sdr_cpu=c, sdr_obj=r.objective, sdr_iter=r.iterations,
                       sdr_status=r.status)
        if i < n_base:
            # Plain (Clarabel defaults, no retry): how often the straightforward code fails.
            try:
                r = baseline_sca(sc, q)
                row.update(plain_status=r.status, plain_iter=r.iterations, plain_obj=r.objective,
                           plain_s=r.solve_s)
            except Exception as exc:
                row.update(plain_status=f"{type(exc).__name__} at iteration 1")
            # Timed: with retries on SolverError, so that it runs to the stopping rule.
            try:
                t, c, r = timed(lambda: baseline_sca(sc, q, retry=True), 1)
                row.update(base_s=t, base_cpu=c, base_obj=r.objective, base_iter=r.iterations,
                           base_status=r.status, base_solver_s=r.solver_s, base_build_s=r.build_s,
                           base_inaccurate=r.inaccurate, base_errors=r.solver_errors)
            except Exception as exc:  # the baseline is allowed to fail; record how
                row.update(base_error=f"{type(exc).__name__}: {str(exc).splitlines()[0]}")
        if i < n_unscaled:
            try:
                r = baseline_sca(sc, q, scaling="none")
                row.update(raw_obj=r.objective, raw_iter=r.iterations, raw_status=r.status,
                           raw_inaccurate=r.inaccurate)
            except Exception as exc:
                row.update(raw_error=f"{type(exc).__name__}: {str(exc).splitlines()[0]}")
        row["gap_pct"] = 100.0 * (row["sdr_obj"] - row["fast_obj"]) / row["sdr_obj"]
        row["warm_gap_pct"] = 100.0 * (row["sdr_obj"] - row["warm_obj"]) / row["sdr_obj"]
        row["load_after"] = load()
        rows.append(row)
        log(f"{i + 1:3d} q=({q[0]:6.1f},{q[1]:6.1f}) fast {row['fast_s']:.2f}s/{row['fast_iter']}it "
            f"warm {row['warm_s']:.2f}s/{row['warm_iter']}it sdr {row['sdr_s']:.1f}s/"
            f"{row['sdr_iter']}it gap {row['gap_pct']:+.4f}% warm-gap {row['warm_gap_pct']:+.4f}%"
            + (f" plain-base {row.get('plain_status')}" if "plain_status" in row else "")
            + (f" base {row['base_s']:.1f}s/{row['base_iter']}it ({row['base_status']}, "
               f"{row['base_errors']} retried, "
               f"obj {row['base_obj']:.4f} vs sdr {row['sdr_obj']:.4f})" if "base_s" in row else "")
            + (f" base {row['base_error']}" if "base_error" in row else "")
            + f" load {row['load_after']}")
    return {"scenario": sc.name, "seed": seed, "draws": draws, "repeat": repeat,
            "load_start": load0, "load_end": load(), "wall_s": time.perf_counter() - t_all,
            "rows": rows}


def summary(res: dict) -> str:
    rows = res["rows"]
    col = lambda k, rs=rows: [r.get(k) for r in rs]  # noqa: E731
    base = [r for r in rows if "base_s" in r]
    out = []
    if any(r.get("sdr_reused") for r in rows):
        out.append(f"NOTE: sdr results (objective, time) reused from {res.get('sdr_from')}, "
                   "not re-run: sdr ratios compare two runs.")
        out.append("")
    out.append(f"{len(rows)} random feasible locations of {res['scenario']}.toml (seed "
               f"{res['seed']}, {res['draws']} draws), load average (1/5/15 min) "
               f"{res['load_start']} at start, {res['load_end']} at end; fast timings are the "
               f"median of {res['repeat']} runs per location.")
    out.append("")
    out.append("| quantity | min | median | max |")
    out.append("| --- | ---: | ---: | ---: |")

    def line(name, xs, fmt):
        lo, med, hi = stats(xs)
        out.append(f"| {name} | {fmt.format(lo)} | {fmt.format(med)} | {fmt.format(hi)} |")

    line("gap fast (cold) vs sdr [%]", col("gap_pct"), "{:+.4f}")
    line("gap fast (warm) vs sdr [%]", col("warm_gap_pct"), "{:+.4f}")
    line("fast cold [s/location]", col("fast_s"), "{:.3f}")
    line("fast warm, 20 m neighbour [s/location]", col("warm_s"), "{:.3f}")
    line("sdr [s/location]", col("sdr_s"), "{:.2f}")
    if base:
        line(f"baseline [s/location] ({len(base)} locations)", col("base_s", base), "{:.2f}")
    line("fast cold, CPU [s/location]", col("fast_cpu"), "{:.3f}")
    line("fast warm, CPU [s/location]", col("warm_cpu"), "{:.3f}")
    line("sdr, CPU [s/location]", col("sdr_cpu"), "{:.2f}")
    if base:
        line("baseline, CPU [s/location]", col("base_cpu", base), "{:.2f}")
        line("gap baseline vs sdr [%]",
             [100 * (r["sdr_obj"] - r["base_obj"]) / r["sdr_obj"] for r in base], "{:+.4f}")
    line("SCA iterations fast cold", col("fast_iter"), "{:.0f}")
    line("SCA iterations fast warm", col("warm_iter"), "{:.0f}")
    line("SCA iterations sdr", col("sdr_iter"), "{:.0f}")
    if base:
        line("SCA iterations baseline", col("base_iter", base), "{:.0f}")
    line("fast cold s/iteration", [r["fast_s"] / r["fast_iter"] for r in rows], "{:.3f}")
    line("sdr s/iteration", [r["sdr_s"] / r["sdr_iter"] for r in rows], "{:.2f}")
    if base:
        line("baseline s/iteration", [r["base_s"] / r["base_iter"] for r in base], "{:.2f}")
    out.append("")
    out.append("Speed-ups (ratio of median times per location, same run):")
    out.append("")
    out.append("| ratio | wall, all locations | wall, baseline subset | CPU, all locations | "
               "CPU, baseline subset |")
    out.append("| --- | ---: | ---: | ---: | ---: |")
    med = lambda k, rs: statistics.median([r[k] for r in rs])  # noqa: E731

    def ratio(a, b):
        cells = []
        for sa, sb in ((a, b), (a[:-2] + "_cpu", b[:-2] + "_cpu")):
            cells.append(f"{med(sa, rows) / med(sb, rows):.1f}x" if not a.startswith("base")
                         else "-")
            cells.append(f"{med(sa, base) / med(sb, base):.1f}x" if base else "-")
        out.append(f"| {a[:-2]} / {b[:-2]} | {cells[0]} | {cells[1]} | {cells[2]} | "
                   f"{cells[3]} |")

    ratio("sdr_s", "fast_s")
    ratio("sdr_s", "warm_s")
    if base:
        ratio("base_s", "fast_s")
        ratio("base_s", "warm_s")
        ratio("base_s", "sdr_s")
    bad = [r for r in rows if r["fast_status"] != "converged" or r["sdr_status"] != "converged"
           or r["warm_status"] != "converged"]
    out.append("")
    out.append(f"Status not 'converged': {len(bad)} of {len(rows)} locations"
               + "".join(f"; q=({r['q'][0]:.1f}, {r['q'][1]:.1f}) fast {r['fast_status']}, "
                         f"warm {r['warm_status']}, sdr {r['sdr_status']}" for r in bad[:5]))
    if base:
        st = {}
        for r in base:
            st[r["base_status"]] = st.get(r["base_status"], 0) + 1
        out.append(f"Baseline statuses: {st}; baseline time inside problem.solve(): "
                   f"{100 * sum(r['base_solver_s'] for r in base) / sum(r['base_s'] for r in base):.0f} %.")
    errs = [r for r in rows if "base_error" in r]
    if errs:
        out.append("Baseline errors (first iteration): " + "; ".join(r["base_error"] for r in errs))
    if base:
        n_inacc = sum(r["base_inaccurate"] for r in base)
        n_it = sum(r["base_iter"] for r in base)
        n_err = sum(r["base_errors"] for r in base)
        out.append(f"Timed baseline (retrying a SolverError with the package's settings): "
                   f"{n_err} SolverErrors retried, {n_inacc} of {n_it} SDR5.l solves ended "
                   f"optimal_inaccurate.")
    plain = [r for r in rows if "plain_status" in r]
    if plain:
        st = {}
        for r in plain:
            st[r["plain_status"]] = st.get(r["plain_status"], 0) + 1
        gaps = [100 * (r["sdr_obj"] - r["plain_obj"]) / r["sdr_obj"] for r in plain
                if "plain_obj" in r]
        out.append(f"Plain baseline (Clarabel defaults, no retry) on the same {len(plain)} "
                   f"locations: {st}; gap vs sdr min/median/max "
                   + "/".join(f"{x:+.2f}" for x in stats(gaps)) + " %.")
    raw = [r for r in rows if "raw_obj" in r or "raw_error" in r]
    if raw:
        out.append("")
        out.append(f"Fully unscaled baseline (physical units, sigma^2 = 1e-14) on {len(raw)} "
                   "locations:")
        out.append("")
        out.append("| q [m] | status | iterations | objective | sdr objective | gap [%] |")
        out.append("| --- | --- | ---: | ---: | ---: | ---: |")
        for r in raw:
            qq = f"({r['q'][0]:.1f}, {r['q'][1]:.1f})"
            if "raw_error" in r:
                out.append(f"| {qq} | {r['raw_error'][:60]} | 1 | - | {r['sdr_obj']:.4f} | - |")
            else:
                out.append(f"| {qq} | {r['raw_status']} ({r['raw_inaccurate']} inaccurate) | "
                           f"{r['raw_iter']} | {r['raw_obj']:.4f} | {r['sdr_obj']:.4f} | "
                           f"{100 * (r['sdr_obj'] - r['raw_obj']) / r['sdr_obj']:+.2f} |")
    return "\n".join(out)


# ---------------------------------------------------------------------------------------------
# Profile of the fast method
# ---------------------------------------------------------------------------------------------

def profile_fast(sc, qs, warm_pairs=None, top: int = 20) -> str:
    """cProfile of optimize_beams(method='fast') over the given locations, by component."""
    bf.optimize_beams(sc, qs[0], method="fast")            # compile outside the profile
    pr = cProfile.Profile()
    t0 = time.perf_counter()
    pr.enable()
    for q in qs:
        bf.optimize_beams(sc, q, method="fast")
    for q, (w, R) in warm_pairs or ():
        bf.optimize_beams(sc, q, method="fast", warm=(w, R))
    pr.disable()
    wall = time.perf_counter() - t0
    raw = pstats.Stats(pr).stats  # {(file, line, fn): (cc, nc, tt, ct, callers)}
    total = sum(v[2] for v in raw.values())

    def cum(file_end, name):
        return sum(v[3] for k, v in raw.items() if k[0].endswith(file_end) and k[2] == name)

    native = sum(v[2] for k, v in raw.items() if "DefaultSolver" in k[2])
    via_data = cum("clarabel_conif.py", "solve_via_data")
    cvx_solve = cum("problem.py", "solve")
    spectral = cum("trigpoly.py", "spectral_factor")
    factor = cum("beams/fast.py", "_factor")
    sens = cum("beams/sensing.py", "min_sensing_power")
    ncalls = sum(v[1] for k, v in raw.items() if k[0].endswith("problem.py") and k[2] == "solve")
    parts = [
        ("Clarabel native (DefaultSolver.solve/update)", native),
        ("Clarabel Python interface (cvxpy clarabel_conif, data -> Clarabel matrices)",
         via_data - native),
        ("cvxpy Problem.solve outside the solver (parameters -> problem data, unpacking)",
         cvx_solve - via_data),
        ("spectral factorisation (trigpoly.spectral_factor: np.roots + Gauss-Newton lstsq)",
         spectral),
        ("rest of _factor (lift loop, autocorrelation checks)", factor - spectral),
        ("everything else (linearisation, repair, rates, start point, numpy glue)",
         total - cvx_solve - factor),
    ]
    n_runs = len(qs) + len(warm_pairs or ())
    lines = [f"cProfile of optimize_beams(method='fast') on paper.toml: {len(qs)} cold"
             + (f" + {len(warm_pairs)} warm" if warm_pairs else "") + f" locations, "
             f"{ncalls} conic solves (SCA steps + sensing SDPs); {wall:.2f} s wall under the "
             f"profiler = {wall / n_runs:.3f} s per location (profiler overhead included), "
             f"load {load()}.", "",
             "| component | s | % | ms per conic solve |", "| --- | ---: | ---: | ---: |"]
    for name, v in parts:
        lines.append(f"| {name} | {v:.2f} | {100 * v / total:.0f} | {1e3 * v / ncalls:.1f} |")
    lines.append(f"| (of the above: min_sensing_power, whole) | {sens:.2f} | "
                 f"{100 * sens / total:.0f} | |")
    s = io.StringIO()
    pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(top)
    body = [l for l in s.getvalue().splitlines() if l.strip()]
    i = next(j for j, l in enumerate(body) if l.lstrip().startswith("ncalls"))
    lines += ["", "Top functions by own time:", "", "```", *body[i:i + top + 1], "```"]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# Large arrays and many users: the columns method (issue 17)
# ---------------------------------------------------------------------------------------------

def arc_users(K: int) -> tuple[np.ndarray, np.ndarray]:
    """K users on paper.toml's arc (centre (500, 400) m, radius 130 m, the lower half), weight 1."""
    phi = np.linspace(np.pi, 2 * np.pi, K)
    return np.column_stack([500 + 130 * np.cos(phi), 400 + 130 * np.sin(phi)]), np.ones(K)


def _draw(sc, n: int, seed: int) -> np.ndarray:
    """n feasible locations of sc (the columns method's sensing LP as the screen)."""
    rng = np.random.default_rng(seed)
    lo = np.array([sc.search_x_m[0], sc.search_y_m[0]])
    hi = np.array([sc.search_x_m[1], sc.search_y_m[1]])
    out = []
    while len(out) < n:
        q = rng.uniform(lo, hi)
        if bf.min_sensing_power(sc, q, "columns").gamma_max >= sc.gamma:
            out.append(q)
    return np.array(out)


def run_large(sc0, antennas: list[int], users: list[int], n: int, fast_max_m: int,
              fast_locations: int, seed: int = SEED, log=print) -> dict:
    """Per configuration (M, K): columns cold / warm (from the solution 20 m away), SCA steps,
    objective vs fast (M <= fast_max_m, first ``fast_locations`` locations), all as ratios to
    the reference job (baseline_sca.py at paper.toml's first location, timed here)."""
    t_all = time.perf_counter()
    load0 = load()
    q_ref = draw_locations(sc0, 1, seed)[0][0]
    t0 = time.perf_counter()
    ref = baseline_sca(sc0, q_ref, retry=True)
    ref_s = time.perf_counter() - t0
    log(f"# reference job: baseline_sca at q=({q_ref[0]:.1f}, {q_ref[1]:.1f}) M={sc0.M} "
        f"{ref_s:.1f} s ({ref.iterations} it); load {load()}")
    configs = [(m, sc0.K) for m in antennas] + [(24, k) for k in users]
    rows = []
    for M, K in configs:
        sc = sc0.replace(antennas=M)
        if K != sc0.K:
            u, w = arc_users(K)
            sc = sc.replace(users_m=u, alpha=w)
        qs = _draw(sc, n, seed)
        rng = np.random.default_rng(seed + 1)
        bf.optimize_beams(sc, qs[0], method="columns", max_iter=1)   # build problems (untimed)
        for i, q in enumerate(qs):
            row = {"M": M, "K": K, "q": q.tolist(), "load_before": load()}
            t, c, r = timed(lambda: bf.optimize_beams(sc, q, method="columns"), 1)
            row.update(cols_s=t, cols_cpu=c, cols_obj=r.objective, cols_iter=r.iterations,
                       cols_status=r.status)
            p = neighbour(sc, q, rng, "columns")
            nb = bf.optimize_beams(sc, p, method="columns")
            t, c, r = timed(lambda: bf.optimize_beams(sc, q, method="columns",
                                                      warm=(nb.w, nb.R)), 1)
            row.update(warm_s=t, warm_cpu=c, warm_obj=r.objective, warm_iter=r.iterations,
                       warm_status=r.status)
            if M <= fast_max_m and i < fast_locations:
                t, c, r = timed(lambda: bf.optimize_beams(sc, q, method="fast"), 1)
                row.update(fast_s=t, fast_cpu=c, fast_obj=r.objective, fast_iter=r.iterations,
                           fast_status=r.status,
                           gap_pct=100 * (r.objective - row["cols_obj"]) / r.objective)
            row["load_after"] = load()
            rows.append(row)
            log(f"M={M:2d} K={K:2d} q=({q[0]:6.1f},{q[1]:6.1f}) columns {row['cols_s']:.2f}s/"
                f"{row['cols_iter']}it obj {row['cols_obj']:.5f} warm {row['warm_s']:.2f}s/"
                f"{row['warm_iter']}it" + (f" fast {row['fast_s']:.2f}s/{row['fast_iter']}it "
                f"gap {row['gap_pct']:+.4f}%" if "fast_s" in row else "")
                + f" load {row['load_after']}")
    return {"scenario": sc0.name, "seed": seed, "ref_s": ref_s, "ref_q": q_ref.tolist(),
            "ref_iter": ref.iterations, "load_start": load0, "load_end": load(),
            "wall_s": time.perf_counter() - t_all, "rows": rows}


def summary_large(res: dict) -> str:
    ref = res["ref_s"]
    out = [f"Reference job (baseline_sca.py, paper.toml M = 12, one location, same run): "
           f"{ref:.1f} s. Load average {res['load_start']} at start, {res['load_end']} at end.",
           "", "| M | K | locations | columns cold [s] (median, max) | / reference | warm [s] | "
           "/ reference | SCA steps cold (median) | fast [s] | columns - fast objective [%] |",
           "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    keys = sorted({(r["M"], r["K"]) for r in res["rows"]}, key=lambda x: (x[1], x[0]))
    for M, K in keys:
        rs = [r for r in res["rows"] if r["M"] == M and r["K"] == K]
        med = lambda k: statistics.median([r[k] for r in rs])  # noqa: E731
        fast = [r for r in rs if "fast_s" in r]
        fcell = (f"{statistics.median([r['fast_s'] for r in fast]):.2f}" if fast else "-")
        gcell = (", ".join(f"{-r['gap_pct']:+.4f}" for r in fast) if fast else "-")
        out.append(f"| {M} | {K} | {len(rs)} | {med('cols_s'):.2f}, "
                   f"{max(r['cols_s'] for r in rs):.2f} | {med('cols_s') / ref:.2f} | "
                   f"{med('warm_s'):.2f} | {med('warm_s') / ref:.2f} | {med('cols_iter'):.0f} | "
                   f"{fcell} | {gcell} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="beamforming benchmark (fast / sdr / baseline)")
    ap.add_argument("--scenario", default=str(ROOT / "missions" / "paper.toml"))
    ap.add_argument("--locations", type=int, default=50)
    ap.add_argument("--baseline", type=int, default=8, help="locations for the baseline")
    ap.add_argument("--unscaled", type=int, default=3,
                    help="locations for the fully unscaled baseline (quality only)")
    ap.add_argument("--repeat", type=int, default=3, help="repeats of each fast timing")
    ap.add_argument("--seed", type=int, default=SEED)
    ap.add_argument("--quick", action="store_true", help="6 locations, 2 baseline, 1 repeat")
    ap.add_argument("--profile", action="store_true", help="also profile the fast method")
    ap.add_argument("--profile-only", action="store_true")
    ap.add_argument("--json", type=Path, help="write the raw rows here")
    ap.add_argument("--sdr-from", type=Path,
                    help="reuse sdr results of an earlier --json run (same seed), skip sdr and "
                         "the baseline: a quick re-measure of the fast method")
    ap.add_argument("--antennas", help="large-array run of the columns method, e.g. 12,24,48,64")
    ap.add_argument("--users", help="... and K users at M = 24, e.g. 8,16,32")
    ap.add_argument("--fast-max-m", type=int, default=24,
                    help="large-array run: also time fast up to this M")
    ap.add_argument("--fast-locations", type=int, default=1,
                    help="large-array run: fast on this many locations per configuration")
    args = ap.parse_args(argv)
    if args.antennas or args.users:
        sc = load_scenario(args.scenario)
        print(f"# bench_beamforming large arrays: {sc.name}, {os.cpu_count()} cores, "
              f"load {load()}; {provenance()}", flush=True)
        ints = lambda x: [int(v) for v in x.split(",")] if x else []  # noqa: E731
        res = run_large(sc, ints(args.antennas), ints(args.users), args.locations,
                        args.fast_max_m, args.fast_locations, args.seed,
                        log=lambda s: print(s, flush=True))
        print()
        print(summary_large(res))
        if args.json:
            args.json.write_text(json.dumps(res, indent=1))
        return 0
    if args.quick:
        args.locations, args.baseline, args.repeat, args.unscaled = 6, 2, 1, 1
    sc = load_scenario(args.scenario)
    print(f"# bench_beamforming: {sc.name} (M={sc.M}, K={sc.K}, J={sc.J}), "
          f"{os.cpu_count()} cores, load {load()}", flush=True)
    print(f"# {provenance()}", flush=True)
    if not args.profile_only:
        sdr_from = None
        if args.sdr_from:
            old = json.loads(args.sdr_from.read_text())
            sdr_from = {(round(r["q"][0], 6), round(r["q"][1], 6)): r for r in old["rows"]}
            args.baseline = args.unscaled = 0
        res = run(sc, args.locations, args.baseline, args.repeat, args.seed, args.unscaled,
                  log=lambda s: print(s, flush=True), sdr_from=sdr_from)
        res["sdr_from"] = str(args.sdr_from) if args.sdr_from else None
        print()
        print(summary(res))
        if args.json:
            args.json.write_text(json.dumps(res, indent=1))
    if args.profile or args.profile_only:
        n = 3 if args.quick else 10
        qs, _ = draw_locations(sc, n, args.seed)
        rng = np.random.default_rng(args.seed + 1)
        pairs = []
        for q in qs:
            nb = bf.optimize_beams(sc, neighbour(sc, q, rng), method="fast")
            pairs.append((q, (nb.w, nb.R)))
        print()
        print(profile_fast(sc, qs, pairs))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
