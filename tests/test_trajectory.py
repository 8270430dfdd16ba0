"""Mobile UAV planner (isac_mission.planning.trajectory): Algorithm 1, benchmarks, P10, FP2, gradients.

Default tests use missions/quick.toml (K=3, M=6, J=6, N=8); the paper.toml comparisons are
marked slow. Every solution is checked from its saved files with channel.py directly.
"""

from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

import isac_mission as im
from isac_mission.model import channel
from isac_mission.planning import feasibility
from isac_mission.planning import trajectory as tj
from isac_mission.beams import min_sensing_power
from isac_mission.errors import InfeasibleProblem
from isac_mission.model.scenario import parse_scenario
from isac_mission.solution import Solution

ROOT = Path(__file__).resolve().parents[1]
DESIGNS = ("isac", "comm-only", "sensing-only", "straight", "fly-hover-fly")


# ------------------------------------------------------------------------------------ fixtures

@pytest.fixture(scope="module")
def hover(quick):
    return im.plan_hover(quick, "isac", workers=1)


@pytest.fixture(scope="module")
def gmap(quick):
    return feasibility.gamma_max_map(quick, workers=1)


@pytest.fixture(scope="module")
def plans(quick, hover, gmap):
    """One plan per design on quick.toml, 1 worker."""
    return {
        "straight": tj.plan_mobile(quick, "straight", workers=1),
        "fly-hover-fly": tj.plan_mobile(quick, "fly-hover-fly", workers=1, init=hover),
        "isac": tj.plan_mobile(quick, "isac", workers=1, init=hover, gamma_map=gmap),
        # comm-only starts from the ISAC hover point here (its own P1 search costs ~10 s; the
        # default path is the one the 2-worker test runs for isac)
        "comm-only": tj.plan_mobile(quick, "comm-only", workers=1, init=hover),
        "sensing-only": tj.plan_mobile(quick, "sensing-only", workers=1),
    }


@pytest.fixture(scope="module")
def isac_fixed(quick, hover, gmap):
    """The paper's literal Algorithm 1 (fixed-beam acceptance)."""
    return tj.plan_mobile(quick, "isac", workers=1, init=hover, gamma_map=gmap,
                          acceptance="fixed-beams")


