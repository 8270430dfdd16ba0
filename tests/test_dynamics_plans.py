"""Plans under an acceleration limit ([uav] max_accel_mps2, issue 13): scenario field, initial
trajectories, planner output and saved files, the unreachable-end message."""

from __future__ import annotations

import copy
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

import isac_mission as im
from isac_mission.errors import ScenarioError
from isac_mission.model import dynamics, vehicle
from isac_mission.model.scenario import parse_scenario
from isac_mission.planning.trajectory.initial import (fly_hover_fly_trajectory,
                                                      straight_trajectory)

ROOT = Path(__file__).resolve().parents[1]
QUICK = ROOT / "missions" / "quick.toml"


def second_differences_by_hand(q: np.ndarray) -> np.ndarray:
    """||q[n+1] - 2 q[n] + q[n-1]|| with q[-1] = q[0], q[N] = q[N-1] (rest at both ends)."""
    qp = np.vstack([q[:1], q, q[-1:]])
    return np.linalg.norm(qp[2:] - 2.0 * qp[1:-1] + qp[:-2], axis=1)


@pytest.mark.parametrize("bad, phrase", [(0.0, "must be > 0"), (-1.0, "must be > 0"),
                                         (math.nan, "finite"), (math.inf, "finite"),
                                         ("3", "must be a number")])
def test_bad_max_accel_is_rejected_naming_the_field(quick_toml, bad, phrase):
    d = copy.deepcopy(quick_toml)
    d["uav"]["max_accel_mps2"] = bad
    with pytest.raises(ScenarioError) as info:
        parse_scenario(d)
    assert "uav.max_accel_mps2:" in str(info.value), str(info.value)
    assert phrase in str(info.value), str(info.value)


def test_absent_max_accel_is_the_kinematic_model(quick_toml):
    sc = parse_scenario(quick_toml)
    assert sc.max_accel_mps2 is None
    assert [type(x) for x in sc.vehicle_limits] == [vehicle.SpeedLimit]
    d = copy.deepcopy(quick_toml)
    d["uav"]["max_accel_mps2"] = 3
    sc3 = parse_scenario(d)
    assert sc3.max_accel_mps2 == 3.0
    assert [type(x) for x in sc3.vehicle_limits] == [vehicle.SpeedLimit,
                                                     vehicle.AccelerationLimit]


def test_acceleration_limit_checks_the_rests_and_names_the_slots():
    lim = vehicle.AccelerationLimit(2.0, 1.0)          # A dt^2 = 2 m
    q = np.array([[0.0, 0.0], [1.0, 0.0], [3.0, 0.0], [4.0, 0.0]])
    assert lim.holds(q)
    assert_allclose(lim.second_differences_m(q), second_differences_by_hand(q))
    jump = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 0.0]])   # departs at 3 m/s^2
    assert not lim.holds(jump)
    assert lim.first_violation(jump) == (0, 1)
    assert "departure from rest" in lim.violations(jump, 1e-9)[0]


