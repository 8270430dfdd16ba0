"""LoS air-to-ground channel of a vertical ULA (paper section II, eqs 2-9), vectorised.

Conventions
-----------
* UAV horizontal positions ``q`` have shape ``(..., 2)`` [m]; ground points ``p`` shape ``(P, 2)``.
  Every function broadcasts over the leading ``...`` (slots, grid locations).
* ``H`` is the altitude [m], ``spacing`` = d / lambda, ``M`` antennas.
* Beams ``w`` have shape ``(..., K, M)`` (row k is w_k), the sensing covariance ``R`` ``(..., M, M)``.
* The AoD only enters through cos(theta) = H / d (eq. 5), so a(q, p) depends on the distance only.

The functions implement the model; :class:`LosUla` packages them with the scenario's
geometry (built once, ``Scenario.channel``) behind the :class:`Channel` protocol.
Nothing here imports I/O, plotting or a solver.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

import numpy as np

LOG2E = 1.0 / np.log(2.0)


def horizontal_offsets(q: np.ndarray, points: np.ndarray) -> np.ndarray:
    """q - p for every point: ``(..., P, 2)`` [m]."""
    q = np.asarray(q, dtype=float)
    return q[..., None, :] - np.asarray(points, dtype=float)


def distances(q: np.ndarray, points: np.ndarray, altitude_m: float) -> np.ndarray:
    """3D UAV-to-ground distance d(q, p) = sqrt(H^2 + ||q - p||^2), ``(..., P)`` [m] (eq. 3)."""
    off = horizontal_offsets(q, points)
    return np.sqrt(altitude_m**2 + np.einsum("...i,...i->...", off, off))


def cos_aod(q: np.ndarray, points: np.ndarray, altitude_m: float) -> np.ndarray:
    """cos(theta(q, p)) = H / d(q, p), ``(..., P)`` (eq. 5)."""
    return altitude_m / distances(q, points, altitude_m)


def steering_from_cos(cos_theta: np.ndarray, antennas: int, spacing: float) -> np.ndarray:
    """a = [1, e^{j 2 pi (d/lambda) cos}, ..., e^{j 2 pi (d/lambda)(M-1) cos}]^T, ``(..., M)`` (eq. 4)."""
    m = np.arange(antennas)
    return np.exp(1j * 2.0 * np.pi * spacing * np.asarray(cos_theta)[..., None] * m)


def steering_by_powers(cos_theta: np.ndarray, antennas: int, spacing: float) -> np.ndarray:
    """:func:`steering_from_cos` (eq. 4) as the powers 1, z, ..., z^(M-1) of
    z = e^{j 2 pi (d/lambda) cos}, ``(..., M)``: one complex exponential per angle instead of M
    (the same vectors to ~M ulp), for the thousands of instants of a continuous-time evaluation."""
    z = np.exp(1j * 2.0 * np.pi * spacing * np.asarray(cos_theta))
    a = np.empty(z.shape + (antennas,), dtype=complex)
    a[..., 0] = 1.0
    if antennas > 1:
        a[..., 1] = z
    for m in range(2, antennas):
        np.multiply(a[..., m - 1], z, out=a[..., m])
    return a


def steering(q: np.ndarray, points: np.ndarray, antennas: int, spacing: float,
             altitude_m: float) -> np.ndarray:
    """Steering vectors a(q, p) toward each point, ``(..., P, M)`` complex (eqs 4-5)."""
    return steering_from_cos(cos_aod(q, points, altitude_m), antennas, spacing)


def channels(q: np.ndarray, users: np.ndarray, antennas: int, spacing: float, altitude_m: float,
             ref_gain: float) -> np.ndarray:
    """h_k(q, u_k) = sqrt(beta / d^2) a(q, u_k), ``(..., K, M)`` complex (eq. 3)."""
    d = distances(q, users, altitude_m)
    return np.sqrt(ref_gain) / d[..., None] * steering_from_cos(altitude_m / d, antennas, spacing)


def quadratic_forms(vectors: np.ndarray, X: np.ndarray) -> np.ndarray:
    """v^H X v for each row v of ``vectors`` ``(..., P, M)``, X ``(..., M, M)``: ``(..., P)`` real."""
    return np.einsum("...pm,...mn,...pn->...p", vectors.conj(), X, vectors).real


def beam_powers(h: np.ndarray, w: np.ndarray) -> np.ndarray:
    """|h_k^H w_i|^2 as ``(..., K, I)``: row k = receiver, column i = beam."""
    return np.abs(np.einsum("...km,...im->...ki", h.conj(), w)) ** 2


def total_covariance(w: np.ndarray, R: np.ndarray) -> np.ndarray:
    """G = sum_k w_k w_k^H + R_s, ``(..., M, M)`` (the matrix inside eq. 9)."""
    return np.einsum("...km,...kn->...mn", w, w.conj()) + R


def transmit_power(w: np.ndarray, R: np.ndarray) -> np.ndarray:
    """sum_k ||w_k||^2 + tr(R_s) [W], ``(...)`` (eq. 2)."""
    return np.sum(np.abs(w) ** 2, axis=(-2, -1)) + np.trace(R, axis1=-2, axis2=-1).real


def sinr(h: np.ndarray, w: np.ndarray, R: np.ndarray, noise_w: float) -> np.ndarray:
    """SINR of each user, ``(..., K)`` (eq. 7).

    The sensing signal interferes with every user (h_k^H R_s h_k in the denominator).
    """
    p = beam_powers(h, w)
    signal = np.einsum("...kk->...k", p)
    interference = p.sum(axis=-1) - signal + quadratic_forms(h, R)
    return signal / (interference + noise_w)


def rates(h: np.ndarray, w: np.ndarray, R: np.ndarray, noise_w: float) -> np.ndarray:
    """Achievable rates r_k = log2(1 + SINR_k) [bps/Hz], ``(..., K)`` (eq. 8)."""
    return np.log2(1.0 + sinr(h, w, R, noise_w))


def beampattern_gains(a: np.ndarray, w: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Transmit beampattern gain zeta = a^H (sum_k w_k w_k^H + R_s) a, ``(..., J)`` (eq. 9)."""
    return quadratic_forms(a, total_covariance(w, R))


