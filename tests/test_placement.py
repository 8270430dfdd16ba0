"""Quasi-stationary UAV (P1) and feasibility (FP1-FP4, FP2) on quick.toml."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from isac_mission import InfeasibleProblem, plan_hover
from isac_mission.planning import feasibility as fz
from isac_mission.beams import min_sensing_power
from isac_mission.solution import Solution


@pytest.fixture(scope="module")
def hover_isac(quick):
    return plan_hover(quick, "isac", workers=2)


def test_hover_solution_is_feasible_and_self_consistent(quick, hover_isac, tmp_path):
    sol = hover_isac
    assert sol.N == 1 and sol.mode == "hover" and sol.design == "isac"
    assert sol.violations() == []
    assert_allclose(sol.slot_s, quick.duration_s)
    sol.save(tmp_path)
    back = Solution.load(tmp_path)
    rates, gains, thr = back.recompute()
    assert_allclose(rates, back.rates)
    assert np.all(gains >= thr * (1 - 1e-6))
    assert np.all(np.diff(sol.history) >= 0)


def test_symmetric_layout_reports_both_mirror_optima(hover_isac):
    optima = np.array(hover_isac.extra["optima_m"])
    assert len(optima) >= 2
    mirrored = optima.copy()
    mirrored[:, 0] = 1000.0 - mirrored[:, 0]
    # each optimum's mirror image is also among the optima
    for p in mirrored:
        assert np.min(np.linalg.norm(optima - p, axis=1)) < 1e-6, optima
    vals = hover_isac.extra["optima_objective"]
    assert_allclose(vals, vals[0], rtol=2e-3)


def test_hover_point_beats_every_coarse_grid_point(quick, hover_isac):
    """The refined optimum is at least as good as any grid point we can evaluate directly."""
    from isac_mission.planning.placement import evaluate_location
    for q in quick.search_grid(100.0):
        ev = evaluate_location(quick, q, "isac", "fast")
        assert ev.objective <= hover_isac.avg_weighted_sum_rate * (1 + 1e-6)


def test_comm_only_beats_isac_and_sensing_only_sits_at_the_strip(quick, hover_isac):
    comm = plan_hover(quick, "comm-only", workers=2)
    assert comm.avg_weighted_sum_rate >= hover_isac.avg_weighted_sum_rate
    sens = plan_hover(quick, "sensing-only", workers=2)
    assert_allclose(sens.q[0], [500.0, 600.0])      # centre of the sensing strip
    assert sens.violations() == []
    assert_allclose(sens.gamma, min_sensing_power(quick, sens.q[0]).gamma_max, rtol=1e-9)


def test_larger_gamma_never_raises_the_rate_and_moves_toward_the_sensing_area(quick):
    centre = quick.targets_m.mean(axis=0)
    rates, dists = [], []
    for gdb in (-60.0, -45.0, -40.0, -37.0):
        sol = plan_hover(quick.replace(gamma_db=gdb), "isac", workers=2)
        rates.append(sol.avg_weighted_sum_rate)
        dists.append(min(np.linalg.norm(np.array(o) - centre) for o in sol.extra["optima_m"]))
    assert all(b <= a * (1 + 1e-6) for a, b in zip(rates, rates[1:])), rates
    assert all(b <= a + 1e-9 for a, b in zip(dists, dists[1:])), dists
    assert dists[-1] < dists[0]


def test_infeasible_gamma_names_the_largest_feasible_gamma_and_where(quick):
    sc = quick.replace(gamma_db=-30.0)
    with pytest.raises(InfeasibleProblem) as info:
        plan_hover(sc, "isac", workers=1)
    err = info.value
    assert err.gamma_max < sc.gamma
    assert err.where_m is not None
    msg = str(err)
    assert f"{10 * math.log10(err.gamma_max):.2f} dB" in msg
    assert f"({err.where_m[0]:.1f}, {err.where_m[1]:.1f})" in msg


def test_exhaustive_search_agrees_with_refined_search(quick):
    sc = quick.replace(gamma_db=-45.0)
    import dataclasses
    small = dataclasses.replace(sc, search_x_m=np.array([400.0, 600.0]),
                                search_y_m=np.array([350.0, 500.0]), search_step_m=25.0)
    ex = plan_hover(small, "isac", exhaustive=True, workers=2)
    fast = plan_hover(small, "isac", workers=2)
    assert ex.extra["locations_evaluated"] == 9 * 7
    assert fast.avg_weighted_sum_rate >= ex.avg_weighted_sum_rate * (1 - 5e-3)


def test_gamma_max_map_and_feasibility_report(quick):
    report, gm = fz.check_scenario(quick, workers=2)
    assert gm.gamma_max.shape == (gm.ys.size, gm.xs.size)
    best, gbest = gm.best()
    # the best place to sense is over the strip
    assert 580 <= best[1] <= 620 and 450 <= best[0] <= 550
    assert_allclose(report.best_gamma_max_db, 10 * math.log10(gbest))
    assert 0 < report.feasible_fraction < 1
    assert report.start_feasible and report.end_feasible and report.reachable
    assert_allclose(10 ** (report.start_gamma_max_db / 10),
                    min_sensing_power(quick, quick.start_m).gamma_max, rtol=1e-9)
    text = "\n".join(report.lines())
    assert "feasible fraction" in text and "best location" in text


def test_shortest_hop_path_on_a_grid_with_a_wall():
    xs, ys = np.meshgrid(np.arange(0.0, 110.0, 10.0), np.arange(0.0, 110.0, 10.0))
    pts = np.column_stack([xs.ravel(), ys.ravel()])
    wall = (np.abs(pts[:, 0] - 50.0) < 1e-9) & (pts[:, 1] < 90.0)     # gap only at the top
    feasible = pts[~wall]
    path = fz.feasible_graph_path(feasible, np.array([0.0, 0.0]), np.array([100.0, 0.0]), 10.0)
    assert path is not None
    # up 9, across 10, down 9 (with the 10 m step only 4-neighbours connect)
    assert path.hops == 28
    assert np.all(np.linalg.norm(np.diff(path.points, axis=0), axis=1) <= 10.0 + 1e-9)
    diag = fz.feasible_graph_path(feasible, np.array([0.0, 0.0]), np.array([100.0, 0.0]), 15.0)
    assert diag.hops < path.hops
    blocked = pts[~(np.abs(pts[:, 0] - 50.0) < 1e-9)]
    assert fz.feasible_graph_path(blocked, np.array([0.0, 0.0]), np.array([100.0, 0.0]), 10.0) is None


def test_infeasible_start_is_named(quick):
    import dataclasses
    sc = dataclasses.replace(quick, start_m=np.array([300.0, 250.0]))
    with pytest.raises(InfeasibleProblem) as info:
        fz.require_feasible_endpoints(sc)
    assert "start point (300.0, 250.0)" in str(info.value)
    assert "uav.start_m" in str(info.value)


def _west_half(points):
    return np.asarray(points)[:, 0] <= 500.0


def test_search_region_restriction(quick, hover_isac):
    sol = plan_hover(quick, "isac", workers=2, within=_west_half)
    optima = np.array(sol.extra["optima_m"])
    assert np.all(optima[:, 0] <= 500.0)
    # the western mirror image of the unrestricted optimum
    assert_allclose(sol.avg_weighted_sum_rate, hover_isac.avg_weighted_sum_rate, rtol=2e-3)
    # (on this symmetric layout the full search solves one of each mirror pair: the western
    # half is no cheaper)
    assert sol.extra["locations_evaluated"] <= hover_isac.extra["locations_evaluated"]


def test_screened_search_finds_the_full_search_optimum_and_both_mirrors(quick, hover_isac):
    """The large-array screen (2 SCA iterations per coarse point, the best few continued, one
    of each mirror pair refined) ends at the full search's optimum on quick.toml."""
    scr = plan_hover(quick, "isac", workers=2, screen_steps=2)
    assert scr.extra["screen_steps"] == 2 and hover_isac.extra["screen_steps"] == 0
    assert_allclose(scr.avg_weighted_sum_rate, hover_isac.avg_weighted_sum_rate, rtol=1e-4)
    assert scr.violations() == []
    optima = np.array(scr.extra["optima_m"])
    mirrored = optima.copy()
    mirrored[:, 0] = 1000.0 - mirrored[:, 0]
    for p in mirrored:
        assert np.min(np.linalg.norm(optima - p, axis=1)) < 1e-6, optima
    assert scr.extra["locations_evaluated"] < hover_isac.extra["locations_evaluated"]


