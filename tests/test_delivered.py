"""Continuous-time delivered rate and sensing margin; the dense beam schedule."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

import isac_mission as im
from isac_mission.beams import schedule as bs
from isac_mission.model import channel, dynamics
from isac_mission.analysis import delivered as dl

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def quick():
    return im.load_scenario(ROOT / "missions" / "quick.toml")


def random_schedule(sc, q, seed=0, slot_s=2.0):
    """A Solution at positions ``q`` with random (feasible-power) beams per point."""
    rng = np.random.default_rng(seed)
    P, K, M = len(q), sc.K, sc.M
    w = rng.normal(size=(P, K, M)) + 1j * rng.normal(size=(P, K, M))
    X = rng.normal(size=(P, M, M)) + 1j * rng.normal(size=(P, M, M))
    R = X @ np.conj(np.swapaxes(X, -1, -2))
    scale = sc.max_power_w / channel.transmit_power(w, R)
    w, R = w * np.sqrt(scale)[:, None, None], R * scale[:, None, None]
    return im.Solution.build(sc, q, w, R, design="isac", mode="mobile", slot_s=slot_s)


def brute_force(sol, n_per_slot=20000):
    """Midpoint rule over the window with the rule round(t / dt) = n, positions interpolated."""
    dt = sol.slot_s
    lo, hi = -dt / 2, (sol.N - 0.5) * dt
    n = int(n_per_slot * sol.N)
    t = lo + (np.arange(n) + 0.5) * (hi - lo) / n
    idx = np.clip(np.floor(t / dt + 0.5).astype(int), 0, sol.N - 1)
    tn = np.arange(sol.N) * dt
    pos = np.column_stack([np.interp(t, tn, sol.q[:, 0]), np.interp(t, tn, sol.q[:, 1])])
    h = channel.channels(pos, sol.users, sol.antennas, sol.spacing_wavelengths, sol.altitude_m,
                         sol.ref_gain)
    rate = channel.rates(h, sol.w[idx], sol.Rs[idx], sol.noise_w) @ sol.alpha
    a = channel.steering(pos, sol.targets, sol.antennas, sol.spacing_wavelengths, sol.altitude_m)
    g = channel.beampattern_gains(a, sol.w[idx], sol.Rs[idx])
    thr = channel.sensing_thresholds(pos, sol.targets, sol.altitude_m, sol.gamma)
    return float(rate.mean()), float((10 * np.log10(g / thr)).min())


def test_hover_delivers_exactly_the_sample_average(quick):
    q = np.repeat([[500.0, 480.0]], 5, axis=0)
    sol = random_schedule(quick, q, seed=1)
    d = dl.along_plan(sol)
    assert_allclose(d.avg_weighted_sum_rate, sol.avg_weighted_sum_rate, rtol=1e-12)
    assert_allclose(d.window_s, (-1.0, 9.0))
    assert_allclose(np.sum(d.weights_s), 10.0)
    margins = 10 * np.log10(sol.gains / sol.thresholds).min()
    assert_allclose(d.worst_margin_db, margins, rtol=1e-12)
    assert d.motion.max_speed_mps == 0.0


def test_moving_schedule_matches_a_fine_midpoint_rule(quick):
    rng = np.random.default_rng(2)
    q = np.array([500.0, 500.0]) + np.cumsum(rng.normal(0, 20, (6, 2)), axis=0)
    sol = random_schedule(quick, q, seed=3)
    d = dl.along_plan(sol)
    rate, margin = brute_force(sol)
    assert_allclose(d.avg_weighted_sum_rate, rate, rtol=1e-6)
    assert_allclose(d.worst_margin_db, margin, atol=1e-3)
    assert not np.isclose(d.avg_weighted_sum_rate, sol.avg_weighted_sum_rate, rtol=1e-3)


def test_quadrature_converges(quick):
    rng = np.random.default_rng(4)
    q = np.array([500.0, 500.0]) + np.cumsum(rng.normal(0, 30, (6, 2)), axis=0)
    sol = random_schedule(quick, q, seed=5)
    vals = [dl.along_plan(sol, nodes_per_piece=n).avg_weighted_sum_rate for n in (4, 8, 16, 64)]
    assert_allclose(vals[2], vals[3], rtol=1e-9)
    assert abs(vals[0] - vals[3]) > abs(vals[2] - vals[3])


def test_track_along_the_plan_points_is_the_plan(quick):
    rng = np.random.default_rng(6)
    q = np.array([500.0, 500.0]) + np.cumsum(rng.normal(0, 10, (5, 2)), axis=0)
    sol = random_schedule(quick, q, seed=7)
    plan = dl.along_plan(sol)
    t = 100.0 + np.arange(5) * sol.slot_s
    track = dl.along_track(sol, t, q, mission_start_s=100.0, nodes_per_piece=16)
    assert_allclose(track.avg_weighted_sum_rate, plan.avg_weighted_sum_rate, rtol=1e-12)
    # a track shifted sideways by 1 m delivers something else
    off = dl.along_track(sol, t, q + [1.0, 0.0], mission_start_s=100.0)
    assert not np.isclose(off.avg_weighted_sum_rate, plan.avg_weighted_sum_rate, rtol=1e-4)


def test_path_motion_of_a_plan_is_its_discrete_dynamics(quick):
    q = dynamics.straight_profile([450, 525], [550, 525], 8, 2.0, 30.0, 3.0)
    m = dl.path_motion(np.arange(8) * 2.0, q)
    assert_allclose([m.max_speed_mps, m.max_accel_mps2],
                    [dynamics.measure(q, 2.0).max_speed_mps,
                     dynamics.measure(q, 2.0).max_accel_mps2], rtol=1e-12)


def test_segment_scenario_reproduces_the_sensing_rows_of_other_positions(quick):
    c = np.array([500.0, 500.0])
    others = np.array([[510.0, 505.0], [490.0, 480.0]])
    s2 = bs.segment_scenario(quick, c, others)
    a_virtual = channel.steering(c, s2.targets_m, quick.M, quick.spacing_wavelengths,
                                 quick.altitude_m)
    a_real = channel.steering(others, quick.targets_m, quick.M, quick.spacing_wavelengths,
                              quick.altitude_m).reshape(-1, quick.M)
    assert_allclose(a_virtual, a_real, atol=1e-12)
    thr_v = channel.sensing_thresholds(c, s2.targets_m, quick.altitude_m, quick.gamma)
    thr_r = channel.sensing_thresholds(others, quick.targets_m, quick.altitude_m, quick.gamma)
    assert_allclose(thr_v, thr_r.reshape(-1), rtol=1e-12)


def test_dense_grid_spans_the_plan_window_from_first_to_last_instant():
    t = bs.dense_times_s(4, 2.0, 3)
    assert_allclose(t[[0, -1]], [-1.0, 7.0])
    assert t.size == 13


@pytest.fixture(scope="module")
def small_plan():
    """quick.toml with 5 slots of 2 s at 15 m/s: an ISAC plan in about a second."""
    sc = im.load_scenario(ROOT / "missions" / "quick.toml").replace(
        slots=5, duration_s=10.0, max_speed_mps=15.0)
    return sc, im.plan_mobile(sc, init=(500.0, 500.0), workers=1, max_outer=3)


def test_dense_schedule_delivers_its_reported_rate_on_quick(small_plan):
    sc, plan = small_plan
    held = dl.along_plan(plan)
    ds = bs.dense_schedule(sc, plan, 4, workers=1)
    assert ds.N == 5 * 4 + 1 and ds.slot_s == 0.5
    assert ds.violations() == []
    d = dl.along_plan(ds)
    assert_allclose(d.window_s, (-0.25, 10.25))   # its own clock: T + dt / S
    assert d.avg_weighted_sum_rate >= 0.99 * ds.avg_weighted_sum_rate
    assert d.worst_margin_db >= -0.5
    # the plan's per-slot beams held over their slots do not (the reason for the schedule)
    assert held.avg_weighted_sum_rate < 0.99 * plan.avg_weighted_sum_rate
    # the dense points follow the flyable trajectory: same limits as the plan, rest at the ends
    m, mp = dynamics.measure(ds.q, ds.slot_s), dynamics.measure(plan.q, plan.slot_s)
    assert m.max_speed_mps <= mp.max_speed_mps * (1 + 1e-9)
    assert m.max_accel_mps2 <= mp.max_accel_mps2 * (1 + 1e-9)
    assert_allclose(ds.q[[0, -1]], plan.q[[0, -1]])


def test_segment_sensing_holds_the_margin_with_slot_beams(small_plan):
    sc, plan = small_plan
    ds = bs.dense_schedule(sc, plan, 1, segment_points=5, workers=1)
    d = dl.along_plan(ds)
    assert d.worst_margin_db >= -0.05
    assert ds.violations() == []
