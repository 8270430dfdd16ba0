"""The scenario's channel object (LosUla) gives the values of the eq. 3-10a functions."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose

from isac_mission.model import channel as ch


def test_los_ula_evaluates_the_paper_formulas(quick):
    rng = np.random.default_rng(3)
    q = rng.uniform(300, 700, size=(4, 2))
    w = rng.normal(size=(4, quick.K, quick.M)) + 1j * rng.normal(size=(4, quick.K, quick.M))
    X = rng.normal(size=(4, quick.M, quick.M)) + 1j * rng.normal(size=(4, quick.M, quick.M))
    R = X @ np.conj(np.swapaxes(X, -1, -2))
    rates, gains, thr = quick.channel.evaluate(q, w, R, quick.gamma)
    # by hand from eqs 3-10a: h = sqrt(beta) / d a, SINR with R_s interference, a^H G a, Gamma d^2
    d_u = np.sqrt(quick.altitude_m**2 + ((q[:, None] - quick.users_m) ** 2).sum(-1))
    a_u = np.exp(2j * np.pi * quick.spacing_wavelengths * (quick.altitude_m / d_u)[..., None]
                 * np.arange(quick.M))
    h = np.sqrt(quick.ref_gain) / d_u[..., None] * a_u
    p = np.abs(np.einsum("nkm,nim->nki", h.conj(), w)) ** 2
    sig = np.einsum("nkk->nk", p)
    rs = np.einsum("nkm,nmj,nkj->nk", h.conj(), R, h).real
    assert_allclose(rates, np.log2(1 + sig / (p.sum(-1) - sig + rs + quick.noise_w)), rtol=1e-10)
    d_t = np.sqrt(quick.altitude_m**2 + ((q[:, None] - quick.targets_m) ** 2).sum(-1))
    a_t = np.exp(2j * np.pi * quick.spacing_wavelengths * (quick.altitude_m / d_t)[..., None]
                 * np.arange(quick.M))
    G = np.einsum("nkm,nkj->nmj", w, w.conj()) + R
    assert_allclose(gains, np.einsum("npm,nmj,npj->np", a_t.conj(), G, a_t).real, rtol=1e-10)
    assert_allclose(thr, quick.gamma * d_t**2, rtol=1e-12)


def test_at_altitude_moves_only_the_uav(quick):
    q = np.array([510.0, 440.0])
    low = quick.channel.at_altitude(50.0)
    assert_allclose(low.target_steering(q),
                    ch.steering(q, quick.targets_m, quick.M, quick.spacing_wavelengths, 50.0))
    assert quick.channel.altitude_m == quick.altitude_m