def test_mirror_optima_a_few_metres_apart_are_both_reported(quick):
    """quick.toml at M = 4, comm-only: the optimum lies 6.9 m off the axis x = 500 m, its image
    13.9 m away (closer than the 1.5-step distinct-optimum distance). The rate dips on the
    axis between them, so both are optima and both are reported, the plan's point first."""
    from isac_mission.planning.placement import evaluate_location
    sc = quick.replace(antennas=4)
    sol = plan_hover(sc, "comm-only", workers=2)
    pts = np.array(sol.hover_optima.points_m)
    assert len(pts) == 2, pts
    assert_allclose(pts[0], sol.q[0])
    assert_allclose(pts[1], [1000.0 - pts[0][0], pts[0][1]], atol=1e-6)
    assert 5.0 < abs(pts[0][0] - 500.0) < 0.75 * sc.search_step_m
    axis = evaluate_location(sc, [500.0, pts[0][1]], "comm-only", "fast")    # cold start
    assert axis.objective < min(sol.hover_optima.objectives) * (1 - 1e-4)
    assert_allclose(sol.hover_optima.objectives, sol.avg_weighted_sum_rate, rtol=1e-6)


def test_polish_climbs_a_ridge_by_grid_restarts_until_the_grid_gains_nothing(quick, monkeypatch):
    """On a ridge the gradient ascent cannot follow (here: no gradient at all), each 1 m grid
    check moves one diagonal step; the polish keeps restarting until a check finds nothing
    better, not for a fixed number of restarts (a cap of 3 stopped paper.toml's M = 28 hover
    point 3 m short of its top). Synthetic value V(q): rises along (-1, 1) to a top 6 m away,
    falls across it; the result is checked against every 1 m grid neighbour by brute force."""
    from types import SimpleNamespace

    from isac_mission.planning import placement as pl

    q0 = np.array([500.0, 400.0])

    def value(q):
        d = np.asarray(q, float) - q0
        u, v = (d[1] - d[0]) / math.sqrt(2), (d[0] + d[1]) / math.sqrt(2)
        return 100.0 + 0.05 * min(u, 12.0 - u) - abs(v)

    beams = SimpleNamespace(w=np.zeros((1, 1)), R=np.zeros((1, 1)))

    def evaluate(sc, q, design, method, warm=None, rtol=None, max_iter=None):
        q = np.asarray(q, float)
        return pl.Evaluation(q=q, objective=value(q), gamma_max=math.inf, beams=beams)

    monkeypatch.setattr(pl, "evaluate_location", evaluate)
    monkeypatch.setattr(pl, "_value_gradient", lambda sc, ev, design: None)
    best, n, _ = pl._polish(evaluate(quick, q0, "isac", "fast"), quick, "isac", "fast", 10.0)
    # 4 diagonal steps of sqrt(2) m: u = 5.66 m (the 5th, to u = 7.07, is past the top)
    assert_allclose(best.q, q0 + 4 * np.array([-1.0, 1.0]), atol=1e-12)
    neighbours = [best.q + np.array([dx, dy], float) for dx in (-1, 0, 1) for dy in (-1, 0, 1)]
    assert max(value(p) for p in neighbours) <= best.objective * (1 + pl.POLISH_RESTART_RTOL)
    assert best.objective > value(q0 + 3 * np.array([-1.0, 1.0])) * (1 + pl.POLISH_RESTART_RTOL)
    assert n > 0
