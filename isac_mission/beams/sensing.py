"""Sensing-only problem at one location: minimum power for unit thresholds (FP4 / P9).

By homogeneity one SDP gives FP4 for every Gamma, the P9 optimum and Gamma_max(q)
(:func:`min_sensing_power`); every beamforming method starts from it. The columns method
solves the same problem as an LP over rank-one atoms (:func:`min_power_for_gains`).
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import functools
import math
import os
import time

import cvxpy as cp
import numpy as np

from ..conic import embed_functional, psd_part, solve_checked, unembed
from ..errors import InfeasibleProblem, SolverFailed
from ..model import channel, trigpoly
from ..model.scenario import Scenario
from .location import THRESHOLD_MARGIN, Method, resolve_method, solver_attempts


@functools.lru_cache(maxsize=None)
def _sensing_problem_sdr(M: int, J: int):
    """min tr R s.t. a_j^H R a_j >= s_j, R Hermitian PSD as a real 2M x 2M embedding."""
    Z = cp.Variable((2 * M, 2 * M), PSD=True)
    F = cp.Parameter((J, 4 * M * M))
    s = cp.Parameter(J, nonneg=True)
    prob = cp.Problem(cp.Minimize(cp.trace(Z)), [F @ cp.vec(Z, order="F") >= s])
    return prob, Z, F, s


@functools.lru_cache(maxsize=None)
def _sensing_problem_fast(M: int, J: int):
    """The same in autocorrelation coordinates: one real M x M Gram cone."""
    T = trigpoly.gram_map(M)
    Q = cp.Variable((M, M), PSD=True)
    theta = T @ cp.vec(Q, order="F")
    B = cp.Parameter((J, T.shape[0]))
    s = cp.Parameter(J, nonneg=True)
    prob = cp.Problem(cp.Minimize(theta[0]), [B @ theta >= s])
    return prob, theta, B, s


#: The columns method's sensing LP stops when its value is within this (relative) of the
#: duality lower bound (the SDPs are solved to ~1e-8; Gamma_max agrees to ~1e-7, see tests).
SENSING_RTOL = 1e-7
#: Atoms (eigenvectors) added per column-generation round of the sensing LP.
SENSING_ATOMS_PER_ROUND = 3


def min_power_for_gains(a: np.ndarray, s: np.ndarray, max_rounds: int = 200
                        ) -> tuple[np.ndarray, np.ndarray, float, float]:
    """min tr R s.t. a_j^H R a_j >= s_j, R >= 0 (FP4 with unit Gamma), over rank-one atoms.

    R = sum_n lam_n x_n x_n^H: for a fixed pool an LP (HiGHS); with its multipliers nu >= 0
    the best new atom is the top eigenvector of N = sum_j nu_j a_j a_j^H, and
    s . nu / lambda_max(N) is a lower bound on the minimum (nu / lambda_max(N) is dual
    feasible). Stops when the LP value is within SENSING_RTOL of that bound. No M x M cone:
    the work per round is one LP with J rows and one M x M eigenproblem.

    Returns (lam (n,), atoms (n, M), value, lower bound).
    """
    from scipy.optimize import linprog
    J, M = a.shape
    atoms = a / math.sqrt(M)                       # matched beams toward each point
    lower = 0.0
    for _ in range(max_rounds):
        T = np.abs(a.conj() @ atoms.T) ** 2        # (J, n)
        res = linprog(np.ones(atoms.shape[0]), A_ub=-T, b_ub=-s, bounds=(0, None),
                      method="highs")
        if res.status != 0:
            raise SolverFailed(f"sensing LP: {res.message}")
        nu = np.maximum(-np.asarray(res.ineqlin.marginals), 0.0)
        N = (a.T * nu) @ a.conj()                  # sum_j nu_j a_j a_j^H
        vals, vecs = np.linalg.eigh(N)
        lower = max(lower, float(s @ nu) / float(vals[-1]))
        if res.fun <= lower * (1.0 + SENSING_RTOL) or vals[-1] <= 1.0 + SENSING_RTOL:
            break
        keep = res.x > 1e-12 * res.fun
        atoms = np.vstack([atoms[keep], vecs[:, -SENSING_ATOMS_PER_ROUND:].T])
    else:
        raise SolverFailed(f"sensing LP: no convergence in {max_rounds} rounds "
                           f"(value {res.fun:.9g}, bound {lower:.9g})")
    keep = res.x > 0
    return res.x[keep], atoms[keep], float(res.fun), lower


@dataclasses.dataclass(frozen=True, eq=False)
class SensingResult:
    """Solution of min tr(R) s.t. a_j^H R a_j >= d_j^2 (unit Gamma) at one location.

    ``R_unit`` (M, M) [W per unit Gamma], ``power_unit`` = tr(R_unit). For a threshold Gamma the
    minimum sensing power is Gamma * power_unit, and the largest feasible Gamma (P9 value) is
    ``gamma_max = P_max / power_unit``.
    """

    q: np.ndarray
    R_unit: np.ndarray
    power_unit: float
    gamma_max: float
    solve_s: float

    @property
    def gamma_max_db(self) -> float:
        return 10.0 * math.log10(self.gamma_max)

    def full_power(self, power_w: float = 1.0) -> np.ndarray:
        """The P9 optimum at power ``power_w``: power_w R_unit / tr(R_unit), (M, M)."""
        return power_w * self.R_unit / self.power_unit


#: The results of :func:`min_sensing_power` within :func:`shared_solves` (owning process id,
#: {key: result}); None outside.
_SOLVES: contextvars.ContextVar[tuple[int, dict] | None] = contextvars.ContextVar(
    "sensing_solves", default=None)


@contextlib.contextmanager
def shared_solves():
    """Within this block, :func:`min_sensing_power` solves each (geometry, position, method)
    once in this process and returns the same result after (a plan checks a slot position's
    feasibility, solves its beams and linearises its full-power sensing rows, each of which
    needs this SDP; on paper_px4 213 of 799 solves repeated a position). The SDP depends on
    the position and the scenario's sensing geometry only and is deterministic (the conic
    solver starts afresh every solve, ``conic.solve_checked``), so the numbers are the same as
    without. Nested blocks share the outer one's results; a forked worker process does not use
    its parent's (the owner's process id is checked)."""
    token = _SOLVES.set((os.getpid(), {})) if _SOLVES.get() is None else None
    try:
        yield
    finally:
        if token is not None:
            _SOLVES.reset(token)


def _shared(sc: Scenario, q: np.ndarray, method: str, attempts) -> tuple[dict, tuple] | None:
    """The shared results and this solve's key, when a :func:`shared_solves` block of this
    process is open and the scenario's default solver settings are used (part of the key:
    :func:`location.solver_attempts`)."""
    memo = _SOLVES.get()
    default = solver_attempts(sc)
    if memo is None or memo[0] != os.getpid() or attempts is not default:
        return None
    return memo[1], (method, q.tobytes(), sc.M, sc.spacing_wavelengths, sc.altitude_m,
                     sc.max_power_w, np.ascontiguousarray(sc.targets_m, dtype=float).tobytes(),
                     id(default))


def known_sensing(sc: Scenario, q, method: Method = "fast") -> SensingResult | None:
    """The result at ``q`` already solved within the open :func:`shared_solves` (None if not,
    or outside one); solves nothing."""
    shared = _shared(sc, np.asarray(q, dtype=float).reshape(2), resolve_method(method, sc.M),
                     solver_attempts(sc))
    return None if shared is None else shared[0].get(shared[1])


def remember(sc: Scenario, result: SensingResult, method: Method = "fast") -> None:
    """Add a result solved elsewhere (a worker process) to the open :func:`shared_solves`."""
    shared = _shared(sc, np.asarray(result.q, dtype=float).reshape(2),
                     resolve_method(method, sc.M), solver_attempts(sc))
    if shared is not None:
        shared[0].setdefault(shared[1], result)


def min_sensing_power(sc: Scenario, q, method: Method = "fast",
                      attempts: tuple[dict, ...] | None = None) -> SensingResult:
    """FP4 / P9 at ``q``: the cheapest covariance meeting a_j^H R a_j >= d_j^2 for all j.

    By homogeneity this one SDP gives FP4 for every Gamma, the P9 optimum
    R = P_max R_unit / tr(R_unit), and Gamma_max(q) = P_max / tr(R_unit). ``method="sdr"``
    solves it with a Hermitian M x M matrix (real 2M x 2M embedding); ``"fast"`` with a real
    M x M Gram matrix of the beampattern polynomial, and returns the rank-one R = r r^H of its
    spectral factor r; ``"columns"`` by :func:`min_power_for_gains` (no M x M cone; R_unit of
    rank <= J). ``"auto"`` is resolved by :func:`location.resolve_method`. ``attempts``: the
    conic solver's settings in order (:func:`conic.solve_checked`; None: the scenario's,
    :func:`location.solver_attempts`).
    """
    method = resolve_method(method, sc.M)
    if attempts is None:
        attempts = solver_attempts(sc)
    q = np.asarray(q, dtype=float).reshape(2)
    shared = _shared(sc, q, method, attempts)
    if shared is not None and shared[1] in shared[0]:
        return shared[0][shared[1]]
    res = _min_sensing_power(sc, q, method, attempts)
    if shared is not None:
        shared[0][shared[1]] = res
    return res


def _min_sensing_power(sc: Scenario, q: np.ndarray, method: str, attempts) -> SensingResult:
    t0 = time.perf_counter()
    cos_t = channel.cos_aod(q, sc.targets_m, sc.altitude_m)
    a = channel.steering_from_cos(cos_t, sc.M, sc.spacing_wavelengths)
    d2 = (sc.altitude_m / cos_t) ** 2
    scale = float(d2.mean())
    where = f"sensing SDP at q=({q[0]:.1f}, {q[1]:.1f})"
    if method == "sdr":
        prob, Z, F, s = _sensing_problem_sdr(sc.M, sc.J)
        F.value = embed_functional(a)
        s.value = d2 / scale * (1.0 + THRESHOLD_MARGIN)
        solve_checked(prob, where, attempts)
        R = psd_part(unembed(Z.value))
    elif method == "columns":
        where = f"sensing LP at q=({q[0]:.1f}, {q[1]:.1f})"
        lam, atoms, _, _ = min_power_for_gains(a, d2 / scale * (1.0 + THRESHOLD_MARGIN))
        R = np.einsum("n,nm,nl->ml", lam, atoms, atoms.conj())
    else:
        prob, theta, B, s = _sensing_problem_fast(sc.M, sc.J)
        B.value = trigpoly.basis(trigpoly.phase(cos_t, sc.spacing_wavelengths), sc.M)
        s.value = d2 / scale * (1.0 + THRESHOLD_MARGIN)
        solve_checked(prob, where, attempts)
        r = trigpoly.spectral_factor(np.asarray(theta.value), sc.M)
        R = np.outer(r, r.conj())
    # Make the unit thresholds hold exactly on the recomputed gains (solver tolerance aside).
    ratio = (channel.quadratic_forms(a, R) / (d2 / scale)).min()
    if not ratio > 0:
        raise SolverFailed(f"{where} returned a zero beampattern")
    R = R * (scale / ratio)
    p = float(np.trace(R).real)
    return SensingResult(q=q, R_unit=R, power_unit=p, gamma_max=sc.max_power_w / p,
                         solve_s=time.perf_counter() - t0)


def infeasible_here(sc: Scenario, sens: SensingResult, gamma: float) -> InfeasibleProblem:
    q = sens.q
    return InfeasibleProblem(
        f"sensing threshold Gamma = {10 * math.log10(gamma):.2f} dB is infeasible at "
        f"q = ({q[0]:.1f}, {q[1]:.1f}) m: the largest feasible Gamma there is "
        f"{sens.gamma_max_db:.2f} dB (lower radio.gamma_db, raise radio.max_power_w, or move "
        f"the UAV closer to the sensing area)",
        gamma_max=sens.gamma_max, where_m=(float(q[0]), float(q[1])))
