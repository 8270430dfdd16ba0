"""Discrete vehicle dynamics: closed forms against brute force, ACB profiles, the cvxpy cone."""

from __future__ import annotations

import math

import cvxpy as cp
import numpy as np
import pytest
from numpy.testing import assert_allclose

from isac_mission.model import dynamics as dy

LIMITS = [(1.0, 30.0, 3.0), (2.0, 30.0, 5.0), (0.5, 20.0, 3.0), (1.0, 5.0, 10.0), (0.3, 12.0, 1.5)]


def lp_max_distance(m: int, dt: float, V: float, A: float) -> float:
    """Brute force: max sum v dt over 1D speeds with |v| <= V, |v[n] - v[n-1]| <= A dt, rests."""
    v = cp.Variable(m)
    padded = cp.hstack([np.zeros(1), v, np.zeros(1)])
    prob = cp.Problem(cp.Maximize(cp.sum(v) * dt),
                      [cp.abs(v) <= V, cp.abs(cp.diff(padded)) <= A * dt])
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == cp.OPTIMAL
    return float(prob.value)


def socp_max_displacement(m: int, dt: float, V: float, A: float, direction) -> float:
    """Brute force in 2D: the farthest q[m] along ``direction`` from q[0] = 0 in m steps."""
    q = cp.Variable((m + 1, 2))
    D2 = dy.second_difference_matrix(m + 1)
    cons = [q[0] == 0, cp.norm(cp.diff(q, axis=0), 2, axis=1) <= V * dt,
            cp.norm(D2 @ q, 2, axis=1) <= A * dt * dt]
    prob = cp.Problem(cp.Maximize(q[m] @ np.asarray(direction)), cons)
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == cp.OPTIMAL
    return float(prob.value)


@pytest.mark.parametrize("dt,V,A", LIMITS)
def test_max_distance_matches_lp(dt, V, A):
    for m in (1, 2, 3, 4, 7, 10, 21, 40):
        assert_allclose(dy.max_distance_m(m, dt, V, A), lp_max_distance(m, dt, V, A), rtol=1e-6)


def test_max_distance_is_the_2d_optimum_too():
    d = np.array([0.6, -0.8])
    for m in (3, 8, 17):
        assert_allclose(dy.max_distance_m(m, 1.0, 30.0, 3.0),
                        socp_max_displacement(m, 1.0, 30.0, 3.0, d), rtol=1e-6)


@pytest.mark.parametrize("dt,V,A", LIMITS)
def test_min_steps_is_the_first_m_that_reaches(dt, V, A):
    rng = np.random.default_rng(7)
    for D in np.concatenate([rng.uniform(0, 1500, 300), [0.0, 1e-9]]):
        m = dy.min_steps(D, dt, V, A)
        brute = next(k for k in range(10**5) if dy.max_distance_m(k, dt, V, A) >= D * (1 - 1e-9))
        assert m == brute, (D, m, brute)
    # at the exact distances D_max(m) the answer is m (round-off at the boundary)
    for m in range(1, 40):
        assert dy.min_steps(dy.max_distance_m(m, dt, V, A), dt, V, A) == m


def test_kinematic_model_is_speed_only():
    assert dy.min_steps(100.0, 1.0, 30.0, None) == 4
    assert dy.max_distance_m(4, 1.0, 30.0, None) == 120.0
    assert dy.violations(np.array([[0, 0], [30, 0], [0, 0]]), 1.0, 30.0, None) == []


@pytest.mark.parametrize("D,V,A,expected", [(100.0, 30.0, 3.0, 2 * math.sqrt(100 / 3)),
                                            (1000.0, 20.0, 3.0, 1000 / 20 + 20 / 3),
                                            (300.0, 30.0, 3.0, 20.0)])   # D = V^2 / A: both
def test_acb_time_closed_form(D, V, A, expected):
    assert_allclose(dy.acb_time_s(D, V, A), expected, rtol=1e-12)


@pytest.mark.parametrize("D", [40.0, 100.0, 300.0, 1000.0])
def test_discrete_rest_to_rest_time_tends_to_the_acb_time(D):
    """m steps fly rest to rest in (m + 1) dt (the smooth realisation); never faster than the
    continuous optimum, and within 2 dt of it."""
    V, A = 20.0, 3.0
    t_cont = dy.acb_time_s(D, V, A)
    for dt in (2.0, 1.0, 0.25, 0.05):
        t = (dy.min_steps(D, dt, V, A) + 1) * dt
        assert t_cont - 1e-9 <= t <= t_cont + 2 * dt


@pytest.mark.parametrize("dt,V,A", LIMITS)
def test_shortest_slot_reaches_exactly(dt, V, A):
    for m, D in [(5, 40.0), (24, 100.0), (24, 600.0), (50, 2000.0), (3, 1.0)]:
        s = dy.shortest_slot_s(D, m, V, A)
        assert_allclose(dy.max_distance_m(m, s, V, A), D, rtol=1e-9)
        assert dy.max_distance_m(m, s * (1 - 1e-6), V, A) < D


