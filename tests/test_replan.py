"""Re-planning the rest from the vehicle's state (planning/replan.py): the re-planned rest keeps
every vehicle and sensing constraint (recomputed here from the positions and beams with numpy
and channel.py, not with the planner's own checks), and is never worse than continuing."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import MISSIONS
from isac_mission.model import channel
from isac_mission.planning import replan as rp
from isac_mission.planning.replan import (AccelerationFromState, FlownPlan, continue_prediction,
                                          flight_positions, replan_rest, rest_accel_for)

RTOL = 1e-6


@pytest.fixture(scope="module")
def straight_px4():
    """quick_px4.toml flown straight (accelerate-cruise-brake), beams by P6: a plan that a
    re-plan can improve, made in seconds."""
    from isac_mission import load_scenario
    from isac_mission.planning.trajectory import plan_mobile
    sc = load_scenario(MISSIONS / "quick_px4.toml")
    return plan_mobile(sc, "straight", workers=1, sub_slots=0)


def _behind(plan, time_s: float, behind_m: float):
    """Where the plan was when it was ``behind_m`` back along its path, with its velocity then."""
    f = FlownPlan.of(plan)
    t = time_s + f.offset_s
    here = f.position([t])[0]
    lags = np.linspace(0.0, t, 4001)
    d = np.linalg.norm(f.position(t - lags) - here, axis=1)
    lag = lags[int(np.argmax(d >= behind_m))]
    v = (f.position([t - lag + 0.01])[0] - f.position([t - lag - 0.01])[0]) / 0.02
    return f.position([t - lag])[0], v


def _assert_sensing(sc, gamma, q, w, R):
    """Sensing (eq. 14a) at every point q (N, 2) with beams w (N, K, M), R (N, M, M), from the
    steering vectors by channel.py and numpy."""
    a = channel.steering(q, sc.targets_m, sc.M, sc.spacing_wavelengths, sc.altitude_m)
    G = np.einsum("nkm,nkl->nml", w, w.conj()) + R
    gain = np.einsum("njm,nml,njl->nj", a.conj(), G, a).real
    d2 = sc.altitude_m**2 + np.sum((q[:, None, :] - sc.targets_m[None]) ** 2, axis=-1)
    assert np.all(gain >= gamma * d2 * (1 - RTOL))


def _assert_power(sc, w, R):
    power = np.einsum("nkm,nkm->n", w, w.conj()).real + np.trace(R, axis1=1, axis2=2).real
    assert power.max() <= sc.max_power_w * (1 + RTOL)


def _meets_limits_and_sensing(plan, p, v, s):
    """The rest ``s`` from (p, v): q[0] = p, ends at q^F, speed, acceleration from v to rest,
    sensing (eq. 14a) at every future slot and power, recomputed with numpy and channel.py."""
    sc, q, dt = s.scenario, s.q, s.slot_s
    assert_allclose(q[0], p, atol=1e-9)
    assert_allclose(q[-1], plan.scenario.end_m, atol=1e-9)
    vel = np.vstack([v, np.diff(q, axis=0) / dt, [0.0, 0.0]])      # v[-1] = now, rest at the end
    assert np.linalg.norm(vel[1:-1], axis=1).max() <= plan.scenario.max_speed_mps * (1 + RTOL)
    acc = np.linalg.norm(np.diff(vel, axis=0), axis=1) / dt
    assert acc.max() <= plan.scenario.max_accel_mps2 * (1 + RTOL)
    _assert_sensing(sc, plan.gamma, q[1:], s.w[1:], s.Rs[1:])
    _assert_power(sc, s.w, s.Rs)


def _rate_at(s, q, w, R):
    """Weighted sum rate (eq. 8) per point from the channels and the beams, by channel.py."""
    h = channel.channels(q, s.users, s.antennas, s.spacing_wavelengths, s.altitude_m, s.ref_gain)
    return channel.rates(h, w, R, s.noise_w) @ s.alpha


@pytest.fixture(scope="module")
def replanned(straight_px4):
    t = 0.5 * FlownPlan.of(straight_px4).end_s
    p, v = _behind(straight_px4, t, 12.0)
    r = replan_rest(straight_px4, t, p, v, budget_s=120.0, workers=1)
    return straight_px4, t, p, v, r


def test_acceleration_from_state_uses_the_current_velocity_and_the_rest_at_the_end():
    dt, v0 = 2.0, np.array([3.0, -1.0])
    q = np.array([[0.0, 0.0], [8.0, 0.0], [12.0, 2.0], [12.0, 2.0]])
    lim = AccelerationFromState(3.0, dt, v0)
    # by hand: v[-1] = v0, v = steps / dt, v[N-1] = 0
    v = np.vstack([v0, np.diff(q, axis=0) / dt, [0.0, 0.0]])
    assert_allclose(lim.second_differences_m(q) / dt**2, np.linalg.norm(np.diff(v, axis=0), axis=1) / dt)
    assert lim.holds(q) == bool(np.all(np.linalg.norm(np.diff(v, axis=0), axis=1) / dt <= 3.0 * (1 + 1e-9)))
    assert not AccelerationFromState(0.5, dt, v0).holds(q)


def test_replanned_rest_meets_speed_acceleration_rest_and_sensing(replanned):
    plan, t, p, v, r = replanned
    assert r.status in ("improved", "no gain"), r.reason
    sol = r.solution
    f = FlownPlan.of(plan)
    # on the plan's clock: from now to the plan's end
    assert_allclose((sol.N - 1) * sol.slot_s, f.end_s - t, rtol=1e-12)
    _meets_limits_and_sensing(plan, p, v, sol)


def test_replanned_rest_is_never_worse_than_continuing_the_plan(replanned):
    plan, t, p, v, r = replanned
    cont, sol = r.continued, r.solution
    # the two rates recomputed from positions and beams (eq. 8), future slots only
    def rate(s):
        return float(_rate_at(s, s.q, s.w, s.Rs)[1:].mean())
    assert_allclose(rate(cont), r.continue_rate, rtol=1e-9)
    assert_allclose(rate(sol), r.predicted_rate, rtol=1e-9)
    assert r.predicted_rate >= r.continue_rate
    assert_allclose(r.predicted_gain, r.predicted_rate - r.continue_rate, rtol=1e-12, atol=1e-15)
    # the straight plan leaves room: the re-plan finds it
    assert r.status == "improved" and r.predicted_gain > 0
    # "continue" is the plan rejoined from this state within the limits, then followed
    vel = np.vstack([v, np.diff(cont.q, axis=0) / cont.slot_s, [0.0, 0.0]])
    acc = np.linalg.norm(np.diff(vel, axis=0), axis=1) / cont.slot_s
    assert acc.max() <= plan.scenario.max_accel_mps2 * (1 + RTOL)
    f = FlownPlan.of(plan)
    target = f.position(t + np.arange(cont.N) * cont.slot_s)
    assert np.linalg.norm(cont.q[-2] - target[-2]) < np.linalg.norm(cont.q[1] - target[1]) + 1e-9


def test_flight_path_of_the_rest_starts_here_ends_at_rest_and_keeps_the_limits(replanned):
    plan, t, p, v, r = replanned
    S = 8
    tt, pos = flight_positions(r.solution, S)
    assert_allclose(tt[-1], (r.solution.N - 1) * r.solution.slot_s)
    assert np.linalg.norm(pos[0] - p) <= plan.scenario.max_accel_mps2 * r.solution.slot_s**2 / 8 + \
        np.linalg.norm(v) * r.solution.slot_s / 2 + 1e-9
    assert_allclose(pos[-1], plan.scenario.end_m)
    step = np.linalg.norm(np.diff(pos, axis=0), axis=1) / (tt[1] - tt[0])
    assert step.max() <= plan.scenario.max_speed_mps * (1 + 1e-6)


def test_continue_prediction_is_the_plan_on_the_plan(straight_px4):
    f = FlownPlan.of(straight_px4)
    t = 0.5 * f.end_s
    here = f.position([t])[0]
    vel = (f.position([t + 0.01])[0] - f.position([t - 0.01])[0]) / 0.02
    on, plan_rate = continue_prediction(straight_px4, t, here, vel)
    assert on == pytest.approx(plan_rate, rel=1e-3)
    # the plan's own rate is the plan's beams at its positions, at the rest's instants (eq. 8)
    m = round((f.end_s - t) / f.dt)
    times = t + np.arange(1, m + 1) * (f.end_s - t) / m
    q = f.position(times)
    idx = np.clip(np.floor(times / f.dt + 0.5).astype(int), 0, straight_px4.N - 1)
    s = straight_px4
    h = channel.channels(q, s.users, s.antennas, s.spacing_wavelengths, s.altitude_m, s.ref_gain)
    r = np.einsum("nk,k->n", channel.rates(h, s.w[idx], s.Rs[idx], s.noise_w), s.alpha)
    assert_allclose(plan_rate, r.mean(), rtol=1e-9)
    far, _ = continue_prediction(straight_px4, t, (5000.0, 5000.0), (0.0, 0.0))
    assert far == -math.inf


@pytest.mark.parametrize("state, status", [
    (((5000.0, 5000.0), (0.0, 0.0)), "infeasible"),       # the end is out of reach
    (((math.nan, 0.0), (0.0, 0.0)), "failed"),
])
def test_replan_from_a_bad_state_returns_a_status_never_raises(straight_px4, state, status):
    t = 0.5 * FlownPlan.of(straight_px4).end_s
    r = replan_rest(straight_px4, t, *state, budget_s=10.0, workers=1)
    assert r.status == status and r.solution is None and not r.improved
    assert r.reason


def test_replan_too_close_to_the_end_is_too_late(straight_px4):
    f = FlownPlan.of(straight_px4)
    r = replan_rest(straight_px4, f.end_s - f.dt, straight_px4.end_m, (0.0, 0.0), workers=1)
    assert r.status == "too late"


def test_mission_mode_rest_is_planned_at_the_plans_acceleration(straight_px4):
    """PX4's mission mode flies the uploaded rest per axis at MPC_ACC_HOR = A / sqrt 2: the rest
    is planned at the plan's 0.85 A / sqrt 2, offboard at A (acceleration recomputed by hand)."""
    sc = straight_px4.scenario
    t = 0.5 * FlownPlan.of(straight_px4).end_s
    p, v = _behind(straight_px4, t, 12.0)
    r = replan_rest(straight_px4, t, p, v, budget_s=120.0, workers=1, flight_mode="mission")
    assert r.status in ("improved", "no gain"), r.reason
    plan_accel = 0.85 * sc.max_accel_mps2 / math.sqrt(2.0)
    assert_allclose(rest_accel_for(sc, "mission"), plan_accel, rtol=1e-12)
    assert rest_accel_for(sc, "offboard") == sc.max_accel_mps2
    for s in (r.solution, r.continued):
        vel = np.vstack([v, np.diff(s.q, axis=0) / s.slot_s, [0.0, 0.0]])
        acc = np.linalg.norm(np.diff(vel, axis=0), axis=1) / s.slot_s
        assert acc.max() <= plan_accel * (1 + RTOL)
    # the velocity now is kept: the first step leaves with it within the plan's acceleration
    assert s.scenario.rest_accel == pytest.approx(plan_accel)
    with pytest.raises(ValueError, match="flight_mode"):
        rest_accel_for(sc, "manual")


