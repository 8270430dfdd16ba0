"""``isac-mission fly DIR --offboard --replan``: re-plans in flight on real sitl-mock over UDP,
logged in flight.rrd (read back with rerun's reader); a re-plan that times out leaves the
flight on the current plan (logged); bad options are one-line errors."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import MISSIONS, one_error_line, run_isac_mission
from conftest_sitl import sitl  # noqa: F401
from isac_mission.flight.offboard import OffboardPlan
from isac_mission.flight.recording import read_rrd
from isac_mission.flight.replan_loop import ReplanLoop


@pytest.fixture(scope="module")
def straight_dir(tmp_path_factory):
    """quick_px4.toml flown straight (ACB), beams by P6, saved as a plan folder."""
    from isac_mission import load_scenario
    from isac_mission.planning.trajectory import plan_mobile
    sol = plan_mobile(load_scenario(MISSIONS / "quick_px4.toml"), "straight", workers=1,
                      sub_slots=0)
    out = tmp_path_factory.mktemp("straight-px4")
    sol.save(out)
    return out, sol


def _events(rec):
    data = read_rrd(rec)
    assert "replan/events" in data.entities
    docs = [json.loads(v[0]) for _, v in data.component("replan/record", "TextDocument:text")]
    return data, docs


def _fly(sitl, plan_dir, rec, *extra):
    from isac_mission.solution import Solution
    lat, lon, alt = np.asarray(Solution.load(plan_dir).origin, dtype=float)[:3]
    # still air: with wind the offboard approach to the plan's start (within 1 m, fly_offboard)
    # can stall on the mock's steady tracking error, which is not what these tests are about
    mock = sitl("--speedup", "4", f"--home={lat:.7f},{lon:.7f},{alt:.2f}", "--max-speed-mps", "20")
    return run_isac_mission("fly", plan_dir, "--connect", f"udpout:127.0.0.1:{mock.port}",
                            "--offboard", "--replan", "--record", rec, "-v", "--timeout", "400", *extra,
                            timeout=900)


def test_offboard_flight_with_replan_logs_every_replan_in_flight_rrd(sitl, straight_dir, tmp_path):
    plan_dir, _ = straight_dir
    rec = tmp_path / "flight.rrd"
    r = _fly(sitl, plan_dir, rec, "--replan-cadence", "3", "--replan-budget", "1.5")
    assert r.returncode == 0, r.stderr
    assert "offboard flight completed" in r.stderr and "re-plans: " in r.stderr
    data, docs = _events(rec)
    assert len(docs) >= 1, r.stderr
    for ev in docs:
        assert {"time_s", "reason", "predicted_gain", "solve_s", "applied", "status"} <= set(ev)
        assert ev["reason"].startswith("cadence")
    applied = data.scalars("replan/applied")
    assert len(applied.values) == len(docs)
    assert_allclose(applied.values, [float(ev["applied"]) for ev in docs])
    said = [ln for ln in r.stderr.splitlines() if ln.startswith("re-plan at t = ")]
    assert len(said) == len(docs)


@pytest.mark.slow
def test_replan_timeout_keeps_flying_on_the_current_plan(sitl, straight_dir, tmp_path):
    plan_dir, _ = straight_dir
    rec = tmp_path / "flight.rrd"
    r = _fly(sitl, plan_dir, rec, "--replan-cadence", "3", "--replan-timeout", "0.001")
    assert r.returncode == 0, r.stderr
    _, docs = _events(rec)
    assert docs and all(not ev["applied"] and ev["note"].startswith("timeout") for ev in docs)


def test_replan_loop_timeout_is_logged_and_the_stream_stays_on_the_plan(straight_dir):
    """The loop itself with the real re-planner and a 1 ms timeout: the set-points stay the
    plan's, the timeout is an event, nothing is raised."""
    _, sol = straight_dir
    home = tuple(np.asarray(sol.origin, dtype=float)[:3])
    plan = OffboardPlan.from_solution(sol, home)
    loop = ReplanLoop(sol, threshold=None, cadence_s=1.0, min_gap_s=1.0, timeout_s=0.001,
                      check_period_s=0.02, workers=1)
    # built before the flight: the plan's beams at its own path, which the re-plans start from
    assert loop.anchors is not None and loop.anchors.plan is sol and loop.anchors.ok.all()
    loop.start(plan, home, 0.0)
    try:
        deadline = time.monotonic() + 60.0
        tau = 0.0
        while not loop.events and time.monotonic() < deadline:
            p, v, a = plan.at(tau)
            sp = loop.setpoint(tau, p, v)
            for x, y in zip(sp, (p, v, a)):
                assert_allclose(x, y)
            tau = min(tau + 0.05, 0.4 * plan.duration_s)
            time.sleep(0.01)
    finally:
        loop.stop()
    assert loop.events, "no re-plan was attempted"
    assert loop.end_s == plan.duration_s            # nothing applied: the plan's own end
    ev = loop.events[0]
    assert not ev["applied"] and ev["note"].startswith("timeout") and ev["status"] == "no result"


@pytest.mark.parametrize("args, field", [
    (("--replan", "--replan-threshold", "2"), "--replan-threshold"),   # mission mode
    (("--offboard", "--replan", "--replan-threshold", "2"), "--replan-threshold"),
    (("--offboard", "--replan", "--replan-threshold", "0"), "--replan"),
    (("--offboard", "--replan", "--replan-budget", "nan"), "--replan-budget"),
    (("--offboard", "--replan", "--replan-cadence", "-1"), "--replan-cadence"),
])
def test_bad_replan_options_are_one_line_errors(straight_dir, args, field):
    plan_dir, _ = straight_dir
    r = run_isac_mission("fly", plan_dir, "--connect", "udpout:127.0.0.1:9", *args, timeout=60)
    assert r.returncode == 2
    assert one_error_line(r).startswith(f"error: {field}")
