"""Baseline: the straightforward cvxpy implementation of the paper's SCA + SDR (section IV).

This is the implementation one writes first from the paper, kept only as a timing reference
for ``benchmarks/bench_beamforming.py`` (it is not used by the package):

* at every SCA iteration l the problem (SDR5.l) is *rebuilt* from scratch with cvxpy complex
  Hermitian variables ``cp.Variable((M, M), hermitian=True)`` and ``>> 0`` constraints for
  W_1..W_K and R_s, the objective of eqs (19)-(21) written literally with traces, and solved
  with Clarabel's default settings;
* the rank-one solution is rebuilt with Prop. 1 (eqs 40-42);
* it starts from the same point as ``optimize_beams`` (``beams.location._initial_point`` on the
  cheapest sensing covariance of ``min_sensing_power``, made exactly feasible by
  ``beams.location._repair``) and stops by the same rule: relative gain of the true objective
  <= ``rtol`` (1e-5) or a step that does not improve.

Scaling: none of the package's scaling (unit power, thresholds / P_max) is applied. Only the
noise is normalised: the channels are h_k / sigma, so sigma^2 becomes 1 and powers stay in
watts. With fully unscaled data (entries of h h^H ~ 1e-11 against sigma^2 = 1e-14) Clarabel
raises ``SolverError`` or stops inaccurate; ``scaling="none"`` keeps that variant so it can be
shown (see ``python benchmarks/baseline_sca.py --unscaled``).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import cvxpy as cp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from isac_mission.model import channel  # noqa: E402
from isac_mission.beams import (SensingResult, location_data, min_sensing_power,  # noqa: E402
                                rank_one_reconstruction)
from isac_mission.beams.location import _initial_point, _repair  # noqa: E402
from isac_mission.conic import SOLVER_ATTEMPTS  # noqa: E402
from isac_mission.errors import InfeasibleProblem, SolverFailed  # noqa: E402
from isac_mission.model.scenario import Scenario  # noqa: E402


@dataclass
class BaselineResult:
    q: np.ndarray
    w: np.ndarray          # (K, M) [sqrt(W)]
    R: np.ndarray          # (M, M) [W]
    objective: float
    history: tuple
    iterations: int
    status: str
    solve_s: float         # wall time of the whole call (start point included)
    build_s: float         # time spent building cvxpy problems
    solver_s: float        # time inside problem.solve() (cvxpy compile + Clarabel)
    inaccurate: int = 0    # solves that ended "optimal_inaccurate"
    solver_errors: int = 0  # solves that raised SolverError (retried if retry=True)


def _sdr5(h: np.ndarray, a: np.ndarray, thr: np.ndarray, P: float, noise: float,
          alpha: np.ndarray, w_l: np.ndarray, R_l: np.ndarray):
    """(SDR5.l) at the local point (w_l, R_l), built literally from eqs (19)-(21)."""
    K, M = h.shape
    Hs = [np.outer(h[k], h[k].conj()) for k in range(K)]          # h_k h_k^H
    W = [cp.Variable((M, M), hermitian=True) for _ in range(K)]
    R = cp.Variable((M, M), hermitian=True)
    W_l = [np.outer(w_l[k], w_l[k].conj()) for k in range(K)]
    obj = 0
    for k in range(K):
        total = sum(cp.real(cp.trace(Hs[k] @ W[i])) for i in range(K)) \
            + cp.real(cp.trace(Hs[k] @ R)) + noise
        interf_l = sum(np.real(np.trace(Hs[k] @ W_l[i])) for i in range(K) if i != k) \
            + np.real(np.trace(Hs[k] @ R_l)) + noise
        a_k = math.log2(interf_l)                                       # eq. (20)
        B_k = math.log2(math.e) * Hs[k] / interf_l                      # eq. (21)
        lin = sum(cp.real(cp.trace(B_k @ (W[i] - W_l[i]))) for i in range(K) if i != k) \
            + cp.real(cp.trace(B_k @ (R - R_l)))
        obj = obj + alpha[k] * (cp.log(total) / math.log(2.0) - (a_k + lin))  # eq. (19)
    G = sum(W) + R
    cons = [Wk >> 0 for Wk in W] + [R >> 0]
    cons.append(sum(cp.real(cp.trace(Wk)) for Wk in W) + cp.real(cp.trace(R)) <= P)
    for j in range(a.shape[0]):
        A_j = np.outer(a[j], a[j].conj())
        cons.append(cp.real(cp.trace(A_j @ G)) >= thr[j])
    return cp.Problem(cp.Maximize(obj), cons), W, R


def _lifted_value(h, Ws, R, noise, alpha) -> float:
    P = np.einsum("km,imn,kn->ki", h.conj(), Ws, h).real
    sig = np.diag(P)
    interf = P.sum(axis=1) - sig + channel.quadratic_forms(h, R) + noise
    return float(alpha @ np.log2(1.0 + sig / interf))


def baseline_sca(sc: Scenario, q, *, rtol: float = 1e-5, max_iter: int = 200,
                 scaling: str = "noise", sensing: SensingResult | None = None,
                 solver_opts: dict | None = None, retry: bool = False) -> BaselineResult:
    """The paper's SCA + SDR at ``q``, rebuilt every iteration (see module docstring).

    scaling : "noise" (h / sigma, noise 1; the default) or "none" (physical units).
    sensing : a ``min_sensing_power(sc, q, "sdr")`` result, computed here if not given
        (its time is then part of ``solve_s``).
    retry : after a ``SolverError`` with the default settings, retry the same problem with the
        package's ``conic.SOLVER_ATTEMPTS`` (as a careful implementation would); the failed
        attempts' time is included. Without it a failure ends the iteration.
    """
    t0 = time.perf_counter()
    q = np.asarray(q, dtype=float).reshape(2)
    P = sc.max_power_w
    gamma = sc.gamma
    if sensing is None:
        sensing = min_sensing_power(sc, q, "sdr")
    if gamma > sensing.gamma_max:
        raise InfeasibleProblem(f"Gamma infeasible at q={q}", gamma_max=sensing.gamma_max,
                                where_m=(float(q[0]), float(q[1])))
    # Same start as optimize_beams (built in its scaled units, then converted back).
    ld = location_data(sc, q, gamma)
    R_min = gamma * sensing.R_unit / P if gamma > 0 else None
    R_full = sensing.R_unit / sensing.power_unit if gamma > 0 else None
    fixed = _repair(ld, *_initial_point(ld, R_min), R_full)
    if fixed is None:
        raise SolverFailed(f"no feasible start at q={q}")
    w, R = fixed[0] * math.sqrt(P), fixed[1] * P

    h = channel.channels(q, sc.users_m, sc.M, sc.spacing_wavelengths, sc.altitude_m,
                         sc.ref_gain)
    noise = sc.noise_w
    if scaling == "noise":
        h, noise = h / math.sqrt(sc.noise_w), 1.0
    elif scaling != "none":
        raise ValueError(scaling)
    a = channel.steering(q, sc.targets_m, sc.M, sc.spacing_wavelengths, sc.altitude_m)
    thr = channel.sensing_thresholds(q, sc.targets_m, sc.altitude_m, gamma)
    alpha = sc.alpha.astype(float)
    opts = dict(solver=cp.CLARABEL) if solver_opts is None else solver_opts

    def true_obj(w_, R_):
        return float(alpha @ channel.rates(h, w_, R_, noise))

    best = true_obj(w, R)
    history = [best]
    status, it = "max_iterations", 0
    build_s = solver_s = 0.0
    n_inaccurate = n_errors = 0
    for it in range(1, max_iter + 1):
        tb = time.perf_counter()
        prob, Wv, Rv = _sdr5(h, a, thr, P, noise, alpha, w, R)
        ts = time.perf_counter()
        build_s += ts - tb
        err = None
        for k, o in enumerate([opts, *(SOLVER_ATTEMPTS if retry else ())]):
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", UserWarning)
                    prob.solve(**o)
                err = None
                break
            except cp.error.SolverError as exc:
                err = exc
                n_errors += 1
        solver_s += time.perf_counter() - ts
        if err is not None:
            if it == 1:
                raise err
            status = "solver_error"                # keep the last accepted point
            break
        n_inaccurate += prob.status == cp.OPTIMAL_INACCURATE
        if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            if it == 1:
                raise SolverFailed(f"baseline SDR5.l at q={q}: {prob.status}")
            status = "stalled"
            break
        Ws = np.stack([W.value for W in Wv])
        Rd = Rv.value
        w_new, R_new = rank_one_reconstruction(h, Ws, Rd)      # Prop. 1
        val = true_obj(w_new, R_new)
        if val < best:                             # never accept a worse step
            status = "converged" if best - val <= 10 * rtol * max(1.0, abs(best)) else "stalled"
            break
        gain = val - best
        w, R, best = w_new, R_new, val
        history.append(best)
        if gain <= rtol * max(1.0, abs(best)):
            status = "converged"
            break
    return BaselineResult(q=q, w=w, R=R, objective=best, history=tuple(history), iterations=it,
                          status=status, solve_s=time.perf_counter() - t0, build_s=build_s,
                          solver_s=solver_s, inaccurate=n_inaccurate, solver_errors=n_errors)


def main(argv=None) -> int:
    from isac_mission import load_scenario
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(ROOT / "missions" / "paper.toml"))
    ap.add_argument("--q", type=float, nargs=2, default=(480.0, 520.0))
    ap.add_argument("--unscaled", action="store_true", help="physical units (no normalisation)")
    ap.add_argument("--retry", action="store_true", help="retry solver errors (package settings)")
    args = ap.parse_args(argv)
    sc = load_scenario(args.scenario)
    try:
        r = baseline_sca(sc, args.q, scaling="none" if args.unscaled else "noise",
                         retry=args.retry)
    except cp.error.SolverError as exc:
        print(f"SolverError: {str(exc).splitlines()[0]}")
        return 1
    except SolverFailed as exc:
        print(f"SolverFailed: {exc}")
        return 1
    print(f"objective {r.objective:.6f} bps/Hz, {r.iterations} iterations ({r.status}, "
          f"{r.inaccurate} solves optimal_inaccurate, {r.solver_errors} SolverError), "
          f"{r.solve_s:.1f} s (build {r.build_s:.1f} s, solve {r.solver_s:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