def test_prepare_builds_every_problem_a_replan_solves(straight_px4):
    """After prepare, a re-plan (at a rest length not used before) builds no cvxpy problem: the
    rejoin and trust-region problems of every rest length are compiled (DPP) beforehand."""
    from isac_mission.planning.trajectory import subproblems
    f = FlownPlan.of(straight_px4)
    assert rp.prepare(straight_px4, workers=1) > 0.0
    caches = (rp._rejoin_problem, subproblems._p8_problem)
    sizes = {c: c.cache_info().currsize for c in caches}
    for m in range(rp.MIN_STEPS, f.q.shape[0] + rp.MAX_LATE_STEPS):
        prob = rp._rejoin_problem(m + 1, True)[0]
        assert prob._cache.param_prog is not None, m        # compiled, parameters only left
    t = 0.3 * f.end_s
    p, v = _behind(straight_px4, t, 8.0)
    r = replan_rest(straight_px4, t, p, v, budget_s=120.0, workers=1, max_rounds=2)
    assert r.status in ("improved", "no gain"), r.reason
    assert {c: c.cache_info().currsize for c in caches} == sizes
    assert set(r.stages_s) == {"rejoin", "start", "rounds"}


def test_rest_steps_of_two_slots_end_with_the_plan_and_fall_back_to_one_near_the_end(straight_px4):
    f = FlownPlan.of(straight_px4)
    n = f.q.shape[0] - 1
    t = 1.3 * f.dt
    m, dt2, now = rp.rest_instants(f, t, step_slots=2)
    assert m == round((f.end_s - now) / (2 * f.dt)) and m * dt2 == pytest.approx(f.end_s - now)
    assert rp.rest_instants(f, t, step_slots=1)[0] == round((f.end_s - now) / f.dt)
    # near the end two-slot steps would leave fewer than MIN_STEPS: one slot per step
    late = f.end_s - (rp.MIN_STEPS + 0.2) * f.dt
    assert rp.rest_instants(f, late, step_slots=2)[0] == rp.MIN_STEPS
    assert n >= 2 * rp.MIN_STEPS
    r = replan_rest(straight_px4, 0.5 * f.end_s, *_behind(straight_px4, 0.5 * f.end_s, 12.0),
                    budget_s=120.0, workers=1, step_slots=2, max_rounds=3)
    assert r.solution is not None, r.reason
    assert r.solution.diagnostics["replan"]["step_slots"] == 2
    assert r.solution.slot_s == pytest.approx(rp.rest_instants(f, 0.5 * f.end_s, 2)[1])


