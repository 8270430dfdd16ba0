"""Mobile UAV (P2): trajectory and beams over N slots (paper section V, Algorithm 1).

Designs (all return the same :class:`Solution` schema, ``mode="mobile"``, N = ``sc.slots``)
-----------------------------------------------------------------------------------------
``isac``           Algorithm 1: alternate (a) the beams of every slot (P6 = N independent P3
                   problems, solved across processes, each warm-started from the previous
                   round's beams of the same slot) and (b) the trust-region SCA on the
                   trajectory (P7 -> P8.l), until the average weighted sum rate stops rising.
``comm-only``      Algorithm 1 with Gamma = 0 (no sensing constraint).
``straight``       SF benchmark: constant speed from start to end, beams by P6.
``fly-hover-fly``  FHF benchmark: at V_max to the P1 hover point (``plan_hover(sc, "isac")``),
                   hover, at V_max to the end; beams by P6. When the hover point cannot be
                   reached and left in time, the UAV hovers at the furthest point of the
                   segment start -> hover point from which the end is still reachable.
``sensing-only``   P10: maximise the average over slots of min_j a^H R_s a / d^2 with R_s only:
                   alternate per-slot P9 (:func:`beamforming.min_sensing_power`) and a
                   trust-region step on the linearised per-slot minimum (epigraph variables);
                   trials are judged with P9 re-solved at them (or, ``acceptance=
                   "fixed-beams"``, with the current R_s).
                   ``Solution.gamma`` is the achieved min over slots and points of gain / d^2,
                   so the stored thresholds gamma d^2 hold.

Feasibility (FP2, section III-B)
--------------------------------
Before Algorithm 1 (Gamma > 0): both endpoints are checked (:func:`require_feasible_endpoints`),
the Gamma_max map is built once per plan call (``gamma_map=`` reuses one) on the search-grid
points some trajectory can visit (|p - start| + |p - end| <= (N - 1) V_max dt; the others cannot
matter), and a shortest-hop path from start to end through Q^h with steps <= V_max dt is
searched. Unreachable within N - 1 steps ->
:class:`InfeasibleProblem` with the hop count needed vs available and the shortest feasible
duration. When V_max dt is shorter than the grid step the grid cannot express a step, so the path
is searched with edges of k V_max dt (k the smallest integer reaching one grid step) and each
edge is split into k steps whose points are checked one by one (conservative hop count).

Initial trajectory (Algorithm 1, line 1)
----------------------------------------
As in the paper, fly-hover-fly toward the P1 hover point of the design. When a slot of it is
outside the feasible set (Gamma_max(q[n]) < Gamma, checked at every slot), the shortest feasible
grid path is used instead: start -> hover point -> end if that fits into N - 1 steps (hovering
there), else the shortest-hop path start -> end hovering at its node nearest the hover point.
Every slot position is then a grid point of Q^h (or start/end), steps are <= V_max dt, the
endpoints exact; the extra slots are spent hovering. ``init=`` overrides this (see
:func:`plan_mobile`).

Trajectory step (P8.l)
----------------------
The rates are linearised in the "A" form of eq. 23, r_k = log2 e_k - log2 f_k with
e_k = sum_i |a^H w_i|^2 + a^H R_s a + (sigma^2 / beta) d^2(q, u_k) and f_k = e_k - |a^H w_k|^2;
their gradients use :func:`channel.rank_one_form_and_grad` / :func:`channel.quadratic_form_and_grad`
(eqs 28, 29, 36; the gradient of d^2 is 2 (q - u_k), eq. 27 drops the 2). The sensing constraints
are linearised as in eq. 34 with the exact convex right side Gamma (H^2 + ||q - m_j||^2). The
convex problem (built once per shape with cvxpy Parameters, DPP) is written in the displacement
delta = q - q^l, with speed (13), endpoints (11, 12) and one trust-region radius per slot (37);
solved with Clarabel, status checked. The objective and the sensing constraints are separable
over slots, only the speed constraints couple them, so a rejected trial halves the radius of the
slots that lost (below the length of their last move) rather than all radii; a radius below
``TR_MIN_FRAC * V_max dt`` freezes its slot. Radii start at ``TR_INIT_FRAC * V_max dt``.

Acceptance (``acceptance=``)
----------------------------
``"fixed-beams"`` -- the paper's Algorithm 1 literally. The inner loop accepts a trial when the
true P7 objective with the *current* beams increases and their true sensing constraints hold at
every slot (recomputed with :mod:`channel`: the linearisation of a non-concave gain is not a lower
bound, so this check keeps the iterates feasible); it ends when every radius is frozen; then the
beams are re-optimised warm-started from the current ones. An accepted trajectory keeps the
previous beams feasible, so the outer objective cannot decrease (checked; a round that would
lower it is discarded).

``"reoptimised"`` (default) -- the same model, with the trial judged on the objective with the
beams *re-optimised* at it (P3 per moved slot, warm-started from that slot's beams). Why: with
fixed beams, P7 is sharply peaked at q^l because the optimised beams null the inter-user
interference, and moving the UAV by a centimetre shifts the steering phases off the nulls. On
paper.toml (M = 12) a 0.1 m move along the P7 gradient *loses* 0.07 bps/Hz at a slot where the
linear model predicts +0.04, and 1 m loses 5 bps/Hz; the fixed-beam inner loop then shrinks its
radius to ~1 cm and Algorithm 1 stops at the initial trajectory. The value with re-optimised
beams, V_n(q) = max_w P3(q), is smooth, and by the envelope theorem its gradient is the same
fixed-beam gradient of eqs 26-29 (measured: +0.190 vs +0.199 predicted over 10 m). Since
per-slot optima make the objective separable, every slot that improved keeps its move (a
speed-feasible subset of them, dropped greedily by smallest gain) unless the whole trial gains
more. Radii follow the usual trust-region ratio test per slot (rho = true / predicted gain): a
slot that lost, or gained less than ``TR_SHRINK_RATIO`` of the prediction, halves its radius; one
that gained more than ``TR_GROW_RATIO`` of it with the move on the boundary doubles it, at most
back to the initial radius (the paper only halves). The sensing rows linearise the full-power
sensing-only beampattern (P9 at q^l), a first-order model of staying inside Q^h (Gamma_max(q) >= min_j zeta_full,j / d_j^2); a slot whose
trial position has Gamma_max < Gamma counts as lost. The objective only increases (checked).
Stops when every radius is frozen, when an iteration without a losing slot gains less than
``outer_rtol``, or when ``STALL_WINDOW`` iterations together gain less than that.

Constants: TR_INIT_FRAC = 0.5 (psi^(0) = V_max dt / 2, 15 m on paper.toml), TR_MIN_FRAC = 1e-3
(varsigma-hat = 3 cm there), OUTER_RTOL = 1e-4 (varsigma-bar, relative), MAX_OUTER = 30,
STALL_WINDOW = 3, TR_SHRINK_RATIO = 0.25, TR_GROW_RATIO = 0.75, MAX_INNER = 60 (fixed-beam inner
loop). On paper.toml Algorithm 1 stops after 9 outer iterations (cf. ~12 in the paper's Fig. 5).

Beams per slot are solved across processes (:func:`beam_round`); identical problems (hovering
slots with identical warm starts) are solved once. Results do not depend on the worker count.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import time
from typing import Any

import cvxpy as cp
import numpy as np

from ...model import channel
from ...beams.sca import METHODS, Method, min_sensing_power, optimize_beams
from ...conic import solve_checked
from ...errors import InfeasibleProblem
from ..feasibility import (GammaMap, db, feasible_graph_path, gamma_max_at, gamma_max_map,
                          require_feasible_endpoints, shortest_feasible_duration)
from ...parallel import pmap
from ..placement import plan_hover
from ...model.scenario import Scenario
from ...solution import Solution

log = logging.getLogger(__name__)

DESIGNS = ("isac", "comm-only", "sensing-only", "straight", "fly-hover-fly")

#: Outer iterations of Algorithm 1 (beams + trajectory) at most ...
MAX_OUTER = 30
#: ... stopping when one raises the objective by less than this (relative).
OUTER_RTOL = 1e-4
#: Initial trust-region radius psi^(0), as a fraction of V_max dt (per slot, per outer round).
TR_INIT_FRAC = 0.5
#: The inner loop stops when every radius is below this fraction of V_max dt (varsigma-hat).
TR_MIN_FRAC = 1e-3
#: SCA tolerance of the per-slot beam problems inside Algorithm 1 (every round warm-starts from
#: the last, so the final beams are polished over the rounds anyway).
BEAM_RTOL = 1e-4
#: Re-optimised acceptance, per slot: a move that improved by less than TR_SHRINK_RATIO of
#: the model's prediction shrinks the radius like a losing move; one that gained more than
#: TR_GROW_RATIO of it on the boundary doubles the radius (at most back to the initial one).
TR_SHRINK_RATIO = 0.25
TR_GROW_RATIO = 0.75
#: Re-optimised acceptance: also stop when STALL_WINDOW iterations together gain < OUTER_RTOL.
STALL_WINDOW = 3
#: At most this many P8.l solves per trajectory step.
MAX_INNER = 60
#: The convex model uses a speed bound this much tighter, so solver tolerance never shows up
#: as a speed violation (accepted steps are checked against V_max dt exactly).
SPEED_MARGIN = 1e-7


# ---------------------------------------------------------------------------------------------
# Per-slot functions of the trajectory and their gradients (eqs 23-37), vectorised over slots
# ---------------------------------------------------------------------------------------------

def slot_rates_and_grad(sc: Scenario, q: np.ndarray, w: np.ndarray,
                        R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rates r_k[n] and their gradients with respect to q[n] for fixed beams.

    Uses the "A" form of eq. 23: r_k = log2(e_k) - log2(f_k) with

        e_k = sum_i |a_k^H w_i|^2 + a_k^H R_s a_k + (sigma^2 / beta) d^2(q, u_k)   (eq. 30)
        f_k = e_k - |a_k^H w_k|^2                                                  (eq. 31)

    (the SINR of eq. 7 with numerator and denominator multiplied by d^2 / beta). The gradient is
    log2(e) (grad e_k / e_k - grad f_k / f_k) (eq. 27), where the gradients of the eta / mu terms
    are eqs 28-29 and the gradient of (sigma^2 / beta) d^2 is (sigma^2 / beta) 2 (q - u_k).
    The paper's eq. 27 writes (sigma^2 / beta)(q - u_k), i.e. misses the factor 2 of
    d(||q - u||^2)/dq; this implements the correct gradient (tests check it against finite
    differences).

    Parameters
    ----------
    q : (N, 2) [m];  w : (N, K, M);  R : (N, M, M)

    Returns
    -------
    rates : (N, K) [bps/Hz];  grad : (N, K, 2) [bps/Hz per m]
    """
    q = np.asarray(q, dtype=float)
    M, sp, H = sc.M, sc.spacing_wavelengths, sc.altitude_m
    K = sc.K
    P, dP = channel.rank_one_form_and_grad(q, sc.users_m, w, M, sp, H)   # (N,K,K), (N,K,K,2)
    Q, dQ = channel.quadratic_form_and_grad(q, sc.users_m, R, M, sp, H)  # (N,K), (N,K,2)
    off = channel.horizontal_offsets(q, sc.users_m)                       # (N,K,2)
    c = sc.noise_w / sc.ref_gain
    d2 = H**2 + np.einsum("...i,...i->...", off, off)
    others = 1.0 - np.eye(K)
    f = np.einsum("...ki,ki->...k", P, others) + Q + c * d2
    df = np.einsum("...kix,ki->...kx", dP, others) + dQ + 2.0 * c * off
    idx = np.arange(K)
    e = f + P[..., idx, idx]
    de = df + dP[..., idx, idx, :]
    rates = channel.LOG2E * (np.log(e) - np.log(f))
    grad = channel.LOG2E * (de / e[..., None] - df / f[..., None])
    return rates, grad


