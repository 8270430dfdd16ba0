"""Online and robust beams (issue 18, item 3): the per-solve problem, the worker, the review with
logged beams in force, and the command line's bad values."""

from __future__ import annotations

import time

import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import one_error_line, run_isac_mission
from isac_mission.analysis import delivered as dl
from isac_mission.analysis import flown
from isac_mission.beams import robust
from isac_mission.beams.online import (OnlineBeams, OnlineJob, PositionFilter, nearest_point,
                                       prefer_online, sensing_set, solve_online, uncertainty_points)
from isac_mission.solution import Solution


def _hand_margins(sol, points_m, w, R):
    """min_j gain / (Gamma d^2) [linear] seen from each point (P,), recomputed by hand from
    eqs 4, 5, 9 and 10a: a_m = exp(j 2 pi delta m cos theta), cos theta = H / d,
    gain = sum_k |a^H w_k|^2 + a^H R a."""
    H, M, delta = sol.altitude_m, w.shape[1], sol.spacing_wavelengths
    out = []
    for p in np.asarray(points_m, float):
        d = np.sqrt(np.sum((sol.targets - p) ** 2, axis=1) + H ** 2)
        a = np.exp(1j * 2 * np.pi * delta * np.outer(H / d, np.arange(M)))       # (J, M)
        gain = np.sum(np.abs(a.conj() @ w.T) ** 2, axis=1) + np.real(np.einsum("jm,mn,jn->j", a.conj(), R, a))
        out.append(np.min(gain / (sol.gamma * d ** 2)))
    return np.array(out)


def test_online_beams_replace_the_schedule_only_when_predicted_better():
    # (worst margin dB, rate): the sensing shortfall first, then the rate
    assert prefer_online((-0.2, 10.0), (-2.0, 12.0))       # fixes a shortfall > SHORTFALL_DB
    assert not prefer_online((-2.0, 12.0), (-0.2, 10.0))    # a larger shortfall is never better
    assert not prefer_online((0.0, 8.0), (-0.3, 12.0))      # a small shortfall is not worth the rate
    assert not prefer_online((0.5, 10.0), (0.1, 10.5))      # both meet sensing: the rate decides
    assert prefer_online((0.0, 10.6), (1.0, 10.5))
    assert not prefer_online((-0.03, 11.0), (0.0, 11.0))     # equal within the tolerance, equal rate


def test_uncertainty_points_lie_on_the_circle():
    pts = uncertainty_points([10.0, -5.0], 0.7, n=8)
    assert pts.shape == (8, 2)
    assert_allclose(np.linalg.norm(pts - [10.0, -5.0], axis=1), 0.7)
    assert uncertainty_points([0.0, 0.0], 0.0).shape == (0, 2)


def test_robust_beams_meet_sensing_at_every_point_of_their_uncertainty_set(quick_plan_dir):
    sol = Solution.load(quick_plan_dir)
    assert sol.gamma > 0
    i = sol.N // 2
    c = np.asarray(sol.q[i], float) + [1.3, -0.8]          # off the plan, as a tracking error
    seg = c + np.outer(np.linspace(0.0, 1.0, 3), [4.0, 0.0])
    robust = solve_online(sol.scenario, OnlineJob(c, sensing_set(c, seg, 0.7), (sol.w[i], sol.Rs[i])))
    pts = sensing_set(c, seg, 0.7)
    assert pts.shape == (3 + 8, 2)
    m_robust = _hand_margins(sol, pts, robust.w, robust.R)
    assert np.all(m_robust >= 1.0 - 1e-6), m_robust
    # and the power budget (eq. 10b)
    power = np.sum(np.abs(robust.w) ** 2) + np.real(np.trace(robust.R))
    assert power <= sol.scenario.max_power_w * (1 + 1e-6)
    # beams optimised for the centre only are short somewhere on the circle: the rows matter
    nominal = solve_online(sol.scenario, OnlineJob(c, c[None], (sol.w[i], sol.Rs[i])))
    m_nominal = _hand_margins(sol, uncertainty_points(c, 0.7), nominal.w, nominal.R)
    assert m_nominal.min() < m_robust.min()
    assert_allclose(_hand_margins(sol, c[None], nominal.w, nominal.R).min(), 1.0, atol=1e-3)  # active
    # the robust rows cost rate at the centre (never gain it)
    assert robust.objective <= nominal.objective * (1 + 1e-6)


