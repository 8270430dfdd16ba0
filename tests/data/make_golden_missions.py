"""Regenerate the golden mission files under tests/data/ (run from anywhere):

    .venv/bin/python tests/data/make_golden_missions.py

Writes ``golden_solution/`` (solution.npz + summary.json: a hand-made 8-slot trajectory on
missions/quick.toml, NOT from the optimiser), ``golden_quick.plan`` and
``golden_quick.waypoints`` made from it (what :func:`isac_mission.flight.mission.write_mission_files` writes).
The trajectory climbs from the start towards the sensing strip, hovers one slot (a repeated
position -> hold time), and comes back down symmetrically to the end, so the mission has speed
changes, a repeated speed (no DO_CHANGE_SPEED) and a hold.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
SCENARIO = ROOT / "missions" / "quick.toml"

#: Hand-made trajectory q[1..8] [m] on quick.toml (start (450, 525), end (550, 525), 2 s slots,
#: every step below V_max * dt = 60 m).
TRAJECTORY_M = [(450.0, 525.0), (470.0, 560.0), (490.0, 585.0), (500.0, 590.0),
                (500.0, 590.0), (510.0, 585.0), (530.0, 560.0), (550.0, 525.0)]


def build_solution():
    """The golden Solution: deterministic beams (equal power split, isotropic R_s)."""
    sys.path.insert(0, str(ROOT))
    from isac_mission.model.scenario import load_scenario
    from isac_mission.solution import Solution

    sc = load_scenario(SCENARIO)
    q = np.asarray(TRAJECTORY_M, dtype=float)
    n, k, m = q.shape[0], sc.K, sc.M
    w = np.full((n, k, m), np.sqrt(0.5 * sc.max_power_w / (k * m)), dtype=complex)
    rs = np.tile(np.eye(m, dtype=complex) * (0.5 * sc.max_power_w / m), (n, 1, 1))
    return Solution.build(sc, q, w, rs, design="isac", mode="mobile")


def write_all(directory: Path = HERE) -> list[Path]:
    """Write the golden Solution and mission files into ``directory``; returns the paths."""
    from isac_mission.flight.mission import mission_from_solution, write_plan, write_waypoints
    from isac_mission.solution import Solution

    directory = Path(directory)
    sol_dir = directory / "golden_solution"
    build_solution().save(sol_dir)
    # The mission files are made from the Solution *as loaded*, like `isac-mission plan` does.
    sol = Solution.load(sol_dir)
    mission = mission_from_solution(sol, end="land")
    out = [write_plan(mission, directory / "golden_quick.plan"),
           write_waypoints(mission, directory / "golden_quick.waypoints")]
    return [sol_dir / "solution.npz", sol_dir / "summary.json", *out]


if __name__ == "__main__":
    for p in write_all():
        print(p.relative_to(ROOT))
