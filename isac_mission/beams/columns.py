"""The ``columns`` beamforming method (large arrays): the paper's SCA, each step solved by column
generation.

Every SCA step of the paper (SDR5.l, eqs 19-21) is a concave problem over K + 1 PSD matrices
(W_1..W_K, R_s) that sees each matrix X only through K + J + 1 numbers: g_k^H X g_k (users),
a_j^H X a_j (targets) and tr X (power). The PSD cone is the conic hull of rank-one matrices
x x^H, so each X is written as a nonnegative combination  X_i = sum_n lam_in x_n x_n^H  of
unit "atoms" x_n (one pool shared by all beams). For a fixed pool the step is a small concave
problem in lam ((K + 1) x pool size, K exponential cones, J + 1 linear constraints) whose size
does not depend on M. Column generation makes it exact: with the multipliers of that restricted
problem (nu_j for the gains, mu for the power) and the objective's gradient, the best atom to
add for beam i is the top eigenvector of the M x M Hermitian matrix

    Z_i = sum_k c_ik g_k g_k^H + sum_j nu_j a_j a_j^H - mu I,

and lambda_max(Z_i) <= 0 for every i proves the restricted optimum optimal for the full step
(Lagrange duality: the full step can beat it by at most max_i lambda_max(Z_i), power <= 1).
The restricted problem itself has only one weight per atom: each atom goes to the beam where
its linearised interference is smallest (exact, see :func:`_restricted_problem`), which made
each solve ~3x cheaper at M = 32 and stopped a slow creep of the SCA at sensing-heavy
locations (paper.toml q = (500, 700), M = 12: 5.13 bps/Hz after 200 steps before, 18.851 in
30 steps after, fast 18.850), where the solver had spread near-tied atoms over all beams.
The step stops adding atoms when that bound is below CG_RTOL (1e-6) of the objective or
below a tenth of what the step has gained so far: early steps are inexact (still ascent steps,
the driver checks), the last ones within a tenth of the SCA's stopping tolerance, so the method
stops at the stationary points of the paper's SCA (benchmarks: within 0.0012 % of fast).

Cost per step: restricted solves whose size does not depend on M, plus K + 1 eigenproblems of size M
(O(M^3) flops, milliseconds at M = 64), and M (K + J) work to evaluate new atoms: the
M x M cones of the other methods are gone.

The iterate is (lam, atoms): every rate, gain and the power are exact sums over atoms, so the
points are feasible by construction (an inner description of the cone). The beams are rebuilt
at the end by Prop. 1 (eqs 38-40; :func:`sdr.rank_one_reconstruction`), which keeps every
functional; they are re-evaluated with :mod:`channel` and repaired as for the other methods.

:class:`ColumnsMethod` is its face to the SCA driver (:mod:`isac_mission.beams.sca`); its
sensing problem (FP4 / P9 as an LP over atoms) is :func:`sensing.min_power_for_gains`.
"""

from __future__ import annotations

import dataclasses
import functools

import cvxpy as cp
import numpy as np

from ..conic import solve_checked
from ..errors import SolverFailed
from ..model import channel
from ..model.scenario import Scenario
from .location import THRESHOLD_MARGIN, LocationData, _repair, _sensing_mix, scaled_objective
from .sdr import rank_one_reconstruction

#: Atoms kept in the pool (shared by all beams; at least 5 per beam, see pool_size). Unused
#: atoms are recycled.
POOL = 48
#: Column generation stops when the duality bound on what more atoms could gain is below
#: this fraction of the objective: a tenth of the SCA's stopping tolerance (1e-5) ...
CG_RTOL = 1e-6
#: ... or when the bound is below this fraction of what the step has gained so far (an
#: inexact step is still an ascent step; the driver checks it) ...
CG_GAIN_FRACTION = 0.1
#: ... or after this many restricted solves in one SCA step.
CG_MAX_ROUNDS = 60
#: Atoms added per beam and round (the eigenvectors of Z_i with the largest eigenvalues).
ATOMS_PER_ROUND = 3
#: An atom whose weight is below this fraction of the power is unused (an interior-point
#: zero) and may be dropped from the pool.
USED = 1e-9


def pool_size(K: int) -> int:
    """Atoms in the pool for K users: POOL, and at least 5 per beam (K + 1 beams)."""
    return max(POOL, 5 * (K + 1))