def test_online_worker_returns_beams_in_force_without_blocking(quick_plan_dir):
    sol = Solution.load(quick_plan_dir)
    with OnlineBeams(sol, rate_hz=2.0, robust_m=0.5, by_position=False) as ob:
        ob.start()
        tau, got = 0.0, None
        t_call = []
        deadline = time.monotonic() + 120.0
        while got is None and time.monotonic() < deadline:
            t1 = time.perf_counter()
            got = ob.step(tau, sol.q[0] + [0.5, 0.0], [3.0, 0.0])
            t_call.append(time.perf_counter() - t1)
            time.sleep(0.02)
    assert got is not None and got.source == "online"
    assert got.solved_for_s == 0.0 and got.applied_at_s == 0.0
    assert got.index == ob.schedule_index(0.5 * ob.period_s + 0.5 * ob.period_s)
    assert ob.solves == 1
    # step() only polls: it never ran a solve itself (a solve is >= 10 ms of conic solves)
    assert max(t_call) < 0.5 * got.solve_s + 0.05


def test_review_with_the_schedule_logged_as_beams_in_force_equals_the_schedule(quick_plan_dir):
    """A second formulation: logging the schedule's own beams at its switch times gives the
    schedule's delivered rate and margin (delivered.along_track)."""
    sol = Solution.load(quick_plan_dir)
    t0 = 100.0
    rng = np.random.default_rng(3)
    tt = t0 - 2.0 + np.linspace(0.0, sol.N * sol.slot_s + 4.0, 200)
    plan_t = np.arange(sol.N) * sol.slot_s
    pos = np.column_stack([np.interp(tt - t0, plan_t, sol.q[:, 0]), np.interp(tt - t0, plan_t, sol.q[:, 1])])
    pos += rng.normal(0.0, 2.0, pos.shape)
    alt = np.full(tt.size, sol.altitude_m)
    ref = dl.along_track(sol, tt, pos, alt, mission_start_s=t0)
    none = flown.along_track_in_force(sol, tt, pos, alt, mission_start_s=t0, beams=flown.LoggedBeams.none(sol))
    assert_allclose(none.avg_weighted_sum_rate, ref.avg_weighted_sum_rate, rtol=1e-12)
    assert_allclose(none.worst_margin_db, ref.worst_margin_db, atol=1e-9)
    switches = t0 + np.concatenate([[-0.5 * sol.slot_s], (np.arange(sol.N - 1) + 0.5) * sol.slot_s])
    same = flown.LoggedBeams(switches, sol.w.copy(), sol.Rs.copy(), ("online",) * sol.N)
    got = flown.along_track_in_force(sol, tt, pos, alt, mission_start_s=t0, beams=same)
    assert_allclose(got.avg_weighted_sum_rate, ref.avg_weighted_sum_rate, rtol=1e-9)
    assert_allclose(got.worst_margin_db, ref.worst_margin_db, atol=1e-9)
    # a "schedule" row puts the schedule's beams (by plan time) back in force
    back = flown.LoggedBeams(np.array([t0 - 1.0, t0 - 0.5 * sol.slot_s]), sol.w[:2] * 0.5, sol.Rs[:2] * 0.5,
                             ("online", "schedule"))
    got = flown.along_track_in_force(sol, tt, pos, alt, mission_start_s=t0, beams=back)
    assert_allclose(got.avg_weighted_sum_rate, ref.avg_weighted_sum_rate, rtol=1e-12)
    # other beams in force do change it
    other = flown.LoggedBeams(switches[:1], sol.w[:1], sol.Rs[:1], ("online",))
    assert flown.along_track_in_force(sol, tt, pos, alt, mission_start_s=t0, beams=other
                                      ).avg_weighted_sum_rate < 0.99 * ref.avg_weighted_sum_rate


