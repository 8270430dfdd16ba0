"""The columns beam method (beams/columns.py) against the fast method and the exact constraints."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from isac_mission import beams as bf
from isac_mission.beams import sensing as bs
from isac_mission.model import channel as ch
from isac_mission import solve_beams
from isac_mission.solution import Solution

QUICK = Path(__file__).resolve().parents[1] / "missions" / "quick.toml"

QUICK_LOCATIONS = [(500.0, 450.0), (430.0, 520.0), (560.0, 480.0), (480.0, 600.0)]


def _check_constraints(sc, q, w, R):
    """Power <= P_max, gains >= Gamma d^2, R_s PSD, recomputed with channel.py."""
    p = float(ch.transmit_power(w, R))
    assert p <= sc.max_power_w * (1 + 1e-12)
    a = ch.steering(q, sc.targets_m, sc.M, sc.spacing_wavelengths, sc.altitude_m)
    gains = ch.beampattern_gains(a, w, R)
    thr = ch.sensing_thresholds(q, sc.targets_m, sc.altitude_m, sc.gamma)
    assert np.all(gains >= thr)
    assert_allclose(R, R.conj().T, atol=1e-15 * sc.max_power_w)
    assert np.linalg.eigvalsh(R).min() >= -1e-12 * sc.max_power_w


@pytest.mark.parametrize("q", QUICK_LOCATIONS)
def test_columns_matches_fast_on_quick_locations(quick, q):
    q = np.asarray(q)
    fast = bf.optimize_beams(quick, q, method="fast")
    cols = bf.optimize_beams(quick, q, method="columns")
    assert cols.status == "converged"
    # Same SCA (SDR5.l steps), so the same stationary point up to the stopping tolerances.
    assert_allclose(cols.objective, fast.objective, rtol=5e-4)
    _check_constraints(quick, q, cols.w, cols.R)
    # The reported objective is the one of the returned beams.
    h = ch.channels(q, quick.users_m, quick.M, quick.spacing_wavelengths, quick.altitude_m,
                    quick.ref_gain)
    assert_allclose(quick.alpha @ ch.rates(h, cols.w, cols.R, quick.noise_w), cols.objective,
                    rtol=1e-9)


def test_sensing_lp_matches_the_sensing_sdp(quick, paper):
    for sc, q in ((quick, (500.0, 450.0)), (paper, (480.0, 520.0)), (paper, (715.0, 663.0))):
        lp = bf.min_sensing_power(sc, q, "columns")
        sdp = bf.min_sensing_power(sc, q, "fast")
        assert_allclose(lp.power_unit, sdp.power_unit, rtol=2e-7)
        a = ch.steering(np.asarray(q), sc.targets_m, sc.M, sc.spacing_wavelengths, sc.altitude_m)
        d2 = ch.distances(np.asarray(q), sc.targets_m, sc.altitude_m) ** 2
        assert np.all(ch.quadratic_forms(a, lp.R_unit) >= d2 * (1 - 1e-12))   # exact up to round-off


def test_sensing_lp_bound_certifies_the_minimum():
    """The LP's dual bound brackets the minimum power; a steering-vector-only pool would not."""
    rng = np.random.default_rng(3)
    M = 10
    a = ch.steering_from_cos(rng.uniform(0.2, 1.0, 7), M, 0.5)
    s = rng.uniform(0.5, 2.0, 7)
    lam, atoms, value, lower = bs.min_power_for_gains(a, s)
    assert lower <= value <= lower * (1 + bs.SENSING_RTOL)
    R = np.einsum("n,nm,nl->ml", lam, atoms, atoms.conj())
    assert np.all(ch.quadratic_forms(a, R) >= s * (1 - 1e-9))
    assert_allclose(np.trace(R).real, value, rtol=1e-12)


def test_constraints_hold_on_saved_arrays_at_32_antennas(quick, tmp_path):
    sc = quick.replace(antennas=32)
    q = np.array([480.0, 470.0])
    sol = solve_beams(sc, q, method="columns")
    sol.save(tmp_path)
    back = Solution.load(tmp_path)
    w, R = back.w[0], back.Rs[0]
    assert w.shape == (sc.K, 32) and R.shape == (32, 32)
    _check_constraints(sc, q, w, R)
    h = ch.channels(q, sc.users_m, 32, sc.spacing_wavelengths, sc.altitude_m, sc.ref_gain)
    assert_allclose(back.rates[0], ch.rates(h, w, R, sc.noise_w), rtol=1e-12)
    assert_allclose(float(sc.alpha @ back.rates[0]), sol.history[-1], rtol=1e-9)