@pytest.fixture(scope="module")
def anchors(straight_px4):
    return rp.plan_beams(straight_px4, workers=1)


def test_plan_beams_are_feasible_and_no_worse_than_the_flown_beams_at_the_plans_points(
        straight_px4, anchors):
    plan, A = straight_px4, anchors
    f = FlownPlan.of(plan)
    # the plan's instants and the midpoints between them, on its path
    assert_allclose(A.times_s, np.arange(2 * f.q.shape[0] - 1) * f.dt / 2)
    assert_allclose(A.q, f.position(A.times_s), atol=1e-12)
    assert A.ok.all()
    sc = plan.scenario
    _assert_sensing(sc, plan.gamma, A.q, A.w, A.R)
    _assert_power(sc, A.w, A.R)
    # SCA warm-started from the flown beams in force never ends below them (monotone)
    idx = f.beams_index(A.times_s)
    flown_rate = _rate_at(plan, A.q, plan.w[idx], plan.Rs[idx])
    assert np.all(_rate_at(plan, A.q, A.w, A.R) >= flown_rate * (1 - 1e-9))
    # a plan's full-power sensing covariance has trace P_max
    assert_allclose(np.trace(A.full, axis1=1, axis2=2).real, sc.max_power_w, rtol=1e-6)


def test_anchored_start_keeps_the_plan_beams_where_the_rest_is_on_the_plan(straight_px4,
                                                                           anchors):
    """At a plan instant (the rest's steps on the plan's instants), 8 m behind: the rest points
    where the rejoin trajectory has met the plan keep the plan beams unsolved; the moved ones
    are solved. The start is "continue" either way: the same rate to the solver tolerance."""
    plan = straight_px4
    f = FlownPlan.of(plan)
    t = 2 * f.dt
    p, v = _behind(plan, t, 8.0)
    r = replan_rest(plan, t, p, v, budget_s=120.0, workers=1, max_rounds=3, anchors=anchors)
    plain = replan_rest(plan, t, p, v, budget_s=120.0, workers=1, max_rounds=3)
    assert r.solution is not None and plain.solution is not None, (r.reason, plain.reason)
    d = r.solution.diagnostics["replan"]
    m = r.solution.N - 1
    assert d["start_reused"] >= 1 and d["start_reused"] + d["start_solved"] <= m
    assert plain.solution.diagnostics["replan"]["start_reused"] == 0
    cont = r.continued
    on_plan = np.flatnonzero(np.linalg.norm(cont.q - f.position(t + np.arange(m + 1) *
                                                                cont.slot_s), axis=1) < 1e-6)
    on_plan = on_plan[(on_plan > 0) & (on_plan < m)]
    assert on_plan.size >= d["start_reused"]
    # the reused slots carry the plan beams of the point they sit on, exactly
    for n in on_plan:
        k = int(np.argmin(np.linalg.norm(anchors.q - cont.q[n], axis=1)))
        assert np.linalg.norm(anchors.q[k] - cont.q[n]) <= rp.ANCHOR_SNAP_M
        assert_allclose(cont.w[n], anchors.w[k], rtol=0, atol=0)
    for s in (r.solution, r.continued):
        _meets_limits_and_sensing(plan, p, v, s)
    assert r.predicted_rate >= r.continue_rate
    assert_allclose(float(_rate_at(cont, cont.q, cont.w, cont.Rs)[1:].mean()), r.continue_rate,
                    rtol=1e-9)
    assert r.continue_rate == pytest.approx(plain.continue_rate, rel=2e-3)


def test_plan_beams_of_another_plan_are_ignored(straight_px4, anchors):
    from isac_mission.solution import Solution
    other = Solution.build(straight_px4.scenario, straight_px4.q, straight_px4.w, straight_px4.Rs,
                           design=straight_px4.design, mode="mobile", gamma=straight_px4.gamma)
    f = FlownPlan.of(other)
    t = 2 * f.dt
    r = replan_rest(other, t, *_behind(other, t, 8.0), budget_s=120.0, workers=1, max_rounds=1,
                    anchors=anchors)
    assert r.solution is not None, r.reason
    assert r.solution.diagnostics["replan"]["start_reused"] == 0
