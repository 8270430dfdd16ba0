"""Behaviour check for refactors: the plans' numbers against a stored reference.

``python benchmarks/check_reference.py --save`` records, through the public API only, the
mobile ISAC objective and trajectory and the P1 (hover) optima of ``missions/paper.toml`` and
``missions/quick.toml`` into ``benchmarks/results/reference_numbers.json``; without ``--save``
it recomputes them and fails (exit 1) unless the objectives and trajectories agree to 1e-9
relative and the P1 optima are identical. ``--quick`` restricts it to quick.toml (seconds;
``tests/test_reference_numbers.py`` runs that part). paper.toml mobile takes ~40-60 s.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "benchmarks" / "results" / "reference_numbers.json"
RTOL = 1e-9


def numbers(scenario_name: str) -> dict:
    """Mobile ISAC objective/trajectory and P1 optima of one scenario, as JSON-able values."""
    import isac_mission as im
    sc = im.load_scenario(ROOT / "missions" / scenario_name)
    hover = im.plan_hover(sc, design="isac")
    mobile = im.plan_mobile(sc, design="isac")
    return {
        "hover_objective": hover.avg_weighted_sum_rate,
        "hover_q": hover.q.tolist(),
        "hover_optima_m": hover.summary()["extra"]["optima_m"],
        "mobile_objective": mobile.avg_weighted_sum_rate,
        "mobile_history": list(mobile.history),
        "mobile_q": mobile.q.tolist(),
    }


def compare(ref: dict, new: dict) -> list[str]:
    """Differences beyond the tolerance (empty = same behaviour)."""
    out = []
    for key in ("hover_objective", "mobile_objective"):
        if not np.isclose(new[key], ref[key], rtol=RTOL, atol=0):
            out.append(f"{key}: {new[key]!r} != reference {ref[key]!r}")
    for key in ("hover_q", "mobile_q", "mobile_history"):
        a, b = np.asarray(new[key]), np.asarray(ref[key])
        if a.shape != b.shape or not np.allclose(a, b, rtol=RTOL, atol=1e-9):
            out.append(f"{key} differs from the reference")
    if new["hover_optima_m"] != ref["hover_optima_m"]:
        out.append(f"hover_optima_m: {new['hover_optima_m']} != {ref['hover_optima_m']}")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--save", action="store_true", help="record the reference instead of checking")
    ap.add_argument("--quick", action="store_true", help="quick.toml only")
    args = ap.parse_args()
    names = ["quick.toml"] + ([] if args.quick else ["paper.toml"])
    got = {name: numbers(name) for name in names}
    if args.save:
        REFERENCE.parent.mkdir(parents=True, exist_ok=True)
        old = json.loads(REFERENCE.read_text()) if REFERENCE.exists() else {}
        REFERENCE.write_text(json.dumps({**old, **got}, indent=1, sort_keys=True) + "\n")
        print(f"wrote {REFERENCE}")
        return 0
    ref = json.loads(REFERENCE.read_text())
    bad = [f"{name}: {d}" for name in names for d in compare(ref[name], got[name])]
    for name in names:
        print(f"{name}: mobile {got[name]['mobile_objective']!r}, "
              f"P1 optima {got[name]['hover_optima_m']}")
    print("\n".join(bad) if bad else "same numbers as the reference")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
