"""`Solution.violations()` reports each broken constraint (many tests rely on it being empty, so
it must be shown to fill up): power above P_max, a gain below Gamma d^2, R_s not PSD, endpoints,
a step longer than V_max dt."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from isac_mission import solve_beams
from isac_mission.solution import Solution


@pytest.fixture(scope="module")
def sol(quick) -> Solution:
    """Beams solved at one quick.toml location (N = 1)."""
    return solve_beams(quick, (500.0, 450.0))


def _rebuild(sol: Solution, sc, w, Rs) -> Solution:
    return Solution.build(sc, sol.q, w, Rs, design=sol.design, mode=sol.mode)


def test_a_solved_location_has_no_violation_and_uses_the_whole_power(quick, sol):
    assert sol.violations() == []
    # the optimum spends the whole budget, so 2 % more power below is 2 % above P_max
    assert_allclose(sol.power_w, [quick.max_power_w], rtol=1e-6)
    assert np.all(sol.gains >= sol.thresholds)


def test_power_above_p_max_is_reported(quick, sol):
    over = _rebuild(sol, quick, sol.w * np.sqrt(1.02), sol.Rs * 1.02)    # 2 % more power
    p = 1.02 * quick.max_power_w                                          # 0.51 W
    assert over.violations() == [f"slot 0: power {over.power_w[0]:.9g} W > P_max 0.5 W"]
    assert_allclose(over.power_w[0], p, rtol=1e-6)


def test_gain_below_threshold_is_reported_per_point(quick, sol):
    # no sensing covariance and no beams: every gain is 0 < Gamma d^2
    dark = _rebuild(sol, quick, np.zeros_like(sol.w), np.zeros_like(sol.Rs))
    thr = dark.thresholds[0]
    assert np.all(thr > 0)
    assert dark.violations() == [f"slot 0: gain at point {j} is 0 < {thr[j]:.6g}"
                                 for j in range(quick.J)]


def test_indefinite_sensing_covariance_is_reported(quick, sol):
    Rs = np.diag([0.2, -1e-3, 0.0, 0.0, 0.0, 0.0]).astype(complex)[None]    # eigenvalue -1 mW
    out = _rebuild(sol, quick, np.zeros_like(sol.w), Rs).violations()
    assert "slot 0: R_s not PSD (min eigenvalue -0.001)" in out, out
    assert sol.violations() == []                                  # the original is PSD


def _straight(sc, n_slots: int) -> np.ndarray:
    return np.linspace(sc.start_m, sc.end_m, n_slots)


def _comm_only(sc, q) -> Solution:
    """Zero beams with Gamma = 0: power and gains hold, only the trajectory is judged."""
    N = q.shape[0]
    return Solution.build(sc, q, np.zeros((N, sc.K, sc.M)), np.zeros((N, sc.M, sc.M)),
                          design="comm-only", mode="mobile", gamma=0.0)


def test_step_above_v_max_dt_is_reported(quick):
    assert quick.max_speed_mps * quick.slot_s == 60.0               # V_max dt on quick.toml
    q = _straight(quick, quick.slots)                               # 100 m in 7 steps: fine
    assert _comm_only(quick, q).violations() == []
    # slots 2..7 wait at the start, then one 100 m step to the end: 100 m > 60 m
    q = np.vstack([np.repeat(quick.start_m[None], quick.slots - 1, axis=0), quick.end_m])
    assert _comm_only(quick, q).violations() == ["step 6->7: 100 m > V_max dt = 60 m"]
    # 60 m exactly is allowed (the limit is <=), 60.01 m is not
    q = np.array([[450.0, 525.0], [450.0, 525.0], [450.0, 525.0], [450.0, 525.0],
                  [450.0, 525.0], [480.0, 525.0], [490.0, 525.0], [550.0, 525.0]])
    assert _comm_only(quick, q).violations() == []
    q[6, 0] = 489.99
    assert _comm_only(quick, q).violations() == ["step 6->7: 60.01 m > V_max dt = 60 m"]


def test_endpoints_off_start_and_end_are_reported(quick):
    q = _straight(quick, quick.slots)
    q[0] += [1.0, 0.0]
    q[-1] += [0.0, -1.0]
    out = _comm_only(quick, q).violations()
    assert len(out) == 2
    assert out[0].startswith("q[1] = [451. 525.] is not the start"), out
    assert out[1].startswith("q[N] = [550. 524.] is not the end"), out


def test_a_solution_without_sensing_constraint_reloads(quick, tmp_path):
    """gamma_db = -inf (Gamma = 0) is written to summary.json as the string "-inf" (JSON has no
    infinity); reloading must give back the same scenario, not a validation error."""
    sc = quick.replace(gamma_db=-np.inf)
    sol = solve_beams(sc, (500.0, 450.0), design="comm-only")
    sol.save(tmp_path)
    back = Solution.load(tmp_path)
    assert back.scenario.gamma_db == -np.inf and back.gamma == 0.0
    assert_allclose(back.rates, sol.rates, rtol=1e-12)
    assert back.violations() == []
