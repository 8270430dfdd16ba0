"""The segment beam problem (beams/segment.py): one beam set for the average rate over L
positions, and the schedule built from it (issue 13: beams for every instant)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

import isac_mission as im
from isac_mission.analysis import delivered as dl
from isac_mission.beams import schedule as bs
from isac_mission.beams.sca import optimize_beams
from isac_mission.beams.segment import optimize_segment_beams
from isac_mission.model import channel

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def quick():
    return im.load_scenario(ROOT / "missions" / "quick.toml")


def rates_by_hand(sc, positions, w, R):
    """sum_k alpha_k r_k at each position (physical units, eqs 3, 7, 8), (L,)."""
    h = channel.channels(np.asarray(positions), sc.users_m, sc.M, sc.spacing_wavelengths,
                         sc.altitude_m, sc.ref_gain)
    return channel.rates(h, w, R, sc.noise_w) @ sc.alpha


def gains_over_thresholds(sc, positions, w, R):
    """a^H G a / (Gamma d^2) for every position and target (eqs 9, 10a), (L, J)."""
    a = channel.steering(np.asarray(positions), sc.targets_m, sc.M, sc.spacing_wavelengths,
                         sc.altitude_m)
    thr = channel.sensing_thresholds(np.asarray(positions), sc.targets_m, sc.altitude_m,
                                     sc.gamma)
    return channel.beampattern_gains(a, w, R) / thr


SEGMENT = np.array([[480.0, 470.0], [486.0, 472.0], [492.0, 474.0], [498.0, 476.0],
                    [504.0, 478.0]])


def test_one_point_segment_is_p3(quick):
    q = SEGMENT[2]
    p3 = optimize_beams(quick, q)
    seg = optimize_segment_beams(quick, q, q[None])
    assert_allclose(seg.objective, p3.objective, rtol=1e-4)
    assert_allclose(rates_by_hand(quick, q[None], seg.w, seg.R)[0], seg.objective, rtol=1e-9)


def test_segment_objective_is_the_average_rate_and_beats_point_beams():
    # paper.toml (M = 12): P3's beams null the interference at their point, sharply
    sc = im.load_scenario(ROOT / "missions" / "paper.toml")
    center = np.array([500.0, 500.0])
    seg_pts = center + np.linspace(-2.5, 2.5, 5)[:, None] * np.array([1.0, 0.0])
    seg = optimize_segment_beams(sc, center, seg_pts)
    assert_allclose(seg.objective, rates_by_hand(sc, seg_pts, seg.w, seg.R).mean(), rtol=1e-9)
    # P3 at the centre on the same sensing rows is a feasible point of the segment problem:
    # higher at the centre, far lower over the segment (measured 24.51 vs 21.86 bps/Hz)
    p3 = optimize_beams(bs.segment_scenario(sc, center, seg_pts), center)
    p3_avg = rates_by_hand(sc, seg_pts, p3.w, p3.R).mean()
    assert p3.objective > seg.objective > p3_avg + 1.0
    seg_warm = optimize_segment_beams(sc, center, seg_pts, warm=(p3.w, p3.R))
    assert_allclose(seg_warm.objective, seg.objective, rtol=1e-3)


def test_segment_beams_meet_sensing_and_power_at_every_position(quick):
    seg = optimize_segment_beams(quick, SEGMENT[2], SEGMENT)
    assert gains_over_thresholds(quick, SEGMENT, seg.w, seg.R).min() >= 1.0 - 1e-9
    assert channel.transmit_power(seg.w, seg.R) <= quick.max_power_w * (1 + 1e-9)
    # R_s is a covariance
    assert np.linalg.eigvalsh(seg.R).min() >= -1e-12 * quick.max_power_w


def test_a_cached_sensing_covariance_serves_the_next_set_when_it_meets_its_rows(quick):
    """SensingCache: P9's full-power covariance of one beam set, carried to the next (1.5 m
    on), replaces that set's sensing SDP only where it meets the set's rows (by the channel
    model); the beams then still meet sensing and power everywhere, and the set's objective is
    that of the solve without the cache (same warm start) to the SCA's tolerance."""
    from isac_mission.beams.location import location_data
    from isac_mission.beams.segment import SensingCache

    first, second = SEGMENT[:3], SEGMENT[1:4]
    cache = SensingCache()
    a = optimize_segment_beams(quick, first[1], first, rtol=1e-3, sensing_cache=cache)
    assert np.isfinite(a.gamma_max) and cache.R_full is not None     # solved, kept
    R_first = cache.R_full
    ld = location_data(bs.segment_scenario(quick, second[1], second), second[1])
    # meets(): every row a^H R a >= t by hand (scaled units: R_full has unit power)
    by_hand = channel.quadratic_forms(ld.a, R_first) >= ld.t * (1 + 1e-7)
    assert cache.meets(ld) == bool(by_hand.all())
    assert by_hand.all()          # quick.toml: Gamma_max far above Gamma a few metres on
    plain = optimize_segment_beams(quick, second[1], second, warm=(a.w, a.R), rtol=1e-3)
    b = optimize_segment_beams(quick, second[1], second, warm=(a.w, a.R), rtol=1e-3,
                               sensing_cache=cache)
    assert np.isnan(b.gamma_max) and cache.R_full is R_first        # not solved again
    assert gains_over_thresholds(quick, second, b.w, b.R).min() >= 1.0 - 1e-9
    assert channel.transmit_power(b.w, b.R) <= quick.max_power_w * (1 + 1e-9)
    assert_allclose(rates_by_hand(quick, second, b.w, b.R).mean(), b.objective, rtol=1e-9)
    assert_allclose(b.objective, plain.objective, rtol=3e-3)
    # a covariance that misses a row (no sensing power at all) is not used: P9 solved, kept
    cache.R_full = 1e-6 * R_first
    assert not cache.meets(ld)
    c = optimize_segment_beams(quick, second[1], second, warm=(a.w, a.R), rtol=1e-3,
                               sensing_cache=cache)
    assert np.isfinite(c.gamma_max) and cache.meets(ld)
    assert_allclose(c.objective, plain.objective, rtol=1e-9)