def test_auto_uses_fast_below_24_antennas_and_columns_from_24():
    assert bf.resolve_method("auto", 20) == "fast"
    assert bf.resolve_method("auto", bf.AUTO_COLUMNS_FROM_M) == "columns"
    assert bf.resolve_method("sdr", 48) == "sdr"


def test_auto_keeps_the_fast_numbers_at_paper_size(quick):
    q = np.array([500.0, 450.0])
    auto = bf.optimize_beams(quick, q, method="auto")
    fast = bf.optimize_beams(quick, q, method="fast")
    assert auto.method == "fast"
    assert auto.objective == fast.objective
    assert_allclose(auto.w, fast.w, rtol=0, atol=0)


def test_antennas_above_the_limit_are_refused(tmp_path):
    text = QUICK.read_text()
    assert "antennas = 6" in text
    bad = tmp_path / "big.toml"
    bad.write_text(text.replace("antennas = 6", "antennas = 65"))
    r = subprocess.run([sys.executable, "-m", "isac_mission.cli", "check", str(bad)],
                       capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, ISAC_NO_PROGRESS="1"))
    assert r.returncode == 2
    assert re.search(r"radio\.antennas: must be .*64", r.stderr), r.stderr
    assert "Traceback" not in r.stderr


def test_one_weight_per_atom_is_the_full_restricted_step(paper):
    """The restricted step in one weight per atom (each atom in its cheapest beam) has the optimum
    of the restricted SDR5.l over all (K + 1) x n weights, written out here in cvxpy."""
    import cvxpy as cp
    from isac_mission.beams import columns as bc
    from isac_mission.beams.location import _initial_point, location_data
    sc, q = paper, np.array([500.0, 700.0])
    ld = location_data(sc, q)
    sens = bs.min_sensing_power(sc, q, "columns")
    w, R = _initial_point(ld, sc.gamma * sens.R_unit / sc.max_power_w)
    prog = bc.AtomProgram(ld, sens.full_power())
    s0 = prog.theta(w, R)
    K, M, J = sc.K, sc.M, sc.J
    n = bc.pool_size(K)
    rng = np.random.default_rng(3)
    shape = (n - s0.atoms.shape[0], M)
    extra = rng.normal(size=shape) + 1j * rng.normal(size=shape)
    atoms = np.vstack([s0.atoms, extra / np.linalg.norm(extra, axis=1, keepdims=True)])
    U, T = bc._functionals(ld, atoms)
    P = s0.U @ s0.lam.T
    y = 1.0 + P.sum(axis=1) - np.diag(P[:, :K])
    b = ld.alpha * ch.LOG2E / y
    s_k = 1.0 + P.sum(axis=1)
    Lc = np.tile(b @ U, (K + 1, 1))
    Lc[:K] -= b[:, None] * U
    t = ld.t * (1.0 + bf.location.THRESHOLD_MARGIN)
    prob, x, par = bc._restricted_problem(K, J, n, True, tuple(ld.alpha.tolist()))
    par["Us"].value, par["c"].value = U / s_k[:, None], 1.0 / s_k
    par["Cmin"].value = Lc.min(axis=0)
    par["T"].value, par["t"].value = T, t
    prob.solve(solver=cp.CLARABEL)
    lam = cp.Variable((K + 1, n), nonneg=True)
    tot = cp.sum(lam, axis=0)
    full = cp.Problem(cp.Maximize(ch.LOG2E * cp.sum(cp.multiply(ld.alpha, cp.log(1 + U @ tot)))
                                  - cp.sum(cp.multiply(Lc, lam))),
                      [cp.sum(lam) <= 1, T @ tot >= t])
    full.solve(solver=cp.CLARABEL)
    assert prob.status == full.status == "optimal"
    # the reduced objective drops the constant sum_k alpha_k log2(s_k) of the rescaled logs
    assert_allclose(prob.value + ch.LOG2E * float(ld.alpha @ np.log(s_k)), full.value, rtol=1e-6)


def test_columns_reaches_fast_at_a_sensing_heavy_location(paper):
    """100 m from the sensing strip (paper.toml): the old columns step crept to 5.1 bps/Hz in
    200 SCA steps here; it must reach fast's optimum (18.85 bps/Hz)."""
    q = np.array([500.0, 700.0])
    c = bf.optimize_beams(paper, q, method="columns")
    f = bf.optimize_beams(paper, q, method="fast")
    assert c.status == "converged"
    assert c.objective >= f.objective * (1 - 1e-3)
    _check_constraints(paper, q, c.w, c.R)
