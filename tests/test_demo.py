"""`isac-mission demo` end to end: plan quick.toml, start sitl-mock, upload, fly, record."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from isac_mission.flight.recording import summarize
from isac_mission.solution import Solution

ROOT = Path(__file__).resolve().parents[1]


def test_demo_plans_flies_and_records(tmp_path):
    out = tmp_path / "demo"
    env = dict(os.environ, ISAC_NO_PROGRESS="1")
    r = subprocess.run([sys.executable, "-m", "isac_mission.cli", "demo", "--out", str(out),
                        "--speedup", "20", "--workers", "2"],
                       capture_output=True, text=True, timeout=900, cwd=ROOT, env=env)
    assert r.returncode == 0, r.stderr + r.stdout
    for name in ("solution.npz", "summary.json", "mission.plan", "mission.waypoints", "plan.rrd",
                 "flight.rrd", "trajectory.png", "convergence.png"):
        assert (out / name).stat().st_size > 0, name
    assert "sitl-mock stopped" in " ".join(r.stderr.split())  # rich may wrap the line
    assert str(out) in r.stdout
    sol = Solution.load(out)
    assert sol.mode == "mobile" and sol.violations() == []
    plan = summarize(out / "plan.rrd")
    assert plan["slots"] == sol.N
    flight = summarize(out / "flight.rrd")
    assert flight["samples"] > 20 and flight["flight_time_s"] > 0