def test_sf_and_fhf_are_acb_profiles_with_the_closed_form_times():
    sc = im.load_scenario(QUICK).replace(max_accel_mps2=3.0, slots=100, duration_s=40.0)  # dt 0.4 s
    # the optimiser plans at 0.85 PX4's per-axis MPC_ACC_HOR = 3 / sqrt(2) (vehicle.py)
    assert_allclose(sc.plan_accel_mps2, 0.85 * 3.0 / math.sqrt(2.0))
    dt, V, A = sc.slot_s, sc.max_speed_mps, sc.plan_accel_mps2
    for q in (straight_trajectory(sc),
              fly_hover_fly_trajectory(sc, np.array([500.0, 600.0]))[0]):
        assert second_differences_by_hand(q).max() <= A * dt * dt * (1 + 1e-9)
        assert_allclose(q[[0, -1]], [sc.start_m, sc.end_m])
    # FHF: each leg takes its fewest steps; m steps from rest to rest last (m + 1) dt, which
    # is never shorter than the continuous accelerate-cruise-brake time and within 2 dt of it
    p = np.array([500.0, 600.0])
    q, info = fly_hover_fly_trajectory(sc, p)
    assert info["hover_reached"]
    moving = np.linalg.norm(np.diff(q, axis=0), axis=1) > 1e-9
    m1 = int(np.argmax(~moving))                       # first zero step = arrival at p
    assert_allclose(q[m1], p, atol=1e-9)
    L1 = float(np.linalg.norm(p - sc.start_m))
    assert m1 == dynamics.min_steps(L1, dt, V, A * (1 - 2e-6))
    t_acb = dynamics.acb_time_s(L1, V, A)
    assert t_acb <= (m1 + 1) * dt + 1e-9 <= t_acb + 2 * dt
    # SF: the slowest cruise that arrives on time (constant speed between the ramps)
    v = np.linalg.norm(np.diff(straight_trajectory(sc), axis=0), axis=1) / dt
    assert_allclose(v.sum() * dt, np.linalg.norm(sc.end_m - sc.start_m))
    assert_allclose(v[len(v) // 2], v.max())


@pytest.fixture(scope="module")
def accel_plan(tmp_path_factory):
    sc = im.load_scenario(QUICK).replace(max_accel_mps2=5.0)     # planned at 3.005 m/s^2
    sol = im.plan_mobile(sc, workers=1, max_outer=4)
    out = tmp_path_factory.mktemp("accel")
    sol.save(out)
    return sc, sol, out


def test_saved_plan_meets_the_acceleration_limit_and_rests(accel_plan):
    sc, sol, out = accel_plan
    with np.load(out / "solution.npz") as z:
        q, dt, A = z["q"], float(z["slot_s"]), float(z["max_accel_mps2"])
        V = float(z["max_speed_mps"])
    assert A == 5.0
    # the optimiser's own limit, 0.85 x 5 / sqrt(2), below the vehicle's A
    A = 0.85 * A / math.sqrt(2.0)
    assert second_differences_by_hand(q).max() <= A * dt * dt * (1 + 1e-6)
    assert np.linalg.norm(q[1] - q[0]) <= A * dt * dt * (1 + 1e-6)      # departs from rest
    assert np.linalg.norm(q[-1] - q[-2]) <= A * dt * dt * (1 + 1e-6)    # arrives at rest
    assert np.linalg.norm(np.diff(q, axis=0), axis=1).max() <= V * dt * (1 + 1e-6)
    loaded = im.Solution.load(out)
    assert loaded.max_accel_mps2 == 5.0
    assert loaded.violations() == []


def test_isac_under_the_limit_is_no_worse_than_its_best_start(accel_plan):
    """The FHF and SF profiles (both rest to rest under the limit) compete; the better starts."""
    sc, sol, _ = accel_plan
    assert sol.history[-1] >= sol.history[0]
    cands = {c["method"]: c["objective"] for c in sol.extra["init"]["candidates"]}
    assert {"fly-hover-fly", "straight"} <= set(cands)
    assert sol.extra["init"]["method"] == max(cands, key=cands.get)


def test_kinematic_plan_saves_nan_for_no_acceleration_limit(tmp_path):
    sc = im.load_scenario(QUICK)
    sol = im.solve_beams(sc, (500.0, 500.0))
    sol.save(tmp_path)
    with np.load(tmp_path / "solution.npz") as z:
        assert math.isnan(float(z["max_accel_mps2"]))
    assert im.Solution.load(tmp_path).max_accel_mps2 is None


def test_unreachable_end_under_the_acceleration_limit_exits_2_with_the_shortest_duration(
        tmp_path):
    text = QUICK.read_text()
    assert "slots = 8\n" in text
    p = tmp_path / "slow.toml"
    p.write_text(text.replace("slots = 8\n", "slots = 8\nmax_accel_mps2 = 0.5\n"))
    env = dict(os.environ, ISAC_NO_PROGRESS="1")
    r = subprocess.run([sys.executable, "-m", "isac_mission.cli", "plan", str(p), "--out",
                        str(tmp_path / "o"), "--workers", "1"], capture_output=True, text=True,
                       timeout=600, cwd=ROOT, env=env)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr + r.stdout
    assert "max_accel_mps2" in r.stderr
    # the straight rest-to-rest flight bounds it from below: 100 m in 7 steps of dt with
    # D_max = A dt^2 (1 + 2 + 3 + 4 + 3 + 2 + 1) gives dt = sqrt(100 / 8), T = 8 dt = 28.3 s
    t_straight = 8 * dynamics.shortest_slot_s(100.0, 7, 30.0, 0.5)
    assert_allclose(t_straight, 8 * math.sqrt(12.5))
    assert "shortest feasible duration is about" in r.stderr
    t_msg = float(r.stderr.split("shortest feasible duration is about ")[1].split(" s")[0])
    assert t_msg >= t_straight - 0.05


# ---------------------------------------------------------------------------------------------
# Beams for every instant: the saved schedule (dynamics-aware mode)
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def small_dyn(tmp_path_factory):
    """quick.toml with 6 slots of 2 s at 15 m/s and 3 m/s^2: the plan and its schedule."""
    from isac_mission.beams import schedule
    sc = im.load_scenario(QUICK).replace(slots=6, duration_s=12.0, max_speed_mps=15.0,
                                         max_accel_mps2=5.0)     # planned at 3.005 m/s^2
    plan = im.plan_mobile(sc, init=(500.0, 500.0), workers=1, max_outer=3, sub_slots=0)
    sched = schedule.with_schedule(plan, workers=1)
    out = tmp_path_factory.mktemp("sched")
    sched.save(out)
    return sc, plan, sched, out


def test_schedule_delivers_its_reported_rate_in_continuous_time(small_dyn):
    from isac_mission.analysis import delivered
    sc, plan, sched, _ = small_dyn
    S = sched.diagnostics["sub_slots"]
    assert sched.N == plan.N * S + 1
    assert_allclose(sched.slot_s, plan.slot_s / S)
    d = delivered.along_plan(sched)
    assert_allclose(d.sample_avg_rate, sched.avg_weighted_sum_rate)
    assert d.avg_weighted_sum_rate >= 0.99 * sched.avg_weighted_sum_rate
    assert d.worst_margin_db >= -0.5


def test_saved_schedule_is_flyable_at_its_own_slot_and_keeps_the_plan(small_dyn):
    sc, plan, sched, out = small_dyn
    with np.load(out / "solution.npz") as z:
        q, dt, A = z["q"], float(z["slot_s"]), float(z["max_accel_mps2"])
        plan_q, S = z["plan_q"], int(z["sub_slots"])
        assert_allclose(float(z["plan_slot_s"]), plan.slot_s)
    assert_allclose(plan_q, plan.q)
    assert q.shape == (plan.N * S + 1, 2)
    assert second_differences_by_hand(q).max() <= A * dt * dt * (1 + 1e-6)
    assert_allclose(q[[0, -1]], [sc.start_m, sc.end_m])
    assert im.Solution.load(out).violations() == []


def test_mission_of_a_schedule_uses_the_optimiser_slots(small_dyn):
    from isac_mission.beams.schedule import mission_solution
    _, plan, sched, _ = small_dyn
    m = mission_solution(sched)
    assert_allclose(m.q, plan.q)
    assert_allclose(m.slot_s, plan.slot_s)
    assert mission_solution(plan) is plan


def test_kinematic_mode_has_no_schedule_unless_asked(small_plan_kinematic):
    sol = small_plan_kinematic
    assert "plan_q" not in sol.diagnostics and sol.N == sol.scenario.slots


@pytest.fixture(scope="module")
def small_plan_kinematic():
    sc = im.load_scenario(QUICK).replace(slots=5, duration_s=10.0, max_speed_mps=15.0)
    return im.plan_mobile(sc, design="straight", workers=1)


def test_check_and_review_report_the_continuous_time_rate(small_dyn, tmp_path):
    _, _, sched, out = small_dyn
    env = dict(os.environ, ISAC_NO_PROGRESS="1")
    r = subprocess.run([sys.executable, "-m", "isac_mission.cli", "check", str(QUICK),
                        "--plan", str(out), "--workers", "1"], capture_output=True, text=True,
                       timeout=600, cwd=ROOT, env=env)
    assert r.returncode == 0, r.stderr
    assert "continuous-time rate along the plan" in r.stdout
    assert "worst sensing margin over time" in r.stdout
    assert "acceleration used" in r.stdout and "limit 5 m/s^2" in r.stdout
    from isac_mission.analysis import delivered
    d = delivered.along_plan(sched)
    assert f"{d.avg_weighted_sum_rate:.3f} bps/Hz" in r.stdout


def test_check_reports_the_end_unreachable_under_the_acceleration_limit():
    from isac_mission.planning.feasibility import check_scenario
    sc = im.load_scenario(QUICK).replace(max_accel_mps2=0.5)
    report, _ = check_scenario(sc, workers=1)
    assert report.reachable is False
    assert report.min_duration_s >= 8 * math.sqrt(12.5) - 1e-6    # the straight bound
    assert "NOT reachable" in "\n".join(report.lines())
    ok, _ = check_scenario(im.load_scenario(QUICK).replace(max_accel_mps2=5.0), workers=1)
    assert ok.reachable is True and ok.hops_needed <= 7


def test_a_schedule_can_seed_the_next_plan(small_dyn):
    sc, plan, sched, _ = small_dyn
    again = im.plan_mobile(sc, init=sched, workers=1, max_outer=1, sub_slots=0)
    assert again.N == sc.slots
    assert again.history[0] >= plan.history[-1] * (1 - 1e-3)
    assert again.violations() == []


def rest_to_rest_reach_by_hand(steps: int, dt: float, V: float, A: float) -> float:
    """The longest rest-to-rest flight in ``steps`` steps: step k (1-based) at most
    min(V, A dt min(k, steps + 1 - k)) dt long (speed ramps by A dt per step from rest and back)."""
    k = np.arange(1, steps + 1)
    return float(np.sum(np.minimum(V, A * dt * np.minimum(k, steps + 1 - k))) * dt)


def test_dynamics_aware_hover_search_region_is_where_the_uav_can_stop_and_still_end():
    from isac_mission.planning.trajectory.planner import reachable_at_rest
    sc = im.load_scenario(ROOT / "missions" / "paper_px4.toml")
    dt, V, A, N = sc.slot_s, sc.max_speed_mps, sc.plan_accel_mps2, sc.slots
    pts = sc.search_grid(sc.search_step_m)
    got = reachable_at_rest(sc, pts)

    def steps_by_hand(d):
        m = 0
        while rest_to_rest_reach_by_hand(m, dt, V, A) < d * (1 - 1e-9):
            m += 1
        return m
    want = np.array([steps_by_hand(np.linalg.norm(p - sc.start_m)) + 1
                     + steps_by_hand(np.linalg.norm(sc.end_m - p)) <= N - 1 for p in pts])
    np.testing.assert_array_equal(got, want)
    assert 0 < got.sum() < 0.3 * reachable_mask_count(sc, pts)
    # the kinematic model keeps the kinematic ellipse
    kin = sc.replace(max_accel_mps2=None)
    assert reachable_at_rest(kin, pts).sum() == reachable_mask_count(kin, pts)


def test_a_dynamics_aware_plan_maps_gamma_only_where_a_trajectory_at_rest_at_both_ends_passes():
    """plan_gamma_map under an acceleration limit: the points with |p - s| + |e - p| above the
    longest rest-to-rest flight in N - 1 steps (by hand: every step k at most
    min(V, A dt min(k, N - k)) dt, whatever the direction) are not evaluated (0); the others
    keep the full map's values; FP2 gives the same answer from both maps. Kinematic scenarios
    keep the kinematic ellipse."""
    from isac_mission.planning import feasibility as fz
    sc = im.load_scenario(ROOT / "missions" / "quick_px4.toml")
    dt, V, A, N = sc.slot_s, sc.max_speed_mps, sc.plan_accel_mps2, sc.slots
    pts = sc.search_grid()
    budget = rest_to_rest_reach_by_hand(N - 1, dt, V, A)
    want = (np.linalg.norm(pts - sc.start_m, axis=1) + np.linalg.norm(pts - sc.end_m, axis=1)
            <= budget * (1 + 1e-6))
    got = fz.passable_at_rest_ends(sc, pts)
    np.testing.assert_array_equal(got, want)
    assert 0 < got.sum() < 0.2 * reachable_mask_count(sc, pts)      # 11 of 93 points
    pruned, was_pruned = fz.plan_gamma_map(sc, workers=1)
    full = fz.gamma_max_map(sc, workers=1)
    assert was_pruned
    flat, ref = pruned.gamma_max.ravel(), full.gamma_max.ravel()
    np.testing.assert_array_equal(flat[got], ref[got])
    assert not flat[~got].any()
    a, b = fz.reachability(sc, pruned), fz.reachability(sc, full)
    assert (a.witness, a.steps) == (b.witness, b.steps)
    kin = im.load_scenario(ROOT / "missions" / "quick.toml")
    kp = kin.search_grid()
    np.testing.assert_array_equal(fz.passable_at_rest_ends(kin, kp), fz.reachable_mask(kin, kp))


def reachable_mask_count(sc, pts) -> int:
    from isac_mission.planning.feasibility import reachable_mask
    return int(reachable_mask(sc, pts).sum())
