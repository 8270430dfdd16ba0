"""The convex trajectory steps: (P8.l) for P7 and the epigraph step of P10.

Both are written in the displacement delta = q - q^l and built once per shape with cvxpy
Parameters (DPP), then re-solved with Clarabel (status checked). Their constraints are the
endpoints (eqs 11, 12), one trust-region radius per slot (eq. 37) and the vehicle limits, which
each compile themselves (:mod:`isac_mission.model.vehicle`; eq. 13 for the speed).
"""

from __future__ import annotations

import functools

import cvxpy as cp
import numpy as np

from ...conic import solve_checked
from ...model import channel, vehicle
from ...model.scenario import Scenario
from .gradients import normalised_gains_and_grad, slot_gains_and_grad


def _flight_constraints(N: int, d: cp.Variable, limit_types: tuple[type, ...]):
    """Endpoints, vehicle limits and trust region on delta; the Parameters by name."""
    psi = cp.Parameter(N, nonneg=True, name="psi")
    cons = [d[0] == 0, d[N - 1] == 0]                    # eqs 11, 12 (q^l has them already)
    par: dict = {"psi": psi, "limits": []}
    for kind in limit_types:
        c, p = kind.constraints(d, N)
        cons += c
        par["limits"].append(p)
    cons.append(cp.norm(d, 2, axis=1) <= psi)            # eq. 37, one radius per slot
    return cons, par


def _per_point(x, N: int, J: int):
    """(N,) expression broadcast to (N, J)."""
    return cp.reshape(x, (N, 1), order="C") @ np.ones((1, J))


@functools.lru_cache(maxsize=None)
def _p8_problem(N: int, J: int, sensing: bool, limit_types: tuple[type, ...]):
    """(P8.l) in delta = q - q^l: max sum_n g_n . delta_n s.t. (34), (37), (11)-(13).

    Sensing rows (one per slot and point, scaled by 1 / (Gamma d^2(q^l, m_j))):
        h + i . delta >= Gamma (d^2(q^l) + 2 (q^l - m) . delta + ||delta||^2)
    i.e.  b + cx dx + cy dy >= k s  with s >= ||delta||^2 (one cone per slot).
    """
    d = cp.Variable((N, 2), name="delta")
    g = cp.Parameter((N, 2), name="grad")
    cons, par = _flight_constraints(N, d, limit_types)
    par["g"] = g
    if sensing:
        s = cp.Variable(N, name="s")
        b = cp.Parameter((N, J), name="b")
        cx = cp.Parameter((N, J), name="cx")
        cy = cp.Parameter((N, J), name="cy")
        k = cp.Parameter((N, J), nonneg=True, name="k")
        cons += [cp.square(d[:, 0]) + cp.square(d[:, 1]) <= s,
                 b + cp.multiply(cx, _per_point(d[:, 0], N, J))
                 + cp.multiply(cy, _per_point(d[:, 1], N, J))
                 >= cp.multiply(k, _per_point(s, N, J))]
        par.update(b=b, cx=cx, cy=cy, k=k)
    prob = cp.Problem(cp.Maximize(cp.sum(cp.multiply(g, d))), cons)
    return prob, d, par


@functools.lru_cache(maxsize=None)
def _p10_problem(N: int, J: int, limit_types: tuple[type, ...]):
    """Trust-region step of P10: max sum_n tau_n s.t. tau_n <= f_nj + grad f_nj . delta_n."""
    d = cp.Variable((N, 2), name="delta")
    tau = cp.Variable(N, name="tau")
    cons, par = _flight_constraints(N, d, limit_types)
    f0 = cp.Parameter((N, J), name="f0")
    fx = cp.Parameter((N, J), name="fx")
    fy = cp.Parameter((N, J), name="fy")
    cons.append(_per_point(tau, N, J) <= f0 + cp.multiply(fx, _per_point(d[:, 0], N, J))
                + cp.multiply(fy, _per_point(d[:, 1], N, J)))
    par.update(f0=f0, fx=fx, fy=fy)
    prob = cp.Problem(cp.Maximize(cp.sum(tau)), cons)
    return prob, d, par


def _set_flight(sc: Scenario, par: dict, q: np.ndarray, psi: np.ndarray) -> None:
    for lim, p in zip(sc.vehicle_limits, par["limits"]):
        lim.set_parameters(p, q)
    par["psi"].value = np.asarray(psi, dtype=float)


def _limit_types(sc: Scenario) -> tuple[type, ...]:
    return tuple(type(lim) for lim in sc.vehicle_limits)


def _finish_trial(sc: Scenario, q: np.ndarray, dvar: cp.Variable) -> np.ndarray:
    delta = np.asarray(dvar.value, dtype=float)
    q_try = q + delta
    q_try[0], q_try[-1] = sc.start_m, sc.end_m
    return q_try


def p8_trial(sc: Scenario, q: np.ndarray, grad: np.ndarray, psi: np.ndarray, gamma: float,
             sensing_beams: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
    """One (P8.l) solve at q^l = ``q``: the trial trajectory (N, 2).

    ``grad`` (N, 2) is the gradient of the per-slot objective (the linear objective of eq. 27),
    ``psi`` (N,) the trust-region radii, ``sensing_beams`` = (w, R) whose beampattern is
    linearised in the sensing rows (eq. 34) when ``gamma`` > 0.
    """
    q = np.asarray(q, dtype=float)
    N = q.shape[0]
    sensing = gamma > 0 and sensing_beams is not None
    prob, dvar, par = _p8_problem(N, sc.J, sensing, _limit_types(sc))
    scale = max(float(np.abs(grad).max()), 1e-300)
    par["g"].value = grad / scale
    if sensing:
        h, i = slot_gains_and_grad(sc, q, *sensing_beams)
        off = channel.horizontal_offsets(q, sc.targets_m)            # q^l - m_j
        d2 = sc.altitude_m**2 + np.einsum("...i,...i->...", off, off)
        thr = gamma * d2
        par["b"].value = np.maximum(h - thr, 0.0) / thr
        c = (i - 2.0 * gamma * off) / thr[..., None]
        par["cx"].value = c[..., 0]
        par["cy"].value = c[..., 1]
        par["k"].value = gamma / thr
    _set_flight(sc, par, q, psi)
    solve_checked(prob, "P8.l (trust-region trajectory step)")
    return _finish_trial(sc, q, dvar)


def p10_trial(sc: Scenario, q: np.ndarray, R: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """One trust-region step of P10 for fixed sensing covariances: the trial trajectory."""
    q = np.asarray(q, dtype=float)
    N = q.shape[0]
    prob, dvar, par = _p10_problem(N, sc.J, _limit_types(sc))
    f, gf = normalised_gains_and_grad(sc, q, R)
    scale = max(float(f.min(axis=1).mean()), 1e-300)
    par["f0"].value = f / scale
    par["fx"].value = gf[..., 0] / scale
    par["fy"].value = gf[..., 1] / scale
    _set_flight(sc, par, q, psi)
    solve_checked(prob, "P10 trust-region trajectory step")
    return _finish_trial(sc, q, dvar)


def limits_hold(sc: Scenario, q: np.ndarray) -> bool:
    """Every vehicle limit holds exactly (to 1e-9 relative) on the trajectory ``q``."""
    return vehicle.all_hold(sc.vehicle_limits, q)