def _random_beams(sc, N, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.uniform(380.0, 620.0, (N, 2))
    w = 0.1 * (rng.normal(size=(N, sc.K, sc.M)) + 1j * rng.normal(size=(N, sc.K, sc.M)))
    A = rng.normal(size=(N, sc.M, sc.M)) + 1j * rng.normal(size=(N, sc.M, sc.M))
    R = 0.01 * A @ np.conj(np.swapaxes(A, -1, -2))
    return q, w, R


def _central_difference(fun, q, eps=1e-4):
    """d fun / d q[n, x] for a function of q (N, 2) returning (N, ...) (slot-separable)."""
    out = []
    for x in range(2):
        dq = np.zeros_like(q)
        dq[:, x] = eps
        out.append((fun(q + dq) - fun(q - dq)) / (2 * eps))
    return np.stack(out, axis=-1)


# ------------------------------------------------------------------------------------ gradients

def test_slot_rates_are_the_channel_rates(quick):
    q, w, R = _random_beams(quick, 5)
    r, _ = tj.slot_rates_and_grad(quick, q, w, R)
    h = channel.channels(q, quick.users_m, quick.M, quick.spacing_wavelengths,
                         quick.altitude_m, quick.ref_gain)
    assert_allclose(r, channel.rates(h, w, R, quick.noise_w), rtol=1e-12, atol=1e-14)
    assert_allclose(tj.slot_objectives(quick, q, w, R), r @ quick.alpha, rtol=1e-12)


@pytest.mark.parametrize("seed", [0, 1])
def test_rate_gradient_matches_finite_differences(quick, seed):
    q, w, R = _random_beams(quick, 6, seed)
    _, g = tj.slot_rates_and_grad(quick, q, w, R)
    fd = _central_difference(lambda x: tj.slot_rates_and_grad(quick, x, w, R)[0], q)
    assert_allclose(g, fd, rtol=1e-6, atol=1e-9 * np.abs(g).max())
    _, gw = tj.slot_objective_and_grad(quick, q, w, R)
    assert_allclose(gw, np.einsum("nkx,k->nx", g, quick.alpha), rtol=1e-12)


def test_rate_gradient_at_optimised_beams(quick, plans):
    """Optimised beams put nulls on the other users: the sharpest case for the gradient."""
    s = plans["isac"]
    _, g = tj.slot_rates_and_grad(quick, s.q, s.w, s.Rs)
    fd = _central_difference(lambda x: tj.slot_rates_and_grad(quick, x, s.w, s.Rs)[0], s.q,
                             eps=1e-5)
    assert_allclose(g, fd, rtol=1e-5, atol=1e-7 * np.abs(g).max())


def test_noise_term_gradient_has_the_factor_two(quick):
    """With no beams at all, e_k = f_k = (sigma^2 / beta) d^2 + ...; check the d^2 part."""
    q, w, R = _random_beams(quick, 3)
    w[:, 1:] = 0.0            # only user 0 has a beam: f_0 is the noise term plus R
    R = np.zeros_like(R)
    _, g = tj.slot_rates_and_grad(quick, q, w, R)
    fd = _central_difference(lambda x: tj.slot_rates_and_grad(quick, x, w, R)[0], q)
    assert_allclose(g[:, 0], fd[:, 0], rtol=1e-6)


def test_beampattern_gradient_matches_finite_differences(quick):
    q, w, R = _random_beams(quick, 6, seed=3)
    gains, grad = tj.slot_gains_and_grad(quick, q, w, R)
    a = channel.steering(q, quick.targets_m, quick.M, quick.spacing_wavelengths,
                         quick.altitude_m)
    assert_allclose(gains, channel.beampattern_gains(a, w, R), rtol=1e-12)
    fd = _central_difference(lambda x: tj.slot_gains_and_grad(quick, x, w, R)[0], q)
    assert_allclose(grad, fd, rtol=1e-6, atol=1e-9 * np.abs(grad).max())


def test_normalised_gain_gradient_matches_finite_differences(quick):
    q, _, R = _random_beams(quick, 4, seed=4)
    _, grad = tj.normalised_gains_and_grad(quick, q, R)
    fd = _central_difference(lambda x: tj.normalised_gains_and_grad(quick, x, R)[0], q)
    assert_allclose(grad, fd, rtol=1e-6, atol=1e-9 * np.abs(grad).max())


# ------------------------------------------------------------------------------------ solutions

@pytest.mark.parametrize("design", DESIGNS)
def test_saved_solution_meets_every_constraint(quick, plans, design, tmp_path):
    sol = plans[design]
    sol.save(tmp_path)
    s = Solution.load(tmp_path)
    assert s.design == design and s.mode == "mobile"
    assert s.q.shape == (quick.slots, 2)
    assert s.violations() == []
    # endpoints, speed (eqs 11-13)
    assert_allclose(s.q[0], quick.start_m, rtol=0, atol=1e-9)
    assert_allclose(s.q[-1], quick.end_m, rtol=0, atol=1e-9)
    steps = np.linalg.norm(np.diff(s.q, axis=0), axis=1)
    assert np.all(steps <= quick.max_step_m * (1 + 1e-6))
    assert_allclose(s.slot_s, quick.duration_s / quick.slots)
    # power (14b) and PSD
    power = np.sum(np.abs(s.w) ** 2, axis=(1, 2)) + np.trace(s.Rs, axis1=1, axis2=2).real
    assert np.all(power <= quick.max_power_w * (1 + 1e-6))
    assert np.linalg.eigvalsh(s.Rs).min() >= -1e-9 * quick.max_power_w
    # rates and gains recomputed with channel.py from the saved arrays
    h = channel.channels(s.q, s.users, s.antennas, s.spacing_wavelengths, s.altitude_m,
                         s.ref_gain)
    a = channel.steering(s.q, s.targets, s.antennas, s.spacing_wavelengths, s.altitude_m)
    rates = channel.rates(h, s.w, s.Rs, s.noise_w)
    gains = channel.beampattern_gains(a, s.w, s.Rs)
    assert_allclose(s.rates, rates, rtol=1e-9, atol=1e-12)
    assert_allclose(s.gains, gains, rtol=1e-9, atol=1e-15)
    d2 = channel.distances(s.q, s.targets, s.altitude_m) ** 2
    expected_gamma = {"comm-only": 0.0, "sensing-only": (gains / d2).min()}.get(design,
                                                                                 quick.gamma)
    assert_allclose(s.gamma, expected_gamma, rtol=1e-12)
    assert np.all(gains >= s.gamma * d2 * (1 - 1e-9))
    assert_allclose(s.avg_weighted_sum_rate, np.mean(rates @ quick.alpha), rtol=1e-12)
    assert_allclose(s.history[-1], (np.mean(rates @ quick.alpha) if design != "sensing-only"
                                    else np.mean((gains / d2).min(axis=1))), rtol=1e-9)


def test_sensing_only_meets_the_isac_threshold_on_quick(quick, plans):
    s = plans["sensing-only"]
    assert s.gamma >= quick.gamma
    assert np.all(s.w == 0) and s.avg_weighted_sum_rate == 0.0
    # P10 beats P9 beams on the straight line and at the fly-hover-fly positions
    for other in ("straight", "fly-hover-fly"):
        q = plans[other].q
        R = tj.FullPowerSensing(quick, "fast")(q)
        assert s.history[-1] >= tj.slot_min_normalised_gain(quick, q, R).mean() * (1 - 1e-9)


@pytest.mark.parametrize("design", ["isac", "comm-only", "sensing-only"])
def test_outer_history_never_decreases(plans, design):
    h = np.asarray(plans[design].history)
    assert len(h) >= 2
    assert np.all(np.diff(h) >= 0.0)
    assert h[-1] > h[0]
    log = plans[design].extra["outer_log"]
    assert [e["objective"] for e in log] == list(h[1:])


def test_isac_history_starts_at_the_best_of_fly_hover_fly_and_straight(plans):
    """The initial trajectory is the better of FHF toward the P1 hover point and SF, with cold
    beams as the benchmarks have them: the start value is the benchmarks' maximum exactly."""
    s = plans["isac"]
    cands = {c["method"]: c["objective"] for c in s.extra["init"]["candidates"]}
    assert_allclose(cands["fly-hover-fly"], plans["fly-hover-fly"].avg_weighted_sum_rate,
                    rtol=1e-12)
    assert_allclose(cands["straight"], plans["straight"].avg_weighted_sum_rate, rtol=1e-12)
    best = max(plans["fly-hover-fly"].avg_weighted_sum_rate,
               plans["straight"].avg_weighted_sum_rate)
    assert_allclose(s.history[0], best, rtol=1e-12)
    assert s.extra["init"]["method"] == max(cands, key=cands.get)


def test_fixed_beam_algorithm_history_and_p7_steps(quick, isac_fixed, plans):
    s = isac_fixed
    assert s.violations() == []
    h = np.asarray(s.history)
    assert np.all(np.diff(h) >= 0.0)
    assert_allclose(h[0], plans["fly-hover-fly"].avg_weighted_sum_rate, rtol=1e-12)
    steps = s.extra["trajectory_steps"]
    assert steps and steps[0]["accepted"] > 0
    for st in steps:
        p7 = np.asarray(st["p7"])
        assert len(p7) == st["accepted"] + 1
        assert np.all(np.diff(p7) > 0.0)          # a worse P7 value is never accepted
    assert h[-1] >= plans["fly-hover-fly"].avg_weighted_sum_rate


def test_trajectory_step_keeps_the_beams_feasible(quick, plans):
    """One P8.l trust-region run from the FHF solution with its (fixed) beams."""
    f = plans["fly-hover-fly"]
    st = tj.trajectory_step(quick, f.q, f.w, f.Rs, quick.gamma)
    vals = np.asarray(st.values)
    assert st.accepted >= 1 and len(vals) == st.accepted + 1
    assert np.all(np.diff(vals) > 0)
    assert_allclose(vals[0], tj.slot_objectives(quick, f.q, f.w, f.Rs).mean(), rtol=1e-12)
    assert_allclose(vals[-1], tj.slot_objectives(quick, st.q, f.w, f.Rs).mean(), rtol=1e-12)
    assert np.all(tj.slot_sensing_ok(quick, st.q, f.w, f.Rs, quick.gamma))
    assert_allclose(st.q[[0, -1]], [quick.start_m, quick.end_m], atol=1e-9)
    assert np.linalg.norm(np.diff(st.q, axis=0), axis=1).max() <= quick.max_step_m * (1 + 1e-9)
    assert st.radii.max() < tj.TR_INIT_FRAC * quick.max_step_m or st.solves == tj.MAX_INNER


def test_trust_region_of_zero_keeps_the_trajectory(quick, plans):
    f = plans["fly-hover-fly"]
    _, g = tj.slot_objective_and_grad(quick, f.q, f.w, f.Rs)
    q = tj.p8_trial(quick, f.q, g, np.zeros(quick.slots), quick.gamma, (f.w, f.Rs))
    assert_allclose(q, f.q, atol=1e-6)


def test_isac_beats_the_benchmarks_and_comm_only_beats_isac(plans):
    isac = plans["isac"].avg_weighted_sum_rate
    assert isac >= plans["fly-hover-fly"].avg_weighted_sum_rate
    assert isac >= plans["straight"].avg_weighted_sum_rate
    assert plans["comm-only"].avg_weighted_sum_rate >= isac


def test_two_workers_give_the_same_solution(quick, plans):
    """Full default chain (P1 hover point, Gamma_max map, Algorithm 1) with 2 processes."""
    two = tj.plan_mobile(quick, "isac", workers=2)
    one = plans["isac"]
    assert_allclose(two.q, one.q, rtol=0, atol=1e-9)
    assert_allclose(two.w, one.w, rtol=0, atol=1e-12)
    assert_allclose(two.avg_weighted_sum_rate, one.avg_weighted_sum_rate, rtol=1e-12)
    assert_allclose(two.history, one.history, rtol=1e-12)


def test_a_plans_shared_sensing_solve_is_the_fresh_solve(quick):
    """Within sensing.shared_solves a position's SDP is solved once and reused; the reused
    result has the same floats as a solve outside (the plan's numbers do not change), a
    position 1e-9 m away is solved for itself, and a block opened by another process (a forked
    worker's inherited copy) is not used."""
    from isac_mission.beams import sensing
    q = np.array([55.0, 40.0])
    fresh = min_sensing_power(quick, q)
    with sensing.shared_solves():
        assert sensing.known_sensing(quick, q) is None
        a = min_sensing_power(quick, q)
        assert sensing.known_sensing(quick, q) is a
        assert min_sensing_power(quick, q.copy()) is a
        near = min_sensing_power(quick, q + [1e-9, 0.0])
        assert near is not a
    assert np.array_equal(a.R_unit, fresh.R_unit) and a.gamma_max == fresh.gamma_max
    assert sensing.known_sensing(quick, q) is None          # closed with its block
    token = sensing._SOLVES.set((-1, {}))                   # another process's block
    try:
        assert min_sensing_power(quick, q) is not min_sensing_power(quick, q)
    finally:
        sensing._SOLVES.reset(token)


def test_a_beam_round_in_workers_brings_their_sensing_solves_back(quick, plans):
    """beam_round across 2 processes inside shared_solves: every solved position's SDP is
    known to this process afterwards (so the full-power sensing rows at it are not solved
    again) and equals a fresh solve here; the beams equal a 1-process round outside."""
    from isac_mission.beams import sensing
    from isac_mission.planning.trajectory.slots import FullPowerSensing, beam_round
    q = plans["isac"].q + np.array([0.7, -0.4])            # positions nobody solved yet
    ref = beam_round(quick, q, "isac", workers=1)
    with sensing.shared_solves():
        two = beam_round(quick, q, "isac", workers=2)
        for p in q:
            known = sensing.known_sensing(quick, p)
            assert known is not None
            fresh = sensing._min_sensing_power(quick, p, "fast", sensing.solver_attempts(quick))
            assert np.array_equal(known.R_unit, fresh.R_unit)
        full = FullPowerSensing(quick, "fast")(q)
    assert np.array_equal(full, FullPowerSensing(quick, "fast")(q))
    assert np.array_equal(two.w, ref.w) and np.array_equal(two.R, ref.R)


def test_a_plan_solves_each_positions_sensing_sdp_once(quick, hover, gmap, monkeypatch):
    """Algorithm 1 checks a slot position's feasibility, solves its beams and linearises its
    full-power sensing rows at it: with one process, each position's SDP is solved once."""
    from isac_mission.beams import sensing
    solved = []
    real = sensing._min_sensing_power

    def counted(sc, q, method, attempts):
        solved.append(q.tobytes())
        return real(sc, q, method, attempts)

    monkeypatch.setattr(sensing, "_min_sensing_power", counted)
    sol = tj.plan_mobile(quick, "isac", workers=1, init=hover, gamma_map=gmap)
    assert sol.iterations >= 1 and len(solved) > sol.N
    assert len(solved) == len(set(solved))


# ------------------------------------------------------------------------------------ benchmarks

def test_straight_flight_has_constant_speed(quick, plans):
    q = plans["straight"].q
    steps = np.linalg.norm(np.diff(q, axis=0), axis=1)
    assert_allclose(steps, np.linalg.norm(quick.end_m - quick.start_m) / (quick.slots - 1))


def test_fly_hover_fly_reaches_the_hover_point_at_full_speed(quick, hover, plans):
    q = plans["fly-hover-fly"].q
    p = tj.choose_hover_point(quick, hover)
    assert any(np.allclose(p, o) for o in hover.extra["optima_m"])
    at = np.flatnonzero(np.linalg.norm(q - p, axis=1) < 1e-9)
    assert at.size >= 2 and np.all(np.diff(at) == 1)
    steps = np.linalg.norm(np.diff(q, axis=0), axis=1)
    out, back = steps[:at[0]], steps[at[-1]:]
    V = quick.max_step_m
    assert np.all(out[:-1] >= V * (1 - 1e-9)) and np.all(back[1:] >= V * (1 - 1e-9))


def test_fly_hover_fly_hovers_at_the_furthest_point_when_time_is_short(quick):
    sc = quick.replace(duration_s=7.0, slots=8)      # V dt = 26.25 m, 7 steps
    p = np.array([450.0, 425.0])                       # 100 m out, 141 m back: 4 + 6 > 7
    q, info = tj.fly_hover_fly_trajectory(sc, p)
    V = sc.max_step_m
    assert not info["hover_reached"]
    assert_allclose(q[[0, -1]], [sc.start_m, sc.end_m], atol=1e-12)
    assert np.linalg.norm(np.diff(q, axis=0), axis=1).max() <= V * (1 + 1e-12)
    x = np.asarray(info["hover_at_m"])
    u = (p - sc.start_m) / np.linalg.norm(p - sc.start_m)
    t = (x - sc.start_m) @ u
    assert_allclose(x, sc.start_m + t * u, atol=1e-9)          # on the way to the hover point
    assert 0 < t < np.linalg.norm(p - sc.start_m)

    def hops(y):
        return math.ceil(np.linalg.norm(y - sc.start_m) / V - 1e-9) + \
            math.ceil(np.linalg.norm(sc.end_m - y) / V - 1e-9)

    assert hops(x) <= sc.slots - 1
    assert hops(x + 1e-3 * u) > sc.slots - 1                 # furthest such point


def test_straight_flight_too_slow_is_infeasible(quick):
    sc = quick.replace(duration_s=3.0, slots=4)       # 3 steps of 22.5 m < 100 m
    with pytest.raises(InfeasibleProblem, match=r"about 4\.4 s"):
        tj.plan_mobile(sc, "straight", workers=1)


# ------------------------------------------------------------------------------------ feasibility

def test_start_outside_the_feasible_set(quick_toml):
    data = copy.deepcopy(quick_toml)
    data["uav"]["start_m"] = [450.0, 300.0]
    sc = parse_scenario(data, where="test")
    g_start = min_sensing_power(sc, sc.start_m).gamma_max
    assert g_start < sc.gamma
    for design in ("isac", "straight", "fly-hover-fly"):
        with pytest.raises(InfeasibleProblem) as err:
            tj.plan_mobile(sc, design, workers=1, init=np.array([450.0, 425.0]))
        msg = str(err.value)
        assert "start point (450.0, 300.0)" in msg
        assert f"{10 * math.log10(g_start):.2f} dB" in msg
        assert err.value.where_m == (450.0, 300.0)
        assert_allclose(err.value.gamma_max, g_start)


def test_duration_too_short_to_connect_start_and_end(quick, gmap):
    sc = quick.replace(duration_s=4.0, slots=4)       # V dt = 30 m, 3 steps, 100 m to go
    pts = gmap.points[gmap.feasible(sc.gamma).ravel()]
    t_min = feasibility.shortest_feasible_duration(sc, pts)
    assert 4.0 < t_min < 5.0
    with pytest.raises(InfeasibleProblem) as err:
        tj.plan_mobile(sc, "isac", workers=1, gamma_map=gmap, init=np.array([450.0, 425.0]))
    msg = str(err.value)
    assert f"about {t_min:.1f} s" in msg
    assert "needs 4 steps" in msg and "3 are available" in msg
    # the duration the message gives suffices (FP2 has a witness there), a hair less does not
    assert feasibility.reachability(sc.replace(duration_s=t_min), pts).reachable
    assert not feasibility.reachability(sc.replace(duration_s=0.99 * t_min), pts).reachable
    with pytest.raises(InfeasibleProblem, match=r"shortest feasible duration is about"):
        tj.plan_mobile(sc, "comm-only", workers=1, init=np.array([450.0, 425.0]))


def test_fine_time_resolution_path_is_split_into_short_steps(quick, gmap):
    """V dt below the grid step: the FP2 path uses k-fold edges split into k checked steps."""
    sc = quick.replace(duration_s=16.0, slots=40)     # V dt = 12 m < 25 m grid step
    pts, route = feasibility.fp2_route(sc, gmap, "fast")
    steps = np.linalg.norm(np.diff(route, axis=0), axis=1)
    assert np.all(steps <= sc.max_step_m)
    assert np.all(feasibility.slot_gamma_max(sc, route) >= sc.gamma)
    assert len(route) - 1 <= sc.slots - 1


def test_initial_trajectory_falls_back_to_the_feasible_grid_path(quick):
    """Gamma = -41 dB leaves a strip above the sensing area: FHF toward (450, 425) leaves it."""
    sc = quick.replace(gamma_db=-41.0)
    gm = feasibility.gamma_max_map(sc, workers=1)
    pts, route = feasibility.fp2_route(sc, gm, "fast")
    p = np.array([450.0, 425.0])
    fhf, _ = tj.fly_hover_fly_trajectory(sc, p)
    assert np.any(feasibility.slot_gamma_max(sc, fhf) < sc.gamma)
    q, info = tj.initial_trajectory(sc, p, sc.gamma, feasible_points=pts, route=route)
    assert info["method"].startswith("graph-path")
    assert q.shape == (sc.slots, 2)
    assert_allclose(q[[0, -1]], [sc.start_m, sc.end_m], atol=0)
    assert np.linalg.norm(np.diff(q, axis=0), axis=1).max() <= sc.max_step_m
    assert np.all(feasibility.slot_gamma_max(sc, q) >= sc.gamma)


def test_bad_arguments(quick):
    with pytest.raises(ValueError, match="design"):
        tj.plan_mobile(quick, "hover")
    with pytest.raises(ValueError, match="acceptance"):
        tj.plan_mobile(quick, "isac", acceptance="greedy")
    with pytest.raises(ValueError, match="shape"):
        tj.plan_mobile(quick, "comm-only", init=np.zeros((3, 2)))


def test_public_api_plan_mobile(quick, plans):
    s = im.plan_mobile(quick, design="straight", workers=1)
    assert_allclose(s.q, plans["straight"].q)


# ------------------------------------------------------------------------------------ paper

def _small_paper(paper_toml: dict):
    """paper.toml's 8-user arc and sensing strip, cut down to plan in seconds: 6 antennas, a
    3 x 2 sensing grid, 5 slots of 2 s (T = 10 s), a 25 m search step."""
    d = copy.deepcopy(paper_toml)
    d["radio"]["antennas"] = 6
    d["sensing"]["grid"] = [3, 2]
    d["uav"].update(slots=5, duration_s=10.0)
    d["search"]["step_m"] = 25.0
    return parse_scenario(d)


def test_small_paper_variant_isac_beats_benchmarks_and_comm_only_beats_isac(tmp_path):
    """Default-set representative of the slow paper.toml design ordering. comm-only starts from
    the ISAC plan here: planned from its own hover point it ends at a local optimum 4 % below
    ISAC on this variant (21.22 vs 22.10 bps/Hz), although ISAC's plan is feasible for it."""
    sc = _small_paper(tomllib.loads((ROOT / "missions" / "paper.toml").read_text()))
    assert (sc.K, sc.M, sc.J, sc.slots) == (8, 6, 6, 5)
    hov = im.plan_hover(sc, "isac", workers=1)
    isac = tj.plan_mobile(sc, "isac", workers=1, init=hov)
    fhf = tj.plan_mobile(sc, "fly-hover-fly", workers=1, init=hov)
    sf = tj.plan_mobile(sc, "straight", workers=1)
    comm = tj.plan_mobile(sc, "comm-only", workers=1, init=isac)
    for s in (isac, fhf, sf, comm):
        s.save(tmp_path / s.design)
        assert Solution.load(tmp_path / s.design).violations() == []
    assert np.all(np.diff(isac.history) >= 0)
    assert isac.history[0] == pytest.approx(fhf.avg_weighted_sum_rate, rel=1e-12)
    assert isac.avg_weighted_sum_rate > fhf.avg_weighted_sum_rate * (1 + 1e-3)   # it moved
    assert isac.avg_weighted_sum_rate > sf.avg_weighted_sum_rate
    assert comm.avg_weighted_sum_rate >= isac.avg_weighted_sum_rate * (1 - 1e-9)


# ------------------------------------------------------------------------------------ paper (slow)

@pytest.mark.slow
def test_paper_isac_beats_benchmarks_and_comm_only_beats_isac(paper, tmp_path):
    hov = im.plan_hover(paper, "isac")
    isac = tj.plan_mobile(paper, "isac", init=hov)
    fhf = tj.plan_mobile(paper, "fly-hover-fly", init=hov)
    sf = tj.plan_mobile(paper, "straight")
    comm = tj.plan_mobile(paper, "comm-only")
    for s in (isac, fhf, sf, comm):
        s.save(tmp_path / s.design)
        assert Solution.load(tmp_path / s.design).violations() == []
    assert np.all(np.diff(isac.history) >= 0)
    assert isac.avg_weighted_sum_rate >= fhf.avg_weighted_sum_rate
    assert isac.avg_weighted_sum_rate >= sf.avg_weighted_sum_rate
    assert comm.avg_weighted_sum_rate >= isac.avg_weighted_sum_rate


def test_isac_stops_with_a_stationarity_certificate(plans):
    s = plans["isac"]
    st = s.extra["stationarity"]
    assert st["certified"], st
    assert s.extra["stopped"] in ("stationary", "trust region below threshold")
    if s.extra["stopped"] == "stationary":
        assert st["model_gain"] <= st["tolerance"]
    else:
        assert st["radius_max_m"] == 0.0


@pytest.mark.parametrize("rho, radius_after", [(1.0, 30.0), (0.5, 30.0), (0.1, 15.0)])
def test_a_kept_move_keeps_its_radius_unless_the_model_overpredicted_it(quick, rho,
                                                                        radius_after):
    """Re-optimised acceptance: rho = true / predicted gain of the kept move decides the radius.

    The per-slot value is c * y (known exactly), each interior slot moves by its radius across
    the straight path and the model predicts 1 / rho times the true gain. rho >= 0.25 keeps the
    radius (0.5 V_max dt = 30 m); rho < 0.25 halves it to 15 m.
    """
    from isac_mission.planning.trajectory import trust_region as tr

    N, c = quick.slots, 0.01
    q0 = np.linspace(quick.start_m, quick.end_m, N)
    state0 = (np.zeros((N, 1)),)

    def solve_trial(q, state, psi):
        q_try = q + np.stack([np.zeros(N), psi], axis=1)
        return q_try, c * psi / rho

    def reoptimise(q_try, moved, state):
        return state, c * q_try[:, 1], np.ones(N, bool)

    res = tr.reoptimising_loop(quick, q0, state0, c * q0[:, 1], solve_trial, reoptimise,
                               max_outer=1, outer_rtol=1e-12, what="test")
    entry = res.log[0]
    assert_allclose(res.q[1:-1, 1], q0[1:-1, 1] + 30.0)
    assert_allclose(res.values[1:-1] - c * q0[1:-1, 1], c * 30.0)
    assert entry["shrunk"] == (N - 2 if rho < tr.TR_SHRINK_RATIO else 0)
    assert_allclose(res.stationarity.radius_max_m, radius_after)


def test_a_slot_stuck_in_a_worse_optimum_is_solved_again_from_its_neighbours_beams(quick):
    """slots.neighbour_walks: a slot whose beams serve no user (a worse fixed point of the SCA,
    which keeps the users its start serves) below its neighbours' by more than MODE_JUMP
    is solved again from a neighbour's beams: it gains, keeps power and sensing by the channel
    model, no slot loses, and the slots no walk improved keep their beams; beams with no such
    slot are returned as they are."""
    from isac_mission.planning.trajectory import slots
    from isac_mission.planning.trajectory.gradients import slot_objectives
    from isac_mission.planning.trajectory.initial import straight_trajectory

    ch = channel
    q = straight_trajectory(quick)
    b = slots.beam_round(quick, q, "isac", workers=1)
    v0 = slot_objectives(quick, q, b.w, b.R)
    jumps = (v0[1:] > v0[:-1] * (1 + slots.MODE_JUMP)) | (v0[:-1] > v0[1:] * (1 + slots.MODE_JUMP))
    if not jumps.any():                               # nothing to walk: the beams themselves
        w_same, R_same, none = slots.neighbour_walks(quick, q, b.w, b.R, "isac", workers=1)
        assert w_same is b.w and R_same is b.R and none == []
    n = len(q) // 2
    w = b.w.copy()
    w[n] = 0.0              # no user served: a fixed point of the SCA (R_s keeps the sensing)
    vp = slot_objectives(quick, q, w, b.R)
    assert vp[n - 1] > vp[n] * (1 + slots.MODE_JUMP)
    ww, wR, changed = slots.neighbour_walks(quick, q, w, b.R, "isac", workers=2)
    v = slot_objectives(quick, q, ww, wR)
    assert v[n] > vp[n] * (1 + slots.MODE_JUMP)
    assert np.all(v >= vp * (1 - 1e-12))
    same = v == vp
    assert np.array_equal(ww[same], w[same]) and np.array_equal(wR[same], b.R[same])
    assert changed == list(np.flatnonzero(~same)) and len(changed) >= 1
    assert ch.transmit_power(ww[n], wR[n]) <= quick.max_power_w * (1 + 1e-9)
    gains = ch.beampattern_gains(ch.steering(q[n], quick.targets_m, quick.M,
                                             quick.spacing_wavelengths, quick.altitude_m),
                                 ww[n], wR[n])
    assert np.all(gains >= ch.sensing_thresholds(q[n], quick.targets_m, quick.altitude_m,
                                                 quick.gamma) * (1 - 1e-9))
