"""Transmit beamforming at one UAV location: problem (P3) and its benchmarks.

Methods
-------
``sdr``  (the paper's method, section IV)
    SCA on the lifted problem (P4): at each iteration the interference log-term is linearised
    (eqs 19-21), the rank constraint is dropped (SDR5.l, K + 1 PSD cones) and the rank-one
    solution of Prop. 1 (eqs 38-40) is rebuilt after every solve.
``fast`` (the default)
    The *same* SCA, solved in autocorrelation coordinates. With a ULA and LoS channels every
    functional of the problem (rates, beampattern gains, power) is a value of the beampattern
    polynomial P_X(w) = a(w)^H X a(w) or its constant term, so X enters only through its
    autocorrelation, and the PSD cone of each W_k and R_s can be replaced, exactly, by the cone
    of nonnegative trigonometric polynomials, which has a *real* Gram representation of size M
    (:mod:`trigpoly`). SDR5.l then has K + 1 real M x M cones instead of K + 1 real 2M x 2M
    embeddings of complex M x M matrices. The SCA iterates on the polynomials themselves (the
    solver's Gram matrices projected on the PSD cone), and the beams are their spectral
    factors (Fejer-Riesz), computed once at the end, which plays the role of Prop. 1's
    reconstruction; R_s comes out rank one. The iterates coincide with the sdr method's (tests
    check it), only cheaper. Beams with (almost) no power are left out of a solve (active set);
    a Lagrange-duality certificate, not a full solve, confirms that they could not gain.

Designs: ``isac`` (Gamma of the scenario), ``comm-only`` (Gamma = 0), ``sensing-only`` (P9: R_s
only, max-min gain / d^2).

Numerics: everything is solved in scaled units: channels g_k = h_k sqrt(P_max) / sigma
(noise 1), beams w / sqrt(P_max), R_s / P_max (power budget 1), thresholds Gamma d^2 / P_max.
Every solver output is re-evaluated with :mod:`channel` from the beam vectors: constraints are
verified (a tiny repair toward the full-power sensing covariance absorbs solver tolerance, see
``_repair``) and a step is accepted only if the true objective does not decrease.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import Literal

import logging

import cvxpy as cp
import numpy as np

from ..model import channel, trigpoly
from ..conic import embed_functional, psd_part, solve_checked, unembed
from ..errors import InfeasibleProblem, SolverFailed
from ..model.scenario import Scenario

log = logging.getLogger(__name__)

Method = Literal["fast", "sdr"]
Design = Literal["isac", "comm-only", "sensing-only"]
METHODS = ("fast", "sdr")
DESIGNS = ("isac", "comm-only", "sensing-only")

#: Stop when an SCA iteration raises the weighted sum rate by less than this (relative).
SCA_RTOL = 1e-5
#: ... or after this many iterations.
SCA_MAX_ITER = 200
#: Thresholds are enforced this much tighter inside the solver, so that its feasibility
#: tolerance never shows up as a violation when constraints are recomputed.
THRESHOLD_MARGIN = 1e-7
#: A repair aims this much (relative) above the thresholds (see ``_repair``).
REPAIR_MARGIN = 1e-9
#: The fast method's beams (spectral factors of its last iterate) may lose this much (relative)
#: objective against the iterate itself, through round-off and the final repair.
FACTOR_RTOL = 1e-6


# ---------------------------------------------------------------------------------------------
# Location data (scaled)
# ---------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True, eq=False)
class LocationData:
    """Everything the per-location problems need, in scaled units.

    g : (K, M) complex   h_k sqrt(P_max) / sigma
    a : (J, M) complex   steering vectors toward the sensing points
    d2 : (J,) float      squared distances d^2(q, m_j) [m^2]
    t : (J,) float       scaled thresholds Gamma d^2 / P_max (0 without sensing)
    alpha : (K,) float
    """

    q: np.ndarray
    g: np.ndarray
    a: np.ndarray
    d2: np.ndarray
    t: np.ndarray
    alpha: np.ndarray
    gamma: float
    max_power_w: float

    @property
    def sensing(self) -> bool:
        return self.gamma > 0


def location_data(sc: Scenario, q, gamma: float | None = None) -> LocationData:
    """Scaled problem data at horizontal location ``q`` (2,) [m]."""
    q = np.asarray(q, dtype=float).reshape(2)
    gamma = sc.gamma if gamma is None else float(gamma)
    h = channel.channels(q, sc.users_m, sc.M, sc.spacing_wavelengths, sc.altitude_m, sc.ref_gain)
    a = channel.steering(q, sc.targets_m, sc.M, sc.spacing_wavelengths, sc.altitude_m)
    d2 = channel.distances(q, sc.targets_m, sc.altitude_m) ** 2
    g = h * math.sqrt(sc.max_power_w / sc.noise_w)
    return LocationData(q=q, g=g, a=a, d2=d2, t=gamma * d2 / sc.max_power_w,
                        alpha=sc.alpha.astype(float), gamma=gamma, max_power_w=sc.max_power_w)


def scaled_objective(ld: LocationData, w: np.ndarray, R: np.ndarray) -> float:
    """sum_k alpha_k r_k [bps/Hz] for scaled beams (the objective of P3)."""
    return float(ld.alpha @ channel.rates(ld.g, w, R, 1.0))


# ---------------------------------------------------------------------------------------------
# Sensing-only: minimum power for unit thresholds (FP4 / P9)
# ---------------------------------------------------------------------------------------------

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


def min_sensing_power(sc: Scenario, q, method: Method = "fast") -> SensingResult:
    """FP4 / P9 at ``q``: the cheapest covariance meeting a_j^H R a_j >= d_j^2 for all j.

    By homogeneity this one SDP gives FP4 for every Gamma, the P9 optimum
    R = P_max R_unit / tr(R_unit), and Gamma_max(q) = P_max / tr(R_unit). ``method="sdr"``
    solves it with a Hermitian M x M matrix (real 2M x 2M embedding); ``"fast"`` with a real
    M x M Gram matrix of the beampattern polynomial, and returns the rank-one R = r r^H of its
    spectral factor r.
    """
    t0 = time.perf_counter()
    q = np.asarray(q, dtype=float).reshape(2)
    cos_t = channel.cos_aod(q, sc.targets_m, sc.altitude_m)
    a = channel.steering_from_cos(cos_t, sc.M, sc.spacing_wavelengths)
    d2 = (sc.altitude_m / cos_t) ** 2
    scale = float(d2.mean())
    where = f"sensing SDP at q=({q[0]:.1f}, {q[1]:.1f})"
    if method == "sdr":
        prob, Z, F, s = _sensing_problem_sdr(sc.M, sc.J)
        F.value = embed_functional(a)
        s.value = d2 / scale * (1.0 + THRESHOLD_MARGIN)
        solve_checked(prob, where)
        R = psd_part(unembed(Z.value))
    else:
        prob, theta, B, s = _sensing_problem_fast(sc.M, sc.J)
        B.value = trigpoly.basis(trigpoly.phase(cos_t, sc.spacing_wavelengths), sc.M)
        s.value = d2 / scale * (1.0 + THRESHOLD_MARGIN)
        solve_checked(prob, where)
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


# ---------------------------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True, eq=False)
class BeamResult:
    """Beams at one location (physical units) and how the iteration went.

    w : (K, M) complex [sqrt(W)];  R : (M, M) complex [W]
    objective : weighted sum rate [bps/Hz] (P9 value for sensing-only)
    history : objective after each iteration, history[0] = starting point
    status : "converged" | "max_iterations" | "stalled" (the solver could not improve further)
    """

    q: np.ndarray
    w: np.ndarray
    R: np.ndarray
    objective: float
    history: tuple
    iterations: int
    converged: bool
    status: str
    method: str
    design: str
    gamma: float
    gamma_max: float
    solve_s: float


# ---------------------------------------------------------------------------------------------
# Feasibility helpers (scaled units)
# ---------------------------------------------------------------------------------------------

def _repair(ld: LocationData, w: np.ndarray, R: np.ndarray,
            R_full: np.ndarray | None) -> tuple[np.ndarray, np.ndarray] | None:
    """Make (w, R) exactly feasible: R PSD, power <= 1, gains >= t. None if it cannot.

    Power is fixed by scaling; a gain shortfall by mixing with the full-power sensing covariance
    R_full (gains linear in (w w^H, R): (1 - theta) old + theta R_full meets every threshold for
    the smallest theta that fixes the worst point). Solver outputs need theta ~ 1e-8; warm starts
    from a neighbouring location may need more.
    """
    R = psd_part(R)
    p = channel.transmit_power(w, R)
    if p > 1.0:
        w, R = w / math.sqrt(p), R / p
    if not ld.sensing:
        return w, R
    gains = channel.beampattern_gains(ld.a, w, R)
    short = gains < ld.t
    if not np.any(short):
        return w, R
    if R_full is None:
        return None
    theta = _sensing_mix(gains, channel.quadratic_forms(ld.a, R_full), ld.t)
    if theta is None:
        return None
    w2, R2 = w * math.sqrt(1 - theta), (1 - theta) * R + theta * R_full
    if np.any(channel.beampattern_gains(ld.a, w2, R2) < ld.t):
        return None
    return w2, R2


def _sensing_mix(gains: np.ndarray, gains_full: np.ndarray, t: np.ndarray) -> float | None:
    """Smallest theta in (0, 1] with (1 - theta) gains + theta gains_full above every threshold
    t (J,) that ``gains`` misses; None if the full-power covariance cannot lift a short point."""
    # Aim a hair above the thresholds: evaluated in floating point, the mixture can land an ulp
    # below an exact target, and a repair that fails by round-off would stop the SCA.
    target = t * (1.0 + REPAIR_MARGIN)
    short = gains < target
    denom = gains_full - gains
    if np.any(denom[short] <= 0):
        return None
    return min(1.0, float(np.max((target[short] - gains[short]) / denom[short])))


def _initial_point(ld: LocationData, R_min: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """A feasible start serving every user.

    G0 = (cheapest sensing covariance) + (remaining power as MRT beams); then beams are carved
    out of G0 as w_k = G0 g_k / sqrt(K g_k^H G0 g_k) (the Prop. 1 construction, scaled by 1/K so
    that sum_k w_k w_k^H <= G0) and R_s = G0 - sum_k w_k w_k^H >= 0. Gains and power are those
    of G0, so the start is feasible, and no beam starts at zero (zero is a fixed point of MM).
    """
    K, M = ld.g.shape
    R0 = np.zeros((M, M), complex) if R_min is None else R_min
    rem = max(0.0, 1.0 - float(np.trace(R0).real))
    mrt = ld.g / np.linalg.norm(ld.g, axis=1, keepdims=True)
    G0 = R0 + (rem / K) * mrt.T @ mrt.conj()
    Gg = np.einsum("mn,kn->km", G0, ld.g)
    energy = np.einsum("km,km->k", ld.g.conj(), Gg).real
    w = Gg / np.sqrt(K * np.maximum(energy, 1e-300))[:, None]
    R = psd_part(G0 - w.T @ w.conj())
    return w, R


# ---------------------------------------------------------------------------------------------
# Fast method: the same SCA, each PSD cone replaced by a real Gram cone of size M
# ---------------------------------------------------------------------------------------------

#: Beams carrying less than this fraction of the power are frozen (kept as they are) in the next
#: SCA solve: the optimum often serves a few users only, and a smaller conic problem is cheaper.
#: Frozen beams stay in the total covariance, so the current point remains feasible and the
#: step cannot lose; a dual certificate (GramProgram.certificate) confirms convergence.
ACTIVE_FLOOR = 1e-4


@functools.lru_cache(maxsize=None)
def _gram_problem(M: int, K: int, J: int, sensing: bool, alpha: tuple, beams: int):
    """SDR5.l in autocorrelation coordinates (see :mod:`trigpoly`), with ``beams`` of the K beams.

    theta_i = T vec(Q_i) with Q_i real PSD (M x M) describes the beams W_i and R_s (last row);
    S = sum theta_i is the total covariance G (eq. 9). K + 1 real M x M cones replace K + 1 real
    2M x 2M embeddings of complex M x M matrices: ~4x fewer cone entries, ~50x cheaper dense KKT
    blocks. All K users keep their rate terms whatever ``beams`` is.
    """
    T = trigpoly.gram_map(M)
    n2 = T.shape[0]
    Qs = [cp.Variable((M, M), PSD=True) for _ in range(beams + 1)]
    Th = cp.vstack([T @ cp.vec(Q, order="F") for Q in Qs])     # (beams+1, 2M-1)
    # S as its own variable keeps the log, sensing and power rows sparse (one block, not K+1).
    S = cp.Variable(n2)
    Bu = cp.Parameter((K, n2))        # kappa_k b(w_k): g_k^H X g_k = Bu_k . theta(X)
    Lin = cp.Parameter((beams + 1, n2))   # linearised interference (eq. 21)
    S_frozen = cp.Parameter(n2)           # autocorrelation of the frozen beams (a constant)
    objective = (channel.LOG2E * cp.sum(cp.multiply(np.asarray(alpha), cp.log(1.0 + Bu @ S)))
                 - cp.sum(cp.multiply(Lin, Th)))
    cons = [S == cp.sum(Th, axis=0) + S_frozen, S[0] <= 1.0]
    params = {"Bu": Bu, "Lin": Lin, "S_frozen": S_frozen}
    if sensing:
        Bt = cp.Parameter((J, n2))
        t = cp.Parameter(J, nonneg=True)
        cons.append(Bt @ S >= t)
        params.update(Bt=Bt, t=t)
    params["S_balance"] = cons[0]      # its multiplier certifies reduced solves
    return cp.Problem(cp.Maximize(objective), cons), Qs, params


class GramProgram:
    """The fast method at one location: SDR5.l with exact real Gram cones.

    Every functional of the model is a value of the beampattern polynomial P_X(w) at the users'
    and targets' phases w = 2 pi (d / lambda) cos(theta), or its constant term (power), so the
    SCA iterates are those of the paper's SDR; the beams are spectral factors (Fejer-Riesz)
    instead of Prop. 1's construction.

    Active set: a beam the current point gives (almost) no power (< ``ACTIVE_FLOOR``) is frozen
    for the next solve (its autocorrelation enters as a constant), which shrinks the conic
    problem to the users actually served while keeping the current point feasible. When a
    reduced step stops gaining (:attr:`last_reduced` tells the driver), :meth:`certificate`
    bounds what the full step could gain from the reduced solve's multipliers; the driver
    stops only if that bound is below its tolerance, otherwise it adds the beams that could
    gain (or, if that was tried already, solves for all of them), so the returned point is a
    fixed point of the full SCA map to the stated tolerance.
    """

    def __init__(self, sc: Scenario, ld: LocationData, active_set: bool = True,
                 R_full: np.ndarray | None = None) -> None:
        self.ld = ld
        K, M = ld.g.shape
        self.K, self.M, self.J = K, M, ld.a.shape[0]
        self.T = trigpoly.gram_map(M)
        self.active_set = active_set
        self.last_reduced = False
        self._frozen = None
        spacing = sc.spacing_wavelengths
        om_u = trigpoly.phase(channel.cos_aod(ld.q, sc.users_m, sc.altitude_m), spacing)
        om_t = trigpoly.phase(channel.cos_aod(ld.q, sc.targets_m, sc.altitude_m), spacing)
        kappa = np.sum(np.abs(ld.g) ** 2, axis=1) / M          # g_k^H X g_k = kappa_k P_X(w_k)
        self.Bu = kappa[:, None] * trigpoly.basis(om_u, M)
        self.Bt = trigpoly.basis(om_t, M)
        self.theta_full = None if R_full is None else trigpoly.autocorrelation(R_full)

    # The iterate is Th (K + 1, 2M - 1): the beampattern polynomials of w_1..w_K and R_s. Rates,
    # gains and power are linear in Th (see :mod:`trigpoly`), so the SCA runs on Th and the
    # beams are factored once at the end (:meth:`beams`) instead of after every solve.

    def theta(self, w: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Th of beams w (K, M) and covariance R (M, M), scaled units."""
        return np.vstack([trigpoly.autocorrelation_of_vectors(w), trigpoly.autocorrelation(R)])

    def objective(self, Th: np.ndarray) -> float:
        """sum_k alpha_k r_k [bps/Hz] (eqs 7, 8) from the polynomials: P[k, i] = g_k^H X_i g_k."""
        P = self.Bu @ Th.T
        signal = np.diag(P[:, :self.K])
        sinr = signal / (1.0 + P.sum(axis=1) - signal)
        return float(self.ld.alpha @ np.log2(1.0 + sinr))

    def repair(self, Th: np.ndarray) -> np.ndarray | None:
        """:func:`_repair` on polynomials: power <= 1 by scaling, gains >= t by mixing with the
        full-power sensing covariance. None if it cannot."""
        p = float(Th[:, 0].sum())
        if p > 1.0:
            Th = Th / p
        if not self.ld.sensing:
            return Th
        gains = self.Bt @ Th.sum(axis=0)
        if not np.any(gains < self.ld.t):
            return Th
        if self.theta_full is None:
            return None
        mix = _sensing_mix(gains, self.Bt @ self.theta_full, self.ld.t)
        if mix is None:
            return None
        Th = (1.0 - mix) * Th
        Th[self.K] += mix * self.theta_full
        if np.any(self.Bt @ Th.sum(axis=0) < self.ld.t):
            return None
        return Th

    def step(self, Th0: np.ndarray, full: bool = False,
             force: np.ndarray | None = None) -> np.ndarray:
        """One SCA iteration (SDR5.l at the local point Th0, scaled units).

        ``full`` solves for every beam; ``force`` (K,) bool adds beams to the active set.
        The solver's Gram matrices are projected on the PSD cone, so every returned row is
        exactly a beampattern (a nonnegative polynomial), up to round-off.
        """
        K, M = self.K, self.M
        P = self.Bu @ Th0.T
        y = 1.0 + P.sum(axis=1) - np.diag(P[:, :K])            # interference + noise (eq. 20)
        b = self.ld.alpha * channel.LOG2E / y                  # B_k = b_k h_k h_k^H (eq. 21)
        lin = np.tile(b @ self.Bu, (K + 1, 1))
        lin[:K] -= b[:, None] * self.Bu                        # beam k does not interfere with k
        keep = np.ones(K, bool)
        if self.active_set and not full:
            keep = Th0[:K, 0] > ACTIVE_FLOOR * max(float(Th0[:, 0].sum()), 1e-300)
            if force is not None:
                keep |= force
        rows = np.concatenate([np.flatnonzero(keep), [K]])
        self.last_reduced = bool(not keep.all())
        prob, Qs, par = _gram_problem(M, K, self.J, self.ld.sensing,
                                      tuple(self.ld.alpha.tolist()), int(keep.sum()))
        par["Bu"].value = self.Bu
        par["Lin"].value = lin[rows]
        par["S_frozen"].value = Th0[:K][~keep].sum(axis=0)
        if self.ld.sensing:
            par["Bt"].value = self.Bt
            par["t"].value = self.ld.t * (1.0 + THRESHOLD_MARGIN)
        solve_checked(prob, f"fast beamforming at q=({self.ld.q[0]:.1f}, {self.ld.q[1]:.1f})")
        nu = par["S_balance"].dual_value
        self._frozen = None if nu is None else (~keep, lin, Th0, np.asarray(nu, dtype=float))
        Q = psd_part(np.stack([np.asarray(Qv.value) for Qv in Qs]))
        Th = Th0.copy()
        Th[rows] = np.swapaxes(Q, 1, 2).reshape(rows.size, -1) @ self.T.T   # T vec(Q), column-major
        return Th

    def beams(self, Th: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Beams w (K, M) and the rank-one R_s = r r^H: the spectral factors of the rows of Th."""
        total = float(Th[:, 0].sum())
        xs = np.array([_factor(t, self.M, total) for t in Th])
        return xs[:-1], np.outer(xs[-1], xs[-1].conj())

    def certificate(self, tol: float) -> tuple[float, np.ndarray]:
        """How much the *full* SCA step could beat the last reduced one, and which beams to add.

        Lagrange duality with the multiplier nu of the last reduced solve's balance constraint
        (S = sum_i theta_i + S_frozen): the full surrogate's maximum exceeds the reduced one by at
        most  sum_k <Lin_k - nu, theta_k>  over the frozen beams, provided every
        Y_k = mat(T^T (Lin_k - nu)) is PSD (nu is then dual feasible for the full problem: no
        beam left out could gain). A negative eigenvalue -e of Y_k adds 2 e at most (power <= 1
        bounds tr Q_k <= 2 theta_k[0] <= 2). Costs K eigenvalue problems of size M instead of a
        K + 1 cone solve.

        Returns
        -------
        bound : float, in objective units [bps/Hz]
        add : (K,) bool, the frozen beams whose share of the bound exceeds ``tol`` / K
        """
        if self._frozen is None:
            return math.inf, np.ones(self.K, bool)
        frozen, lin, Th0, nu = self._frozen
        add = np.zeros(self.K, bool)
        if not frozen.any():
            return 0.0, add
        idx = np.flatnonzero(frozen)
        Y = (self.T.T @ (lin[idx] - nu).T).T.reshape(idx.size, self.M, self.M, order="F")
        lam = np.linalg.eigvalsh(0.5 * (Y + np.swapaxes(Y, 1, 2)))[:, 0]
        contrib = np.maximum(np.einsum("kn,kn->k", lin[idx] - nu, Th0[idx]), 0.0)
        share = contrib + 2.0 * np.maximum(-lam, 0.0)
        bound = float(contrib.sum() + 2.0 * max(0.0, -float(lam.min())))
        add[idx] = share > tol / self.K
        return bound, add


def _factor(theta: np.ndarray, M: int, total: float) -> np.ndarray:
    """Spectral factor of one beampattern polynomial, robust to solver round-off.

    Errors are measured relative to ``total``, the power of all beams together (what the
    constraints see). An interior-point answer sits a hair inside or outside the cone; when the
    factor does not reproduce theta to 1e-9, the polynomial is lifted by 1e-9 .. 1e-5 of the
    total power (the caller's repair step scales the power back). The result is only a candidate: the
    driver re-evaluates rates and constraints from the vectors and keeps the step only if it
    is feasible and no worse.
    """
    if theta[0] <= 1e-10 * max(total, 1e-300):      # an unserved beam: nothing to factor
        return np.zeros(M, complex)
    scale = max(total, float(theta[0]))
    best, best_err = None, np.inf
    for lift in (0.0, 1e-9, 1e-7, 1e-5):
        t = theta.copy()
        t[0] += lift * scale
        x = trigpoly.spectral_factor(t, M)
        err = np.abs(trigpoly.autocorrelation_of_vectors(x) - theta).max() / scale
        if err < best_err:
            best, best_err = x, err
        if err <= 1e-9 + lift:
            break
    if best_err > 1e-4:
        raise SolverFailed(f"spectral factorisation failed (relative error {best_err:.1e})")
    return best


def _beams_of(prog: GramProgram, ld: LocationData, Th: np.ndarray, R_full: np.ndarray | None,
              value: float) -> tuple[np.ndarray, np.ndarray, float]:
    """The fast method's final beams: spectral factors of Th, checked with :mod:`channel`.

    The factors reproduce Th to ~1e-13 (1e-9 where the polynomial has nulls and needs a lift);
    the vectors are re-evaluated from scratch (rates, power, gains) and repaired if the
    factorisation left a constraint short by round-off. Returns (w, R, objective of (w, R)),
    or raises SolverFailed if that objective is more than ``FACTOR_RTOL`` below Th's.
    """
    w, R = prog.beams(Th)
    fixed = _repair(ld, w, R, R_full)
    if fixed is None:
        raise SolverFailed(f"the spectral factors at q={ld.q} violate a constraint")
    val = scaled_objective(ld, *fixed)
    if val < value - FACTOR_RTOL * max(1.0, abs(value)):
        raise SolverFailed(f"spectral factors at q={ld.q} lose objective: {value:.9g} -> {val:.9g}")
    return (*fixed, val)


# ---------------------------------------------------------------------------------------------
# SDR method (the paper's): SCA on the lifted problem + Prop. 1 reconstruction
# ---------------------------------------------------------------------------------------------

@functools.lru_cache(maxsize=None)
def _sdr_problem(M: int, K: int, J: int, sensing: bool, alpha: tuple):
    Zs = [cp.Variable((2 * M, 2 * M), PSD=True) for _ in range(K + 1)]   # W_1..W_K, R_s
    V = cp.vstack([cp.vec(Z, order="F") for Z in Zs])                     # (K+1, 4M^2)
    Cg = cp.Parameter((K, 4 * M * M))            # g_k^H X g_k functionals
    Lin = cp.Parameter((K + 1, 4 * M * M))       # linearised interference terms (eq. 21)
    P = Cg @ V.T                                 # (K, K+1): P[k, i] = g_k^H X_i g_k
    total = cp.sum(P, axis=1)
    alpha = np.asarray(alpha)
    objective = (channel.LOG2E * cp.sum(cp.multiply(alpha, cp.log(1.0 + total)))
                 - cp.sum(cp.multiply(Lin, V)))
    cons = [sum(cp.trace(Z) for Z in Zs) <= 1.0]
    params = {"Cg": Cg, "Lin": Lin}
    if sensing:
        F = cp.Parameter((J, 4 * M * M))
        t = cp.Parameter(J, nonneg=True)
        cons.append(F @ cp.sum(V, axis=0) >= t)
        params.update(F=F, t=t)
    prob = cp.Problem(cp.Maximize(objective), cons)
    return prob, Zs, params


def rank_one_reconstruction(g: np.ndarray, Ws: np.ndarray, R: np.ndarray,
                            rel_floor: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """Prop. 1 (eqs 38-40): w_k = W_k g_k / sqrt(g_k^H W_k g_k), R = sum W_k + R - sum w_k w_k^H.

    A user the optimum does not serve has W_k ~ 0; dividing by g_k^H W_k g_k ~ 0 would blow up,
    so such beams (g^H W g below ``rel_floor`` of the largest) are set to zero and their W_k is
    left in R (still PSD, same gains and power).

    Parameters
    ----------
    g : (K, M) complex channels;  Ws : (K, M, M) PSD;  R : (M, M) PSD

    Returns
    -------
    w : (K, M), R_bar : (M, M) Hermitian (PSD up to round-off; the caller checks)
    """
    K, M = g.shape
    Wg = np.einsum("kmn,kn->km", Ws, g)
    e = np.einsum("km,km->k", g.conj(), Wg).real
    floor = rel_floor * max(float(e.max()), 1e-300)
    w = np.zeros((K, M), complex)
    served = e > floor
    w[served] = Wg[served] / np.sqrt(e[served])[:, None]
    R_bar = Ws.sum(axis=0) + R - w.T @ w.conj()
    return w, 0.5 * (R_bar + R_bar.conj().T)


def _lifted_objective(ld: LocationData, Ws: np.ndarray, R: np.ndarray) -> float:
    """sum_k alpha_k r^_k({W_k}, R) of (P4) for lifted matrices."""
    P = np.einsum("km,imn,kn->ki", ld.g.conj(), Ws, ld.g).real
    sig = np.diag(P)
    interf = P.sum(axis=1) - sig + channel.quadratic_forms(ld.g, R) + 1.0
    return float(ld.alpha @ np.log2(1.0 + sig / interf))


def _sdr_step(ld: LocationData, w: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One SCA iteration (SDR5.l at the local point (w, R)) followed by Prop. 1."""
    K, M = ld.g.shape
    J = ld.a.shape[0]
    prob, Zs, par = _sdr_problem(M, K, J, ld.sensing, tuple(ld.alpha.tolist()))
    Cg = embed_functional(ld.g)                                # (K, 4M^2)
    p = channel.beam_powers(ld.g, w)
    y = p.sum(axis=1) - np.diag(p) + channel.quadratic_forms(ld.g, R) + 1.0
    b = ld.alpha * channel.LOG2E / y                           # B_k = b_k g_k g_k^H  (eq. 21)
    Lin = np.tile(b @ Cg, (K + 1, 1))
    Lin[:K] -= b[:, None] * Cg                                 # beam i does not interfere with i
    par["Cg"].value = Cg
    par["Lin"].value = Lin
    if ld.sensing:
        par["F"].value = embed_functional(ld.a)
        par["t"].value = ld.t * (1.0 + THRESHOLD_MARGIN)
    solve_checked(prob, f"SDR5.l at q=({ld.q[0]:.1f}, {ld.q[1]:.1f})")
    Xs = np.stack([psd_part(unembed(Z.value)) for Z in Zs])
    Ws, Rd = Xs[:K], Xs[K]
    w_bar, R_bar = rank_one_reconstruction(ld.g, Ws, Rd)
    # Prop. 1: the reconstruction is PSD and keeps the objective; check, do not assume.
    lifted = _lifted_objective(ld, Ws, Rd)
    rebuilt = scaled_objective(ld, w_bar, R_bar)
    if abs(rebuilt - lifted) > 1e-6 * max(1.0, abs(lifted)):
        raise SolverFailed(f"rank-one reconstruction changed the objective at q={ld.q}: "
                           f"{lifted:.9g} -> {rebuilt:.9g}")
    tr = float(np.trace(R_bar).real)
    if np.linalg.eigvalsh(R_bar).min() < -1e-8 * max(tr, 1e-12):
        raise SolverFailed(f"rank-one reconstruction left R_s indefinite at q={ld.q}")
    return w_bar, R_bar


# ---------------------------------------------------------------------------------------------
# Driver
# ---------------------------------------------------------------------------------------------

def optimize_beams(sc: Scenario, q, *, method: Method = "fast", design: Design = "isac",
                   warm: tuple[np.ndarray, np.ndarray] | None = None,
                   sensing: SensingResult | None = None, rtol: float = SCA_RTOL,
                   max_iter: int = SCA_MAX_ITER, active_set: bool = True) -> BeamResult:
    """Solve (P3) at location ``q`` (2,) [m] for one design.

    Parameters
    ----------
    method : "fast" | "sdr"
    design : "isac" | "comm-only" | "sensing-only"
    warm : (w, R) in physical units from a neighbouring location or a previous round; used
        when it (repaired if needed) is at least as good as the cold start.
    sensing : a :func:`min_sensing_power` result at this ``q`` if already computed.
    active_set : fast method only: leave unpowered beams out of intermediate solves.

    Raises
    ------
    InfeasibleProblem
        when Gamma exceeds Gamma_max(q); the message gives Gamma_max(q) in dB.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, not {method!r}")
    if design not in DESIGNS:
        raise ValueError(f"design must be one of {DESIGNS}, not {design!r}")
    t0 = time.perf_counter()
    q = np.asarray(q, dtype=float).reshape(2)
    P = sc.max_power_w
    K, M = sc.K, sc.M
    gamma = 0.0 if design == "comm-only" else sc.gamma
    needs_sensing = design == "sensing-only" or gamma > 0
    if needs_sensing and (sensing is None or not np.allclose(sensing.q, q)):
        sensing = min_sensing_power(sc, q, method)
    gamma_max = sensing.gamma_max if sensing is not None else math.inf

    if design == "sensing-only":
        R = sensing.full_power(P)
        return BeamResult(q=q, w=np.zeros((K, M), complex), R=R, objective=sensing.gamma_max,
                          history=(sensing.gamma_max,), iterations=1, converged=True,
                          status="converged", method=method, design=design,
                          gamma=sensing.gamma_max, gamma_max=sensing.gamma_max,
                          solve_s=time.perf_counter() - t0)
    if gamma > 0 and gamma > gamma_max:
        raise infeasible_here(sc, sensing, gamma)

    ld = location_data(sc, q, gamma)
    R_min = R_full = None
    if ld.sensing:
        R_min = gamma * sensing.R_unit / P          # scaled: meets t exactly
        R_full = sensing.full_power()  # scaled, full power, gains >= t
    w, R = _initial_point(ld, R_min)
    fixed = _repair(ld, w, R, R_full)
    if fixed is None:
        raise SolverFailed(f"could not build a feasible starting point at q={q}")
    w, R = fixed
    best = scaled_objective(ld, w, R)     # to choose between the cold and the warm start
    if warm is not None:
        ws, Rs_ = np.asarray(warm[0]) / math.sqrt(P), np.asarray(warm[1]) / P
        fixed = _repair(ld, ws, Rs_, R_full)
        if fixed is not None:
            val = scaled_objective(ld, *fixed)
            if val >= best:
                (w, R), best = fixed, val

    confirm = False          # the next fast step solves for every beam (certificate fallback)
    force = None             # beams the certificate says to add to the next reduced solve
    # One SCA driver for both methods; the iterate is (w, R) for sdr and the polynomials Th
    # for fast (rates, gains, power are evaluated from either exactly, see GramProgram).
    if method == "fast":
        prog = GramProgram(sc, ld, active_set, R_full)
        state = prog.theta(w, R)
        step = lambda s: prog.step(s, full=confirm, force=force)
        repair, value = prog.repair, prog.objective
    else:
        prog = None
        state = (w, R)
        step = lambda s: _sdr_step(ld, *s)
        repair = lambda s: _repair(ld, *s, R_full)
        value = lambda s: scaled_objective(ld, *s)
    best = value(state)
    history = [best]
    status, converged, it = "max_iterations", False, 0

    def stationary_for_served_users() -> bool:
        """After a reduced step that gained (almost) nothing: converged, or what to solve next."""
        nonlocal confirm, force
        tol = rtol * max(1.0, abs(best))
        bound, add = prog.certificate(tol)
        if bound <= tol:
            return True
        if force is None and add.any():
            force = add                  # add the beams that could gain, still a reduced solve
        else:
            confirm = True               # no progress from adding beams: solve them all
        return False

    for it in range(1, max_iter + 1):
        try:
            new_state = step(state)
        except SolverFailed as exc:
            if it == 1 and method == "fast":
                # Robustness over speed: one location solved by the reference method.
                log.info("fast method failed at q=%s (%s); falling back to sdr", q, exc)
                return optimize_beams(sc, q, method="sdr", design=design, warm=warm,
                                      sensing=sensing, rtol=rtol, max_iter=max_iter)
            if prog is not None and confirm:
                status, converged = "converged", True      # the reduced problem was stationary
                break
            if it == 1:
                raise
            log.debug("iteration %d at q=%s: %s", it, q, exc)
            status = "stalled"
            break
        fixed = repair(new_state)
        if fixed is None:
            log.debug("iteration %d at q=%s: could not repair the step", it, q)
            status = "stalled"
            break
        val = value(fixed)
        reduced = prog is not None and prog.last_reduced
        if val < best:
            log.debug("iteration %d at q=%s: objective %.9g < %.9g", it, q, val, best)
            # Near the optimum, solver tolerance and the feasibility repair can make the step
            # look a hair worse: keep the better point; within 10 x rtol that is convergence.
            converged = (best - val) <= 10 * rtol * max(1.0, abs(best))
            if converged and reduced:
                if stationary_for_served_users():
                    status = "converged"
                    break
                continue
            status = "converged" if converged else "stalled"
            break
        gain = val - best
        state, best = fixed, val
        history.append(best)
        if gain <= rtol * max(1.0, abs(best)):
            if reduced:
                if stationary_for_served_users():
                    status, converged = "converged", True
                    break
                continue
            status, converged = "converged", True
            break
        confirm, force = False, None
    if prog is None:
        w, R = state
    elif len(history) > 1:
        try:
            w, R, best = _beams_of(prog, ld, state, R_full, best)
        except SolverFailed as exc:
            log.info("fast method at q=%s: %s; falling back to sdr", q, exc)
            return optimize_beams(sc, q, method="sdr", design=design, warm=warm,
                                  sensing=sensing, rtol=rtol, max_iter=max_iter)
    return BeamResult(q=q, w=w * math.sqrt(P), R=R * P, objective=best, history=tuple(history),
                      iterations=it, converged=converged, status=status, method=method,
                      design=design, gamma=gamma, gamma_max=gamma_max,
                      solve_s=time.perf_counter() - t0)
