"""Shared conic-solver plumbing: the real embedding of Hermitian matrices and checked solves.

Every cvxpy problem in this package is built once with Parameters (DPP) and re-solved; this
module holds the pieces they share. Nothing here knows about the paper's problems.

Real embedding
--------------
A Hermitian PSD matrix X (M x M) is represented by a real symmetric PSD matrix Z (2M x 2M) with
X = (Z11 + Z22) + j (Z21 - Z12). The map is onto the Hermitian PSD cone, tr X = tr Z, and for a
vector v = vr + j vi:  v^H X v = u1^T Z u1 + u2^T Z u2 with u1 = [vr; vi], u2 = [-vi; vr].
Measured on paper-size problems it solves faster than cvxpy's complex variables and reaches
``optimal`` where the complex form often stops at ``optimal_inaccurate``.
"""

from __future__ import annotations

import logging
import warnings

import cvxpy as cp
import numpy as np

from .errors import SolverFailed

log = logging.getLogger(__name__)

#: Solver attempts, in order. Clarabel with the faer backend and one thread is the fastest here
#: (processes, not threads, use the second core); the retries change the step length and the
#: factorisation, which is what cured the InsufficientProgress / NumericalError stops we saw.
#: SCS is never used: it returns wrong "optimal_inaccurate" answers on these problems.
SOLVER_ATTEMPTS: tuple[dict, ...] = (
    dict(solver=cp.CLARABEL, direct_solve_method="faer", max_threads=1,
         tol_gap_abs=1e-8, tol_gap_rel=1e-8, tol_feas=1e-8, max_iter=200),
    dict(solver=cp.CLARABEL, direct_solve_method="qdldl", max_step_fraction=0.9,
         tol_gap_abs=1e-7, tol_gap_rel=1e-7, tol_feas=1e-7, max_iter=400),
    dict(solver=cp.CLARABEL, direct_solve_method="qdldl", max_step_fraction=0.8,
         equilibrate_max_iter=50, static_regularization_constant=1e-7,
         tol_gap_abs=1e-6, tol_gap_rel=1e-6, tol_feas=1e-6, max_iter=600),
)

#: The same attempts starting from the second: for problems the first one (faer, 1e-8) all but
#: never solves to ``optimal``. The sensing SDP of a beam set (:mod:`beams.segment`: the
#: sensing points seen from 5 nearby positions, rows 1e-3 apart) ended ``optimal_inaccurate``
#: there at 84 of paper_px4's 101 beam sets along its PX4 flight, and was solved again.
RETRY_FIRST_ATTEMPTS: tuple[dict, ...] = SOLVER_ATTEMPTS[1:] + SOLVER_ATTEMPTS[:1]

#: The same attempts with the first one's iterative refinement off (same tolerances): the SCA
#: steps of dynamics-aware plans (:func:`beams.location.solver_attempts`). Clarabel refines every
#: interior-point step's linear solve by default; on the fast method's SCA steps (M = 12, K = 8,
#: J = 18) that is ~22 % of a step's time (53 -> 41 ms per step, benchmarks/RESULTS.md, tenth
#: session) for objectives that agree to ~1e-6 relative. A step that then stops short of
#: ``optimal`` is solved again by the later attempts, as with SOLVER_ATTEMPTS.
UNREFINED_FIRST_ATTEMPTS: tuple[dict, ...] = (
    (dict(SOLVER_ATTEMPTS[0], iterative_refinement_enable=False),) + SOLVER_ATTEMPTS[1:])


def embed_functional(v: np.ndarray) -> np.ndarray:
    """Rows F with F . vec(Z) = v^H X v for the embedding above.

    Parameters
    ----------
    v : (P, M) complex

    Returns
    -------
    (P, 4 M^2) float; symmetric in the (2M, 2M) sense, so row- and column-major vec agree.
    """
    v = np.atleast_2d(v)
    u1 = np.concatenate([v.real, v.imag], axis=-1)
    u2 = np.concatenate([-v.imag, v.real], axis=-1)
    F = np.einsum("pi,pj->pij", u1, u1) + np.einsum("pi,pj->pij", u2, u2)
    return F.reshape(v.shape[0], -1)


