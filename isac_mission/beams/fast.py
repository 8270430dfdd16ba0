"""The fast beamforming method: the paper's SCA with each PSD cone replaced by a real Gram cone
of size M (nonnegative trigonometric polynomials, :mod:`isac_mission.model.trigpoly`).

:class:`FastMethod` is its face to the SCA driver (:mod:`isac_mission.beams.sca`); the iterate
is the array of beampattern polynomials, factored into beams once at the end.
"""

from __future__ import annotations

import functools
import math

import cvxpy as cp
import numpy as np

from ..conic import psd_part, solve_checked
from ..errors import SolverFailed
from ..model import channel, trigpoly
from ..model.scenario import Scenario
from .location import (THRESHOLD_MARGIN, LocationData, _repair, _sensing_mix, scaled_objective,
                       solver_attempts, within_power)

#: The fast method's beams (spectral factors of its last iterate) may lose this much (relative)
#: objective against the iterate itself, through round-off and the final repair.
FACTOR_RTOL = 1e-6

#: Beams carrying less than this fraction of the power are frozen (kept as they are) in the next
#: SCA solve: the optimum often serves a few users only, and a smaller conic problem is cheaper.
#: Frozen beams stay in the total covariance, so the current point remains feasible and the
#: step cannot lose; a dual certificate (GramProgram.certificate) confirms convergence.
ACTIVE_FLOOR = 1e-4


@functools.lru_cache(maxsize=None)
def _gram_problem(M: int, K: int, J: int, sensing: bool, alpha: tuple, beams: int):
    """SDR5.l in autocorrelation coordinates (see :mod:`trigpoly`), with ``beams`` of the K beams.

    ``K`` is the number of rate terms (rows of Bu, weights ``alpha``): the K users in P3, K L
    in the segment problem (:mod:`segment`); the beams are always the scenario's.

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
        params.update(Bt=Bt, t=t, sensing_rows=cons[-1])   # multipliers: see sca.BeamResult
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
                 R_full: np.ndarray | None = None,
                 attempts: tuple[dict, ...] | None = None) -> None:
        self.ld = ld
        # the conic solver's settings for every SCA step (conic.solve_checked; None: by the
        # scenario, :func:`location.solver_attempts`)
        self.attempts = solver_attempts(sc) if attempts is None else attempts
        K, M = ld.g.shape
        self.K, self.M, self.J = K, M, ld.a.shape[0]
        self.T = trigpoly.gram_map(M)
        self.active_set = active_set
        self.last_reduced = False
        self._frozen = None
        self.sensing_dual = None
        spacing = sc.spacing_wavelengths
        om_u = trigpoly.phase(channel.cos_aod(ld.q, sc.users_m, sc.altitude_m), spacing)
        om_t = trigpoly.phase(channel.cos_aod(ld.q, sc.targets_m, sc.altitude_m), spacing)
        kappa = np.sum(np.abs(ld.g) ** 2, axis=1) / M          # g_k^H X g_k = kappa_k P_X(w_k)
        self.Bu = kappa[:, None] * trigpoly.basis(om_u, M)
        # Rate terms: row r of Bu is a receiver served by beam owner[r], weighted weight[r]
        # (P3: one row per user, weight alpha_k; :mod:`segment` has K L rows).
        self.owner = np.arange(K)
        self.weight = ld.alpha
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
        signal = P[np.arange(P.shape[0]), self.owner]
        sinr = signal / (1.0 + P.sum(axis=1) - signal)
        return float(self.weight @ np.log2(1.0 + sinr))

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
        y = 1.0 + P.sum(axis=1) - P[np.arange(P.shape[0]), self.owner]   # interference + noise (eq. 20)
        b = self.weight * channel.LOG2E / y                    # B_k = b_k h_k h_k^H (eq. 21)
        lin = np.tile(b @ self.Bu, (K + 1, 1))
        own = np.zeros((K, lin.shape[1]))
        np.add.at(own, self.owner, b[:, None] * self.Bu)
        lin[:K] -= own                                         # beam k does not interfere with k
        keep = np.ones(K, bool)
        if self.active_set and not full:
            keep = Th0[:K, 0] > ACTIVE_FLOOR * max(float(Th0[:, 0].sum()), 1e-300)
            if force is not None:
                keep |= force
        rows = np.concatenate([np.flatnonzero(keep), [K]])
        self.last_reduced = bool(not keep.all())
        prob, Qs, par = _gram_problem(M, self.Bu.shape[0], self.J, self.ld.sensing,
                                      tuple(self.weight.tolist()), int(keep.sum()))
        par["Bu"].value = self.Bu
        par["Lin"].value = lin[rows]
        par["S_frozen"].value = Th0[:K][~keep].sum(axis=0)
        if self.ld.sensing:
            par["Bt"].value = self.Bt
            par["t"].value = self.ld.t * (1.0 + THRESHOLD_MARGIN)
        solve_checked(prob, f"fast beamforming at q=({self.ld.q[0]:.1f}, {self.ld.q[1]:.1f})",
                      self.attempts)
        if self.ld.sensing:
            lam = par["sensing_rows"].dual_value
            self.sensing_dual = None if lam is None else np.maximum(np.asarray(lam, float), 0.0)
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


def unrepaired_warm(ld: LocationData, warm, P: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Physical warm beams (w, R) scaled (power P -> 1, R PSD, within the budget) but not
    repaired, when they miss a sensing row of ``ld`` (what :meth:`FastMethod.linearised_start`
    starts from); None without warm beams or sensing rows, or when they meet every row (their
    repair changes nothing then)."""
    if warm is None or not ld.sensing:
        return None
    w, R = within_power(np.asarray(warm[0]) / math.sqrt(P), np.asarray(warm[1]) / P)
    if not np.any(channel.beampattern_gains(ld.a, w, R) < ld.t):
        return None
    return w, R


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


