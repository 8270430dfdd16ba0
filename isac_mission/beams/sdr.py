"""The sdr beamforming method (the paper's, section IV): SCA on the lifted problem (P4) with the
interference term linearised (eqs 19-21), the rank constraint relaxed (SDR5.l) and the rank-one
solution rebuilt after every solve by Prop. 1 (eqs 40-42).

:class:`SdrMethod` is its face to the SCA driver (:mod:`isac_mission.beams.sca`).
"""

from __future__ import annotations

import functools

import cvxpy as cp
import numpy as np

from ..conic import embed_functional, psd_part, solve_checked, unembed
from ..errors import SolverFailed
from ..model import channel
from .location import THRESHOLD_MARGIN, LocationData, _repair, scaled_objective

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
        params.update(F=F, t=t, sensing_rows=cons[-1])
    prob = cp.Problem(cp.Maximize(objective), cons)
    return prob, Zs, params


def rank_one_reconstruction(g: np.ndarray, Ws: np.ndarray, R: np.ndarray,
                            rel_floor: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """Prop. 1 (eqs 40-42): w_k = W_k g_k / sqrt(g_k^H W_k g_k), R = sum W_k + R - sum w_k w_k^H.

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


def _sdr_step(ld: LocationData, w: np.ndarray, R: np.ndarray,
              duals: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One SCA iteration (SDR5.l at the local point (w, R)) followed by Prop. 1; the sensing
    rows' multipliers go to ``duals["sensing"]`` when given."""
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
    if duals is not None and ld.sensing and par["sensing_rows"].dual_value is not None:
        duals["sensing"] = np.maximum(np.asarray(par["sensing_rows"].dual_value, float), 0.0)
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


class SdrMethod:
    """The sdr method behind the SCA driver's interface (see :class:`sca.BeamMethod`)."""

    name = "sdr"
    fallback = None
    last_reduced = False
    confirming = False

    def __init__(self, ld: LocationData, R_full: np.ndarray | None) -> None:
        self.ld, self.R_full = ld, R_full
        self._duals: dict = {}

    @property
    def sensing_dual(self) -> np.ndarray | None:
        """Multipliers (J,) of the scaled sensing rows of the last solve (None: no sensing)."""
        return self._duals.get("sensing")

    def start(self, w: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return w, R

    def step(self, state: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        return _sdr_step(self.ld, *state, duals=self._duals)

    def repair(self, state):
        return _repair(self.ld, *state, self.R_full)

    def objective(self, state) -> float:
        return scaled_objective(self.ld, *state)

    def stationary(self, tol: float) -> bool:
        return True                  # every step solves for every beam

    def progressed(self) -> None:
        pass

    def finish(self, state, value: float, steps: int) -> tuple[np.ndarray, np.ndarray, float]:
        return (*state, value)