@dataclasses.dataclass(frozen=True, eq=False)
class AtomPoint:
    """An iterate: X_i = sum_n lam[i, n] x_n x_n^H for unit atoms x_n (rows of ``atoms``).

    lam : (K + 1, n) >= 0 (row K is R_s);  atoms : (n, M) complex, unit norm
    U : (K, n) |g_k^H x_n|^2;  T : (J, n) |a_j^H x_n|^2  (scaled units)
    """

    lam: np.ndarray
    atoms: np.ndarray
    U: np.ndarray
    T: np.ndarray


def _functionals(ld, atoms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return (np.abs(ld.g.conj() @ atoms.T) ** 2, np.abs(ld.a.conj() @ atoms.T) ** 2)


def _atoms_of(X: np.ndarray, floor: float = 1e-14) -> tuple[np.ndarray, np.ndarray]:
    """Eigen-atoms of a PSD matrix: (weights (r,), unit atoms (r, M)) with X = sum w x x^H."""
    vals, vecs = np.linalg.eigh(0.5 * (X + X.conj().T))
    keep = vals > floor * max(float(vals.max()), 1e-300)
    return vals[keep], vecs[:, keep].T


@functools.lru_cache(maxsize=None)
def _restricted_problem(K: int, J: int, n: int, sensing: bool, alpha: tuple):
    """SDR5.l over X_i = sum_n lam_in x_n x_n^H for a pool of n atoms (DPP, size free of M).

    Only the weight of each atom in the total covariance, x_n = sum_i lam_in (eq. 9), enters
    the log terms, the power and the gains; the linearised interference (eq. 21) is linear in
    lam with cost Lc[i, n] for atom n in beam i. For fixed x it is therefore minimised by
    putting all of x_n into the beam with the smallest Lc[:, n], so the restricted step is,
    exactly, a problem in x (n variables instead of (K + 1) n) with cost min_i Lc[i, n]
    (``Cmin``); :meth:`AtomProgram.step` assigns the weights back.
    """
    x = cp.Variable(n, nonneg=True)
    # log(1 + U_k . x) = log(s_k) + log(1 / s_k + (U_k / s_k) . x): rows scaled by the current
    # received power s_k keep the exponential cones' arguments ~1 (Clarabel failed without).
    Us = cp.Parameter((K, n))             # |g_k^H x_n|^2 / s_k
    c = cp.Parameter(K, pos=True)         # 1 / s_k
    Cmin = cp.Parameter(n)                # cheapest linearised interference of atom n
    objective = (channel.LOG2E * cp.sum(cp.multiply(np.asarray(alpha), cp.log(c + Us @ x)))
                 - Cmin @ x)
    power = cp.sum(x) <= 1.0
    cons = [power]
    params = {"Us": Us, "c": c, "Cmin": Cmin, "power": power}
    if sensing:
        T = cp.Parameter((J, n))
        t = cp.Parameter(J, nonneg=True)
        gains = T @ x >= t
        cons.append(gains)
        params.update(T=T, t=t, gains=gains)
    return cp.Problem(cp.Maximize(objective), cons), x, params


class AtomProgram:
    """The columns method at one location: iterate, SCA step, repair, beams."""

    def __init__(self, ld: LocationData, R_full: np.ndarray | None = None) -> None:
        self.ld = ld
        self.K, self.M = ld.g.shape
        self.J = ld.a.shape[0]
        self.restricted_solves = 0
        self.cg_rtol = CG_RTOL
        self.full_atoms = None
        if R_full is not None:
            self.full_weights, self.full_atoms = _atoms_of(R_full)

    # -- the iterate -------------------------------------------------------------------------

    def _point(self, lam: np.ndarray, atoms: np.ndarray) -> AtomPoint:
        U, T = _functionals(self.ld, atoms)
        return AtomPoint(lam=lam, atoms=atoms, U=U, T=T)

    def theta(self, w: np.ndarray, R: np.ndarray) -> AtomPoint:
        """The point (w, R) as atoms: one per served beam, R's eigenvectors (scaled units)."""
        K = self.K
        p = np.sum(np.abs(w) ** 2, axis=1)
        served = np.flatnonzero(p > 0)
        rw, ra = _atoms_of(R)
        atoms = np.vstack([w[served] / np.sqrt(p[served])[:, None], ra])
        lam = np.zeros((K + 1, atoms.shape[0]))
        lam[served, np.arange(served.size)] = p[served]
        lam[K, served.size:] = rw
        return self._point(lam, atoms)

    def objective(self, s: AtomPoint) -> float:
        """sum_k alpha_k r_k [bps/Hz] (eqs 7, 8) from the atoms' functionals."""
        P = (s.U @ s.lam.T)                               # (K, K + 1): g_k^H X_i g_k
        signal = np.diag(P[:, :self.K])
        sinr = signal / (1.0 + P.sum(axis=1) - signal)
        return float(self.ld.alpha @ np.log2(1.0 + sinr))

    def repair(self, s: AtomPoint) -> AtomPoint | None:
        """Power <= 1 by scaling, gains >= t by mixing toward the full-power sensing
        covariance (as :func:`location._repair`). None if it cannot."""
        lam = s.lam
        p = float(lam.sum())
        if p > 1.0:
            lam = lam / p
        if not self.ld.sensing:
            return dataclasses.replace(s, lam=lam)
        gains = s.T @ lam.sum(axis=0)
        if not np.any(gains < self.ld.t):
            return dataclasses.replace(s, lam=lam)
        if self.full_atoms is None:
            return None
        full_gains = (np.abs(self.ld.a.conj() @ self.full_atoms.T) ** 2) @ self.full_weights
        mix = _sensing_mix(gains, full_gains, self.ld.t)
        if mix is None:
            return None
        nf = self.full_atoms.shape[0]
        lam2 = np.hstack([(1.0 - mix) * lam, np.zeros((self.K + 1, nf))])
        lam2[self.K, -nf:] = mix * self.full_weights
        out = self._point(lam2, np.vstack([s.atoms, self.full_atoms]))
        if np.any(out.T @ out.lam.sum(axis=0) < self.ld.t):
            return None
        return out

    # -- one SCA step ------------------------------------------------------------------------

    def step(self, s0: AtomPoint) -> AtomPoint:
        """SDR5.l at s0 (eqs 19-21), solved over the atom pool with column generation."""
        ld, K, J = self.ld, self.K, self.J
        P = s0.U @ s0.lam.T
        y = 1.0 + P.sum(axis=1) - np.diag(P[:, :K])        # interference + noise (eq. 20)
        b = ld.alpha * channel.LOG2E / y                    # B_k = b_k h_k h_k^H (eq. 21)
        # The pool: the current point's atoms (so the step cannot lose), padded by copies.
        pool = pool_size(K)
        used = s0.lam.sum(axis=0) > 0
        atoms = s0.atoms[used]
        if atoms.shape[0] > pool:
            keep = np.argsort(s0.lam.sum(axis=0)[used])[::-1][:pool]
            atoms = atoms[keep]
        prob, lam, par = _restricted_problem(K, J, pool, ld.sensing, tuple(ld.alpha.tolist()))
        where = f"columns beamforming at q=({ld.q[0]:.1f}, {ld.q[1]:.1f})"
        if ld.sensing:
            par["t"].value = ld.t * (1.0 + THRESHOLD_MARGIN)
        gram_u = np.einsum("km,kn->kmn", ld.g, ld.g.conj())     # g_k g_k^H
        gram_t = np.einsum("jm,jn->jmn", ld.a, ld.a.conj())     # a_j a_j^H
        s_k = 1.0 + P.sum(axis=1)                          # received power at s0
        scale = max(1.0, abs(self.objective(s0)))
        best = start_value = None
        for _ in range(CG_MAX_ROUNDS):
            n = atoms.shape[0]
            # Empty slots hold zero atoms: no functional, but their weight costs power.
            pad = np.vstack([atoms, np.zeros((pool - n, self.M), complex)])
            U, T = _functionals(ld, pad)
            Lc = np.tile(b @ U, (K + 1, 1))
            Lc[:K] -= b[:, None] * U                       # beam k does not interfere with k
            owner = np.argmin(Lc, axis=0)                  # the beam each atom goes to
            par["Us"].value, par["c"].value = U / s_k[:, None], 1.0 / s_k
            par["Cmin"].value = Lc[owner, np.arange(pool)]
            if ld.sensing:
                par["T"].value = T
            try:
                solve_checked(prob, where)
            except SolverFailed:
                if best is None:
                    raise
                break            # the last restricted optimum is a valid (feasible) step
            self.restricted_solves += 1
            L = np.zeros((K + 1, pool))
            L[owner, np.arange(pool)] = np.maximum(np.asarray(lam.value), 0.0)
            best = self._point(L, pad)
            # Pricing: the objective's gradient in each beam's user functionals, and the
            # multipliers of the power and gain constraints.
            u = ld.alpha * channel.LOG2E / (1.0 + U @ L.sum(axis=0))
            mu = float(par["power"].dual_value)
            Z = np.einsum("k,kmn->mn", u - b, gram_u) - mu * np.eye(self.M)
            if ld.sensing:
                Z = Z + np.einsum("j,jmn->mn", np.asarray(par["gains"].dual_value), gram_t)
            Zs = np.broadcast_to(Z, (K + 1, self.M, self.M)).copy()
            Zs[:K] += b[:, None, None] * gram_u                 # own signal is not interference
            vals, vecs = np.linalg.eigh(Zs)
            value = float(prob.value)
            if start_value is None:
                start_value = value          # the first pool holds s0: its value bounds below
            # Stop when more atoms could add little (CG_RTOL, CG_GAIN_FRACTION).
            tol = max(self.cg_rtol * scale, CG_GAIN_FRACTION * (value - start_value))
            if vals[:, -1].max() <= tol:
                break
            # The top ATOMS_PER_ROUND eigenvectors of every beam that could gain.
            top = vals[:, -ATOMS_PER_ROUND:] > tol
            new = np.swapaxes(vecs[:, :, -ATOMS_PER_ROUND:], 1, 2)[top][:pool // 2]
            # Keep the atoms in use (heaviest first) and add the new ones.
            weight = L.sum(axis=0)[:n]
            order = np.argsort(weight)[::-1]
            in_use = order[weight[order] > USED * weight.sum()][:pool - new.shape[0]]
            atoms = np.vstack([atoms[in_use], new])
        else:
            if best is None:
                raise SolverFailed(f"{where}: no restricted solve")
        # Drop atoms without weight (interior-point zeros) so that points stay small.
        wsum = best.lam.sum(axis=0)
        keep = wsum > USED * wsum.sum()
        return self._point(best.lam[:, keep], best.atoms[keep])

    # -- the beams ---------------------------------------------------------------------------

    def beams(self, s: AtomPoint) -> tuple[np.ndarray, np.ndarray]:
        """Rank-one beams by Prop. 1 (eqs 38-40) from X_i = sum_n lam_in x_n x_n^H."""
        X = np.einsum("in,nm,nl->iml", s.lam, s.atoms, s.atoms.conj())
        return rank_one_reconstruction(self.ld.g, X[:self.K], X[self.K])


#: The rebuilt beams may lose this much (relative) objective against the last iterate (Prop. 1
#: keeps every functional exactly; round-off and the final repair cost ~1e-12).
BEAMS_RTOL = 1e-6


class ColumnsMethod:
    """The columns method behind the SCA driver's interface (see :class:`sca.BeamMethod`).

    Every step solves for every beam (no active set: unserved beams cost no cone here), so
    ``stationary`` is never consulted. No fallback: the cone methods are what this method
    replaces at the sizes it is used for (at M = 48 one fast location did not finish in 15 min).
    """

    name = "columns"
    fallback = None
    last_reduced = False
    confirming = False

    def __init__(self, sc: Scenario, ld: LocationData, R_full: np.ndarray | None) -> None:
        self.ld, self.R_full = ld, R_full
        self.prog = AtomProgram(ld, R_full)
        self.start_beams = None

    def start(self, w: np.ndarray, R: np.ndarray) -> AtomPoint:
        self.start_beams = (w, R)
        return self.prog.theta(w, R)

    def step(self, s: AtomPoint) -> AtomPoint:
        return self.prog.step(s)

    def repair(self, s: AtomPoint) -> AtomPoint | None:
        return self.prog.repair(s)

    def objective(self, s: AtomPoint) -> float:
        return self.prog.objective(s)

    def stationary(self, tol: float) -> bool:
        return True                  # every step solves for every beam

    def progressed(self) -> None:
        pass

    def finish(self, s: AtomPoint, value: float,
               steps: int) -> tuple[np.ndarray, np.ndarray, float]:
        """Beams (scaled) of the final iterate by Prop. 1, re-evaluated with :mod:`channel` and
        repaired; raises SolverFailed if they lose more than BEAMS_RTOL of the objective."""
        if steps == 0:
            return (*self.start_beams, value)
        w, R = self.prog.beams(s)
        fixed = _repair(self.ld, w, R, self.R_full)
        if fixed is None:
            raise SolverFailed(f"the columns beams at q={self.ld.q} violate a constraint")
        val = scaled_objective(self.ld, *fixed)
        if val < value - BEAMS_RTOL * max(1.0, abs(value)):
            raise SolverFailed(f"the columns beams at q={self.ld.q} lose objective: "
                               f"{value:.9g} -> {val:.9g}")
        return (*fixed, val)