def slot_objective_and_grad(sc: Scenario, q, w, R) -> tuple[np.ndarray, np.ndarray]:
    """sum_k alpha_k r_k[n] per slot (N,) and its gradient in q[n] (N, 2)."""
    r, g = slot_rates_and_grad(sc, q, w, R)
    return r @ sc.alpha, np.einsum("nkx,k->nx", g, sc.alpha)


def slot_gains_and_grad(sc: Scenario, q, w, R) -> tuple[np.ndarray, np.ndarray]:
    """Beampattern gains a^H G a toward every sensing point (N, J) and gradients (N, J, 2).

    h_j[n] and i_j[n] of eqs 35-36 (G = sum_k w_k w_k^H + R_s).
    """
    G = channel.total_covariance(np.asarray(w), np.asarray(R))
    return channel.quadratic_form_and_grad(np.asarray(q, dtype=float), sc.targets_m, G, sc.M,
                                           sc.spacing_wavelengths, sc.altitude_m)


def slot_objectives(sc: Scenario, q, w, R) -> np.ndarray:
    """sum_k alpha_k r_k[n] per slot (N,) [bps/Hz], recomputed with :mod:`channel`."""
    h = channel.channels(q, sc.users_m, sc.M, sc.spacing_wavelengths, sc.altitude_m,
                         sc.ref_gain)
    return channel.rates(h, w, R, sc.noise_w) @ sc.alpha


def slot_sensing_ok(sc: Scenario, q, w, R, gamma: float) -> np.ndarray:
    """(N,) bool: every beampattern gain of the slot meets Gamma d^2 (eq. 14a), exactly."""
    if gamma <= 0:
        return np.ones(np.asarray(q).shape[0], bool)
    a = channel.steering(q, sc.targets_m, sc.M, sc.spacing_wavelengths, sc.altitude_m)
    gains = channel.beampattern_gains(a, w, R)
    thr = channel.sensing_thresholds(q, sc.targets_m, sc.altitude_m, gamma)
    return np.all(gains >= thr, axis=-1)


def slot_min_normalised_gain(sc: Scenario, q, R) -> np.ndarray:
    """min_j a^H R_s a / d^2 per slot (N,) (the P10 objective terms)."""
    a = channel.steering(q, sc.targets_m, sc.M, sc.spacing_wavelengths, sc.altitude_m)
    d2 = channel.distances(q, sc.targets_m, sc.altitude_m) ** 2
    return (channel.quadratic_forms(a, R) / d2).min(axis=-1)


def normalised_gains_and_grad(sc: Scenario, q, R) -> tuple[np.ndarray, np.ndarray]:
    """a^H R a / d^2 toward every point (N, J) and its gradient in q (N, J, 2)."""
    q = np.asarray(q, dtype=float)
    g, dg = channel.quadratic_form_and_grad(q, sc.targets_m, R, sc.M, sc.spacing_wavelengths,
                                            sc.altitude_m)
    off = channel.horizontal_offsets(q, sc.targets_m)
    d2 = sc.altitude_m**2 + np.einsum("...i,...i->...", off, off)
    val = g / d2
    return val, dg / d2[..., None] - (2.0 * g / d2**2)[..., None] * off


# ---------------------------------------------------------------------------------------------
# The convex trajectory problems (built once per shape, DPP)
# ---------------------------------------------------------------------------------------------

def _flight_constraints(N: int, d: cp.Variable):
    base = cp.Parameter((N - 1, 2), name="steps")        # q^l[n+1] - q^l[n]
    vmax = cp.Parameter(nonneg=True, name="vmax")
    psi = cp.Parameter(N, nonneg=True, name="psi")
    cons = [d[0] == 0, d[N - 1] == 0,                    # eqs 11, 12 (q^l has them already)
            cp.norm(base + d[1:] - d[:-1], 2, axis=1) <= vmax,   # eq. 13
            cp.norm(d, 2, axis=1) <= psi]                # eq. 37, one radius per slot
    return cons, {"base": base, "vmax": vmax, "psi": psi}


def _per_point(x, N: int, J: int):
    """(N,) expression broadcast to (N, J)."""
    return cp.reshape(x, (N, 1), order="C") @ np.ones((1, J))


