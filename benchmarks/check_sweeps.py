"""Quality goals of issue 16 on sweep CSVs (benchmarks/figures/*_sweep.csv by default):

* ISAC (and comm-only) rate non-increasing in Gamma, non-decreasing in M, within 0.05 %;
* hover sweeps on symmetric layouts: both mirror optima reported (the ``optima_m`` column);
* mobile sweeps: ISAC >= max(FHF, SF) - 0.01 % on every row;
* comm-only >= ISAC on every row that has both (comm-only is the relaxation Gamma = 0).

    .venv/bin/python benchmarks/check_sweeps.py [CSV ...]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from isac_mission.analysis import sweep as sw  # noqa: E402

MONO_RTOL = 5e-4
BENCH_RTOL = 1e-4


def check(path: Path) -> list[str]:
    rows = [r for r in sw.read_csv(path) if r["feasible"]]
    if not rows:
        return [f"{path.name}: no feasible rows"]
    kind, mode = rows[0]["kind"], rows[0]["mode"]
    out = []
    for design in ("isac", "comm-only"):
        mine = sorted((r for r in rows if r["design"] == design), key=lambda r: r["value"])
        if len(mine) < 2 or (kind == "gamma" and design == "comm-only"):
            continue
        bad = []
        for a, b in zip(mine, mine[1:]):
            ra, rb = a["avg_weighted_sum_rate"], b["avg_weighted_sum_rate"]
            # gamma: rate(b) <= rate(a) (b has the larger Gamma); antennas: rate(b) >= rate(a)
            drop = (rb - ra) / ra if kind == "gamma" else (ra - rb) / ra
            if drop > MONO_RTOL:
                bad.append(f"{sw.value_token(kind, a['value'])}->{sw.value_token(kind, b['value'])}"
                           f" {100 * drop:+.3f} %")
        cont = sum(1 for r in mine if r.get("start", "cold") != "cold")
        out.append(f"{path.name}: {design} monotone within 0.05 %: "
                   f"{'yes' if not bad else 'NO (' + ', '.join(bad) + ')'}; "
                   f"{cont} of {len(mine)} rows from continuation")
    # comm-only is ISAC with Gamma = 0 (a relaxation): comm-only >= ISAC on every row
    comm = {r["value"]: r["avg_weighted_sum_rate"] for r in rows if r["design"] == "comm-only"}
    isac = {r["value"]: r["avg_weighted_sum_rate"] for r in rows if r["design"] == "isac"}
    both = sorted(set(comm) & set(isac))
    if both:
        worst = min(both, key=lambda v: (comm[v] - isac[v]) / isac[v])
        margin = (comm[worst] - isac[worst]) / isac[worst]
        out.append(f"{path.name}: min over rows of (comm-only - ISAC) / ISAC = "
                   f"{100 * margin:+.4f} % at {sw.value_token(kind, worst)} "
                   f"({'met' if margin >= -1e-9 else 'NOT met'}: >= 0)")
    if mode == "hover":
        for design in ("isac", "comm-only"):
            mine = [r for r in rows if r["design"] == design]
            single = [sw.value_token(kind, r["value"]) for r in mine if len(r["optima_m"]) < 2]
            if mine:
                out.append(f"{path.name}: {design} rows with both mirror optima: "
                           f"{len(mine) - len(single)} of {len(mine)}"
                           + (f" (single optimum at {', '.join(single)})" if single else ""))
    else:
        by = {}
        for r in rows:
            by.setdefault(r["value"], {})[r["design"]] = r["avg_weighted_sum_rate"]
        worst, where = None, None
        for v, d in sorted(by.items()):
            if "isac" not in d:
                continue
            bench = max(d.get("fly-hover-fly", -1e300), d.get("straight", -1e300))
            margin = (d["isac"] - bench) / abs(bench)
            if worst is None or margin < worst:
                worst, where = margin, v
        if worst is not None:
            out.append(f"{path.name}: min over rows of (ISAC - max(FHF, SF)) / max = "
                       f"{100 * worst:+.3f} % at {sw.value_token(kind, where)} "
                       f"({'met' if worst >= -BENCH_RTOL else 'NOT met'}: >= -0.01 %)")
    return out


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("csv", nargs="*", type=Path,
                    help="sweep CSVs (default: benchmarks/figures/*_sweep.csv)")
    args = ap.parse_args(argv)
    paths = args.csv or sorted((ROOT / "benchmarks" / "figures").glob("*_sweep.csv"))
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        print(f"check_sweeps: no such file: {', '.join(missing)}", file=sys.stderr)
        return 2
    for p in paths:
        for line in check(p):
            print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
