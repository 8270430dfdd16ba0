"""Beampatterns of a ULA as nonnegative trigonometric polynomials.

Every quantity of the model is a quadratic form v^H X v with a Vandermonde vector
v = c [1, e^{j w}, ..., e^{j (M-1) w}] (channels, eq. 3, and steering vectors, eq. 4, with
w = 2 pi (d / lambda) cos(theta)) or a trace (power, eq. 2). All of them depend on a Hermitian
PSD matrix X only through its *autocorrelation* rho_l = sum_{q - p = l} X_pq, l = 0..M-1:

    a(w)^H X a(w) = P_X(w) = rho_0 + 2 sum_l ( Re rho_l cos(l w) - Im rho_l sin(l w) ),
    tr X = rho_0.

P_X is nonnegative on the whole circle, and conversely (Fejer-Riesz) every trigonometric
polynomial of degree M - 1 that is nonnegative on the circle is |a(w)^H x|^2 for some vector x
(its spectral factor). So in problems (P3)-(P10) the PSD cone of each W_k and R_s can be replaced,
exactly, by the cone of nonnegative trigonometric polynomials, and the rank-one beams of Prop. 1
are the spectral factors. This module holds that algebra; :mod:`isac_mission.beams.fast` uses it.

Coefficients are real vectors ``theta = [rho_0, Re rho_1..rho_{M-1}, Im rho_1..rho_{M-1}]``
of length 2M - 1.
"""

from __future__ import annotations

import functools
import math

import numpy as np


def basis(omega: np.ndarray, antennas: int) -> np.ndarray:
    """Rows b(w) with b(w) . theta = P(w). ``omega`` (L,) [rad] -> (L, 2M - 1)."""
    omega = np.asarray(omega, dtype=float).reshape(-1)
    l = np.arange(1, antennas)
    lw = np.outer(omega, l)
    return np.concatenate([np.ones((omega.size, 1)), 2.0 * np.cos(lw), -2.0 * np.sin(lw)], axis=1)


def autocorrelation(X: np.ndarray) -> np.ndarray:
    """theta of a Hermitian matrix X (M, M) (or a stack (..., M, M))."""
    X = np.asarray(X)
    M = X.shape[-1]
    rho = np.stack([np.trace(X, offset=l, axis1=-2, axis2=-1) for l in range(M)], axis=-1)
    return np.concatenate([rho[..., :1].real, rho[..., 1:].real, rho[..., 1:].imag], axis=-1)


def autocorrelation_of_vectors(x: np.ndarray) -> np.ndarray:
    """theta of x x^H for each row of ``x`` (..., M)."""
    return autocorrelation(np.einsum("...m,...n->...mn", x, np.conj(x)))


def phase(cos_theta: np.ndarray, spacing: float) -> np.ndarray:
    """w = 2 pi (d / lambda) cos(theta) [rad], the argument of the beampattern polynomial."""
    return 2.0 * np.pi * spacing * np.asarray(cos_theta)


def _factor_roots(roots: np.ndarray, n: int, band: float = 1e-3) -> np.ndarray:
    """Pick the n roots of a spectral factor from the 2n roots of z^n P(z).

    Roots off the circle come in pairs (r, 1/conj(r)): keep the inside one. Roots on the circle
    (the beampattern's nulls) are double; numerically they split into nearby pairs with
    |r| ~ 1, so sorting by modulus could keep both of a pair. Those within ``band`` of the circle
    are sorted by angle, paired with their neighbour, and each pair contributes one root on the
    circle at the pair's mean angle.
    """
    mod = np.abs(roots)
    inside = roots[mod < 1 - band]
    near = roots[np.abs(mod - 1) <= band]
    if near.size % 2 or inside.size + near.size // 2 != n:
        return roots[np.argsort(mod)][:n]
    ang = np.sort(np.angle(near))
    if near.size:
        # the smallest gap is within a pair; rotate so that pairs are (0,1), (2,3), ...
        gaps = np.diff(np.concatenate([ang, ang[:1] + 2 * np.pi]))
        if gaps[1::2].sum() < gaps[0::2].sum():
            ang = np.roll(ang, -1)
            ang[-1] += 2 * np.pi
        pair_ang = 0.5 * (ang[0::2] + ang[1::2])
        on_circle = np.exp(1j * pair_ang)
    else:
        on_circle = near
    return np.concatenate([inside, on_circle])


def spectral_factor(theta: np.ndarray, antennas: int) -> np.ndarray:
    """A vector x (M,) with |a(w)^H x|^2 = P(w) for all w (Fejer-Riesz).

    ``theta`` must describe a polynomial that is strictly positive, or nonnegative with
    well-separated roots; callers lift it by a tiny margin first. The roots of z^{M-1} P(z) come
    in pairs (r, 1 / conj(r)); the factor keeps the M - 1 roots inside the unit circle.
    """
    M = antennas
    n = M - 1
    theta = np.asarray(theta, dtype=float)
    if n == 0:
        return np.array([np.sqrt(max(theta[0], 0.0))], dtype=complex)
    r = theta[1:M] + 1j * theta[M:]
    # z^n P(z) = sum_{l=-n}^{n} rho_l z^{l+n}; np.roots wants the highest power first.
    coeffs = np.concatenate([r[::-1], [theta[0]], np.conj(r)])
    all_roots = np.roots(coeffs)
    goal = 1e-13 * max(theta[0], 1e-300)
    best, best_err, tried = None, np.inf, []
    # Which roots count as "on the circle" (a split double root) decides the factor: a
    # beampattern with many deep nulls has genuine pairs (r, 1 / conj r) only ~1e-4 off the
    # circle, which the widest band would merge (error ~1e-7). Narrower bands keep them apart;
    # the candidate that reproduces theta best wins.
    for band in (1e-3, 1e-5, 1e-7):
        roots = _factor_roots(all_roots, n, band)
        if any(np.array_equal(roots, r) for r in tried):
            continue                        # this band picks the same roots as a wider one
        tried.append(roots)
        c = np.poly(roots).astype(complex)                  # prod (z - r_i), length M
        # x_m = c_m gives |sum_m x_m e^{-j m w}|^2 proportional to P(w); Parseval fixes the
        # scale: the mean of P over the circle is rho_0 = theta[0] = ||x||^2.
        energy = float(np.sum(np.abs(c) ** 2))
        scale = math.sqrt(max(theta[0], 0.0) / energy) if energy > 0 else 0.0
        x, err = _refine_factor(c * scale, theta)
        if err < best_err:
            best, best_err = x, err
        if best_err <= goal:
            break
    return best


