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
from isac_mission.beams.online import (OnlineBeams, OnlineJob, prefer_online, sensing_set,
                                       solve_online, uncertainty_points)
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
    with OnlineBeams(sol, rate_hz=2.0, robust_m=0.5) as ob:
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
    ob = OnlineBeams(sol, rate_hz=2.0)
    tau, off = 0.4 * sol.N * sol.slot_s, np.array([1.5, -2.0])
    here = ob.plan_at(tau)[0] + off
    ahead = np.array([0.0, 0.7, 2.0])
    t = np.arange(sol.N) * sol.slot_s
    want = np.column_stack([np.interp(tau + ahead, t, sol.q[:, 0]), np.interp(tau + ahead, t, sol.q[:, 1])]) + off
    assert_allclose(ob.predict_m(tau, here, ahead), want)
    job, i = ob.job_for(tau, here, (0.0, 0.0))
    assert_allclose(job.center_m, ob.predict_m(tau, here, [ob.latency_s + 0.5 * ob.period_s])[0])
    assert i == ob.schedule_index(tau + ob.latency_s + 0.5 * ob.period_s)