@pytest.mark.parametrize("dt,V,A", LIMITS)
def test_line_profiles_meet_limits_and_rest_at_both_ends(dt, V, A):
    rng = np.random.default_rng(3)
    for _ in range(40):
        D = rng.uniform(1, 800)
        m = dy.min_steps(D, dt, V, A) + int(rng.integers(0, 12))
        e = D * np.array([0.28, 0.96])
        q = dy.line_profile([10.0, -5.0], np.array([10.0, -5.0]) + e, m, dt, V, A)
        assert q.shape == (m + 1, 2)
        assert dy.violations(q, dt, V, A) == []
        assert_allclose(q[0], [10.0, -5.0])
        assert_allclose(q[-1], np.array([10.0, -5.0]) + e)
        motion = dy.measure(q, dt)
        assert motion.start_accel_mps2 <= A * (1 + 1e-9)
        assert motion.end_accel_mps2 <= A * (1 + 1e-9)


def test_time_optimal_profile_is_accelerate_cruise_brake():
    """Fewest steps: full acceleration to V, cruise at V, full braking (up to the last fit)."""
    dt, V, A = 1.0, 30.0, 3.0
    D = dy.max_distance_m(30, dt, V, A)
    v = dy.profile_speeds(D, 30, dt, V, A)
    expected = np.minimum(V, A * dt * np.minimum(np.arange(1, 31), np.arange(30, 0, -1)))
    assert_allclose(v, expected, rtol=1e-12)
    # V = 10 A dt: 9 ramp steps each side below V, the 12 steps between at V
    assert np.sum(np.isclose(v, V)) == 30 - 2 * 9


def test_straight_profile_is_constant_speed_with_ample_time():
    """With a slow cruise the ramps shrink to what the rests need (the paper's SF otherwise)."""
    q = dy.straight_profile([450, 525], [550, 525], 25, 1.0, 30.0, 3.0)
    steps = np.linalg.norm(np.diff(q, axis=0), axis=1)
    assert_allclose(steps[0], 3.0)                   # A dt^2 from rest
    assert_allclose(steps[1:-1], steps[1])           # cruise
    assert_allclose(steps.sum(), 100.0)
    q_kin = dy.straight_profile([450, 525], [550, 525], 25, 1.0, 30.0, None)
    assert_allclose(np.diff(q_kin[:, 0]), 100 / 24)


def test_straight_profile_too_short_raises():
    with pytest.raises(ValueError, match="steps"):
        dy.straight_profile([0, 0], [1000, 0], 10, 1.0, 30.0, 3.0)


def test_fly_hover_fly_profile_times_match_closed_forms():
    s, p, e = np.array([450.0, 525.0]), np.array([500.0, 450.0]), np.array([550.0, 525.0])
    dt, V, A = 1.0, 30.0, 3.0
    q, info = dy.fly_hover_fly_profile(s, p, e, 25, dt, V, A)
    assert info["hover_reached"]
    assert dy.violations(q, dt, V, A) == []
    at = np.flatnonzero(np.all(np.isclose(q, p), axis=1))
    m1 = dy.min_steps(np.linalg.norm(p - s), dt, V, A)
    m2 = dy.min_steps(np.linalg.norm(e - p), dt, V, A)
    assert at[0] == m1 and at[-1] == 24 - m2      # arrives and leaves on the closed-form steps
    assert info["hover_slots"] == 25 - m1 - m2


def test_fly_hover_fly_profile_unreachable_hover_stops_short():
    s, p, e = np.array([0.0, 0.0]), np.array([0.0, 400.0]), np.array([100.0, 0.0])
    dt, V, A = 1.0, 30.0, 3.0
    q, info = dy.fly_hover_fly_profile(s, p, e, 25, dt, V, A)
    assert not info["hover_reached"]
    assert dy.violations(q, dt, V, A) == []
    x = np.asarray(info["hover_at_m"])
    assert_allclose(q[0], s)
    assert_allclose(q[-1], e)
    assert 0 < x[1] < 400 and abs(x[0]) < 1e-9
    # a hair further would not leave time for the way back
    further = x + 0.5 * (p - s) / 400
    need = dy.min_steps(np.linalg.norm(further - s), dt, V, A) + 1 \
        + dy.min_steps(np.linalg.norm(e - further), dt, V, A)
    assert need > 24


def test_fly_hover_fly_profile_unreachable_end_raises():
    for hover in ([0.0, 0.0], [0.0, 50.0]):
        with pytest.raises(ValueError, match="steps reach"):
            dy.fly_hover_fly_profile([0.0, 0.0], hover, [1000.0, 0.0], 10, 1.0, 30.0, 3.0)


def test_velocity_reversal_needs_the_acceleration_budget():
    q = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 0.0], [0.0, 0.0]])
    assert dy.violations(q, 1.0, 30.0, 3.0) == []
    q2 = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 0.0]])       # +3 -> -3 m/s in one step
    msgs = dy.violations(q2, 1.0, 30.0, 3.0)
    assert len(msgs) == 1 and "point 1" in msgs[0] and "6 m/s^2" in msgs[0]
    q3 = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 0.0]])
    assert "departure from rest" in dy.violations(q3, 1.0, 30.0, 3.0)[0]


