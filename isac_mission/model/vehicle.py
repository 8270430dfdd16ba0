"""Vehicle limits on a trajectory of N slot positions q (N, 2) [m].

The paper's kinematic model bounds the speed only (eq. 13); ``[uav] max_accel_mps2`` adds the
acceleration limit with rest at both ends (:class:`AccelerationLimit`, :mod:`dynamics`). Each
limit is one class that

* checks a trajectory exactly (:meth:`holds`, :meth:`first_violation`, :meth:`violations`), as
  the planners' acceptance tests and :meth:`Solution.violations` do, and
* compiles itself into the convex trajectory step in the displacement ``delta = q - q^l``
  (:meth:`constraints` builds cvxpy expressions with Parameters once per shape, DPP;
  :meth:`set_parameters` writes the values at q^l before every solve).

:func:`limits` lists the limits of a scenario; the trajectory planner collects them from there,
so another limit is one more class here and one more entry in :func:`limits`.
"""

from __future__ import annotations

import math
from typing import Protocol, Sequence

import cvxpy as cp
import numpy as np

from . import dynamics

#: The convex model uses a speed bound this much tighter, so solver tolerance never shows up
#: as a speed violation (accepted steps are checked against V_max dt exactly).
SPEED_MARGIN = 1e-7
#: The same for the acceleration bound: its cones sit on second differences, which carry the
#: solver's tolerance of three positions (a few 1e-9 relative on a saturated step).
ACCEL_MARGIN = 1e-6
#: Relative slack of the exact checks inside the planners.
CHECK_RTOL = 1e-9

#: PX4 limits a multicopter's horizontal acceleration *per axis*: FlightTaskAuto sets
#: MPC_ACC_HOR as the limit of the x and of the y VelocitySmoothing of PositionSmoothing
#: (``setMaxAccelerationXY``: both axes), time-synchronised, so a diagonal accelerates at up to
#: sqrt(2) MPC_ACC_HOR. A vehicle whose acceleration *norm* must stay <= A is therefore set to
#: MPC_ACC_HOR = A / sqrt(2) (:func:`px4_acc_hor_mps2`).
PX4_AXIS_FACTOR = 1.0 / math.sqrt(2.0)
#: The optimiser plans an acceleration norm this fraction of MPC_ACC_HOR (:func:`plan_accel_mps2`):
#: PX4's braking law (computeMaxSpeedFromDistance: v^2 + 4 a^2 v / j = 2 a d) and its jerk limit
#: brake later and slower than an ideal profile at a, so a plan at a itself ends after T; with
#: the headroom PX4 keeps up and is at rest at the end by T (measured: README, RESULTS).
PLAN_ACCEL_HEADROOM = 0.85


def px4_acc_hor_mps2(max_accel_mps2: float) -> float:
    """PX4's MPC_ACC_HOR [m/s^2] for an acceleration-norm limit ``max_accel_mps2``: A / sqrt(2)."""
    return float(max_accel_mps2) * PX4_AXIS_FACTOR


def plan_accel_mps2(max_accel_mps2: float | None) -> float | None:
    """The acceleration-norm limit the optimiser plans with [m/s^2] for a vehicle limit A:
    :data:`PLAN_ACCEL_HEADROOM` x MPC_ACC_HOR = A / sqrt(2) (the worst direction PX4 can fly
    at that setting is an axis); None = the paper's kinematic model."""
    if max_accel_mps2 is None:
        return None
    return px4_acc_hor_mps2(max_accel_mps2) * PLAN_ACCEL_HEADROOM


class TrajectoryLimit(Protocol):
    """What the planner needs from a vehicle limit."""

    def holds(self, q: np.ndarray, rtol: float = CHECK_RTOL) -> bool: ...

    def first_violation(self, q: np.ndarray, rtol: float = CHECK_RTOL) -> tuple[int, ...] | None:
        """Slots involved in the first violation (moving one of them back can fix it)."""

    def violations(self, q: np.ndarray, rtol: float) -> list[str]: ...

    @staticmethod
    def constraints(delta: cp.Variable, N: int) -> tuple[list, dict]:
        """cvxpy constraints on ``delta`` (N, 2) and the Parameters they use (by name)."""

    def set_parameters(self, params: dict, q: np.ndarray) -> None: ...