@pytest.mark.parametrize("args, option", [
    (["--beams", "bogus"], "--beams"),
    (["--beams", "online", "--robust-m", "-0.5", "--record", "x.rrd"], "--robust-m"),
    (["--beams", "online", "--beams-rate-hz", "0", "--record", "x.rrd"], "--beams-rate-hz"),
    (["--robust-m", "0.5"], "--robust-m"),
    (["--beams", "online"], "--beams online"),
])
def test_fly_bad_beam_options_exit_2_naming_the_option(quick_plan_dir, tmp_path, args, option):
    r = run_isac_mission("fly", quick_plan_dir, "--connect", "udpout:127.0.0.1:9", *args, cwd=tmp_path,
                         timeout=60)
    assert r.returncode == 2, r.stderr
    assert option in one_error_line(r)


def test_prediction_follows_the_plan_with_the_current_offset(quick_plan_dir):
    sol = Solution.load(quick_plan_dir)
    ob = OnlineBeams(sol, rate_hz=2.0, by_position=False)
    tau, off = 0.4 * sol.N * sol.slot_s, np.array([1.5, -2.0])
    here = ob.plan_at(tau)[0] + off
    ahead = np.array([0.0, 0.7, 2.0])
    t = np.arange(sol.N) * sol.slot_s
    want = np.column_stack([np.interp(tau + ahead, t, sol.q[:, 0]), np.interp(tau + ahead, t, sol.q[:, 1])]) + off
    assert_allclose(ob.predict_m(tau, here, ahead), want)
    job, i = ob.job_for(tau, here, (0.0, 0.0))
    assert_allclose(job.center_m, ob.predict_m(tau, here, [ob.latency_s + 0.5 * ob.period_s])[0])
    assert i == ob.schedule_index(tau + ob.latency_s + 0.5 * ob.period_s)


def test_nearest_point_is_the_closest_schedule_point_within_the_window():
    rng = np.random.default_rng(5)
    q = np.cumsum(rng.normal(0.0, 1.0, (200, 2)), axis=0)
    slot = 0.1
    for _ in range(50):
        tau, p = rng.uniform(0.0, 20.0), rng.normal(q.mean(0), 5.0)
        got = nearest_point(q, slot, tau, p, window_s=1.5)
        cand = [i for i in range(len(q)) if abs(i * slot - tau) <= 1.5 + 1e-9]
        # brute force over the window (the window's ends rounded outward to whole points)
        want = min(range(max(min(cand) - 1, 0), min(max(cand) + 1, len(q) - 1) + 1),
                   key=lambda i: np.sum((q[i] - p) ** 2))
        assert_allclose(np.sum((q[got] - p) ** 2), np.sum((q[want] - p) ** 2))
        assert abs(got * slot - tau) <= 1.5 + slot + 1e-9


def test_position_filter_follows_the_velocity_and_removes_fast_noise():
    t = np.arange(0.0, 30.0, 0.1)
    v = np.array([12.0, -5.0])
    truth = np.outer(t, v) + [3.0, 4.0]
    f = PositionFilter(tau_s=1.0)
    exact = np.array([f.update(ti, p, v) for ti, p in zip(t, truth)])
    assert_allclose(exact, truth, atol=1e-9)          # no noise: the filter is the truth
    noise = np.random.default_rng(2).normal(0.0, 0.5, truth.shape)
    f = PositionFilter(tau_s=1.0)
    got = np.array([f.update(ti, p, v) for ti, p in zip(t, truth + noise)])
    err, raw = (got - truth)[50:], noise[50:]
    # white noise of sigma through a first-order filter with gain k per sample: sigma^2 k / (2 - k)
    k = 1.0 - np.exp(-0.1)
    assert_allclose(np.std(err), 0.5 * np.sqrt(k / (2 - k)), rtol=0.25)
    assert np.std(err) < 0.4 * np.std(raw)