def sensing_thresholds(q: np.ndarray, targets: np.ndarray, altitude_m: float,
                       gamma: float) -> np.ndarray:
    """Required gains Gamma d^2(q, m_j), ``(..., J)`` (eq. 10a)."""
    return gamma * distances(q, targets, altitude_m) ** 2


# ---------------------------------------------------------------------------------------------
# Derivatives with respect to the UAV position (the first-order terms of eqs 27-37)
# ---------------------------------------------------------------------------------------------

def quadratic_form_and_grad(q: np.ndarray, points: np.ndarray, X: np.ndarray, antennas: int,
                            spacing: float, altitude_m: float) -> tuple[np.ndarray, np.ndarray]:
    """f(q) = a(q, p)^H X a(q, p) and its gradient with respect to q.

    This is eta / mu / h_j of eqs 24, 25, 35 (f = tr(X A(q, p)) with A = a a^H, Appendix B) and
    their gradients gamma / omega / i_j of eqs 30, 31, 36. With phi = 2 pi d / lambda and
    c = H / d(q, p):  df/dc = -2 phi Im(a^H X D a), D = diag(0..M-1), and
    dc/dq = -H (q - p) / d^3.

    Parameters
    ----------
    q : (..., 2) float [m]
    points : (P, 2) float [m]
    X : (..., M, M) complex Hermitian

    Returns
    -------
    f : (..., P) float
    grad : (..., P, 2) float [1/m]
    """
    d = distances(q, points, altitude_m)
    c = altitude_m / d
    a = steering_from_cos(c, antennas, spacing)
    Xa = np.einsum("...mn,...pn->...pm", X, a)
    f = np.einsum("...pm,...pm->...p", a.conj(), Xa).real
    phi = 2.0 * np.pi * spacing
    m = np.arange(antennas)
    aD = a * m
    z = np.einsum("...pn,...nm,...pm->...p", a.conj(), X, aD)
    dfdc = -2.0 * phi * z.imag
    dcdq = -altitude_m * horizontal_offsets(q, points) / d[..., None] ** 3
    return f, dfdc[..., None] * dcdq


def rank_one_form_and_grad(q: np.ndarray, points: np.ndarray, w: np.ndarray, antennas: int,
                           spacing: float, altitude_m: float) -> tuple[np.ndarray, np.ndarray]:
    """|a(q, p)^H w_i|^2 for every beam i and point p, and the gradient in q.

    Same as :func:`quadratic_form_and_grad` with X = w_i w_i^H, without forming X.

    Returns
    -------
    f : (..., P, I) float
    grad : (..., P, I, 2) float
    """
    d = distances(q, points, altitude_m)
    c = altitude_m / d
    a = steering_from_cos(c, antennas, spacing)
    m = np.arange(antennas)
    s = np.einsum("...pm,...im->...pi", a.conj(), w)          # a^H w_i
    sd = np.einsum("...pm,...im->...pi", (a * m).conj(), w)   # (D a)^H w_i
    f = np.abs(s) ** 2
    # a^H X D a = (a^H w)(w^H D a) = s * conj(sd)
    dfdc = -2.0 * 2.0 * np.pi * spacing * (s * sd.conj()).imag
    dcdq = -altitude_m * horizontal_offsets(q, points) / d[..., None] ** 3
    return f, dfdc[..., None] * dcdq[..., :, None, :]