class FastMethod:
    """The fast method behind the SCA driver's interface (see :class:`sca.BeamMethod`).

    The certificate logic of the active set lives here: after a reduced step that gained (almost)
    nothing, :meth:`stationary` either certifies the point or schedules a larger solve (first
    the beams that could gain, then all of them).
    """

    name = "fast"
    #: A failure of this method falls back to sdr (robustness over speed).
    fallback = "sdr"

    def __init__(self, sc: Scenario, ld: LocationData, R_full: np.ndarray | None,
                 active_set: bool = True, prog: GramProgram | None = None) -> None:
        self.ld, self.R_full = ld, R_full
        # ``prog``: another problem on the same iterate (:mod:`segment`'s rate rows)
        self.prog = GramProgram(sc, ld, active_set, R_full) if prog is None else prog
        self.full = False            # the next step solves for every beam
        self.force = None            # beams the certificate says to add to the next solve
        self.start_beams = None
        self.initial = None          # the start's polynomials when :meth:`linearised_start` won

    def linearised_start(self, w: np.ndarray, R: np.ndarray, value: float) -> float | None:
        """One SCA step linearised at the scaled beams (w, R), which need not meet the sensing
        rows (the step's own constraints do): the start of the SCA (:meth:`start`) when, made
        feasible, it beats ``value`` (the repaired start's objective). Returns its objective,
        or None (not used).

        Why: beams solved metres away (a neighbouring beam set, the last round's position)
        miss these sensing rows by a few per cent, and their repair mixes in the full-power
        sensing covariance, which takes power from every user (on paper_px4 a beam set rated
        29 bps/Hz as it is starts at 17 after it). The surrogate of eqs 19-21 is a lower bound
        of the rate, tight at its linearisation point whether or not that point is feasible,
        so the step from the beams as they are lands near their optimum instead.
        """
        try:
            Th = self.prog.step(self.prog.theta(w, R))
        except SolverFailed:
            return None
        fixed = self.prog.repair(Th)
        if fixed is None:
            return None
        v = self.prog.objective(fixed)
        if not v > value:
            return None
        self.initial = fixed
        return v

    def linearised_warm_start(self, warm, P: float, value: float) -> int:
        """:meth:`linearised_start` at the physical ``warm`` beams (power budget ``P`` [W]) when
        they miss a sensing row here (:func:`unrepaired_warm`); returns the conic solves made
        (0 or 1), which the caller counts in its ``iterations``."""
        raw = unrepaired_warm(self.ld, warm, P)
        if raw is None:
            return 0
        self.linearised_start(*raw, value)
        return 1

    def start(self, w: np.ndarray, R: np.ndarray) -> np.ndarray:
        self.start_beams = (w, R)
        return self.prog.theta(w, R) if self.initial is None else self.initial

    def step(self, Th: np.ndarray) -> np.ndarray:
        return self.prog.step(Th, full=self.full, force=self.force)

    def repair(self, Th: np.ndarray) -> np.ndarray | None:
        return self.prog.repair(Th)

    def objective(self, Th: np.ndarray) -> float:
        return self.prog.objective(Th)

    @property
    def sensing_dual(self) -> np.ndarray | None:
        """Multipliers (J,) of the scaled sensing rows of the last solve (None: no sensing)."""
        return self.prog.sensing_dual

    @property
    def last_reduced(self) -> bool:
        return self.prog.last_reduced

    @property
    def confirming(self) -> bool:
        """The last step was the confirming full solve."""
        return self.full

    def stationary(self, tol: float) -> bool:
        """After a reduced step that gained (almost) nothing: converged, or what to solve next."""
        bound, add = self.prog.certificate(tol)
        if bound <= tol:
            return True
        if self.force is None and add.any():
            self.force = add          # add the beams that could gain, still a reduced solve
        else:
            self.full = True          # no progress from adding beams: solve them all
        return False

    def progressed(self) -> None:
        """A step gained: back to the plain active set."""
        self.full, self.force = False, None

    def finish(self, Th: np.ndarray, value: float,
               steps: int) -> tuple[np.ndarray, np.ndarray, float]:
        """Beams (scaled) of the final iterate; raises SolverFailed if the factors fail."""
        if steps == 0 and self.initial is None:
            return (*self.start_beams, value)
        return _beams_of(self.prog, self.ld, Th, self.R_full, value)