def test_the_step_attempts_reach_every_sca_step_and_default_to_the_shared_ones(
        quick, sca_attempts_seen):
    """optimize_segment_beams(step_attempts=...): the conic solver settings of every SCA step
    (fast.GramProgram.step); without it the steps keep conic.SOLVER_ATTEMPTS, the very object
    every other solve uses (so plans that never pass it compute the same floats)."""
    from isac_mission import conic
    from isac_mission.flight import compiler

    seen = sca_attempts_seen
    optimize_segment_beams(quick, SEGMENT[2], SEGMENT, rtol=1e-3)
    assert seen and all(a is conic.SOLVER_ATTEMPTS for a in seen)
    seen.clear()
    mine = compiler._retime_step_attempts()
    optimize_segment_beams(quick, SEGMENT[2], SEGMENT, rtol=1e-3, step_attempts=mine)
    assert seen and all(a is mine for a in seen)


def test_the_retime_solver_tolerance_keeps_the_segment_optimum():
    """The beam sets along a PX4 flight solve their SCA steps to 1e-6 instead of 1e-8, without
    iterative refinement (compiler._retime_step_attempts): only the first attempt differs, and on
    paper.toml's segment (M = 12, where interference nulls are sharp) the set it reaches from
    the same start has the objective of the 1e-8 solve within the SCA's stop (rtol 1e-3: the
    two step sequences may stop at different iterates; measured 23.76167 vs 23.76164 bps/Hz),
    and meets sensing and power at every position by the channel model."""
    from isac_mission import conic
    from isac_mission.flight import compiler

    att = compiler._retime_step_attempts()
    tol = compiler.RETIME_SOLVER_TOL
    assert att[0] == dict(conic.SOLVER_ATTEMPTS[0], tol_gap_abs=tol, tol_gap_rel=tol, tol_feas=tol,
                          iterative_refinement_enable=False)
    assert att[1:] == conic.SOLVER_ATTEMPTS[1:] and tol == 1e-6
    sc = im.load_scenario(ROOT / "missions" / "paper.toml")
    center = np.array([500.0, 500.0])
    pts = center + np.linspace(-1.25, 1.25, 3)[:, None] * np.array([1.0, 0.0])
    tight = optimize_segment_beams(sc, center, pts, rtol=1e-3)
    loose = optimize_segment_beams(sc, center, pts, rtol=1e-3, step_attempts=att)
    assert_allclose(loose.objective, tight.objective, rtol=1e-3)
    assert_allclose(rates_by_hand(sc, pts, loose.w, loose.R).mean(), loose.objective, rtol=1e-9)
    assert gains_over_thresholds(sc, pts, loose.w, loose.R).min() >= 1.0 - 1e-9
    assert channel.transmit_power(loose.w, loose.R) <= sc.max_power_w * (1 + 1e-9)