def _autocorr_vec(x: np.ndarray) -> np.ndarray:
    M = x.size
    full = np.correlate(x, x, mode="full")[M - 1:]          # sum_p x_{p+l} conj(x_p)
    rho = np.conj(full)                                     # sum_p x_p conj(x_{p+l})
    return np.concatenate([rho[:1].real, rho[1:].real, rho[1:].imag])


def _autocorr_jacobian(x: np.ndarray) -> np.ndarray:
    """d theta / d [Re x, Im x], (2M - 1, 2M), for rho_l = sum_p x_p conj(x_{p+l})."""
    M = x.size
    pad = np.concatenate([np.zeros(M, complex), x, np.zeros(M, complex)])
    l = np.arange(M)[:, None]
    m = np.arange(M)[None, :]
    plus = np.conj(pad[M + m + l])        # conj(x_{m+l}), zero out of range
    minus = pad[M + m - l]                # x_{m-l}, zero out of range
    d_re = plus + minus
    d_im = 1j * plus - 1j * minus
    D = np.concatenate([d_re, d_im], axis=1)                # (M, 2M) complex, rows l
    return np.concatenate([D[:1].real, D[1:].real, D[1:].imag], axis=0)


def _refine_factor(x: np.ndarray, theta: np.ndarray, steps: int = 8) -> tuple[np.ndarray, float]:
    """Gauss-Newton on autocorrelation(x) = theta, from the root-based factor.

    Roots on the unit circle (beampattern nulls) are double and np.roots only finds them to
    ~sqrt(eps); a few Gauss-Newton steps bring the factor back to round-off level.
    Returns the best factor and its max-abs autocorrelation error.
    """
    M = x.size
    goal = 1e-13 * max(theta[0], 1e-300)
    r = _autocorr_vec(x) - theta
    best, best_err = x, np.abs(r).max()
    for _ in range(steps):
        if best_err <= goal:
            break
        dx = np.linalg.lstsq(_autocorr_jacobian(x), -r, rcond=None)[0]
        x = x + dx[:M] + 1j * dx[M:]
        r = _autocorr_vec(x) - theta
        err = np.abs(r).max()
        if err >= best_err:
            break                       # no further progress (a root on the circle)
        best, best_err = x, err
    return best, float(best_err)


def half_basis(omega: np.ndarray, antennas: int) -> np.ndarray:
    """Real half-degree basis phi(w), (L, M): P(w) = phi(w)^T Q phi(w) for a real Q >= 0 (M, M).

    For n = M - 1 even: [1, cos w, sin w, ..., cos(n/2 w), sin(n/2 w)]; for n odd the
    half-integer frequencies [cos(w/2), sin(w/2), ..., cos(n/2 w), sin(n/2 w)]. Every
    nonnegative trigonometric polynomial of degree n is phi^T Q phi with Q real PSD of size M
    (write its spectral factor times e^{-j n w / 2} as u + j v with u, v in span(phi), then
    Q = alpha alpha^T + beta beta^T), and every such form is nonnegative.
    """
    omega = np.asarray(omega, dtype=float).reshape(-1)
    n = antennas - 1
    cols = []
    if n % 2 == 0:
        cols.append(np.ones_like(omega))
        freqs = np.arange(1, n // 2 + 1, dtype=float)
    else:
        freqs = np.arange(n // 2 + 1, dtype=float) + 0.5
    for f in freqs:
        cols += [np.cos(f * omega), np.sin(f * omega)]
    return np.stack(cols, axis=1)


@functools.lru_cache(maxsize=None)
def gram_map(antennas: int) -> np.ndarray:
    """Matrix T (2M - 1, M^2) with theta = T vec(Q) (column-major) for P = phi^T Q phi.

    Computed by exact interpolation: each product phi_a phi_b is a trigonometric polynomial of
    degree <= M - 1, so its coefficients follow from 4M samples by least squares (residual at
    round-off, checked). Computed once per M (every beam problem built needs it: ~0.6 ms each,
    hundreds per plan) and returned read-only, the same array to every caller.
    """
    M = antennas
    om = np.linspace(-np.pi, np.pi, 4 * M + 3, endpoint=False)
    phi = half_basis(om, M)                                  # (L, M)
    prods = np.einsum("la,lb->lab", phi, phi).reshape(om.size, M * M, order="F")
    B = basis(om, M)                                         # (L, 2M - 1)
    T, *_ = np.linalg.lstsq(B, prods, rcond=None)
    if np.abs(B @ T - prods).max() > 1e-10:
        raise ArithmeticError("half-degree products are not in the trigonometric span")
    T[np.abs(T) < 1e-13] = 0.0
    T.setflags(write=False)
    return T
