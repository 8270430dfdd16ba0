"""Vehicle limits (model/vehicle.py): the speed limit's checks against hand-made trajectories."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
from numpy.testing import assert_allclose

from isac_mission.model import vehicle


def _trajectory() -> np.ndarray:
    # steps of 3, 5 and 4 m; with V~max = 2 m/s and 2 s slots the bound is 4 m
    return np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 5.0], [3.0, 9.0]])


def test_speed_limit_flags_exactly_the_long_step():
    lim = vehicle.SpeedLimit(max_speed_mps=2.0, slot_s=2.0)
    q = _trajectory()
    assert lim.max_step_m == 4.0
    assert not lim.holds(q)
    assert lim.first_violation(q) == (1, 2)
    assert lim.violations(q, rtol=1e-6) == ["step 1->2: 5 m > V_max dt = 4 m"]
    q[2, 1] = 4.0                          # steps 3, 4, 5: now the last one is too long
    assert lim.first_violation(q) == (2, 3)
    q[3, 1] = 8.0                          # 3, 4, 4: every step at most the bound
    assert lim.holds(q) and lim.first_violation(q) is None and lim.violations(q, 1e-6) == []


def test_speed_constraint_compiles_to_the_same_bound():
    """The cvxpy rows at q^l = q bound ||q[n+1] + d[n+1] - q[n] - d[n]|| by V_max dt."""
    lim = vehicle.SpeedLimit(max_speed_mps=2.0, slot_s=2.0)
    q = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0], [3.0, 8.0]])
    d = cp.Variable((4, 2))
    cons, par = lim.constraints(d, 4)
    lim.set_parameters(par, q)
    # push the middle points as far east as the limit allows, endpoints fixed
    prob = cp.Problem(cp.Maximize(d[1, 0] + d[2, 0]), cons + [d[0] == 0, d[3] == 0])
    prob.solve()
    moved = q + d.value
    steps = np.linalg.norm(np.diff(moved, axis=0), axis=1)
    assert steps.max() <= lim.max_step_m * (1 + 1e-6)
    assert_allclose(steps.max(), lim.max_step_m * (1 - vehicle.SPEED_MARGIN), rtol=1e-6)


def test_scenario_lists_its_speed_limit(quick):
    (lim,) = quick.vehicle_limits
    assert isinstance(lim, vehicle.SpeedLimit)
    assert_allclose(lim.max_step_m, quick.max_speed_mps * quick.duration_s / quick.slots)
