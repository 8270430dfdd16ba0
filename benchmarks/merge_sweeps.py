"""Merge sweep CSVs of one sweep (same kind, mode and fixed setting) run over parts of its axis.

A sweep's point files are the only input of :func:`isac_mission.analysis.sweep.run_sweep`'s
CSV; when a sweep ran in parts (e.g. paper.toml mobile vs M at 8..16, later 16..20 with
M = 16 recomputed so that continuation had its M - 2 start), their CSVs are merged here.
Rows are keyed by (value, design); a key in several files keeps the row of the **last** file
given (the later run), and every such overlap is printed with the rate difference, which is
the reproducibility check of the recomputed point. Files of different sweeps (kind, mode, or
the fixed field: Gamma for an antennas sweep, M for a gamma sweep) are refused: rows of
different problems on one curve would make the monotonicity check meaningless.

    .venv/bin/python benchmarks/merge_sweeps.py A_sweep.csv B_sweep.csv --out merged_sweep.csv \
        [--png merged_sweep_antennas.png]

``--png`` draws the merged curve as the sweep itself draws it (:func:`plots.plot_sweep`, the
designs the sweep plots), so a figure made of parts looks like one made in one run.

Exit codes: 0 merged, 2 the files do not belong to one sweep (nothing written).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from isac_mission.analysis import sweep as sw  # noqa: E402


def _signature(row: dict) -> tuple:
    # the field a sweep keeps fixed: Gamma along M, M along Gamma
    fixed = row["gamma_db"] if row["kind"] == "antennas" else row["antennas"]
    return row["kind"], row["mode"], fixed


def merge(paths: list[Path]) -> tuple[list[dict], list[str]]:
    """Rows of ``paths`` merged (later files win per (value, design)) and the overlap notes.

    Raises ValueError naming the file when the files are not parts of one sweep.
    """
    merged: dict[tuple, dict] = {}
    source: dict[tuple, str] = {}
    sig = None
    notes = []
    for p in paths:
        rows = sw.read_csv(p)
        if not rows:
            raise ValueError(f"{p}: no rows")
        for r in rows:
            s = _signature(r)
            if sig is None:
                sig = s
            elif s != sig:
                raise ValueError(f"{p}: row {r['design']} at {r['value']} is of sweep "
                                 f"(kind, mode, fixed field) = {s}, the first file's is {sig}")
            key = (r["value"], r["design"])
            if key in merged:
                old = merged[key]
                a, b = old["avg_weighted_sum_rate"], r["avg_weighted_sum_rate"]
                rel = (b - a) / abs(a) if a else float("nan")
                notes.append(f"{sw.value_token(r['kind'], r['value'])} {r['design']}: "
                             f"{source[key]} {a:.6f} -> {p.name} {b:.6f} "
                             f"({100 * rel:+.5f} %), kept {p.name}")
            merged[key] = r
            source[key] = p.name
    return sw.sort_rows(merged.values()), notes


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("csv", nargs="+", type=Path, help="sweep CSVs, earliest run first")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--png", type=Path, default=None, help="also draw the merged sweep here")
    args = ap.parse_args(argv)
    try:
        rows, notes = merge(args.csv)
    except (ValueError, OSError, KeyError) as exc:
        print(f"merge_sweeps: {exc}", file=sys.stderr)
        return 2
    for n in notes:
        print(f"overlap: {n}")
    sw.write_csv(rows, args.out)
    print(f"wrote {args.out}: {len(rows)} rows from {len(args.csv)} file(s)")
    if args.png is not None:
        from isac_mission.analysis import plots

        kind = rows[0]["kind"]
        x = "gamma_db" if kind == "gamma" else "antennas"
        xlabel = "sensing threshold Γ [dB]" if kind == "gamma" else "number of antennas M"
        plotted = [r for r in rows if r["design"] not in sw.NOT_PLOTTED] or rows
        plots.plot_sweep(plotted, args.png, x=x, xlabel=xlabel)
        print(f"wrote {args.png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
