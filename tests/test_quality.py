"""Optimum quality (issue 16): zero padding across M, mirror images, the hover polish below the
grid, continuation along sweeps, the stopping certificate. quick.toml, kept small."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

import isac_mission as im
from isac_mission.analysis import continuation as cont
from isac_mission.analysis import sweep as sw
from isac_mission.beams import optimize_beams
from isac_mission.planning import placement
from isac_mission.solution import Solution


def test_zero_padded_beams_are_feasible_at_m_plus_2_with_the_same_rates(quick):
    small = quick.replace(antennas=4)
    q = np.array([480.0, 520.0])      # sensing active at M = 4
    r = optimize_beams(small, q)
    sol4 = Solution.build(small, q[None], r.w[None], r.R[None], design="isac", mode="hover")
    w6, R6 = cont.pad_beams(r.w, r.R, 6)
    assert w6.shape == (quick.K, 6) and R6.shape == (6, 6)
    sol6 = Solution.build(quick, q[None], w6[None], R6[None], design="isac", mode="hover")
    # rates and gains recomputed with the channel model at M = 6 are those at M = 4
    assert_allclose(sol6.rates, sol4.rates, rtol=1e-12)
    assert_allclose(sol6.gains, sol4.gains, rtol=1e-12)
    assert sol6.violations() == []
    # and the M = 6 optimum started there is no worse
    r6 = optimize_beams(quick, q, warm=(w6, R6))
    assert r6.objective >= sol6.avg_weighted_sum_rate * (1 - 1e-9)
    with pytest.raises(ValueError):
        cont.pad_beams(w6, R6, 4)


def test_continuation_order_keeps_feasibility():
    assert cont.order("antennas", [8, 12, 10]) == [8, 10, 12]
    assert cont.order("gamma", [-60.0, -40.0, float("-inf"), -50.0]) == [-40.0, -50.0, -60.0,
                                                                         float("-inf")]


def test_mirror_axes_of_quick_and_a_broken_symmetry(quick, quick_toml):
    assert placement.mirror_axes(quick) == [("x", 500.0)]
    perm = placement._user_permutation(quick, 0, 500.0, 1e-6)
    assert perm.tolist() == [2, 1, 0]
    import copy
    data = copy.deepcopy(quick_toml)
    data["users"][0]["weight"] = 2.0             # the mirror user has weight 1: not symmetric
    assert placement.mirror_axes(im.parse_scenario(data)) == []


def test_mirror_beams_give_the_mirror_point_the_same_rates(quick):
    q = np.array([430.0, 420.0])
    ev = placement.evaluate_location(quick, q, "isac", "fast")
    ((p, warm),) = placement.mirror_candidates(quick, [ev], placement.mirror_axes(quick))
    assert_allclose(p, [570.0, 420.0])
    a = Solution.build(quick, q[None], ev.beams.w[None], ev.beams.R[None], design="isac",
                       mode="hover")
    b = Solution.build(quick, p[None], warm[0][None], warm[1][None], design="isac", mode="hover")
    assert_allclose(b.avg_weighted_sum_rate, a.avg_weighted_sum_rate, rtol=1e-10)
    assert_allclose(b.rates[0], a.rates[0][[2, 1, 0]], rtol=1e-10)
    assert b.violations() == []


@pytest.fixture(scope="module")
def hover(quick):
    return im.plan_hover(quick, "isac", workers=2)


def test_hover_point_beats_the_1m_grid_around_it(quick, hover):
    """The polish goes below the 25 m grid: no point of a 1 m grid around the reported
    point (the point itself included) is better by more than 0.05 %, solved from the cold
    start or from the reported beams (benchmarks/check_hover_grid.py's test)."""
    assert hover.extra["polish_final_step_m"] <= 2 * placement.POLISH_TOL_M
    rate = hover.avg_weighted_sum_rate
    warm = (hover.w[0], hover.Rs[0])
    for dx in (-1.0, 0.0, 1.0):
        for dy in (-1.0, 0.0, 1.0):
            q = hover.q[0] + [dx, dy]
            for start in (None, warm):
                ev = placement.evaluate_location(quick, q, "isac", "fast", warm=start)
                assert ev.objective <= rate * (1 + 5e-4), (dx, dy, start is None,
                                                           ev.objective, rate)
    # the mirror image is reported with the same rate
    pts = np.array(hover.hover_optima.points_m)
    assert len(pts) == 2
    assert_allclose(pts[1], [1000.0 - pts[0][0], pts[0][1]], atol=1e-9)
    assert_allclose(hover.hover_optima.objectives[1], hover.hover_optima.objectives[0],
                    rtol=1e-6)


def test_shared_refinement_cache_changes_no_result(quick):
    """The refinement's cache of cold solves (shared between starts, one solve per mirror pair)
    gives the compass search the values it would compute itself (a mirror point's cold solve
    agrees to the coarse tolerance, not bit for bit): same path, same end."""
    axes = placement.mirror_axes(quick)
    start = placement.evaluate_location(quick, [400.0, 500.0], "isac", "fast",
                                        rtol=placement.COARSE_RTOL)
    alone, n_alone = placement._compass_parallel(start, quick, "isac", "fast", 50.0, 25.0, None,
                                                 False, 1)
    cache = placement._Cache(quick, axes)
    first, n_first = placement._compass_parallel(
        placement.evaluate_location(quick, [600.0, 500.0], "isac", "fast",
                                    rtol=placement.COARSE_RTOL),
        quick, "isac", "fast", 50.0, 25.0, None, False, 1, cache)
    shared, n_shared = placement._compass_parallel(start, quick, "isac", "fast", 50.0, 25.0, None,
                                                   False, 1, cache)
    assert_allclose(shared.q, alone.q)
    assert_allclose(shared.objective, alone.objective, rtol=placement.COARSE_RTOL)
    # the first search was the mirror image of this one: nothing is solved twice
    assert_allclose(first.q, [1000.0 - alone.q[0], alone.q[1]])
    assert n_shared < n_alone and n_first == n_alone


def test_polish_climbs_by_gradient_and_reports_its_final_step(quick):
    """The continuous ascent from a grid point gains, ends where no 1 m grid point solved cold
    is better (its own multi-start check) and reports a final step below the tolerance."""
    ev = placement.evaluate_location(quick, [450.0, 425.0], "isac", "fast")
    best, n, step = placement._polish(ev, quick, "isac", "fast", 12.5)
    assert best.objective > ev.objective * (1 + 1e-3)
    assert step < placement.POLISH_TOL_M and n > 0
    g = placement._value_gradient(quick, best, "isac")
    g0 = placement._value_gradient(quick, ev, "isac")
    assert np.linalg.norm(g) < 0.1 * np.linalg.norm(g0)


def test_continued_hover_start_reports_its_mirror_image(quick):
    """A sweep's hover start from the neighbour's solution (e.g. comm-only from the ISAC
    optimum) that wins keeps both mirror optima: the image is evaluated from the mirrored
    beams (same rates, every constraint met)."""
    ev = placement.evaluate_location(quick, [440.5, 425.0], "isac", "fast")
    prev = {"q": ev.q[None], "w": ev.beams.w[None], "Rs": ev.beams.R[None]}
    start, _ = cont.continued_solution(quick, prev, "hover", "isac", "fast")
    pts = np.array(start.hover_optima.points_m)
    assert_allclose(pts, [[440.5, 425.0], [559.5, 425.0]])
    assert_allclose(start.hover_optima.objectives, [ev.objective, ev.objective], rtol=1e-9)


def test_antenna_sweep_is_monotone_by_continuation(quick, tmp_path):
    res = sw.run_sweep(quick, "antennas", [4, 6], mode="hover", out_dir=tmp_path,
                       designs=("isac", "comm-only"), workers=2, figures=False)
    for design in ("isac", "comm-only"):
        rates = cont.summarise(res.rows, "antennas", design)
        assert len(rates) == 2
        assert rates[1] >= rates[0] * (1 - 5e-4), (design, rates)
    # comm-only also started from the ISAC solution of the same M (a relaxation of it)
    rate = {(r["value"], r["design"]): r["avg_weighted_sum_rate"] for r in res.rows}
    for m in (4, 6):
        assert rate[m, "comm-only"] >= rate[m, "isac"] * (1 - 1e-9), (m, rate)
        data = sw.read_point(tmp_path / "points" / f"{sw.point_name('antennas', m, 'hover', 'comm-only')}.json")
        assert data["isac_start"] == {"from": f"isac at {m}", "from_rate": rate[m, "isac"]}
    # the stored solutions are what the rows say
    for r in res.rows:
        name = sw.point_name("antennas", r["value"], "hover", r["design"])
        arr = sw._read_npz(tmp_path / "points" / f"{name}.npz")
        sc = quick.replace(antennas=r["value"])
        sol = Solution.build(sc, arr["q"], arr["w"], arr["Rs"], design=r["design"],
                             mode="hover", gamma=0.0 if r["design"] == "comm-only" else None)
        assert_allclose(sol.avg_weighted_sum_rate, r["avg_weighted_sum_rate"], rtol=1e-9)
        assert sol.violations() == []
    # a re-run repeats nothing
    again = sw.run_sweep(quick, "antennas", [4, 6], mode="hover", out_dir=tmp_path,
                         designs=("isac", "comm-only"), workers=2, figures=False)
    assert again.computed == [] and again.rows == res.rows


def test_value_gradient_with_multipliers_matches_finite_differences(quick):
    """At (420, 440) on quick.toml two sensing constraints are active; the derivative of the
    re-optimised value V(q) = max P3(q) is the fixed-beam gradient plus the multipliers' term,
    not the fixed-beam gradient alone."""
    from isac_mission.planning.trajectory import gradients as gr
    q0 = np.array([420.0, 440.0])
    r0 = optimize_beams(quick, q0, rtol=1e-10)
    assert r0.sensing_dual is not None and np.sum(r0.sensing_dual > 1e-3) >= 1
    _, g = gr.slot_objective_and_grad(quick, q0[None], r0.w[None], r0.R[None])
    m = gr.sensing_multiplier_grad(quick, q0[None], r0.w[None], r0.R[None],
                                   r0.sensing_dual[None], quick.gamma)
    eps = 0.1
    fd = []
    for x in range(2):
        d = np.zeros(2)
        d[x] = eps
        vp = optimize_beams(quick, q0 + d, rtol=1e-10, warm=(r0.w, r0.R)).objective
        vm = optimize_beams(quick, q0 - d, rtol=1e-10, warm=(r0.w, r0.R)).objective
        fd.append((vp - vm) / (2 * eps))
    assert_allclose(g[0] + m[0], fd, rtol=5e-3, atol=1e-3)
    assert abs(g[0][0] - fd[0]) > 0.03            # the fixed-beam gradient alone is off
    # the sdr method gives the same multipliers (same iterates, same KKT point)
    r1 = optimize_beams(quick, q0, method="sdr", rtol=1e-10, warm=(r0.w, r0.R))
    assert_allclose(r1.sensing_dual, r0.sensing_dual, rtol=2e-2, atol=1e-2 * r0.sensing_dual.max())


# ------------------------------------------------------------------ ISAC >= every benchmark, FP2

def _line_scenario(quick_toml):
    """The issue's layout: users on the straight line start -> end (600 m apart), 14 steps of
    at most 60 m, Gamma = -47 dB, a 20 m grid: the grid route (edges below 60 m) needs 15 hops
    along the line, the straight flight (42.9 m steps) stays inside Q^h."""
    import copy
    data = copy.deepcopy(quick_toml)
    data["radio"]["gamma_db"] = -47.0
    data["uav"].update(start_m=[200.0, 500.0], end_m=[800.0, 500.0], duration_s=30.0, slots=15)
    data["users"] = [{"position_m": [x, 500.0]} for x in (350.0, 500.0, 650.0)]
    data["search"] = {"area_m": {"x": [200.0, 800.0], "y": [300.0, 700.0]}, "step_m": 20.0}
    return im.parse_scenario(data)


def test_a_flyable_benchmark_proves_fp2_and_isac_plans_it(quick_toml):
    from isac_mission.planning import feasibility as fz
    from isac_mission.planning.trajectory import plan_mobile
    sc = _line_scenario(quick_toml)
    report, gm = fz.check_scenario(sc, workers=2)
    assert report.reachable and report.witness == "straight flight"
    assert report.hops_needed == 14 and report.hops_available == 14
    assert "by the straight flight" in "\n".join(report.lines())
    # the grid route alone does not fit: that is what made plan refuse
    fp = fz.reachability(sc, gm)
    assert fp.witness == "straight flight" and fp.steps == 14
    assert len(fz.graph_route(sc, fp.feasible_points, sc.start_m, sc.end_m, "fast")) - 1 == 15
    # plan and check are one computation: the pruned map of plan gives the same answer
    pruned, was_pruned = fz.plan_gamma_map(sc, workers=2)
    fp_plan = fz.reachability(sc, pruned)
    assert (fp_plan.witness, fp_plan.steps) == (fp.witness, fp.steps)
    sf = plan_mobile(sc, "straight", workers=2)
    isac = plan_mobile(sc, "isac", workers=2, init=np.array([500.0, 500.0]), max_outer=2)
    assert isac.extra["fp2_witness"] == "straight flight"
    assert isac.violations() == [] and sf.violations() == []
    assert isac.avg_weighted_sum_rate >= sf.avg_weighted_sum_rate * (1 - 1e-12)


def test_isac_is_no_worse_than_straight_or_fly_hover_fly_at_minus_40_db(quick):
    """quick.toml at Gamma = -40 dB: SF (13.13 bps/Hz) beats FHF (12.39); ISAC started from FHF
    only ended at 12.39. Now it starts from the better of the two and never decreases."""
    from isac_mission.planning.trajectory import plan_mobile
    sc = quick.replace(gamma_db=-40.0)
    hov = im.plan_hover(sc, "isac", workers=2)
    sf = plan_mobile(sc, "straight", workers=2).avg_weighted_sum_rate
    fhf = plan_mobile(sc, "fly-hover-fly", workers=2, init=hov).avg_weighted_sum_rate
    isac = plan_mobile(sc, "isac", workers=2, init=hov)
    assert sf > fhf * 1.05                      # the case of the issue
    assert isac.violations() == []
    assert isac.avg_weighted_sum_rate >= max(sf, fhf) * (1 - 1e-4)
    assert isac.extra["init"]["method"] == "straight"
    assert np.all(np.diff(isac.history) >= 0.0)


def test_an_infeasible_start_is_blended_into_the_feasible_set(quick):
    """Gamma = -41 dB: FHF toward (450, 425) leaves Q^h; blended toward the graph route it keeps
    the speed limit and every slot in Q^h, with t < 1 (not just the route)."""
    from isac_mission.planning import feasibility as fz
    from isac_mission.planning.trajectory import initial
    sc = quick.replace(gamma_db=-41.0)
    gm = fz.gamma_max_map(sc, workers=2)
    fp = fz.reachability(sc, gm)
    assert fp.witness == "grid route"
    starts = initial.start_candidates(sc, np.array([450.0, 425.0]), sc.gamma, fp2=fp)
    names = [c.name for c in starts]
    assert names[0].startswith("graph-path") and "fly-hover-fly made feasible" in names
    for c in starts:
        assert_allclose(c.q[[0, -1]], [sc.start_m, sc.end_m], atol=0)
        assert np.linalg.norm(np.diff(c.q, axis=0), axis=1).max() <= sc.max_step_m * (1 + 1e-9)
        assert np.all(fz.slot_gamma_max(sc, c.q) >= sc.gamma)
    blend = starts[names.index("fly-hover-fly made feasible")]
    assert 0 < blend.info["blend_t"] < 1


def test_gamma_sweep_is_monotone_by_continuation(quick, tmp_path):
    """Hover ISAC on quick.toml: the rate is non-increasing in Gamma (continued from the larger
    Gamma, whose solution is feasible at the smaller one)."""
    res = sw.run_sweep(quick, "gamma", [-45.0, -40.0], mode="hover", out_dir=tmp_path,
                       designs=("isac",), workers=2, figures=False)
    rates = cont.summarise(res.rows, "gamma", "isac")       # Gamma descending
    assert len(rates) == 2
    assert rates[1] >= rates[0] * (1 - 5e-4), rates


@pytest.mark.slow
def test_mobile_gamma_sweep_is_monotone_and_isac_beats_the_benchmarks(quick, tmp_path):
    """Mobile quick.toml, Gamma -45 and -40 dB with comm-only rows: ISAC non-increasing in
    Gamma within 0.05 %, >= max(FHF, SF) - 0.01 % on every row."""
    res = sw.run_sweep(quick, "gamma", [-45.0, -40.0], mode="mobile", out_dir=tmp_path,
                       designs=("isac", "fly-hover-fly", "straight", "comm-only"), workers=2,
                       figures=False)
    rates = cont.summarise(res.rows, "gamma", "isac")
    assert len(rates) == 2 and rates[1] >= rates[0] * (1 - 5e-4), rates
    by = {}
    for r in res.rows:
        by.setdefault(r["value"], {})[r["design"]] = r["avg_weighted_sum_rate"]
    for v, d in by.items():
        assert d["isac"] >= max(d["fly-hover-fly"], d["straight"]) * (1 - 1e-4), (v, d)