# ---------------------------------------------------------------------------------------------
# Channel models: the seam where another propagation model goes
# ---------------------------------------------------------------------------------------------

class Channel(Protocol):
    """A UAV-to-ground channel model as the planners, the Solution and the recorders use it.

    Built once from the Scenario (``Scenario.channel``); positions ``q`` (..., 2) [m], beams
    ``w`` (..., K, M), sensing covariance ``R`` (..., M, M). A second model (e.g. with a
    Rician or a ground-reflection term) implements these methods and is returned by
    ``Scenario.channel``; the fast beamforming method additionally relies on the ULA
    steering structure (:mod:`trigpoly`).
    """

    antennas: int

    def user_channels(self, q: np.ndarray) -> np.ndarray: ...

    def steering(self, q: np.ndarray, points: np.ndarray) -> np.ndarray: ...

    def target_steering(self, q: np.ndarray) -> np.ndarray: ...

    def evaluate(self, q: np.ndarray, w: np.ndarray, R: np.ndarray,
                 gamma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def at_altitude(self, altitude_m: float) -> "Channel": ...


@dataclasses.dataclass(frozen=True, eq=False)
class LosUla:
    """LoS channels of a vertical M-antenna ULA at altitude H (the paper's model, eqs 3-9)."""

    users_m: np.ndarray
    targets_m: np.ndarray
    antennas: int
    spacing_wavelengths: float
    altitude_m: float
    ref_gain: float
    noise_w: float

    def user_channels(self, q: np.ndarray) -> np.ndarray:
        """h_k(q) (..., K, M) (eq. 3)."""
        return channels(q, self.users_m, self.antennas, self.spacing_wavelengths,
                        self.altitude_m, self.ref_gain)

    def steering(self, q: np.ndarray, points: np.ndarray) -> np.ndarray:
        """a(q, p) toward any ground points (..., P, M) (eqs 4-5)."""
        return steering(q, points, self.antennas, self.spacing_wavelengths, self.altitude_m)

    def target_steering(self, q: np.ndarray) -> np.ndarray:
        """a(q, m_j) toward the sensing points (..., J, M)."""
        return self.steering(q, self.targets_m)

    def target_distances(self, q: np.ndarray) -> np.ndarray:
        """d(q, m_j) (..., J) [m]."""
        return distances(q, self.targets_m, self.altitude_m)

    def rates(self, q: np.ndarray, w: np.ndarray, R: np.ndarray) -> np.ndarray:
        """r_k (..., K) [bps/Hz] (eq. 8)."""
        return rates(self.user_channels(q), w, R, self.noise_w)

    def evaluate(self, q: np.ndarray, w: np.ndarray, R: np.ndarray,
                 gamma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rates (..., K), gains (..., J), thresholds Gamma d^2 (..., J)) (eqs 8-10a)."""
        h = self.user_channels(q)
        a = self.target_steering(q)
        return (rates(h, w, R, self.noise_w), beampattern_gains(a, w, R),
                sensing_thresholds(q, self.targets_m, self.altitude_m, gamma))

    def quadratic_form_and_grad(self, q: np.ndarray, points: np.ndarray,
                                X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """a^H X a toward ``points`` and its gradient in q (eqs 24, 25, 35 / 30, 31, 36)."""
        return quadratic_form_and_grad(q, points, X, self.antennas, self.spacing_wavelengths,
                                       self.altitude_m)

    def rank_one_form_and_grad(self, q: np.ndarray, points: np.ndarray,
                               w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """|a^H w_i|^2 toward ``points`` for every beam and its gradient in q."""
        return rank_one_form_and_grad(q, points, w, self.antennas, self.spacing_wavelengths,
                                      self.altitude_m)

    def at_altitude(self, altitude_m: float) -> "LosUla":
        """The same model with the UAV at another altitude (a flown position)."""
        return dataclasses.replace(self, altitude_m=float(altitude_m))