@functools.lru_cache(maxsize=None)
def _p8_problem(N: int, J: int, sensing: bool):
    """(P8.l) in delta = q - q^l: max sum_n g_n . delta_n s.t. (34), (37), (11)-(13).

    Sensing rows (one per slot and point, scaled by 1 / (Gamma d^2(q^l, m_j))):
        h + i . delta >= Gamma (d^2(q^l) + 2 (q^l - m) . delta + ||delta||^2)
    i.e.  b + cx dx + cy dy >= k s  with s >= ||delta||^2 (one cone per slot).
    """
    d = cp.Variable((N, 2), name="delta")
    g = cp.Parameter((N, 2), name="grad")
    cons, par = _flight_constraints(N, d)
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
def _p10_problem(N: int, J: int):
    """Trust-region step of P10: max sum_n tau_n s.t. tau_n <= f_nj + grad f_nj . delta_n."""
    d = cp.Variable((N, 2), name="delta")
    tau = cp.Variable(N, name="tau")
    cons, par = _flight_constraints(N, d)
    f0 = cp.Parameter((N, J), name="f0")
    fx = cp.Parameter((N, J), name="fx")
    fy = cp.Parameter((N, J), name="fy")
    cons.append(_per_point(tau, N, J) <= f0 + cp.multiply(fx, _per_point(d[:, 0], N, J))
                + cp.multiply(fy, _per_point(d[:, 1], N, J)))
    par.update(f0=f0, fx=fx, fy=fy)
    prob = cp.Problem(cp.Maximize(cp.sum(tau)), cons)
    return prob, d, par


# ---------------------------------------------------------------------------------------------
# Trust-region loop shared by P7 and P10
# ---------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True, eq=False)
class TrajectoryStep:
    """Result of the fixed-beam trust-region SCA on the trajectory (inner loop of Algorithm 1).

    values : true objective (mean over slots) at the start and after every accepted step;
        strictly increasing by construction.
    radii : (N,) final trust-region radii [m]
    """

    q: np.ndarray
    values: tuple
    accepted: int
    rejected: int
    solves: int
    radii: np.ndarray
    seconds: float


def _set_flight(par: dict, q: np.ndarray, psi: np.ndarray, V: float) -> None:
    steps = np.diff(q, axis=0)
    par["base"].value = steps
    par["vmax"].value = max(V * (1.0 - SPEED_MARGIN), float(np.linalg.norm(steps, axis=1).max()))
    par["psi"].value = np.asarray(psi, dtype=float)


def _finish_trial(sc: Scenario, q: np.ndarray, dvar: cp.Variable) -> np.ndarray:
    delta = np.asarray(dvar.value, dtype=float)
    q_try = q + delta
    q_try[0], q_try[-1] = sc.start_m, sc.end_m
    return q_try


