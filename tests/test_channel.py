"""Channel model (eqs 3-9) against hand values and brute-force loops."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from isac_mission.model import channel as ch

H = 100.0


def test_steering_vector_hand_values_m2_and_m3():
    # UAV above the origin, point 100 m east: d = 100 sqrt(2), cos(theta) = 1/sqrt(2)
    q = np.array([0.0, 0.0])
    p = np.array([[100.0, 0.0]])
    c = 1 / np.sqrt(2)
    a2 = ch.steering(q, p, 2, 0.5, H)[0]
    assert_allclose(a2, [1.0, np.exp(1j * np.pi * c)])
    a3 = ch.steering(q, p, 3, 0.5, H)[0]
    assert_allclose(a3, [1.0, np.exp(1j * np.pi * c), np.exp(2j * np.pi * c)])
    # directly below: cos = 1, phase pi per element for half-wavelength spacing
    assert_allclose(ch.steering(q, np.array([[0.0, 0.0]]), 3, 0.5, H)[0], [1, -1, 1], atol=1e-12)
    assert_allclose(ch.distances(q, p, H), [100 * np.sqrt(2)])


def test_steering_norm_is_m():
    rng = np.random.default_rng(1)
    a = ch.steering(rng.uniform(0, 1000, (7, 2)), rng.uniform(0, 1000, (5, 2)), 12, 0.5, H)
    assert a.shape == (7, 5, 12)
    assert_allclose(np.sum(np.abs(a) ** 2, axis=-1), 12.0)


@pytest.mark.parametrize("antennas", [1, 2, 3, 16])
def test_steering_by_powers_equals_the_exponential_form(antennas):
    cos_theta = np.random.default_rng(3).uniform(0.05, 1.0, (4, 9))
    a = ch.steering_by_powers(cos_theta, antennas, 0.5)
    assert a.shape == (4, 9, antennas)
    assert_allclose(a, ch.steering_from_cos(cos_theta, antennas, 0.5), rtol=0, atol=1e-13)
    assert_allclose(a[..., 0], 1.0)


def test_channel_hand_value_m2():
    beta = 1e-6
    h = ch.channels(np.zeros(2), np.array([[100.0, 0.0]]), 2, 0.5, H, beta)[0]
    d2 = 2 * 100.0**2
    assert_allclose(h, np.sqrt(beta / d2) * np.array([1.0, np.exp(1j * np.pi / np.sqrt(2))]))


def test_single_user_mrt_rate_is_log2_one_plus_p_beta_m_over_d2_sigma2():
    P, beta, sigma2, M = 0.5, 1e-6, 1e-14, 12
    q, u = np.array([10.0, 20.0]), np.array([[200.0, 150.0]])
    h = ch.channels(q, u, M, 0.5, H, beta)
    w = np.sqrt(P) * h / np.linalg.norm(h)
    d2 = ch.distances(q, u, H)[0] ** 2
    r = ch.rates(h, w, np.zeros((M, M)), sigma2)
    assert_allclose(r, [np.log2(1 + P * beta * M / (d2 * sigma2))], rtol=1e-12)


def _brute_sinr(h, w, R, noise):
    K = h.shape[0]
    out = np.empty(K)
    for k in range(K):
        sig = abs(np.vdot(h[k], w[k])) ** 2
        intf = sum(abs(np.vdot(h[k], w[i])) ** 2 for i in range(K) if i != k)
        intf += np.real(np.vdot(h[k], R @ h[k]))
        out[k] = sig / (intf + noise)
    return out


def test_sinr_rates_gains_power_match_brute_force():
    rng = np.random.default_rng(2)
    K, M, J = 4, 6, 5
    q = rng.uniform(0, 500, (3, 2))                  # three slots at once
    users, targets = rng.uniform(0, 500, (K, 2)), rng.uniform(0, 500, (J, 2))
    w = (rng.normal(size=(3, K, M)) + 1j * rng.normal(size=(3, K, M))) * 1e-2
    B = rng.normal(size=(3, M, 2)) + 1j * rng.normal(size=(3, M, 2))
    R = np.einsum("nma,nka->nmk", B, B.conj()) * 1e-3
    h = ch.channels(q, users, M, 0.5, H, 1e-6)
    a = ch.steering(q, targets, M, 0.5, H)
    sinr = ch.sinr(h, w, R, 1e-14)
    gains = ch.beampattern_gains(a, w, R)
    for n in range(3):
        assert_allclose(sinr[n], _brute_sinr(h[n], w[n], R[n], 1e-14), rtol=1e-10)
        G = sum(np.outer(w[n, k], w[n, k].conj()) for k in range(K)) + R[n]
        assert_allclose(gains[n], [np.real(np.vdot(a[n, j], G @ a[n, j])) for j in range(J)],
                        rtol=1e-10)
        assert_allclose(ch.transmit_power(w[n], R[n]),
                        sum(np.linalg.norm(w[n, k]) ** 2 for k in range(K)) + np.trace(R[n]).real)
    assert_allclose(ch.rates(h, w, R, 1e-14), np.log2(1 + sinr))
    assert_allclose(ch.sensing_thresholds(q, targets, H, 2e-5),
                    2e-5 * ch.distances(q, targets, H) ** 2)


@pytest.mark.parametrize("spacing", [0.5, 0.7])
def test_position_gradients_match_finite_differences(spacing):
    rng = np.random.default_rng(3)
    M = 7
    q = rng.uniform(0, 300, (4, 2))
    pts = rng.uniform(0, 300, (5, 2))
    B = rng.normal(size=(M, M)) + 1j * rng.normal(size=(M, M))
    X = np.broadcast_to(B @ B.conj().T, (4, M, M))
    w = rng.normal(size=(4, 3, M)) + 1j * rng.normal(size=(4, 3, M))
    f, g = ch.quadratic_form_and_grad(q, pts, X, M, spacing, H)
    f1, g1 = ch.rank_one_form_and_grad(q, pts, w, M, spacing, H)
    eps = 1e-4
    for axis in range(2):
        e = np.zeros(2)
        e[axis] = eps
        fd = (ch.quadratic_form_and_grad(q + e, pts, X, M, spacing, H)[0]
              - ch.quadratic_form_and_grad(q - e, pts, X, M, spacing, H)[0]) / (2 * eps)
        assert_allclose(g[..., axis], fd, rtol=1e-6, atol=1e-6 * np.abs(f).max())
        fd1 = (ch.rank_one_form_and_grad(q + e, pts, w, M, spacing, H)[0]
               - ch.rank_one_form_and_grad(q - e, pts, w, M, spacing, H)[0]) / (2 * eps)
        assert_allclose(g1[..., axis], fd1, rtol=1e-6, atol=1e-6 * np.abs(f1).max())
    a = ch.steering(q, pts, M, spacing, H)
    assert_allclose(f, ch.quadratic_forms(a, X))
    assert_allclose(f1, np.abs(np.einsum("npm,nim->npi", a.conj(), w)) ** 2)
