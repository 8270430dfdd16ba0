"""Robustness of beamforming at one location over random locations (issue: no unhandled solver
failure).

At every random location of the search area (feasible and infeasible alike) ``optimize_beams``
must either return beams that meet every constraint when recomputed with :mod:`channel`, with a
non-decreasing SCA history, or raise a typed ``InfeasibleProblem`` whose ``gamma_max`` is below
Gamma and equals the ``min_sensing_power`` value there. Any other exception fails the test.

Default set: 25 quick.toml locations (both methods, and the fast method warm-started from the
previous location's solution) + 5 paper.toml locations. ``-m slow``: 200 paper.toml locations.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from isac_mission import InfeasibleProblem
from isac_mission import beams as bf
from isac_mission.model import channel as ch

SEED = 7


def random_locations(sc, n: int, seed: int = SEED) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lo = np.array([sc.search_x_m[0], sc.search_y_m[0]])
    hi = np.array([sc.search_x_m[1], sc.search_y_m[1]])
    return rng.uniform(lo, hi, size=(n, 2))


def check_location(sc, q, method: str = "fast", warm=None):
    """Solve at q; assert the outcome is a verified solution or a correct InfeasibleProblem.

    Returns the BeamResult, or None when infeasible.
    """
    q = np.asarray(q, dtype=float)
    try:
        r = bf.optimize_beams(sc, q, method=method, warm=warm)
    except InfeasibleProblem as err:
        gmax = bf.min_sensing_power(sc, q, method).gamma_max
        assert err.gamma_max is not None and err.gamma_max < sc.gamma
        assert_allclose(err.gamma_max, gmax, rtol=1e-6)
        assert err.where_m is not None
        assert_allclose(err.where_m, q, atol=1e-9)
        assert f"{10 * math.log10(err.gamma_max):.2f} dB" in str(err)
        return None
    # A solution only where the sensing threshold is feasible.
    assert r.gamma_max >= sc.gamma * (1 - 1e-9)
    assert r.status in ("converged", "max_iterations", "stalled"), r.status
    assert r.iterations >= 1 and len(r.history) >= 1
    assert np.all(np.isfinite(r.w)) and np.all(np.isfinite(r.R)) and math.isfinite(r.objective)
    # Constraints recomputed from the beams with channel.py (physical units).
    P = sc.max_power_w
    assert ch.transmit_power(r.w, r.R) <= P * (1 + 1e-6)
    a = ch.steering(q, sc.targets_m, sc.M, sc.spacing_wavelengths, sc.altitude_m)
    thr = ch.sensing_thresholds(q, sc.targets_m, sc.altitude_m, sc.gamma)
    gains = ch.beampattern_gains(a, r.w, r.R)
    assert np.all(gains >= thr * (1 - 1e-6)), (gains / thr).min()
    tr = float(np.trace(r.R).real)
    assert np.linalg.eigvalsh(r.R).min() >= -1e-9 * max(tr, 1e-30) - 1e-18
    # The reported objective is the recomputed weighted sum rate; the history never decreases.
    h = ch.channels(q, sc.users_m, sc.M, sc.spacing_wavelengths, sc.altitude_m, sc.ref_gain)
    assert_allclose(sc.alpha @ ch.rates(h, r.w, r.R, sc.noise_w), r.objective, rtol=1e-9)
    assert np.all(np.diff(r.history) >= 0), r.history
    # The fast method iterates on beampattern polynomials and returns their spectral factors:
    # the factors' objective (recomputed above) matches the last iterate's to FACTOR_RTOL.
    assert_allclose(r.history[-1], r.objective, rtol=1e-12 if method == "sdr" else bf.FACTOR_RTOL)
    return r


# ---------------------------------------------------------------------------------------------
# Default set: quick.toml (25 locations) and a few paper.toml locations
# ---------------------------------------------------------------------------------------------

QUICK_N = 25


@pytest.fixture(scope="module")
def quick_points(quick):
    return random_locations(quick, QUICK_N)


def test_quick_sample_has_feasible_and_infeasible_locations(quick, quick_points):
    g = np.array([bf.min_sensing_power(quick, q).gamma_max for q in quick_points])
    assert 0 < np.sum(g >= quick.gamma) < QUICK_N


@pytest.mark.parametrize("method", bf.METHODS)
def test_quick_random_locations(quick, quick_points, method):
    outcomes = [check_location(quick, q, method) for q in quick_points]
    n_ok = sum(r is not None for r in outcomes)
    assert 0 < n_ok < QUICK_N


def test_quick_random_locations_warm_started_from_elsewhere(quick, quick_points):
    """A warm start from another location's solution (possibly infeasible here) is handled."""
    prev = None
    for q in quick_points:
        r = check_location(quick, q, "fast", warm=prev)
        if r is not None:
            prev = (r.w, r.R)


@pytest.mark.parametrize("i", range(5))
def test_paper_random_locations(paper, i):
    q = random_locations(paper, 5, seed=SEED + 1)[i]
    check_location(paper, q, "fast")


# ---------------------------------------------------------------------------------------------
# The feasibility repair of a step must absorb solver tolerance
# ---------------------------------------------------------------------------------------------

def test_repair_absorbs_tiny_threshold_shortfalls(paper):
    """Beams a hair (1e-12 .. 1e-7 relative) below the thresholds, as an interior-point step
    returns them, are always repaired toward the full-power sensing covariance."""
    q = np.array([420.0, 550.0])
    sens = bf.min_sensing_power(paper, q)
    ld = bf.location_data(paper, q)
    R_full = sens.R_unit / sens.power_unit
    R_min = paper.gamma * sens.R_unit / paper.max_power_w
    K, M = ld.g.shape
    rng = np.random.default_rng(1)
    failed = []
    for _ in range(300):
        w = rng.normal(size=(K, M)) + 1j * rng.normal(size=(K, M))
        w *= 0.3 * rng.uniform() / np.linalg.norm(w)
        s = (ld.t / ch.beampattern_gains(ld.a, w, R_min)).max()   # min gain / t = 1
        eps = 10 ** rng.uniform(-12, -7)
        w2, R2 = w * math.sqrt(s * (1 - eps)), R_min * s * (1 - eps)
        if ch.transmit_power(w2, R2) > 1.0:
            continue
        fixed = bf.location._repair(ld, w2, R2, R_full)
        if fixed is None:
            failed.append(eps)
            continue
        assert np.all(ch.beampattern_gains(ld.a, *fixed) >= ld.t)
        assert ch.transmit_power(*fixed) <= 1.0 + 1e-12
    assert not failed, f"{len(failed)} repairs failed, shortfalls {failed[:5]}"


# ---------------------------------------------------------------------------------------------
# Slow: 200 paper.toml locations
# ---------------------------------------------------------------------------------------------

PAPER_N = 200


@pytest.mark.slow
@pytest.mark.parametrize("i", range(PAPER_N))
def test_paper_200_random_locations(paper, i):
    q = random_locations(paper, PAPER_N, seed=SEED + 2)[i]
    check_location(paper, q, "fast")