def p8_trial(sc: Scenario, q: np.ndarray, grad: np.ndarray, psi: np.ndarray, gamma: float,
             sensing_beams: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
    """One (P8.l) solve at q^l = ``q``: the trial trajectory (N, 2).

    ``grad`` (N, 2) is the gradient of the per-slot objective (the linear objective of eq. 26),
    ``psi`` (N,) the trust-region radii, ``sensing_beams`` = (w, R) whose beampattern is
    linearised in the sensing rows (eq. 34) when ``gamma`` > 0.
    """
    q = np.asarray(q, dtype=float)
    N = q.shape[0]
    sensing = gamma > 0 and sensing_beams is not None
    prob, dvar, par = _p8_problem(N, sc.J, sensing)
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
    _set_flight(par, q, psi, sc.max_step_m)
    solve_checked(prob, "P8.l (trust-region trajectory step)")
    return _finish_trial(sc, q, dvar)


def p10_trial(sc: Scenario, q: np.ndarray, R: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """One trust-region step of P10 for fixed sensing covariances: the trial trajectory."""
    q = np.asarray(q, dtype=float)
    N = q.shape[0]
    prob, dvar, par = _p10_problem(N, sc.J)
    f, gf = normalised_gains_and_grad(sc, q, R)
    scale = max(float(f.min(axis=1).mean()), 1e-300)
    par["f0"].value = f / scale
    par["fx"].value = gf[..., 0] / scale
    par["fy"].value = gf[..., 1] / scale
    _set_flight(par, q, psi, sc.max_step_m)
    solve_checked(prob, "P10 trust-region trajectory step")
    return _finish_trial(sc, q, dvar)


def _speed_ok(sc: Scenario, q: np.ndarray) -> bool:
    return bool(np.linalg.norm(np.diff(q, axis=0), axis=1).max() <= sc.max_step_m * (1 + 1e-9))


def _shrink(psi: np.ndarray, bad: np.ndarray, length: np.ndarray, rmin: float) -> None:
    """Halve the radii of the ``bad`` slots (below their last trial step), freeze tiny ones."""
    psi[bad] = np.minimum(psi[bad], np.maximum(length[bad], rmin / 4)) / 2.0
    psi[psi < rmin] = 0.0


def _trust_region(sc: Scenario, q0: np.ndarray, solve_trial, evaluate, what: str,
                  radius0: float | None = None, radius_min: float | None = None,
                  max_inner: int = MAX_INNER) -> TrajectoryStep:
    """Trust-region SCA with fixed beams (the paper's inner loop).

    ``solve_trial(q, psi)`` returns a trial trajectory; ``evaluate(q)`` the true per-slot
    objective (N,) and per-slot feasibility (N,) bool for the fixed beams.
    """
    t0 = time.perf_counter()
    N = q0.shape[0]
    V = sc.max_step_m
    r0 = TR_INIT_FRAC * V if radius0 is None else float(radius0)
    rmin = TR_MIN_FRAC * V if radius_min is None else float(radius_min)
    q = q0.copy()
    vals, ok = evaluate(q)
    if not np.all(ok):
        raise AssertionError(f"{what}: the starting trajectory violates its constraints at "
                             f"slots {np.flatnonzero(~ok).tolist()}")
    psi = np.full(N, r0)
    psi[0] = psi[-1] = 0.0
    history = [float(vals.mean())]
    accepted = rejected = solves = 0
    for _ in range(max_inner if N > 2 else 0):
        if psi.max() <= 0.0:
            break
        q_try = solve_trial(q, psi)
        solves += 1
        speed_ok = _speed_ok(sc, q_try)
        vals_try, ok_try = evaluate(q_try)
        if speed_ok and np.all(ok_try) and vals_try.mean() > vals.mean():
            q, vals = q_try, vals_try
            history.append(float(vals.mean()))
            accepted += 1
            continue
        rejected += 1
        length = np.linalg.norm(q_try - q, axis=1)
        bad = (~ok_try) | (vals_try < vals)
        if not speed_ok or not np.any(bad[1:-1]):
            bad = np.ones(N, bool)
        bad[0] = bad[-1] = False
        _shrink(psi, bad, length, rmin)
    return TrajectoryStep(q=q, values=tuple(history), accepted=accepted, rejected=rejected,
                          solves=solves, radii=psi, seconds=time.perf_counter() - t0)


def trajectory_step(sc: Scenario, q: np.ndarray, w: np.ndarray, R: np.ndarray, gamma: float,
                    **kw) -> TrajectoryStep:
    """The paper's trust-region SCA on (P7) for fixed beams: (P8.l) solved repeatedly from ``q``.

    A trial is accepted when the true P7 objective with these beams increases and their true
    sensing constraints (threshold ``gamma``) hold at every slot. Keyword arguments go to the
    trust region (``radius0``, ``radius_min`` [m], ``max_inner``).
    """
    q = np.asarray(q, dtype=float)

    def solve_trial(ql, psi):
        _, g = slot_objective_and_grad(sc, ql, w, R)
        return p8_trial(sc, ql, g, psi, gamma, (w, R))

    def evaluate(qt):
        return slot_objectives(sc, qt, w, R), slot_sensing_ok(sc, qt, w, R, gamma)

    return _trust_region(sc, q, solve_trial, evaluate, "P8.l", **kw)


def sensing_trajectory_step(sc: Scenario, q: np.ndarray, R: np.ndarray, **kw) -> TrajectoryStep:
    """Trust-region SCA on P10 for fixed sensing covariances R (N, M, M)."""
    q = np.asarray(q, dtype=float)

    def evaluate(qt):
        return slot_min_normalised_gain(sc, qt, R), np.ones(qt.shape[0], bool)

    return _trust_region(sc, q, lambda ql, psi: p10_trial(sc, ql, R, psi), evaluate,
                         "P10 trajectory", **kw)


@dataclasses.dataclass
class OuterResult:
    q: np.ndarray
    state: tuple
    values: np.ndarray
    history: list
    log: list
    stopped: str


def _speed_feasible_subset(sc: Scenario, q: np.ndarray, q_try: np.ndarray, good: np.ndarray,
                           gain: np.ndarray) -> np.ndarray:
    """A subset of the ``good`` slots whose moves keep every step <= V_max dt.

    Slots outside the subset stay at ``q``. Greedy: while a step of the mixed trajectory is too
    long, drop the moved slot with the smaller gain at that step.
    """
    keep = good.copy()
    V = sc.max_step_m * (1 + 1e-9)
    while keep.any():
        mix = np.where(keep[:, None], q_try, q)
        too_long = np.flatnonzero(np.linalg.norm(np.diff(mix, axis=0), axis=1) > V)
        if too_long.size == 0:
            break
        n = int(too_long[0])
        cands = [i for i in (n, n + 1) if keep[i]]
        keep[min(cands, key=lambda i: gain[i])] = False
    return keep


def _reoptimising_loop(sc: Scenario, q: np.ndarray, state: tuple, values: np.ndarray,
                       solve_trial, reoptimise, *, max_outer: int, outer_rtol: float,
                       what: str) -> OuterResult:
    """Algorithm 1 with the acceptance test on re-optimised beams (``acceptance="reoptimised"``).

    Each outer iteration: one trial trajectory from the convex model at (q, state)
    (``solve_trial(q, state, psi)`` -> (q_try, predicted per-slot gain)), then the per-slot
    problem re-solved at every slot that
    moved, warm-started from that slot's current solution (``reoptimise(q_try, moved, state)``
    -> (state_try, values_try, feasible)). The objective is separable over slots once the beams
    are per-slot optima, so the improved slots keep their moves (a speed-feasible
    subset of them, see :func:`_speed_feasible_subset`) unless the whole trial gains more;
    slots that lost (or became infeasible), or gained less than TR_SHRINK_RATIO of the
    prediction, halve their radius, and freeze below TR_MIN; slots that gained more than
    TR_GROW_RATIO of it on the boundary double it (at most to the initial radius). Stops when every radius is frozen, when an iteration without a losing slot gains
    less than ``outer_rtol`` (relative), when the last STALL_WINDOW iterations together gain
    less than that, or after ``max_outer`` iterations.
    """
    N = q.shape[0]
    V = sc.max_step_m
    rmin = TR_MIN_FRAC * V
    psi = np.full(N, TR_INIT_FRAC * V)
    psi[0] = psi[-1] = 0.0
    if N <= 2:
        psi[:] = 0.0
    history = [float(values.mean())]
    log_: list[dict] = []
    stopped = "max_outer"
    for it in range(1, max_outer + 1):
        if psi.max() <= 0.0:
            stopped = "trust region below threshold"
            break
        t0 = time.perf_counter()
        q_try, pred = solve_trial(q, state, psi)
        t1 = time.perf_counter()
        length = np.linalg.norm(q_try - q, axis=1)
        moved = length > 1e-9
        state_try, v_try, feas = reoptimise(q_try, moved, state)
        t2 = time.perf_counter()
        v_try = np.where(moved & feas, v_try, np.where(moved, -np.inf, values))
        good = moved & (v_try > values)
        bad = moved & ~good
        entry = {"moved": int(moved.sum()), "improved": int(good.sum()), "worse": int(bad.sum()),
                 "infeasible": int((moved & ~feas).sum()), "radius_max_m": float(psi.max()),
                 "model_s": t1 - t0, "reoptimise_s": t2 - t1}
        before = float(values.mean())
        keep = _speed_feasible_subset(sc, q, q_try, good, v_try - values)
        gain_keep = float(np.sum((v_try - values)[keep]))
        whole_ok = (np.all(np.isfinite(v_try)) and v_try.sum() > values.sum()
                    and _speed_ok(sc, q_try))
        if whole_ok and v_try.sum() - values.sum() > gain_keep:
            pick = moved
            entry["accepted"] = "whole trial"
        elif keep.any():
            pick = keep
            entry["accepted"] = ("improved slots" if keep.sum() == good.sum()
                                 else f"{int(keep.sum())} of {int(good.sum())} improved slots")
        else:
            pick = np.zeros(N, bool)
            entry["accepted"] = "none"
        if pick.any():
            q = np.where(pick[:, None], q_try, q)
            q[0], q[-1] = sc.start_m, sc.end_m
            state = tuple(np.where(pick.reshape((N,) + (1,) * (a.ndim - 1)), b, a)
                          for a, b in zip(state, state_try))
            values = np.where(pick, v_try, values)
        # Radius update per slot (ratio of true to predicted gain): shrink where the model
        # failed (lost, or rho < TR_SHRINK_RATIO), regrow up to the initial radius where it was
        # good and the move reached the boundary.
        gain = v_try - values
        with np.errstate(divide="ignore", invalid="ignore"):
            rho = np.where(pred > 0, gain / np.where(pred > 0, pred, 1.0), 0.0)
        poor = good & (rho < TR_SHRINK_RATIO)
        grow = good & (rho > TR_GROW_RATIO) & (length >= 0.9 * psi)
        psi[grow] = np.minimum(2.0 * psi[grow], TR_INIT_FRAC * V)
        _shrink(psi, bad | poor, length, rmin)
        entry["shrunk"] = int((bad | poor).sum())
        entry["grown"] = int(grow.sum())
        after = float(values.mean())
        if after < before:      # cannot happen: only improving slots / improving trials are taken
            raise AssertionError(f"{what}: outer objective decreased {before} -> {after}")
        history.append(after)
        entry["objective"] = after
        log_.append(entry)
        tol = outer_rtol * max(abs(after), 1e-300)
        if (not bad.any() and after - before <= tol) or (
                it >= STALL_WINDOW and after - history[-1 - STALL_WINDOW] <= tol):
            stopped = "converged"
            break
    return OuterResult(q=q, state=state, values=values, history=history, log=log_,
                       stopped=stopped)


# ---------------------------------------------------------------------------------------------
# Benchmark and initial trajectories
# ---------------------------------------------------------------------------------------------

def _speed_infeasible(sc: Scenario, what: str) -> InfeasibleProblem:
    L = float(np.linalg.norm(sc.end_m - sc.start_m))
    n = max(sc.slots - 1, 1)
    t_min = L * sc.slots / (n * sc.max_speed_mps)
    return InfeasibleProblem(
        f"{what}: the end ({sc.end_m[0]:.1f}, {sc.end_m[1]:.1f}) m is {L:.1f} m from the start, "
        f"more than the {sc.slots - 1} steps of at most V_max dt = {sc.max_step_m:.2f} m allow "
        f"({math.ceil(L / sc.max_step_m - 1e-9)} steps needed); the shortest feasible duration "
        f"is about {t_min:.1f} s (uav.duration_s = {sc.duration_s:g} s): raise uav.duration_s "
        f"or uav.max_speed_mps")


def straight_trajectory(sc: Scenario) -> np.ndarray:
    """SF: N equally spaced positions from start to end (constant speed), (N, 2) [m]."""
    N = sc.slots
    if N == 1:
        if not np.allclose(sc.start_m, sc.end_m):
            raise _speed_infeasible(sc, "straight flight")
        return sc.start_m[None].copy()
    L = float(np.linalg.norm(sc.end_m - sc.start_m))
    if L / (N - 1) > sc.max_step_m * (1 + 1e-12):
        raise _speed_infeasible(sc, "straight flight")
    t = np.arange(N) / (N - 1)
    q = sc.start_m + t[:, None] * (sc.end_m - sc.start_m)
    q[0], q[-1] = sc.start_m, sc.end_m
    return q


def fly_hover_fly_trajectory(sc: Scenario, hover_point) -> tuple[np.ndarray, dict]:
    """FHF: at V_max toward ``hover_point``, hover, at V_max to the end; (N, 2) and info.

    When the hover point cannot be reached and left in N - 1 steps, the UAV hovers at the
    furthest point x of the segment start -> hover point with
    ceil(|x - start| / V) + ceil(|end - x| / V) <= N - 1 (V = V_max dt); ``info["hover_reached"]``
    says which case applies. The last outbound step and the first inbound step may be shorter
    than V so that the hover point and the endpoints are exact.
    """
    s, e = sc.start_m.astype(float), sc.end_m.astype(float)
    p = np.asarray(hover_point, dtype=float).reshape(2)
    N = sc.slots
    steps = N - 1
    V = sc.max_step_m
    if N == 1:
        if not np.allclose(s, e):
            raise _speed_infeasible(sc, "fly-hover-fly")
        return s[None].copy(), {"hover_point_m": p.tolist(), "hover_at_m": s.tolist(),
                                "hover_reached": bool(np.allclose(s, p)), "hover_slots": 1}
    L1 = float(np.linalg.norm(p - s))
    u = (p - s) / L1 if L1 > 0 else np.zeros(2)

    def hops(dist: float) -> int:
        return int(math.ceil(dist / V - 1e-9)) if dist > 0 else 0

    t = None
    if hops(L1) + hops(float(np.linalg.norm(e - p))) <= steps:
        t, m1 = L1, hops(L1)
    else:
        # largest t in ((m1 - 1) V, m1 V] n [0, L1] with |e - (s + t u)| <= (steps - m1) V
        b = float(u @ (s - e))
        c = float((s - e) @ (s - e))
        for m1 in range(min(hops(L1), steps), -1, -1):
            r = (steps - m1) * V
            disc = b * b - c + r * r
            if disc < 0:
                continue
            hi = min(-b + math.sqrt(disc), m1 * V, L1)
            lo = max(-b - math.sqrt(disc), (m1 - 1) * V if m1 > 0 else 0.0, 0.0)
            if hi >= lo and hi >= 0:
                t = hi if m1 > 0 else 0.0
                break
        if t is None:
            raise _speed_infeasible(sc, "fly-hover-fly")
        m1 = hops(t)
    x = s + t * u
    D = float(np.linalg.norm(e - x))
    m2 = hops(D)
    if m1 + m2 > steps:   # round-off at the boundary: the analytic t was a hair too far
        raise _speed_infeasible(sc, "fly-hover-fly")
    out = [s + min(n * V, t) * u for n in range(m1 + 1)]
    v = (x - e) / D if D > 0 else np.zeros(2)
    back = [e + min(m * V, D) * v for m in range(m2 - 1, -1, -1)]   # after x, ends at e
    hover = steps - m1 - m2                                          # extra slots at x
    q = np.array(out + [x] * hover + back) if back else np.array(out + [x] * hover)
    assert q.shape == (N, 2)
    q[0], q[-1] = s, e
    q[m1:m1 + hover + 1] = x
    return q, {"hover_point_m": p.tolist(), "hover_at_m": x.tolist(),
               "hover_reached": bool(t == L1), "hover_slots": int(hover + 1)}


def _unique_rows(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    keys = np.round(q, 9)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    order = np.sort(first)
    remap = {int(f): i for i, f in enumerate(order)}
    inv = np.array([remap[int(first[j])] for j in np.asarray(inverse).reshape(-1)])
    return q[order], inv


def slot_gamma_max(sc: Scenario, q: np.ndarray, method: Method = "fast") -> np.ndarray:
    """Gamma_max(q[n]) (linear) at every slot (repeated positions solved once)."""
    uq, inv = _unique_rows(np.asarray(q, dtype=float))
    g = np.array([min_sensing_power(sc, p, method).gamma_max for p in uq])
    return g[inv]


def _graph_route(sc: Scenario, pts: np.ndarray, a, b, method: Method) -> np.ndarray | None:
    """Shortest-hop route a -> b through feasible points with steps <= V_max dt; nodes or None.

    Edges are kept strictly below V_max dt (the graph search adds 1 mm). When V_max dt is
    shorter than the grid step, edges of k V_max dt are used and split into k steps whose
    intermediate points must pass the FP4 check themselves (None otherwise).
    """
    V = sc.max_step_m
    link = V * (1 - 1e-9) - 1.001e-3
    k = 1
    if link < sc.search_step_m * (1 + 1e-9):
        k = int(math.ceil(sc.search_step_m * (1 + 1e-6) / link))
    path = feasible_graph_path(pts, np.asarray(a, float), np.asarray(b, float), k * link)
    if path is None:
        return None
    nodes = path.points
    if k > 1 and len(nodes) > 1:
        fine = [nodes[0]]
        for p0, p1 in zip(nodes[:-1], nodes[1:]):
            fine += [p0 + (p1 - p0) * (i / k) for i in range(1, k + 1)]
        nodes = np.array(fine)
        if sc.gamma > 0:
            mid = np.ones(len(nodes), bool)
            mid[::k] = False
            if np.any(slot_gamma_max(sc, nodes[mid], method) < sc.gamma):
                return None
    return nodes


def _retime(sc: Scenario, nodes: np.ndarray, hover_index: int) -> np.ndarray:
    """Path nodes -> N slot positions: the spare slots hover at ``nodes[hover_index]``."""
    N = sc.slots
    extra = N - len(nodes)
    assert extra >= 0
    q = np.vstack([nodes[:hover_index + 1], np.repeat(nodes[hover_index:hover_index + 1], extra, 0),
                   nodes[hover_index + 1:]])
    q[0], q[-1] = sc.start_m, sc.end_m
    return q


def reachable_mask(sc: Scenario, points: np.ndarray) -> np.ndarray:
    """Points some trajectory can visit: |p - start| + |p - end| <= (N - 1) V_max dt."""
    pts = np.asarray(points, dtype=float)
    budget = max(sc.slots - 1, 0) * sc.max_step_m
    return (np.linalg.norm(pts - sc.start_m, axis=1) + np.linalg.norm(pts - sc.end_m, axis=1)
            <= budget * (1 + 1e-9) + 1e-6)


def plan_gamma_map(sc: Scenario, *, method: Method = "fast",
                   workers: int | None = None) -> tuple[GammaMap, bool]:
    """The Gamma_max map one plan needs: only grid points inside the reachable ellipse
    (:func:`reachable_mask`) are evaluated, the others are set to 0 (infeasible for any
    Gamma > 0), which does not change FP2 or the graph paths. Returns (map, pruned)."""
    pts = sc.search_grid()
    reach = reachable_mask(sc, pts)
    if reach.all():
        return gamma_max_map(sc, method=method, workers=workers), False
    g = np.zeros(len(pts))
    if reach.any():
        g[reach] = gamma_max_at(sc, pts[reach], method=method, workers=workers)
    xs, ys = np.unique(pts[:, 0]), np.unique(pts[:, 1])
    return GammaMap(xs=xs, ys=ys, gamma_max=g.reshape(ys.size, xs.size)), True


def _fp2(sc: Scenario, gm: GammaMap, method: Method,
         full_map=None) -> tuple[np.ndarray, np.ndarray]:
    """FP2 reachability; returns (feasible grid points, route nodes) or raises.

    ``full_map()`` gives the unpruned map for the shortest-duration estimate of the message
    when ``gm`` was pruned to the reachable ellipse.
    """
    pts = gm.points[gm.feasible(sc.gamma).ravel()]
    nodes = _graph_route(sc, pts, sc.start_m, sc.end_m, method)
    available = sc.slots - 1
    if nodes is None or len(nodes) - 1 > available:
        if full_map is not None:
            full = full_map()
            pts = full.points[full.feasible(sc.gamma).ravel()]
        t_min = shortest_feasible_duration(sc, pts)
        need = (f"the shortest feasible path needs {len(nodes) - 1} steps of at most "
                f"{sc.max_step_m:.2f} m, {available} are available"
                if nodes is not None else "no feasible path connects them at this speed")
        dur = (f"the shortest feasible duration is about {t_min:.1f} s (uav.duration_s = "
               f"{sc.duration_s:g} s): raise uav.duration_s or uav.max_speed_mps"
               if t_min is not None else
               "no duration suffices: start and end lie in different feasible regions "
               "(lower radio.gamma_db)")
        raise InfeasibleProblem(
            f"no feasible trajectory: start ({sc.start_m[0]:.1f}, {sc.start_m[1]:.1f}) m and end "
            f"({sc.end_m[0]:.1f}, {sc.end_m[1]:.1f}) m cannot be connected inside the feasible "
            f"set of Gamma = {db(sc.gamma):.2f} dB in {available} steps: {need}; {dur}",
            gamma_max=None, where_m=None)
    return pts, nodes


def initial_trajectory(sc: Scenario, hover_point, gamma: float, *, method: Method = "fast",
                       feasible_points: np.ndarray | None = None,
                       route: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """Algorithm 1's starting trajectory (see the module docstring): (N, 2) and info."""
    p = np.asarray(hover_point, dtype=float).reshape(2)
    try:
        q, info = fly_hover_fly_trajectory(sc, p)
    except InfeasibleProblem:
        if gamma <= 0 or route is None:
            raise
        q, info = None, {"hover_point_m": p.tolist()}
    if gamma <= 0:
        return q, {**info, "method": "fly-hover-fly"}
    if q is not None:
        gmax = slot_gamma_max(sc, q, method)
        if np.all(gmax >= gamma):
            return q, {**info, "method": "fly-hover-fly"}
        info["fhf_infeasible_slots"] = np.flatnonzero(gmax < gamma).tolist()
    if feasible_points is None or route is None:
        raise InfeasibleProblem("the fly-hover-fly trajectory leaves the feasible set and no "
                                "feasibility map was given for the graph-path fallback")
    scg = sc.replace(gamma=gamma) if gamma != sc.gamma else sc
    nodes = None
    if min_sensing_power(sc, p, method).gamma_max >= gamma:
        r1 = _graph_route(scg, feasible_points, sc.start_m, p, method)
        r2 = _graph_route(scg, feasible_points, p, sc.end_m, method)
        if r1 is not None and r2 is not None and len(r1) + len(r2) - 2 <= sc.slots - 1:
            nodes = np.vstack([r1, r2[1:]])
            hover_index = len(r1) - 1
            info["method"] = "graph-path via hover point"
    if nodes is None:
        nodes = route
        hover_index = int(np.argmin(np.linalg.norm(nodes - p, axis=1)))
        info["method"] = "graph-path, hovering at the node nearest the hover point"
    q = _retime(sc, nodes, hover_index)
    info["hover_at_m"] = q[hover_index].tolist()
    return q, info


# ---------------------------------------------------------------------------------------------
# Beams for all slots (P6)
# ---------------------------------------------------------------------------------------------

def _slot_beams(item, sc: Scenario, method: Method, design: str):
    q, warm = item
    try:
        r = optimize_beams(sc, q, method=method, design=design, warm=warm, rtol=BEAM_RTOL)
    except InfeasibleProblem:
        if warm is None:
            raise
        return None, None, 0, "infeasible"
    return r.w, r.R, r.iterations, r.status


@dataclasses.dataclass(frozen=True, eq=False)
class BeamRound:
    """P6 result: beams (N, K, M), (N, M, M); ``feasible`` (N,) False where Gamma_max(q[n]) <
    Gamma (those slots keep their warm-start beams); ``solved`` distinct problems solved."""

    w: np.ndarray
    R: np.ndarray
    iterations: np.ndarray
    feasible: np.ndarray
    statuses: dict
    solved: int
    seconds: float


def _key(q: np.ndarray, warm) -> bytes:
    k = np.round(np.asarray(q, dtype=float), 9).tobytes()
    if warm is not None:
        k += np.ascontiguousarray(warm[0]).tobytes() + np.ascontiguousarray(warm[1]).tobytes()
    return k


def beam_round(sc: Scenario, q: np.ndarray, design: str, *, method: Method = "fast",
               workers: int | None = None, warm: tuple[np.ndarray, np.ndarray] | None = None,
               only: np.ndarray | None = None, description: str = "P6 beams") -> BeamRound:
    """P6 at a trajectory: N per-slot P3 problems, across processes (order-preserving).

    ``warm`` = (w, R) per slot warm-starts every slot from its own previous beams; ``only``
    (N,) bool restricts the solves to some slots (the others keep ``warm``). Identical problems
    (same position and warm start, e.g. hovering slots) are solved once; the worker processes
    are kept between rounds (:mod:`parallel`), so each compiles its cvxpy problems once.
    Deterministic: the result does not depend on ``workers``.
    """
    t0 = time.perf_counter()
    q = np.asarray(q, dtype=float)
    N = q.shape[0]
    todo = np.ones(N, bool) if only is None else np.asarray(only, bool).copy()
    if warm is None and not todo.all():
        raise ValueError("only= needs warm= beams for the slots that are not solved")
    keys: dict[bytes, int] = {}
    items, which = [], np.full(N, -1)
    for n in np.flatnonzero(todo):
        wm = None if warm is None else (warm[0][n], warm[1][n])
        k = _key(q[n], wm)
        if k not in keys:
            keys[k] = len(items)
            items.append((q[n], wm))
        which[n] = keys[k]
    fn = functools.partial(_slot_beams, sc=sc, method=method, design=design)
    res = pmap(fn, items, workers=workers, description=description) if items else []
    if warm is not None:
        w, R = np.array(warm[0], dtype=complex), np.array(warm[1], dtype=complex)
    else:
        w = np.zeros((N, sc.K, sc.M), complex)
        R = np.zeros((N, sc.M, sc.M), complex)
    its = np.zeros(N, int)
    feasible = np.ones(N, bool)
    statuses: dict[str, int] = {}
    for n in range(N):
        if which[n] < 0:
            statuses["unchanged"] = statuses.get("unchanged", 0) + 1
            continue
        wn, Rn, itn, st = res[which[n]]
        statuses[st] = statuses.get(st, 0) + 1
        its[n] = itn
        if wn is None:
            feasible[n] = False
            continue
        w[n], R[n] = wn, Rn
    return BeamRound(w=w, R=R, iterations=its, feasible=feasible, statuses=statuses,
                     solved=len(items), seconds=time.perf_counter() - t0)


# ---------------------------------------------------------------------------------------------
# Planner
# ---------------------------------------------------------------------------------------------

def choose_hover_point(sc: Scenario, hover: Solution) -> np.ndarray:
    """The hover point of a P1 solution for the FHF / initial trajectory.

    P1 often has several equally good optima (mirror images in symmetric layouts; placement
    lists every optimum within its OPTIMA_RTOL in ``extra["optima_m"]``). Which one ranks first
    can hinge on solver round-off, so the choice here does not use the objective: the optimum
    whose FHF trajectory hovers longest (fewest flight steps), then the lexicographically
    smallest (x, y). Deterministic whatever the number of workers.
    """
    optima = [np.asarray(p, dtype=float) for p in hover.extra.get("optima_m") or []]
    if not optima:
        return hover.q[0].astype(float)
    V = sc.max_step_m

    def hops(p):
        return (math.ceil(np.linalg.norm(p - sc.start_m) / V - 1e-9)
                + math.ceil(np.linalg.norm(sc.end_m - p) / V - 1e-9))

    return min(optima, key=lambda p: (hops(p), round(float(p[0]), 6), round(float(p[1]), 6)))


def _hover_point(sc: Scenario, design: str, method: Method, workers, init) -> tuple[np.ndarray, dict]:
    """The P1 hover point for the initial / FHF trajectory (from ``init`` when it gives one)."""
    if isinstance(init, Solution) and init.mode == "hover":
        return choose_hover_point(sc, init), {"hover_from": "init"}
    if init is not None and not isinstance(init, (str, Solution)):
        arr = np.asarray(init, dtype=float)
        if arr.shape == (2,):
            return arr, {"hover_from": "init"}
    t0 = time.perf_counter()
    # Only the region a trajectory can reach matters (and costs ~40 % of the area on paper.toml).
    hov = plan_hover(sc, design, method=method, workers=workers,
                     within=functools.partial(reachable_mask, sc))
    return choose_hover_point(sc, hov), {"hover_from": f"plan_hover({design})",
                                         "hover_s": time.perf_counter() - t0,
                                         "hover_optima_m": hov.extra.get("optima_m")}


def _explicit_init(sc: Scenario, init) -> tuple[np.ndarray, tuple | None] | None:
    """A full initial trajectory from ``init`` (mobile Solution or (N, 2) array), validated."""
    if isinstance(init, Solution) and init.mode == "mobile":
        q, warm = init.q.astype(float), (init.w, init.Rs)
    elif init is not None and not isinstance(init, (str, Solution)):
        q = np.asarray(init, dtype=float)
        if q.shape == (2,):
            return None
        warm = None
    else:
        return None
    if q.shape != (sc.slots, 2):
        raise ValueError(f"init trajectory has shape {q.shape}, expected ({sc.slots}, 2)")
    if not (np.allclose(q[0], sc.start_m, atol=1e-6) and np.allclose(q[-1], sc.end_m, atol=1e-6)):
        raise ValueError("init trajectory must start at uav.start_m and end at uav.end_m")
    steps = np.linalg.norm(np.diff(q, axis=0), axis=1)
    if steps.size and steps.max() > sc.max_step_m * (1 + 1e-9):
        raise ValueError(f"init trajectory has a step of {steps.max():.3f} m > V_max dt = "
                         f"{sc.max_step_m:.3f} m")
    q = q.copy()
    q[0], q[-1] = sc.start_m, sc.end_m
    return q, warm


def _check_slots(sc: Scenario, q: np.ndarray, method: Method, what: str) -> None:
    if sc.gamma <= 0:
        return
    g = slot_gamma_max(sc, q, method)
    bad = np.flatnonzero(g < sc.gamma)
    if bad.size:
        n = int(bad[np.argmin(g[bad])])
        raise InfeasibleProblem(
            f"{what}: slot {n + 1} at ({q[n, 0]:.1f}, {q[n, 1]:.1f}) m violates the sensing "
            f"threshold Gamma = {db(sc.gamma):.2f} dB (its largest feasible Gamma is "
            f"{db(g[n]):.2f} dB; {bad.size} of {len(q)} slots are infeasible)",
            gamma_max=float(g[n]), where_m=(float(q[n, 0]), float(q[n, 1])))


ACCEPTANCE = ("reoptimised", "fixed-beams")


def plan_mobile(sc: Scenario, design: str = "isac", *, method: Method = "fast",
                workers: int | None = None, max_outer: int = MAX_OUTER,
                outer_rtol: float = OUTER_RTOL, init: Any = None,
                gamma_map: GammaMap | None = None,
                acceptance: str = "reoptimised") -> Solution:
    """Plan a mobile UAV's trajectory and beams (P2 and its benchmarks), ``mode="mobile"``.

    Parameters
    ----------
    design : "isac" | "comm-only" | "sensing-only" | "straight" | "fly-hover-fly"
    method : beamforming method, "fast" (default) or "sdr" (same iterates, slower)
    workers : processes for the per-slot beams, the Gamma_max map and P1 (None: all cores)
    max_outer, outer_rtol : outer loop of Algorithm 1 (and of P10)
    init : None (the paper's start, see the module docstring); a hover Solution or a point
        (2,) to use as the hover point; a mobile Solution (its trajectory and beams) or an
        (N, 2) trajectory to start from (must meet the endpoints and the speed limit).
    gamma_map : a precomputed :func:`gamma_max_map` of this scenario (else computed once here)
    acceptance : how a trajectory step is accepted (isac, comm-only, sensing-only):
        ``"fixed-beams"`` is the paper's Algorithm 1 literally: the inner trust-region loop
        accepts a step when P7 with the *current* beams increases and their sensing constraints
        hold, then the beams are re-optimised. ``"reoptimised"`` (default) accepts a trial
        trajectory on the objective with the beams re-optimised at it (warm-started from the
        current ones); see the module docstring for why.

    Raises
    ------
    InfeasibleProblem
        start or end violates Gamma (the message names the point and its Gamma_max), end not
        reachable inside the feasible set in N - 1 steps (the message gives the steps needed
        and the shortest feasible duration), or a benchmark trajectory crosses an infeasible
        slot.
    """
    if design not in DESIGNS:
        raise ValueError(f"design must be one of {DESIGNS}, not {design!r}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, not {method!r}")
    if acceptance not in ACCEPTANCE:
        raise ValueError(f"acceptance must be one of {ACCEPTANCE}, not {acceptance!r}")
    if design == "sensing-only":
        return _plan_sensing_only(sc, method=method, workers=workers, max_outer=max_outer,
                                  outer_rtol=outer_rtol, init=init, acceptance=acceptance)
    if design in ("straight", "fly-hover-fly"):
        return _plan_benchmark(sc, design, method=method, workers=workers, init=init)
    return _algorithm1(sc, design, method=method, workers=workers, max_outer=max_outer,
                       outer_rtol=outer_rtol, init=init, gamma_map=gamma_map,
                       acceptance=acceptance)


def _plan_benchmark(sc: Scenario, design: str, *, method: Method, workers, init) -> Solution:
    t0 = time.perf_counter()
    timing: dict[str, float] = {}
    require_feasible_endpoints(sc, method)
    extra: dict[str, Any] = {"method": method}
    if design == "straight":
        q = straight_trajectory(sc)
    else:
        p, hinfo = _hover_point(sc, "isac", method, workers, init)
        timing["hover_s"] = hinfo.pop("hover_s", 0.0)
        q, info = fly_hover_fly_trajectory(sc, p)
        extra.update(hinfo, **info)
    _check_slots(sc, q, method, design)
    b = beam_round(sc, q, "isac", method=method, workers=workers, description=f"{design} beams")
    timing["beams_s"] = b.seconds
    obj = float(slot_objectives(sc, q, b.w, b.R).mean())
    extra.update(timing=timing, beam_iterations=b.iterations.tolist(), beam_status=b.statuses)
    return Solution.build(sc, q, b.w, b.R, design=design, mode="mobile", gamma=sc.gamma,
                          iterations=1, history=[obj], solve_s=time.perf_counter() - t0,
                          feasible=True, extra=extra)


class _FullPowerSensing:
    """Cache of the full-power sensing-only covariance P_max R_unit / tr R_unit per position.

    Its beampattern, linearised in (34), is the first-order model of q in Q^h used by the
    re-optimised acceptance: Gamma_max(q') >= min_j zeta_full,j(q') / d_j^2(q').
    """

    def __init__(self, sc: Scenario, method: Method) -> None:
        self.sc, self.method, self.cache = sc, method, {}

    def __call__(self, q: np.ndarray) -> np.ndarray:
        out = []
        for p in np.asarray(q, dtype=float):
            k = _key(p, None)
            if k not in self.cache:
                s = min_sensing_power(self.sc, p, self.method)
                self.cache[k] = self.sc.max_power_w * s.R_unit / s.power_unit
            out.append(self.cache[k])
        return np.stack(out)


def _algorithm1(sc: Scenario, design: str, *, method: Method, workers, max_outer: int,
                outer_rtol: float, init, gamma_map: GammaMap | None,
                acceptance: str) -> Solution:
    t0 = time.perf_counter()
    gamma = sc.gamma if design == "isac" else 0.0
    scd = sc if design == "isac" else sc.replace(gamma=0.0)
    timing: dict[str, Any] = {"gamma_map_s": 0.0, "hover_s": 0.0, "fp2_s": 0.0}
    extra: dict[str, Any] = {"method": method, "acceptance": acceptance,
                             "outer_rtol": outer_rtol, "max_outer": max_outer,
                             "tr_init_m": TR_INIT_FRAC * sc.max_step_m,
                             "tr_min_m": TR_MIN_FRAC * sc.max_step_m}

    # -- feasibility (FP2)
    pts = route = None
    if gamma > 0:
        require_feasible_endpoints(sc, method)
        ts = time.perf_counter()
        pruned = False
        if gamma_map is not None:
            gm = gamma_map
        else:
            gm, pruned = plan_gamma_map(sc, method=method, workers=workers)
        timing["gamma_map_s"] = time.perf_counter() - ts
        extra["gamma_map_points"] = int(np.count_nonzero(gm.gamma_max)) if pruned else \
            int(gm.gamma_max.size)
        ts = time.perf_counter()
        pts, route = _fp2(sc, gm, method, full_map=(
            (lambda: gamma_max_map(sc, method=method, workers=workers)) if pruned else None))
        timing["fp2_s"] = time.perf_counter() - ts
        extra["fp2_hops_needed"] = len(route) - 1
    elif sc.slots > 1 and (np.linalg.norm(sc.end_m - sc.start_m)
                           > (sc.slots - 1) * sc.max_step_m * (1 + 1e-12)):
        raise _speed_infeasible(sc, "no feasible trajectory")
    extra["fp2_hops_available"] = sc.slots - 1

    # -- initial trajectory
    ts = time.perf_counter()
    explicit = _explicit_init(sc, init)
    warm = None
    if explicit is not None:
        q, warm = explicit
        _check_slots(scd, q, method, "init trajectory")
        extra["init"] = {"method": "given"}
    else:
        p, hinfo = _hover_point(scd, design, method, workers, init)
        timing["hover_s"] = hinfo.pop("hover_s", 0.0)
        q, info = initial_trajectory(scd, p, gamma, method=method, feasible_points=pts,
                                     route=route)
        extra["init"] = {**hinfo, **info}
    timing["init_s"] = time.perf_counter() - ts - timing["hover_s"]

    # -- round 0: beams at the initial trajectory
    if warm is not None and not np.all(slot_sensing_ok(sc, q, warm[0], warm[1], gamma)):
        warm = None
    b = beam_round(scd, q, design, method=method, workers=workers, warm=warm,
                   description="P6 beams, round 0")
    w, R = b.w, b.R
    timing["beams_s"] = [b.seconds]
    timing["trajectory_s"] = []
    values = slot_objectives(sc, q, w, R)
    history = [float(values.mean())]

    if acceptance == "fixed-beams":
        steps_log, beam_its, stopped = [], [b.iterations.tolist()], "max_outer"
        obj = history[0]
        for it in range(1, max_outer + 1):
            st = trajectory_step(scd, q, w, R, gamma)
            timing["trajectory_s"].append(st.seconds)
            steps_log.append({"p7": list(st.values), "accepted": st.accepted,
                              "rejected": st.rejected, "solves": st.solves,
                              "radius_max_m": float(st.radii.max())})
            if st.accepted == 0:
                stopped = "trajectory step made no progress"
                break
            b = beam_round(scd, st.q, design, method=method, workers=workers, warm=(w, R),
                           description=f"P6 beams, round {it}")
            # Slots where Gamma_max(q) evaluates a hair below Gamma keep their warm beams,
            # which the accepted step verified feasible there.
            timing["beams_s"].append(b.seconds)
            beam_its.append(b.iterations.tolist())
            new = float(slot_objectives(sc, st.q, b.w, b.R).mean())
            if not new >= obj:
                # Cannot happen in exact arithmetic (warm start from feasible beams); keep the
                # best solution.
                log.warning("outer iteration %d lowered the objective %.12g -> %.12g; kept "
                            "the previous solution", it, obj, new)
                stopped = "objective would decrease"
                break
            gain = new - obj
            q, w, R, obj = st.q, b.w, b.R, new
            history.append(obj)
            if gain <= outer_rtol * max(abs(obj), 1e-12):
                stopped = "converged"
                break
        extra.update(trajectory_steps=steps_log, beam_iterations=beam_its,
                     steps_accepted=sum(s["accepted"] for s in steps_log),
                     steps_rejected=sum(s["rejected"] for s in steps_log))
    else:
        full = _FullPowerSensing(sc, method) if gamma > 0 else None
        its_total = [int(b.iterations.sum())]
        solved = [b.solved]

        def solve_trial(ql, state, psi):
            ts_ = time.perf_counter()
            _, g = slot_objective_and_grad(sc, ql, *state)
            sb = None
            if full is not None:
                sb = (np.zeros((len(ql), sc.K, sc.M), complex), full(ql))
            qt = p8_trial(scd, ql, g, psi, gamma, sb)
            timing["trajectory_s"].append(time.perf_counter() - ts_)
            return qt, np.einsum("nx,nx->n", g, qt - ql)

        def reoptimise(qt, moved, state):
            br = beam_round(scd, qt, design, method=method, workers=workers, warm=state,
                            only=moved, description="P6 beams at the trial trajectory")
            timing["beams_s"].append(br.seconds)
            its_total.append(int(br.iterations.sum()))
            solved.append(br.solved)
            return (br.w, br.R), slot_objectives(sc, qt, br.w, br.R), br.feasible

        res = _reoptimising_loop(sc, q, (w, R), values, solve_trial, reoptimise,
                                 max_outer=max_outer, outer_rtol=outer_rtol, what="Algorithm 1")
        q, (w, R) = res.q, res.state
        history, stopped = res.history, res.stopped
        extra.update(outer_log=res.log, beam_iterations_per_round=its_total,
                     beam_problems_per_round=solved)
    extra.update(timing=timing, outer_history=history, stopped=stopped)
    return Solution.build(sc, q, w, R, design=design, mode="mobile", gamma=gamma,
                          iterations=len(history) - 1, history=history,
                          solve_s=time.perf_counter() - t0, feasible=True, extra=extra)


def _p9_round(sc: Scenario, q: np.ndarray, method: Method,
              only: np.ndarray | None = None, R_old: np.ndarray | None = None) -> np.ndarray:
    """Full-power P9 covariances at every slot (or the ``only`` ones), (N, M, M)."""
    q = np.asarray(q, dtype=float)
    R = np.zeros((len(q), sc.M, sc.M), complex) if R_old is None else R_old.copy()
    todo = np.ones(len(q), bool) if only is None else only
    cache: dict[bytes, np.ndarray] = {}
    for n in np.flatnonzero(todo):
        k = _key(q[n], None)
        if k not in cache:
            s = min_sensing_power(sc, q[n], method)
            cache[k] = sc.max_power_w * s.R_unit / s.power_unit
        R[n] = cache[k]
    return R


def _plan_sensing_only(sc: Scenario, *, method: Method, workers, max_outer: int,
                       outer_rtol: float, init, acceptance: str) -> Solution:
    t0 = time.perf_counter()
    timing: dict[str, Any] = {"hover_s": 0.0, "p9_s": [], "trajectory_s": []}
    if sc.slots > 1 and (np.linalg.norm(sc.end_m - sc.start_m)
                         > (sc.slots - 1) * sc.max_step_m * (1 + 1e-12)):
        raise _speed_infeasible(sc, "no feasible trajectory")
    explicit = _explicit_init(sc, init)
    if explicit is not None:
        q = explicit[0]
        init_info = {"method": "given"}
    else:
        p, hinfo = _hover_point(sc, "sensing-only", method, workers, init)
        timing["hover_s"] = hinfo.pop("hover_s", 0.0)
        q, info = fly_hover_fly_trajectory(sc, p)
        init_info = {**hinfo, **info, "method": "fly-hover-fly"}
    ts = time.perf_counter()
    R = _p9_round(sc, q, method)
    timing["p9_s"].append(time.perf_counter() - ts)
    values = slot_min_normalised_gain(sc, q, R)
    history = [float(values.mean())]
    extra: dict[str, Any] = {"method": method, "acceptance": acceptance}
    if acceptance == "fixed-beams":
        steps_log, stopped, obj = [], "max_outer", history[0]
        for it in range(1, max_outer + 1):
            st = sensing_trajectory_step(sc, q, R)
            timing["trajectory_s"].append(st.seconds)
            steps_log.append({"p10": list(st.values), "accepted": st.accepted,
                              "rejected": st.rejected, "solves": st.solves})
            if st.accepted == 0:
                stopped = "trajectory step made no progress"
                break
            ts = time.perf_counter()
            R_new = _p9_round(sc, st.q, method)
            timing["p9_s"].append(time.perf_counter() - ts)
            new = float(slot_min_normalised_gain(sc, st.q, R_new).mean())
            if not new >= obj:
                stopped = "objective would decrease"
                break
            gain = new - obj
            q, R, obj = st.q, R_new, new
            history.append(obj)
            if gain <= outer_rtol * abs(obj):
                stopped = "converged"
                break
        extra["trajectory_steps"] = steps_log
    else:
        def solve_trial(ql, state, psi):
            ts_ = time.perf_counter()
            qt = p10_trial(sc, ql, state[0], psi)
            timing["trajectory_s"].append(time.perf_counter() - ts_)
            f, gf = normalised_gains_and_grad(sc, ql, state[0])
            model = (f + np.einsum("njx,nx->nj", gf, qt - ql)).min(axis=1)
            return qt, model - f.min(axis=1)

        def reoptimise(qt, moved, state):
            ts_ = time.perf_counter()
            Rt = _p9_round(sc, qt, method, only=moved, R_old=state[0])
            timing["p9_s"].append(time.perf_counter() - ts_)
            return (Rt,), slot_min_normalised_gain(sc, qt, Rt), np.ones(len(qt), bool)

        res = _reoptimising_loop(sc, q, (R,), values, solve_trial, reoptimise,
                                 max_outer=max_outer, outer_rtol=outer_rtol, what="P10")
        q, (R,), history, stopped = res.q, res.state, res.history, res.stopped
        extra["outer_log"] = res.log
    w = np.zeros((sc.slots, sc.K, sc.M), complex)
    achieved = float(slot_min_normalised_gain(sc, q, R).min())
    extra.update(init=init_info, timing=timing, outer_history=history, stopped=stopped,
                 objective="mean over slots of min_j a^H R_s a / d^2 (P10)",
                 achieved_gamma_db=db(achieved))
    return Solution.build(sc, q, w, R, design="sensing-only", mode="mobile", gamma=achieved,
                          iterations=len(history) - 1, history=history,
                          solve_s=time.perf_counter() - t0, feasible=True, extra=extra)