def test_smooth_positions_are_the_moving_average_and_flyable():
    rng = np.random.default_rng(5)
    dt = 1.5
    q = np.cumsum(rng.normal(0, 5, (9, 2)), axis=0)
    t = np.linspace(-2 * dt, 10 * dt, 2401)
    s = dy.smooth_positions(q, dt, t)
    # brute force: average of the linear interpolation over [t - dt/2, t + dt/2]
    tn = np.arange(9) * dt
    u = np.linspace(-0.5, 0.5, 4001) * dt
    for i in range(0, t.size, 97):
        tt = t[i] + u
        p = np.column_stack([np.interp(tt, tn, q[:, 0]), np.interp(tt, tn, q[:, 1])])
        assert_allclose(s[i], np.trapezoid(p, tt, axis=0) / dt, atol=1e-5)
    h = t[1] - t[0]
    vel = np.diff(s, axis=0) / h
    acc = np.diff(vel, axis=0) / h
    m = dy.measure(q, dt)
    assert np.linalg.norm(vel, axis=1).max() <= m.max_speed_mps * (1 + 1e-9)
    assert np.linalg.norm(acc, axis=1).max() <= m.max_accel_mps2 * (1 + 1e-6)
    assert_allclose(s[t <= -dt / 2], np.broadcast_to(q[0], s[t <= -dt / 2].shape))
    assert_allclose(s[t >= 8.5 * dt], np.broadcast_to(q[-1], s[t >= 8.5 * dt].shape))


def test_acceleration_limit_cone_bounds_the_second_differences_and_is_dpp():
    N, dt, A = 12, 1.0, 3.0
    lim = dy.AccelerationCone(N, dt, A)
    q_l = cp.Parameter((N, 2))
    d = cp.Variable((N, 2))
    target = np.array([200.0, 50.0])
    cons = lim.constraints(q_l + d) + [d[0] == 0,
                                       cp.norm(cp.diff(q_l + d, axis=0), 2, axis=1) <= 30.0]
    prob = cp.Problem(cp.Maximize((q_l + d)[N - 1] @ target / np.linalg.norm(target)), cons)
    assert prob.is_dcp(dpp=True)
    q0 = np.zeros((N, 2))
    q_l.value = q0
    lim.update(q0)
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == cp.OPTIMAL
    q = q_l.value + d.value
    assert dy.measure(q, dt).max_accel_mps2 <= A * (1 + 1e-6)
    assert_allclose(prob.value, dy.max_distance_m(N - 1, dt, 30.0, A), rtol=3e-6)  # the margin
    # an expansion point that uses more than A keeps the bound at what it uses
    q_bad = np.vstack([np.zeros((1, 2)), np.full((N - 1, 2), [10.0, 0.0])])
    lim.update(q_bad)
    assert_allclose(lim.bound.value, 10.0)


def test_bad_limits_are_rejected():
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="max_accel_mps2"):
            dy.max_distance_m(3, 1.0, 30.0, bad)


def test_route_legs_merge_collinear_edges_and_drop_repeats():
    nodes = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 0.0], [20.0, 0.0], [20.0, 10.0]])
    assert_allclose(dy.route_legs(nodes), [[0, 0], [20, 0], [20, 10]])


def test_route_profile_flies_each_leg_rest_to_rest_with_a_pause_at_corners():
    dt, V, A = 1.0, 10.0, 2.0
    nodes = np.array([[0.0, 0.0], [40.0, 0.0], [40.0, 30.0]])
    m1, m2 = dy.min_steps(40.0, dt, V, A), dy.min_steps(30.0, dt, V, A)
    assert dy.route_steps(nodes, dt, V, A) == m1 + 1 + m2
    q = dy.route_profile(nodes, m1 + m2 + 4, nodes[2], dt, V, A)   # 3 spare steps at the end
    assert q.shape == (m1 + m2 + 5, 2)
    assert dy.violations(q, dt, V, A) == []
    assert_allclose(q[m1], [40.0, 0.0])                   # at the corner ...
    assert_allclose(q[m1 + 1], [40.0, 0.0])               # ... for one pause step
    assert_allclose(q[-4:], np.repeat([[40.0, 30.0]], 4, axis=0))
    with pytest.raises(ValueError, match="needs"):
        dy.route_profile(nodes, m1 + m2, nodes[0], dt, V, A)


def test_shortest_route_slot_is_the_first_that_fits():
    V, A, steps = 10.0, 2.0, 20
    nodes = np.array([[0.0, 0.0], [40.0, 0.0], [40.0, 30.0]])
    dt = dy.shortest_route_slot_s(nodes, steps, V, A)
    assert dy.route_steps(nodes, dt, V, A) <= steps
    assert dy.route_steps(nodes, dt * (1 - 1e-6), V, A) > steps
    # a single straight leg: the closed form
    line = nodes[:2]
    assert_allclose(dy.shortest_route_slot_s(line, steps, V, A),
                    dy.shortest_slot_s(40.0, steps, V, A), rtol=1e-8)