def embed_hermitian(Q: np.ndarray) -> np.ndarray:
    """(2M, 2M) real C with sum(C * Z) = Re tr(Q X) for Hermitian Q."""
    return np.block([[Q.real, -Q.imag], [Q.imag, Q.real]])


def unembed(Z: np.ndarray) -> np.ndarray:
    """Hermitian X = (Z11 + Z22) + j (Z21 - Z12) from a real (2M, 2M) Z."""
    m = Z.shape[-1] // 2
    Z = 0.5 * (Z + Z.T)
    X = (Z[:m, :m] + Z[m:, m:]) + 1j * (Z[m:, :m] - Z[:m, m:])
    return 0.5 * (X + X.conj().T)


def complex_to_real_cols(w: np.ndarray) -> np.ndarray:
    """(K, M) complex beams -> (2M, K) real columns [Re w_k; Im w_k]."""
    return np.concatenate([w.real, w.imag], axis=-1).T.copy()


def real_cols_to_complex(x: np.ndarray) -> np.ndarray:
    """Inverse of :func:`complex_to_real_cols`."""
    m = x.shape[0] // 2
    return (x[:m] + 1j * x[m:]).T.copy()


def real_inner_rows(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows (r1, r2) with r1 . x = Re(v^H w), r2 . x = Im(v^H w) for x = [Re w; Im w].

    v : (P, M) complex -> two (P, 2M) float arrays.
    """
    r1 = np.concatenate([v.real, v.imag], axis=-1)
    r2 = np.concatenate([-v.imag, v.real], axis=-1)
    return r1, r2


def psd_part(X: np.ndarray) -> np.ndarray:
    """Nearest Hermitian PSD matrix (eigenvalues clipped at 0), of X (M, M) or a stack (..., M, M)."""
    X = 0.5 * (X + np.swapaxes(X.conj(), -1, -2))
    vals, vecs = np.linalg.eigh(X)
    return (vecs * np.clip(vals, 0.0, None)[..., None, :]) @ np.swapaxes(vecs.conj(), -1, -2)


def solve_checked(problem: cp.Problem, what: str,
                  attempts: tuple[dict, ...] = SOLVER_ATTEMPTS) -> str:
    """Solve a DPP problem, retrying with other solver settings (``attempts``, in order);
    return the status.

    Raises
    ------
    SolverFailed
        when no attempt ends ``optimal`` or ``optimal_inaccurate``. Callers verify the returned
        point themselves (constraints recomputed), so an inaccurate answer is never trusted blindly.
    """
    last = "not solved"
    for i, opts in enumerate(attempts):
        try:
            with warnings.catch_warnings():
                # cvxpy warns on inaccurate solutions; the status is checked right below.
                warnings.simplefilter("ignore", UserWarning)
                # warm_start=False: otherwise cvxpy reuses the cached Clarabel solver through
                # update(), whose scaling comes from the first problem solved in the process,
                # so results depended on solve history (~1e-8) and on which worker process
                # solved what. A fresh solver per solve costs nothing measurable here.
                problem.solve(warm_start=False, **opts)
        except cp.error.SolverError as exc:
            last = f"SolverError: {exc}".splitlines()[0]
            log.debug("%s: attempt %d failed: %s", what, i, last)
            continue
        if problem.status == cp.OPTIMAL:
            return problem.status
        last = problem.status
        log.debug("%s: attempt %d ended %s", what, i, last)
        if problem.status == cp.OPTIMAL_INACCURATE and i == len(attempts) - 1:
            return problem.status
    raise SolverFailed(f"{what}: the conic solver failed after {len(attempts)} attempts "
                       f"(last: {last})")
