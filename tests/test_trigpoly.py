"""Beampattern polynomials: autocorrelation, the real Gram cone, spectral factors."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from isac_mission.model import channel as ch
from isac_mission.model import trigpoly as tp


def _random_psd(rng, M, rank):
    B = rng.normal(size=(M, rank)) + 1j * rng.normal(size=(M, rank))
    return B @ B.conj().T


@pytest.mark.parametrize("M", [1, 2, 5, 12])
def test_quadratic_forms_depend_only_on_autocorrelation(M):
    rng = np.random.default_rng(M)
    X = _random_psd(rng, M, 3)
    omega = rng.uniform(-np.pi, np.pi, 9)
    a = np.exp(1j * np.outer(omega, np.arange(M)))
    assert_allclose(tp.basis(omega, M) @ tp.autocorrelation(X), ch.quadratic_forms(a, X),
                    rtol=1e-10, atol=1e-10)
    assert_allclose(tp.autocorrelation(X)[0], np.trace(X).real)


@pytest.mark.parametrize("M", [1, 2, 3, 6, 11, 12])
def test_real_gram_form_is_the_polynomial(M):
    rng = np.random.default_rng(10 + M)
    B = rng.normal(size=(M, 2))
    Q = B @ B.T
    theta = tp.gram_map(M) @ Q.ravel(order="F")
    omega = rng.uniform(-np.pi, np.pi, 11)
    phi = tp.half_basis(omega, M)
    assert_allclose(tp.basis(omega, M) @ theta, np.einsum("la,ab,lb->l", phi, Q, phi),
                    rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("M", [1, 2, 6, 12])
def test_every_psd_autocorrelation_has_a_real_gram_matrix(M):
    """The cone equivalence the fast method relies on: the rank-2 Gram of the spectral factor."""
    rng = np.random.default_rng(20 + M)
    theta = tp.autocorrelation(_random_psd(rng, M, M))
    x = tp.spectral_factor(theta, M)
    # e^{-j n w / 2} x(e^{jw}) = u + j v with u, v in span(phi): fit alpha, beta on samples
    n = M - 1
    om = np.linspace(-np.pi, np.pi, 4 * M, endpoint=False)
    g = np.exp(1j * n * om / 2) * (np.exp(-1j * np.outer(om, np.arange(M))) @ x)
    phi = tp.half_basis(om, M)
    alpha = np.linalg.lstsq(phi, g.real, rcond=None)[0]
    beta = np.linalg.lstsq(phi, g.imag, rcond=None)[0]
    Q = np.outer(alpha, alpha) + np.outer(beta, beta)
    assert_allclose(tp.gram_map(M) @ Q.ravel(order="F"), theta, rtol=1e-9, atol=1e-9 * theta[0])


@pytest.mark.parametrize("M", [2, 6, 12])
def test_spectral_factor_reproduces_the_beampattern(M):
    rng = np.random.default_rng(30 + M)
    theta = tp.autocorrelation(_random_psd(rng, M, 2))
    x = tp.spectral_factor(theta, M)
    assert_allclose(tp.autocorrelation_of_vectors(x), theta, atol=1e-10 * theta[0])


def test_spectral_factor_of_a_beampattern_with_nulls():
    """Double roots on the unit circle (nulls toward other users) are the hard case."""
    M = 8
    # a beam with exact nulls: x = conv of (1 - e^{j w0} z^-1) factors
    roots = np.exp(1j * np.array([0.4, 1.1, -2.0, 2.7]))
    x0 = np.poly(np.concatenate([roots, [0.3, -0.2 + 0.1j, 0.5j]]))
    theta = tp.autocorrelation_of_vectors(x0)
    x = tp.spectral_factor(theta, M)
    assert_allclose(tp.autocorrelation_of_vectors(x), theta, atol=1e-9 * theta[0])
    omega = np.angle(roots)
    assert_allclose(tp.basis(omega, M) @ theta, 0.0, atol=1e-9 * theta[0])


def test_spectral_factor_with_many_roots_just_off_the_circle():
    """A beam nulling many directions: genuine root pairs (r, 1 / conj r) ~5e-4 off the circle,
    close enough to look like split double roots. Found on paper.toml (M = 12): merging them
    onto the circle left a 4e-7 error; the factor must keep them apart."""
    M = 12
    rng = np.random.default_rng(7)
    roots = (1 - 5e-4 * rng.uniform(0.5, 1.5, M - 1)) * np.exp(1j * rng.uniform(-np.pi, np.pi, M - 1))
    x0 = np.poly(roots)
    theta = tp.autocorrelation_of_vectors(x0)
    x = tp.spectral_factor(theta, M)
    assert_allclose(tp.autocorrelation_of_vectors(x), theta, rtol=0, atol=1e-12 * theta[0])


def test_phase_of_steering_vector():
    cos_t = np.array([0.2, 0.9])
    a = ch.steering_from_cos(cos_t, 4, 0.5)
    w = tp.phase(cos_t, 0.5)
    assert_allclose(a, np.exp(1j * np.outer(w, np.arange(4))))