class SpeedLimit:
    """||q[n+1] - q[n]|| <= V_max dt = V~max * slot_s for every step (eq. 13)."""

    def __init__(self, max_speed_mps: float, slot_s: float) -> None:
        self.max_speed_mps = float(max_speed_mps)
        self.max_step_m = float(max_speed_mps) * float(slot_s)

    @staticmethod
    def steps_m(q: np.ndarray) -> np.ndarray:
        """Step lengths ||q[n+1] - q[n]|| (N - 1,) [m]."""
        return np.linalg.norm(np.diff(np.asarray(q, dtype=float), axis=0), axis=1)

    def holds(self, q: np.ndarray, rtol: float = CHECK_RTOL) -> bool:
        s = self.steps_m(q)
        return bool(s.size == 0 or s.max() <= self.max_step_m * (1 + rtol))

    def first_violation(self, q: np.ndarray, rtol: float = CHECK_RTOL) -> tuple[int, ...] | None:
        too_long = np.flatnonzero(self.steps_m(q) > self.max_step_m * (1 + rtol))
        return None if too_long.size == 0 else (int(too_long[0]), int(too_long[0]) + 1)

    def violations(self, q: np.ndarray, rtol: float) -> list[str]:
        s = self.steps_m(q)
        return [f"step {n}->{n + 1}: {s[n]:.6g} m > V_max dt = {self.max_step_m:.6g} m"
                for n in np.flatnonzero(s > self.max_step_m * (1 + rtol))]

    @staticmethod
    def constraints(delta: cp.Variable, N: int) -> tuple[list, dict]:
        base = cp.Parameter((N - 1, 2), name="steps")        # q^l[n+1] - q^l[n]
        vmax = cp.Parameter(nonneg=True, name="vmax")
        return [cp.norm(base + delta[1:] - delta[:-1], 2, axis=1) <= vmax], \
            {"base": base, "vmax": vmax}

    def set_parameters(self, params: dict, q: np.ndarray) -> None:
        steps = np.diff(q, axis=0)
        params["base"].value = steps
        # q^l itself may sit a hair above the tightened bound (it was accepted exactly).
        params["vmax"].value = max(self.max_step_m * (1.0 - SPEED_MARGIN),
                                   float(np.linalg.norm(steps, axis=1).max()))


class AccelerationLimit:
    """||v[n] - v[n-1]|| <= A dt for n = 0 .. N-1 with the rests v[-1] = v[N-1] = 0
    (:mod:`dynamics`): ||(D2 q)[n]|| <= A dt^2 for the second-difference matrix D2.

    In the trajectory step, D2 q = D2 q^l + D2 delta: one second-order cone per slot, affine in
    delta, with D2 q^l and the bound as Parameters (DPP).
    """

    def __init__(self, max_accel_mps2: float, slot_s: float) -> None:
        self.max_accel_mps2 = float(max_accel_mps2)
        self.slot_s = float(slot_s)
        self.max_d2_m = self.max_accel_mps2 * self.slot_s ** 2        # A dt^2

    @staticmethod
    def second_differences_m(q: np.ndarray) -> np.ndarray:
        """||(D2 q)[n]|| (N,) [m] (the first and last rows are the departure and arrival)."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        if q.shape[0] < 2:
            return np.zeros(q.shape[0])
        return np.linalg.norm(dynamics.second_difference_matrix(q.shape[0]) @ q, axis=1)

    def holds(self, q: np.ndarray, rtol: float = CHECK_RTOL) -> bool:
        a = self.second_differences_m(q)
        return bool(a.size == 0 or a.max() <= self.max_d2_m * (1 + rtol))

    def first_violation(self, q: np.ndarray, rtol: float = CHECK_RTOL) -> tuple[int, ...] | None:
        bad = np.flatnonzero(self.second_differences_m(q) > self.max_d2_m * (1 + rtol))
        if bad.size == 0:
            return None
        n, N = int(bad[0]), int(np.atleast_2d(q).shape[0])
        return tuple(i for i in (n - 1, n, n + 1) if 0 <= i < N)

    def violations(self, q: np.ndarray, rtol: float) -> list[str]:
        return dynamics.violations(q, self.slot_s, np.inf, self.max_accel_mps2, rtol)

    @staticmethod
    def constraints(delta: cp.Variable, N: int) -> tuple[list, dict]:
        base = cp.Parameter((N, 2), name="d2q")               # D2 q^l
        amax = cp.Parameter(nonneg=True, name="amax")         # A dt^2
        D2 = dynamics.second_difference_matrix(N)
        return [cp.norm(base + D2 @ delta, 2, axis=1) <= amax], {"base": base, "amax": amax}

    def set_parameters(self, params: dict, q: np.ndarray) -> None:
        d2 = dynamics.second_difference_matrix(q.shape[0]) @ q
        params["base"].value = d2
        params["amax"].value = max(self.max_d2_m * (1.0 - ACCEL_MARGIN),
                                   float(np.linalg.norm(d2, axis=1).max()))


def limits(max_speed_mps: float, slot_s: float,
           max_accel_mps2: float | None = None) -> tuple[TrajectoryLimit, ...]:
    """The vehicle limits of a scenario (or of a solution), in the order they are compiled."""
    if max_accel_mps2 is None:
        return (SpeedLimit(max_speed_mps, slot_s),)
    return (SpeedLimit(max_speed_mps, slot_s), AccelerationLimit(max_accel_mps2, slot_s))


def all_hold(lims: Sequence[TrajectoryLimit], q: np.ndarray, rtol: float = CHECK_RTOL) -> bool:
    return all(lim.holds(q, rtol) for lim in lims)