def test_a_warm_start_that_misses_the_sensing_rows_is_linearised_as_it_is():
    """linearise_warm (the beam sets along a PX4 flight): a neighbouring set's beams (1.3 m
    back on paper.toml, M = 12) miss this set's sensing rows; the first SCA step is then
    linearised at them as they are (one more conic solve, counted in ``iterations``), and the
    set keeps sensing and power by the channel model with an objective at least that of the
    repaired start's SCA within its stop (measured 24.0148 vs 24.0132 bps/Hz). A warm start
    that meets every row is not touched: the same floats as without."""
    from isac_mission.beams.fast import unrepaired_warm
    from isac_mission.beams.location import location_data

    sc = im.load_scenario(ROOT / "missions" / "paper.toml")
    e = np.array([1.0, 0.0])
    c1, c2 = np.array([500.0, 500.0]), np.array([501.3, 500.0])
    p1 = c1 + np.linspace(-0.65, 0.65, 3)[:, None] * e
    p2 = c2 + np.linspace(-0.65, 0.65, 3)[:, None] * e
    a = optimize_segment_beams(sc, c1, p1, rtol=1e-3)
    ld = location_data(bs.segment_scenario(sc, c2, p2), c2)
    assert unrepaired_warm(ld, (a.w, a.R), sc.max_power_w) is not None     # misses a row
    plain = optimize_segment_beams(sc, c2, p2, warm=(a.w, a.R), rtol=1e-3)
    lin = optimize_segment_beams(sc, c2, p2, warm=(a.w, a.R), rtol=1e-3, linearise_warm=True)
    assert lin.objective >= plain.objective * (1 - 1e-3)
    assert lin.iterations >= 2                   # the linearised step and the SCA's own
    assert_allclose(rates_by_hand(sc, p2, lin.w, lin.R).mean(), lin.objective, rtol=1e-9)
    assert gains_over_thresholds(sc, p2, lin.w, lin.R).min() >= 1.0 - 1e-9
    assert channel.transmit_power(lin.w, lin.R) <= sc.max_power_w * (1 + 1e-9)
    own = (plain.w, plain.R)                     # meets every row of this set
    assert unrepaired_warm(ld, own, sc.max_power_w) is None
    x = optimize_segment_beams(sc, c2, p2, warm=own, rtol=1e-3, linearise_warm=True)
    y = optimize_segment_beams(sc, c2, p2, warm=own, rtol=1e-3)
    assert np.array_equal(x.w, y.w) and np.array_equal(x.R, y.R) and x.iterations == y.iterations


@pytest.fixture(scope="module")
def small_plan():
    sc = im.load_scenario(ROOT / "missions" / "quick.toml").replace(
        slots=6, duration_s=12.0, max_speed_mps=15.0,
        max_accel_mps2=5.0)             # planned at 0.85 x 5 / sqrt(2) = 3.005 m/s^2
    return sc, im.plan_mobile(sc, init=(500.0, 500.0), workers=1, max_outer=3, sub_slots=0)


def test_segment_schedule_holds_each_beam_over_its_points_and_delivers(small_plan):
    sc, plan = small_plan
    S, L = 2, 3
    ds = bs.dense_schedule(sc, plan, S, rate_points=L, workers=1)
    assert ds.N == plan.N * S * L + 1 and ds.slot_s == plan.slot_s / (S * L)
    assert ds.diagnostics["sub_slots"] == S * L and ds.diagnostics["beam_sub_slots"] == S
    # beams change only between segments: point j has the beams of segment round(j / L)
    seg_of = np.floor(np.arange(ds.N) / L + 0.5).astype(int)
    for i in np.unique(seg_of):
        j = np.flatnonzero(seg_of == i)
        assert_allclose(ds.w[j], np.broadcast_to(ds.w[j[0]], ds.w[j].shape))
    # the positions are those of the per-point schedule at S L
    assert_allclose(ds.q, bs.dense_positions(plan, S * L))
    assert ds.violations() == []
    d = dl.along_plan(ds)
    assert_allclose(d.sample_avg_rate, ds.avg_weighted_sum_rate)
    assert d.avg_weighted_sum_rate >= 0.99 * ds.avg_weighted_sum_rate
    assert d.worst_margin_db >= -0.5
    # against the per-point schedule with the same number of beam sets (and the same
    # sensing rows on each beam's interval): more rate along the same path
    pp = dl.along_plan(bs.dense_schedule(sc, plan, S, segment_points=3, workers=1))
    assert d.avg_weighted_sum_rate > pp.avg_weighted_sum_rate


def test_even_rate_points_are_refused(small_plan):
    sc, plan = small_plan
    with pytest.raises(ValueError, match="rate_points"):
        bs.dense_schedule(sc, plan, 2, rate_points=4, workers=1)
