"""Per-slot functions of a trajectory and their position gradients (paper eqs 23-37).

Everything is vectorised over the N slots: ``q`` (N, 2) [m], beams ``w`` (N, K, M), sensing
covariances ``R`` (N, M, M). The values are recomputed from the channel model exactly (the
planners' acceptance tests use them); the gradients are the first-order terms of P8.l / P10.
"""

from __future__ import annotations

import numpy as np

from ...model import channel
from ...model.scenario import Scenario


def slot_rates_and_grad(sc: Scenario, q: np.ndarray, w: np.ndarray,
                        R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rates r_k[n] and their gradients with respect to q[n] for fixed beams.

    Uses the "A" form of eq. 23: r_k = log2(e_k) - log2(f_k) with

        e_k = sum_i |a_k^H w_i|^2 + a_k^H R_s a_k + (sigma^2 / beta) d^2(q, u_k)   (eq. 32)
        f_k = e_k - |a_k^H w_k|^2                                                  (eq. 33)

    (the SINR of eq. 7 with numerator and denominator multiplied by d^2 / beta). The gradient is
    log2(e) (grad e_k / e_k - grad f_k / f_k) (eq. 29), where the gradients of the eta / mu terms
    are eqs 30-31 and the gradient of (sigma^2 / beta) d^2 is (sigma^2 / beta) 2 (q - u_k).
    The paper's eq. 29 writes (sigma^2 / beta)(q - u_k), i.e. misses the factor 2 of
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
    H = sc.altitude_m
    K = sc.K
    P, dP = sc.channel.rank_one_form_and_grad(q, sc.users_m, w)   # (N,K,K), (N,K,K,2)
    Q, dQ = sc.channel.quadratic_form_and_grad(q, sc.users_m, R)  # (N,K), (N,K,2)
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
    return sc.channel.quadratic_form_and_grad(np.asarray(q, dtype=float), sc.targets_m, G)


#: The trajectory model (P8.l, re-optimised acceptance) uses the gradient of the value with
#: re-optimised beams, V_n(q) = max P3(q): the fixed-beam gradient plus the sensing multipliers'
#: term (:func:`sensing_multiplier_grad`). False: the fixed-beam gradient alone (envelope
#: theorem without constraints), as before issue 16.
MULTIPLIER_GRADIENT = True


def sensing_multiplier_grad(sc: Scenario, q, w, R, lam, gamma: float) -> np.ndarray:
    """sum_j lambda_j[n] d/dq (a_j^H G a_j - Gamma d_j^2) per slot (N, 2) [bps/Hz per m].

    With the sensing constraints c_j(q, G) = a^H(q, m_j) G a(q, m_j) - Gamma d^2(q, m_j) >= 0
    active, the value with re-optimised beams V(q) = max {f(q, w) : c_j >= 0, power} has, by the
    envelope theorem for constrained problems, dV/dq = df/dq + sum_j lambda_j dc_j/dq at the
    KKT multipliers lambda_j >= 0 [bps/Hz per W] of the beam problem (``BeamResult.sensing_dual``).
    dc_j/dq = i_j (eq. 36) - 2 Gamma (q - m_j). ``lam`` (N, J); zeros where inactive.
    """
    q = np.asarray(q, dtype=float)
    lam = np.asarray(lam, dtype=float)
    if gamma <= 0 or not np.any(lam):
        return np.zeros_like(q)
    _, dg = slot_gains_and_grad(sc, q, w, R)                       # (N, J, 2)
    off = channel.horizontal_offsets(q, sc.targets_m)              # (N, J, 2) q - m_j
    return np.einsum("nj,njx->nx", lam, dg - 2.0 * gamma * off)


def slot_objectives(sc: Scenario, q, w, R) -> np.ndarray:
    """sum_k alpha_k r_k[n] per slot (N,) [bps/Hz], recomputed with :mod:`channel`."""
    return sc.channel.rates(q, w, R) @ sc.alpha


def slot_sensing_ok(sc: Scenario, q, w, R, gamma: float) -> np.ndarray:
    """(N,) bool: every beampattern gain of the slot meets Gamma d^2 (eq. 14a), exactly."""
    if gamma <= 0:
        return np.ones(np.asarray(q).shape[0], bool)
    a = sc.channel.target_steering(q)
    gains = channel.beampattern_gains(a, w, R)
    thr = channel.sensing_thresholds(q, sc.targets_m, sc.altitude_m, gamma)
    return np.all(gains >= thr, axis=-1)


def slot_min_normalised_gain(sc: Scenario, q, R) -> np.ndarray:
    """min_j a^H R_s a / d^2 per slot (N,) (the P10 objective terms)."""
    a = sc.channel.target_steering(q)
    d2 = sc.channel.target_distances(q) ** 2
    return (channel.quadratic_forms(a, R) / d2).min(axis=-1)


def normalised_gains_and_grad(sc: Scenario, q, R) -> tuple[np.ndarray, np.ndarray]:
    """a^H R a / d^2 toward every point (N, J) and its gradient in q (N, J, 2)."""
    q = np.asarray(q, dtype=float)
    g, dg = sc.channel.quadratic_form_and_grad(q, sc.targets_m, R)
    off = channel.horizontal_offsets(q, sc.targets_m)
    d2 = sc.altitude_m**2 + np.einsum("...i,...i->...", off, off)
    val = g / d2
    return val, dg / d2[..., None] - (2.0 * g / d2**2)[..., None] * off

