"""A dynamics-aware plan's beam schedule solved along the predicted PX4 flight only, from the
optimiser's slot beams (flight/compiler.prepare given the optimiser's plan; issue 13): the
schedule's frame, the lazily judged mission candidates, the beam sets and their scores."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

import isac_mission as im
from isac_mission.beams import schedule
from isac_mission.flight import compiler

ROOT = Path(__file__).resolve().parents[1]
QUICK = ROOT / "missions" / "quick.toml"


@pytest.fixture(scope="module")
def small_plan():
    """quick.toml with 6 slots of 2 s at 15 m/s and 5 m/s^2: the optimiser's plan (no
    schedule), its schedule along its own path, and the plan as PX4 flies it from the plan."""
    sc = im.load_scenario(QUICK).replace(slots=6, duration_s=12.0, max_speed_mps=15.0,
                                         max_accel_mps2=5.0)
    plan = im.plan_mobile(sc, init=(500.0, 500.0), workers=1, max_outer=3, sub_slots=0)
    sched = schedule.with_schedule(plan, workers=1)
    flown, compiled = compiler.prepare(plan, workers=1)
    return plan, sched, flown, compiled


def test_the_frame_is_the_schedules_grid_with_the_slot_beams(small_plan):
    plan, sched, _, _ = small_plan
    frame = schedule.schedule_frame(plan)
    assert frame.N == sched.N and frame.slot_s == sched.slot_s
    assert_allclose(frame.q, sched.q, atol=0, rtol=0)
    for key in ("sub_slots", "beam_sub_slots", "rate_points", "plan_slot_s", "plan_q",
                "plan_time_offset_s", "plan_avg_weighted_sum_rate"):
        assert frame.diagnostics[key] == sched.diagnostics[key], key
    # point i at plan time -dt/2 + i dt / SL holds the beams of the slot it falls in
    SL = frame.diagnostics["sub_slots"]
    t = -0.5 * plan.slot_s + np.arange(frame.N) * frame.slot_s
    slot = np.clip(np.floor(t / plan.slot_s + 0.5).astype(int), 0, plan.N - 1)
    assert_allclose(frame.w, plan.w[slot])
    assert slot[SL // 2] == 0 and slot[-1] == plan.N - 1


def test_the_mission_is_the_one_the_schedule_would_choose(small_plan):
    """Judging the candidates lazily (the schedule solved only if candidates tie on their
    flight) chooses what judging them all with the schedule chooses."""
    plan, sched, flown, compiled = small_plan
    full = compiler.compile_mission(sched)
    assert compiled.tolerance_m == full.tolerance_m and compiled.params == full.params
    assert [w.east_m for w in compiled.waypoints] == [w.east_m for w in full.waypoints]
    calls = []

    def judge():
        calls.append(1)
        return sched

    lazy = compiler.compile_mission(schedule.schedule_frame(plan), judge=judge)
    assert lazy.tolerance_m == full.tolerance_m and lazy.params == full.params
    if calls:                    # tied candidates: judged with the schedule's beams
        assert lazy.prediction.delivered == full.prediction.delivered
    else:                        # one candidate left by its flight: predicted by the caller
        assert lazy.prediction is None and lazy.flight is not None


def test_the_plan_flown_from_the_slots_is_the_predicted_flight(small_plan):
    plan, _, flown, compiled = small_plan
    d = flown.diagnostics
    assert d["flown_as"] == compiler.FLOWN_AS and d["optimiser_rate_of"] == "slots"
    assert d["optimiser_avg_weighted_sum_rate"] == plan.avg_weighted_sum_rate
    assert_allclose(d["plan_q"], plan.q)
    assert_allclose(compiled.flight.at(np.arange(flown.N) * flown.slot_s), flown.q, atol=1e-9)
    assert flown.violations() == []
    p = compiled.prediction
    assert p.planned == flown.avg_weighted_sum_rate
    assert p.ratio >= 0.99 and p.worst_margin_db >= -0.5
    line = "\n".join(compiler.report_lines(compiled, flown))
    assert f"of the optimiser's {plan.N}-slot average {plan.avg_weighted_sum_rate:.3f}" in line


def test_a_beam_sets_score_is_its_points_rate_and_sensing_by_the_channel_model(small_plan):
    """_set_score against Solution's own evaluation (channel.evaluate) at the set's points."""
    _, _, flown, _ = small_plan
    L = flown.diagnostics["rate_points"]
    assert L == 3
    sc = flown.scenario
    for b in (1, (flown.N // L) // 2):
        pts = flown.q[b * L - 1:b * L + 2]             # set b is centred on point b L
        assert_allclose(flown.w[b * L - 1:b * L + 2], flown.w[[b * L] * 3], atol=0, rtol=0)
        rows = compiler._set_rows(sc, "isac", flown.q[b * L], pts, pts)
        value, ratio = compiler._set_score(rows, sc, (flown.w[b * L], flown.Rs[b * L]))
        assert_allclose(value, flown.weighted_sum_rates[b * L - 1:b * L + 2].mean(), rtol=1e-10)
        by_hand = (flown.gains[b * L - 1:b * L + 2] / flown.thresholds[b * L - 1:b * L + 2]).min()
        assert_allclose(ratio, by_hand, rtol=1e-9)
        assert ratio >= 1.0 - 1e-6


def test_an_improvement_walk_keeps_only_what_gains_and_meets_the_sensing_rows(small_plan):
    """_improve_walk: a set solved again from a neighbour's beams only while those beat its own
    (by the gain) and the new beams beat them with the sensing rows met; it stops otherwise."""
    _, _, flown, _ = small_plan
    L, sc = 3, flown.scenario
    b = (flown.N // L) // 2
    spec = []
    for c in (b, b - 1):
        pts = flown.q[c * L - 1:c * L + 2]
        rows = compiler._set_rows(sc, "isac", flown.q[c * L], pts, pts)
        own = compiler._set_score(rows, sc, (flown.w[c * L], flown.Rs[c * L]))
        spec.append((c, flown.q[c * L], pts, pts, own))
    neighbour = (flown.w[(b + 1) * L], flown.Rs[(b + 1) * L])
    kw = dict(sc=sc, design="isac", method="fast", max_iter=30, rtol=1e-3, gain=1e-3)
    # its own beams as the start: nothing beats them by the gain, nothing is solved
    assert compiler._improve_walk(([spec[0]], (flown.w[b * L], flown.Rs[b * L])), **kw) == []
    # a set whose own beams were poor (scored 1 % of theirs): solved from the neighbour's
    poor = [(c, q, seg, rt, (0.01 * own[0], own[1])) for c, q, seg, rt, own in spec]
    out = compiler._improve_walk((poor, neighbour), **kw)
    assert [c for c, _, _ in out][:1] == [b]
    for c, beams, score in out:
        pts = flown.q[c * L - 1:c * L + 2]
        rows = compiler._set_rows(sc, "isac", flown.q[c * L], pts, pts)
        assert score == compiler._set_score(rows, sc, beams)
        assert score[0] > 0.01 * dict((s[0], s[4]) for s in spec)[c][0] and score[1] >= 1 - 1e-9



def test_the_walks_from_the_slots_linearise_their_warm_starts_the_improvement_walks_not(
        small_plan, monkeypatch):
    """compiler.RETIME_LINEARISE_WARM: the chains from the optimiser's slots (_retime_slot)
    solve each set with ``linearise_warm`` (segment.optimize_segment_beams); the improvement
    walks (_improve_walk) keep the repaired start (where a walk stops decides a set's local
    optimum: on paper_px4 the linearised start stopped one walk a set early, -0.09 %)."""
    plan, _, _, compiled = small_plan
    phase, seen = ["?"], []
    real_solve, real_slot, real_walk = (compiler._solve_at, compiler._retime_slot,
                                        compiler._improve_walk)

    def solve(*args, **kw):
        seen.append((phase[0], args[10] if len(args) > 10 else kw.get("linearise_warm", False)))
        return real_solve(*args, **kw)

    def in_phase(name, fn):
        def run(item, **kw):
            phase[0] = name
            return fn(item, **kw)
        return run

    monkeypatch.setattr(compiler, "_solve_at", solve)
    monkeypatch.setattr(compiler, "_retime_slot", in_phase("walk", real_slot))
    monkeypatch.setattr(compiler, "_improve_walk", in_phase("improve", real_walk))
    compiler.fly_as_planned(schedule.schedule_frame(plan), compiled, workers=1, plan=plan)
    assert {lin for ph, lin in seen if ph == "walk"} == {compiler.RETIME_LINEARISE_WARM} == {True}
    assert {lin for ph, lin in seen if ph == "improve"} <= {False}


def test_a_schedule_of_one_beam_set_per_slot_ranks_the_candidates_as_the_dense_one(small_plan):
    """Tied mission candidates are ranked with JUDGE_SUB_SLOTS beam sets per slot along the
    plan's path (compiler.prepare): judging every candidate left by its flight with those beams
    chooses the mission that judging them with the dense schedule chooses."""
    plan, sched, _, _ = small_plan
    assert compiler.JUDGE_SUB_SLOTS == 1 < sched.diagnostics["beam_sub_slots"]
    coarse = schedule.with_schedule(plan, compiler.JUDGE_SUB_SLOTS, workers=1)
    assert coarse.diagnostics["beam_sub_slots"] == compiler.JUDGE_SUB_SLOTS
    by_coarse, by_dense = compiler.compile_mission(coarse), compiler.compile_mission(sched)
    assert by_coarse.tolerance_m == by_dense.tolerance_m and by_coarse.params == by_dense.params
    assert ([(w.east_m, w.north_m) for w in by_coarse.waypoints]
            == [(w.east_m, w.north_m) for w in by_dense.waypoints])