def test_beams_by_position_follow_a_vehicle_that_lags_the_plan(quick_plan_dir):
    sol = Solution.load(quick_plan_dir)
    ob = OnlineBeams(sol, solve=False)
    assert ob.start() == 0.0
    lag = 0.6 * sol.slot_s
    t = np.arange(sol.N) * sol.slot_s
    vel = np.diff(sol.q, axis=0) / sol.slot_s
    in_force = None
    checked = 0
    for tau in np.arange(lag, (sol.N - 1) * sol.slot_s + lag, 0.05 * sol.slot_s):
        where = np.array([np.interp(tau - lag, t, sol.q[:, 0]), np.interp(tau - lag, t, sol.q[:, 1])])
        v = vel[min(int((tau - lag) // sol.slot_s), sol.N - 2)]
        got = ob.step(tau, where, v)            # exact velocity: the filter is the track
        if got is not None:
            assert got.source == "nearest"
            assert_allclose(got.w, sol.w[got.index])
            in_force = got.index
        # the beams of where the vehicle is (the plan lag seconds ago), not of the plan now
        best = nearest_point(sol.q, sol.slot_s, tau, where)
        assert_allclose(np.linalg.norm(sol.q[in_force] - where), np.linalg.norm(sol.q[best] - where),
                        atol=1e-6)
        checked += in_force != ob.schedule_index(tau)
    assert checked > 0          # the lag made them differ from the schedule by plan time


def test_review_uses_the_logged_nearest_beams(quick_plan_dir):
    sol = Solution.load(quick_plan_dir)
    t0 = 50.0
    plan_t = np.arange(sol.N) * sol.slot_s
    tt = t0 + np.linspace(-1.0, sol.N * sol.slot_s + 1.0, 300)
    pos = np.column_stack([np.interp(tt - t0, plan_t, sol.q[:, 0]), np.interp(tt - t0, plan_t, sol.q[:, 1])])
    alt = np.full(tt.size, sol.altitude_m)
    ref = flown.along_track_in_force(sol, tt, pos, alt, mission_start_s=t0, beams=flown.LoggedBeams.none(sol))
    # the first point's beams held all along, logged as "nearest": not the schedule's
    held = flown.LoggedBeams(np.array([t0 - 1.0]), sol.w[:1], sol.Rs[:1], ("nearest",))
    got = flown.along_track_in_force(sol, tt, pos, alt, mission_start_s=t0, beams=held)
    lo, hi = dl.schedule_window_s(sol)
    tn = np.linspace(lo, hi, 4001)
    pn = np.column_stack([np.interp(tn, plan_t, sol.q[:, 0]), np.interp(tn, plan_t, sol.q[:, 1])])
    rate, _ = dl.evaluate(flown._WithBeams(sol, sol.w[:1], sol.Rs[:1]), np.zeros(tn.size, int), pn)
    assert_allclose(got.avg_weighted_sum_rate, np.trapezoid(rate, tn) / (hi - lo), rtol=2e-3)
    assert got.avg_weighted_sum_rate < 0.99 * ref.avg_weighted_sum_rate


def test_error_offsets_match_the_gaussian_mean_and_covariance():
    for sigma in (0.3, 0.5, 1.2):
        e = robust.error_offsets(sigma)
        assert e.shape == (robust.RING_POINTS + 1, 2)
        assert_allclose(e.mean(axis=0), 0.0, atol=1e-12)
        assert_allclose(e.T @ e / len(e), sigma ** 2 * np.eye(2), atol=1e-12)
    assert_allclose(robust.error_offsets(0.0), np.zeros((1, 2)))


def test_robust_beams_raise_the_expected_rate_and_sense_over_the_error_set(quick_plan_dir):
    sol = Solution.load(quick_plan_dir)
    sigma = 1.0
    g = robust.beam_groups(sol)[len(robust.beam_groups(sol)) // 2]
    w, R = robust._solve_group((sol.q[g], (sol.w[g[0]], sol.Rs[g[0]])), sol.scenario, sigma, 50, 1e-5)
    pts = (sol.q[g][:, None, :] + robust.error_offsets(sigma)[None]).reshape(-1, 2)
    assert np.all(_hand_margins(sol, pts, w, R) >= 1.0 - 1e-6)
    power = np.sum(np.abs(w) ** 2) + np.real(np.trace(R))
    assert power <= sol.scenario.max_power_w * (1 + 1e-6)
    c = sol.q[g[len(g) // 2]]
    nominal = (sol.w[g[0]], sol.Rs[g[0]])
    # against an independent Monte Carlo average of the rate over the Gaussian error
    mc_r = robust.expected_rate(sol, w, R, c, sigma, draws=4000, seed=1)
    mc_n = robust.expected_rate(sol, *nominal, c, sigma, draws=4000, seed=1)
    assert mc_r >= mc_n * (1 - 1e-3)
    # the cubature is close to the Monte Carlo average it stands for
    assert_allclose(robust.expected_rate(sol, w, R, c, sigma), mc_r, rtol=0.02)


def test_switches_ahead_follow_the_dead_reckoned_estimate(quick_plan_dir):
    sol = Solution.load(quick_plan_dir)
    ob = OnlineBeams(sol, solve=False)
    i = sol.N // 2
    v = (sol.q[i + 1] - sol.q[i]) / sol.slot_s
    tau = i * sol.slot_s
    ob.step(tau, sol.q[i], v)
    got = ob.ahead(tau, horizon_s=sol.slot_s)
    step = 0.5 * sol.slot_s
    # brute force: the nearest point to q[i] + v s on the half-point grid, changes only
    want, last = [], ob._nearest
    for s in np.arange(step, sol.slot_s + 1e-9, step):
        j = nearest_point(sol.q, sol.slot_s, tau + s, sol.q[i] + v * s)
        if j != last:
            want.append((tau + s, j))
            last = j
    assert [(b.applied_at_s, b.index) for b in got] == want
    assert want and all(b.source == "nearest" for b in got)
    for b in got:
        ob.commit(b)
    assert ob._nearest == want[-1][1]


@pytest.mark.parametrize("args", [["--robust-m", "-0.5"], ["--robust-m", "nan"],
                                  ["--robust-m", "0.5", "--mode", "hover"],
                                  ["--robust-m", "0.5", "--sub-slots", "0"]])
def test_plan_bad_robust_option_exits_2_naming_it(tmp_path, args):
    from conftest import MISSIONS
    r = run_isac_mission("plan", MISSIONS / "quick.toml", "--out", tmp_path / "o", *args, cwd=tmp_path,
                         timeout=60)
    assert r.returncode == 2, r.stderr
    assert "--robust-m" in one_error_line(r)


@pytest.mark.slow
def test_plan_with_robust_beams_saves_the_robust_schedule(tmp_path):
    from conftest import MISSIONS
    out = tmp_path / "rob"
    r = run_isac_mission("plan", MISSIONS / "quick_px4.toml", "--out", out, "--robust-m", "0.5",
                         "--workers", "2", cwd=tmp_path, timeout=900)
    assert r.returncode == 0, r.stderr
    sol = Solution.load(out)
    assert sol.diagnostics["robust_sigma_m"] == 0.5
    # the saved rate is the robust beams' own at the planned points; the nominal one is kept
    rate, _ = dl.evaluate(sol, np.arange(sol.N), sol.q)
    assert_allclose(sol.avg_weighted_sum_rate, rate.mean(), rtol=1e-9)
    assert sol.diagnostics["nominal_avg_weighted_sum_rate"] > 0.9 * sol.avg_weighted_sum_rate
    # sensing holds at the schedule points (each is one of its beam set's points)
    for i in range(0, sol.N, max(sol.N // 10, 1)):
        assert _hand_margins(sol, sol.q[i:i + 1], sol.w[i], sol.Rs[i])[0] >= 1.0 - 1e-6
