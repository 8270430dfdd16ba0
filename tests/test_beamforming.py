"""Beamforming at one location (P3): the paper's SCA + SDR, the fast method, benchmarks."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from isac_mission import InfeasibleProblem, parse_scenario, solve_beams
from isac_mission.errors import SolverFailed
from isac_mission import beams as bf
from isac_mission.model import channel as ch
from isac_mission.solution import Solution

QUICK_POINTS = [(500.0, 450.0), (480.0, 520.0), (430.0, 500.0), (560.0, 470.0)]


def _single_user(quick_toml):
    d = copy.deepcopy(quick_toml)
    d["users"] = [{"position_m": [520.0, 430.0]}]
    d["radio"]["gamma_db"] = -math.inf
    return parse_scenario(d)


@pytest.mark.parametrize("method", bf.METHODS)
def test_one_user_without_sensing_gets_the_mrt_rate(quick_toml, method):
    sc = _single_user(quick_toml)
    q = np.array([500.0, 450.0])
    r = bf.optimize_beams(sc, q, method=method)
    d2 = ch.distances(q, sc.users_m, sc.altitude_m)[0] ** 2
    expected = math.log2(1 + sc.max_power_w * sc.ref_gain * sc.M / (d2 * sc.noise_w))
    assert_allclose(r.objective, expected, rtol=1e-6)
    # the beam is matched to the channel and uses the whole power
    h = ch.channels(q, sc.users_m, sc.M, sc.spacing_wavelengths, sc.altitude_m, sc.ref_gain)[0]
    corr = abs(np.vdot(h, r.w[0])) / (np.linalg.norm(h) * np.linalg.norm(r.w[0]))
    assert_allclose(corr, 1.0, rtol=1e-6)
    assert_allclose(ch.transmit_power(r.w, r.R), sc.max_power_w, rtol=1e-6)


def test_rank_one_reconstruction_keeps_objective_and_constraints(quick):
    ld = bf.location_data(quick, (500.0, 450.0))
    rng = np.random.default_rng(0)
    K, M = ld.g.shape
    B = rng.normal(size=(K + 1, M, 3)) + 1j * rng.normal(size=(K + 1, M, 3))
    X = np.einsum("kma,kna->kmn", B, B.conj())
    X /= np.trace(X, axis1=1, axis2=2).real.sum()                     # power 1 (scaled units)
    Ws, R = X[:K], X[K]
    w, R_bar = bf.rank_one_reconstruction(ld.g, Ws, R)
    assert np.linalg.eigvalsh(R_bar).min() >= -1e-12
    assert_allclose(bf.scaled_objective(ld, w, R_bar), bf.sdr._lifted_objective(ld, Ws, R), rtol=1e-6)
    G = Ws.sum(axis=0) + R
    assert_allclose(ch.beampattern_gains(ld.a, w, R_bar), ch.quadratic_forms(ld.a, G), rtol=1e-9)
    assert_allclose(ch.transmit_power(w, R_bar), 1.0, rtol=1e-9)
    # each rebuilt W_k carries the same power toward its own user
    assert_allclose(np.abs(np.einsum("km,km->k", ld.g.conj(), w)) ** 2,
                    np.einsum("km,kmn,kn->k", ld.g.conj(), Ws, ld.g).real, rtol=1e-9)


def test_rank_one_reconstruction_guards_unserved_users(quick):
    ld = bf.location_data(quick, (500.0, 450.0))
    K, M = ld.g.shape
    Ws = np.zeros((K, M, M), complex)
    Ws[1] = np.outer(ld.g[1], ld.g[1].conj()) / np.linalg.norm(ld.g[1]) ** 2
    w, R_bar = bf.rank_one_reconstruction(ld.g, Ws, np.zeros((M, M)))
    assert np.all(np.isfinite(w))
    assert_allclose(w[0], 0.0)
    assert_allclose(w[2], 0.0)
    assert_allclose(R_bar, 0.0, atol=1e-12)


def _check_constraints(sc, r):
    q = r.q
    a = ch.steering(q, sc.targets_m, sc.M, sc.spacing_wavelengths, sc.altitude_m)
    assert ch.transmit_power(r.w, r.R) <= sc.max_power_w * (1 + 1e-6)
    thr = ch.sensing_thresholds(q, sc.targets_m, sc.altitude_m, r.gamma)
    assert np.all(ch.beampattern_gains(a, r.w, r.R) >= thr * (1 - 1e-6))
    assert np.linalg.eigvalsh(r.R).min() >= -1e-9 * np.trace(r.R).real - 1e-18
    h = ch.channels(q, sc.users_m, sc.M, sc.spacing_wavelengths, sc.altitude_m, sc.ref_gain)
    assert_allclose(sc.alpha @ ch.rates(h, r.w, r.R, sc.noise_w), r.objective, rtol=1e-9)


#: |fast - sdr| / sdr allowed on the objective. README and benchmarks/RESULTS.md claim 0.001 %
#: (max 1.0e-5 over 50 cold paper.toml locations); on QUICK_POINTS fast ends 5.3e-6 .. 6.5e-6
#: below sdr (both Clarabel, relative gap 1e-8; the SCA stops at a relative gain of 1e-5).
FAST_SDR_RTOL = 1e-5
#: The iterates of the two methods, step by step: they solve the same surrogate to solver
#: accuracy, so the paths drift apart by at most 2.7e-4 (measured on QUICK_POINTS).
HISTORY_RTOL = 1e-3


@pytest.fixture(scope="module")
def fast_and_sdr(quick):
    """Both methods, cold, at every QUICK_POINTS location (0.5 s in all)."""
    return {q: (bf.optimize_beams(quick, q, method="fast"), bf.optimize_beams(quick, q, method="sdr"))
            for q in QUICK_POINTS}


@pytest.mark.parametrize("q", QUICK_POINTS)
def test_fast_matches_sdr_and_every_constraint_holds(quick, fast_and_sdr, q):
    fast, sdr = fast_and_sdr[q]
    assert (fast.method, sdr.method) == ("fast", "sdr")
    assert_allclose(fast.objective, sdr.objective, rtol=FAST_SDR_RTOL)      # both sides
    for r in (sdr, fast):
        _check_constraints(quick, r)
        assert np.all(np.diff(r.history) >= 0), r.history
        assert r.converged, r.status


@pytest.mark.parametrize("q", QUICK_POINTS)
def test_fast_follows_the_same_sca_iterates_as_sdr(fast_and_sdr, q):
    """Same surrogate, exactly equivalent cone: as many SCA steps, and the histories agree step
    by step. At the converged end a step's gain is at the solvers' accuracy (~1e-7 relative),
    so one method may record it as a hair of progress where the other sees a hair of loss (the
    same iteration count, one history entry more): that last entry must then be a gain below the
    stopping tolerance."""
    fast, sdr = fast_and_sdr[q]
    n = min(len(fast.history), len(sdr.history))
    assert n >= 4
    assert abs(len(fast.history) - len(sdr.history)) <= 1, (fast.history, sdr.history)
    assert fast.iterations == sdr.iterations
    assert_allclose(fast.history[:n], sdr.history[:n], rtol=HISTORY_RTOL)
    for r in (fast, sdr):
        tail_gain = np.diff(r.history[n - 1:])
        assert np.all(tail_gain <= bf.SCA_RTOL * abs(r.history[-1])), r.history


@pytest.mark.slow
@pytest.mark.parametrize("q", [(500.0, 450.0), (480.0, 520.0), (600.0, 400.0)])
def test_fast_matches_sdr_on_paper_locations(paper, q):
    sdr = bf.optimize_beams(paper, q, method="sdr")
    fast = bf.optimize_beams(paper, q, method="fast")
    assert_allclose(fast.objective, sdr.objective, rtol=FAST_SDR_RTOL)
    _check_constraints(paper, fast)
    _check_constraints(paper, sdr)


def test_fast_matches_sdr_on_a_paper_variant_with_six_antennas(paper):
    """Default-set representative of the slow paper.toml check: the paper's 8 users and 18
    sensing points with 6 antennas instead of 12 (sdr ~3 s instead of ~13 s per location).
    The stopping rule (relative gain < 1e-5) fires 2 steps apart here (19 vs 17 iterations),
    so only the end points are compared."""
    sc = paper.replace(antennas=6)
    q = (500.0, 450.0)
    sdr = bf.optimize_beams(sc, q, method="sdr")
    fast = bf.optimize_beams(sc, q, method="fast")
    assert_allclose(fast.objective, sdr.objective, rtol=FAST_SDR_RTOL)
    for r in (sdr, fast):
        _check_constraints(sc, r)
        assert r.converged, r.status


def _fail_fast_at(monkeypatch, where, name="step"):
    """Make the fast method's ``GramProgram.<name>`` raise SolverFailed at location ``where``
    only (as a solver failure or a bad factorisation would), and count the failures."""
    failures = []
    original = getattr(bf.GramProgram, name)

    def failing(self, *args, **kwargs):
        if np.allclose(self.ld.q, where):
            failures.append(tuple(self.ld.q))
            raise SolverFailed(f"injected failure of GramProgram.{name} at {tuple(self.ld.q)}")
        return original(self, *args, **kwargs)

    monkeypatch.setattr(bf.GramProgram, name, failing)
    return failures


@pytest.mark.parametrize("name", ["step", "beams"])
def test_fast_failure_at_a_location_falls_back_to_sdr(quick, fast_and_sdr, monkeypatch, caplog,
                                                       name):
    """A fast-method failure at a location (its first SCA step, or the final spectral factors)
    returns that location's sdr result, recorded as method "sdr"; other locations stay fast."""
    q, other = QUICK_POINTS[1], QUICK_POINTS[0]
    failures = _fail_fast_at(monkeypatch, q, name)
    with caplog.at_level("INFO", logger=bf.sca.log.name):
        r = bf.optimize_beams(quick, q, method="fast")
    assert failures                                          # the injected failure happened
    assert "falling back to sdr" in caplog.text
    assert r.method == "sdr"
    # exactly what sdr returns there, given the FP4 solution the fast method had computed (the
    # fallback reuses it) ...
    sdr = bf.optimize_beams(quick, q, method="sdr", sensing=bf.min_sensing_power(quick, q, "fast"))
    assert r.objective == sdr.objective and r.history == sdr.history
    assert np.array_equal(r.w, sdr.w) and np.array_equal(r.R, sdr.R)
    # ... which is sdr's own cold result up to the FP4 solve's accuracy
    assert_allclose(r.objective, fast_and_sdr[q][1].objective, rtol=1e-8)
    _check_constraints(quick, r)
    untouched = bf.optimize_beams(quick, other, method="fast")
    assert untouched.method == "fast"
    assert_allclose(untouched.objective, fast_and_sdr[other][0].objective, rtol=1e-12)


def test_polynomial_iterate_evaluates_like_the_beams(quick):
    """The fast method's iterate (beampattern polynomials) gives the rates, power and gains that
    channel.py computes from the beams themselves."""
    ld = bf.location_data(quick, (480.0, 520.0))
    prog = bf.GramProgram(quick, ld)
    rng = np.random.default_rng(3)
    K, M = ld.g.shape
    w = 0.3 * (rng.normal(size=(K, M)) + 1j * rng.normal(size=(K, M)))
    B = rng.normal(size=(M, 2)) + 1j * rng.normal(size=(M, 2))
    R = 0.05 * B @ B.conj().T
    Th = prog.theta(w, R)
    assert_allclose(prog.objective(Th), bf.scaled_objective(ld, w, R), rtol=1e-12)
    assert_allclose(Th[:, 0].sum(), ch.transmit_power(w, R), rtol=1e-12)
    assert_allclose(prog.Bt @ Th.sum(axis=0), ch.beampattern_gains(ld.a, w, R), rtol=1e-10)
    # and the beams factored back out of the polynomials give the same objective
    wf, Rf = prog.beams(Th)
    assert_allclose(bf.scaled_objective(ld, wf, Rf), prog.objective(Th), rtol=1e-9)


#: Both steps are interior-point solves with a relative gap tolerance of 1e-8 (conic.py); their
#: surrogate values, and the multiplier the bound uses, are that accurate, not more.
_SOLVER_SLACK = 1e-7


def _surrogate(prog, Th0, Th):
    """SDR5.l's objective (eqs 19-21) at Th, linearised at Th0, summed over every row."""
    P0 = prog.Bu @ Th0.T
    K = prog.K
    y = 1.0 + P0.sum(axis=1) - np.diag(P0[:, :K])
    b = prog.ld.alpha * ch.LOG2E / y
    interference = sum(b[k] * prog.Bu[k] @ (Th.sum(axis=0) - Th[k]) for k in range(K))
    return float(ch.LOG2E * prog.ld.alpha @ np.log(1.0 + prog.Bu @ Th.sum(axis=0)) - interference)


def test_reduced_step_certificate_bounds_what_a_full_step_gains(quick):
    """Lagrange duality: with a served user's beam frozen at zero, the certificate flags that
    beam, and the full SCA step beats the reduced one by no more than its bound."""
    q = (480.0, 520.0)
    r = bf.optimize_beams(quick, q)
    assert np.all(np.linalg.norm(r.w[:2], axis=1) > 0)          # users 0 and 1 are served
    ld = bf.location_data(quick, q)
    P = quick.max_power_w
    w, R = r.w / math.sqrt(P), r.R / P
    R = R + np.outer(w[0], w[0].conj())              # user 0's beam becomes sensing power:
    w = w.copy()                                     # same gains and power, user 0 unserved
    w[0] = 0.0
    prog = bf.GramProgram(quick, ld)
    Th0 = prog.theta(w, R)
    reduced = prog.step(Th0)
    assert prog.last_reduced
    bound, add = prog.certificate(tol=0.0)
    full = prog.step(Th0, full=True)
    gain = _surrogate(prog, Th0, full) - _surrogate(prog, Th0, reduced)
    assert add[0] and bound > 1e-3
    assert gain > 1e-3                               # freezing user 0 was a real loss ...
    assert gain <= bound + _SOLVER_SLACK * r.objective   # ... and the bound covers it


def test_a_frozen_beam_that_could_gain_is_brought_back(quick):
    """Warm-started with a served user's beam turned into sensing power, the reduced steps
    cannot serve that user; the certificate sends the beam back into the solve and the run
    recovers the cold optimum instead of stopping at the reduced problem's fixed point."""
    q = (480.0, 520.0)
    cold = bf.optimize_beams(quick, q)
    w, R = cold.w.copy(), cold.R + np.outer(cold.w[0], cold.w[0].conj())
    w[0] = 0.0
    r = bf.optimize_beams(quick, q, warm=(w, R))
    assert r.history[0] < cold.objective * (1 - 1e-3)       # the start really is worse
    assert r.objective >= cold.objective * (1 - 1e-5)
    assert np.linalg.norm(r.w[0]) ** 2 > 0.1 * quick.max_power_w
    _check_constraints(quick, r)


def test_certificate_confirms_a_converged_point(quick):
    """At the returned optimum a reduced step leaves nothing for the frozen beams to gain."""
    q = (500.0, 450.0)                               # one user served of three
    r = bf.optimize_beams(quick, q)
    ld = bf.location_data(quick, q)
    prog = bf.GramProgram(quick, ld)
    Th0 = prog.theta(r.w / math.sqrt(quick.max_power_w), r.R / quick.max_power_w)
    reduced = prog.step(Th0)
    assert prog.last_reduced
    bound, add = prog.certificate(tol=bf.SCA_RTOL * r.objective)
    assert bound <= bf.SCA_RTOL * r.objective and not add.any()
    full = prog.step(Th0, full=True)
    assert _surrogate(prog, Th0, full) - _surrogate(prog, Th0, reduced) <= \
        bound + _SOLVER_SLACK * r.objective


def test_comm_only_beats_isac_and_ignores_sensing(quick):
    q = (500.0, 450.0)
    isac = bf.optimize_beams(quick, q)
    comm = bf.optimize_beams(quick, q, design="comm-only")
    assert comm.objective >= isac.objective * (1 - 1e-6)
    assert comm.gamma == 0.0
    assert_allclose(np.trace(comm.R).real, 0.0, atol=1e-6 * quick.max_power_w)


def test_sensing_only_is_the_max_min_beampattern(quick):
    q = np.array([500.0, 520.0])
    r = bf.optimize_beams(quick, q, design="sensing-only")
    a = ch.steering(q, quick.targets_m, quick.M, quick.spacing_wavelengths, quick.altitude_m)
    d2 = ch.distances(q, quick.targets_m, quick.altitude_m) ** 2
    ratio = ch.quadratic_forms(a, r.R) / d2
    assert_allclose(ratio.min(), r.gamma_max, rtol=1e-6)
    assert_allclose(np.trace(r.R).real, quick.max_power_w, rtol=1e-6)
    assert_allclose(r.w, 0.0)
    # no covariance of the same power does better: compare with random PSD matrices
    rng = np.random.default_rng(5)
    for _ in range(50):
        B = rng.normal(size=(quick.M, 2)) + 1j * rng.normal(size=(quick.M, 2))
        X = B @ B.conj().T
        X *= quick.max_power_w / np.trace(X).real
        assert (ch.quadratic_forms(a, X) / d2).min() <= r.gamma_max * (1 + 1e-9)


@pytest.mark.parametrize("q", [(500.0, 450.0), (300.0, 250.0), (500.0, 600.0)])
def test_gamma_max_agrees_between_formulations(quick, q):
    assert_allclose(bf.min_sensing_power(quick, q, "fast").gamma_max,
                    bf.min_sensing_power(quick, q, "sdr").gamma_max, rtol=1e-5)


def test_infeasible_location_reports_largest_gamma_and_where(quick):
    q = (300.0, 250.0)
    gmax = bf.min_sensing_power(quick, q).gamma_max
    assert gmax < quick.gamma
    with pytest.raises(InfeasibleProblem) as info:
        bf.optimize_beams(quick, q)
    err = info.value
    assert_allclose(err.gamma_max, gmax, rtol=1e-9)
    assert err.where_m == (300.0, 250.0)
    assert f"{10 * math.log10(gmax):.2f} dB" in str(err)
    assert "(300.0, 250.0)" in str(err)


def test_warm_start_from_a_neighbour_is_feasible_and_cheaper(quick):
    """A warm start keeps the neighbour's served users (its local optimum), costs fewer SCA
    iterations, and never ends below the warm point itself."""
    a = bf.optimize_beams(quick, (500.0, 450.0))
    cold = bf.optimize_beams(quick, (505.0, 455.0))
    warm = bf.optimize_beams(quick, (505.0, 455.0), warm=(a.w, a.R))
    _check_constraints(quick, warm)
    assert warm.iterations < cold.iterations
    ld = bf.location_data(quick, (505.0, 455.0))
    start = bf.scaled_objective(ld, a.w / math.sqrt(quick.max_power_w), a.R / quick.max_power_w)
    assert warm.history[0] >= start * (1 - 1e-6)
    assert np.all(np.diff(warm.history) >= 0)


def test_solve_beams_returns_a_consistent_one_slot_solution(quick, tmp_path):
    sol = solve_beams(quick, (500.0, 450.0))
    assert sol.N == 1 and sol.mode == "hover"
    assert sol.violations() == []
    sol.save(tmp_path)
    back = Solution.load(tmp_path)
    rates, gains, thr = back.recompute()
    assert_allclose(rates, back.rates)
    assert_allclose(gains, back.gains)
    assert_allclose(thr, back.thresholds)
    assert_allclose(back.avg_weighted_sum_rate, sol.avg_weighted_sum_rate)


@pytest.mark.parametrize("q", QUICK_POINTS)
def test_dynamics_aware_sca_steps_skip_iterative_refinement_and_keep_the_optimum(quick, q,
                                                                               sca_attempts_seen):
    """A dynamics-aware scenario's SCA steps solve with the first attempt's iterative refinement
    off (location.solver_attempts, conic.UNREFINED_FIRST_ATTEMPTS: only that key differs); the paper's
    kinematic scenario keeps conic.SOLVER_ATTEMPTS, the very object (its floats unchanged). From
    the same cold start both reach the same optimum within the SCA's stop, every constraint
    holds by the channel model, and the objective never decreases."""
    from isac_mission import conic

    assert [{k: v for k, v in a.items() if k != "iterative_refinement_enable"}
            for a in conic.UNREFINED_FIRST_ATTEMPTS] == list(conic.SOLVER_ATTEMPTS)
    assert conic.UNREFINED_FIRST_ATTEMPTS[0]["iterative_refinement_enable"] is False
    dyn = quick.replace(max_accel_mps2=3.0)
    seen = sca_attempts_seen
    kin_r = bf.optimize_beams(quick, q, method="fast")
    assert seen and all(a is conic.SOLVER_ATTEMPTS for a in seen)
    seen.clear()
    dyn_r = bf.optimize_beams(dyn, q, method="fast")
    assert seen and all(a is conic.UNREFINED_FIRST_ATTEMPTS for a in seen)
    assert dyn_r.converged, dyn_r.status
    assert np.all(np.diff(dyn_r.history) >= 0), dyn_r.history
    _check_constraints(dyn, dyn_r)
    assert_allclose(dyn_r.objective, kin_r.objective, rtol=10 * bf.SCA_RTOL)


@pytest.mark.parametrize("q", QUICK_POINTS)
def test_dynamics_aware_sensing_sdp_keeps_gamma_max(quick, q):
    """The sensing SDP (P9 / FP4) of a dynamics-aware scenario solves with the same settings as
    its SCA steps (location.solver_attempts: iterative refinement off) and gives the same
    Gamma_max(q) and the same exactly-met unit thresholds as the kinematic scenario's; within a
    plan's shared solves each scenario remembers its own result."""
    from isac_mission import conic
    from isac_mission.beams import sensing

    dyn = quick.replace(max_accel_mps2=3.0)
    assert sensing.solver_attempts(dyn) is conic.UNREFINED_FIRST_ATTEMPTS
    assert sensing.solver_attempts(quick) is conic.SOLVER_ATTEMPTS
    with sensing.shared_solves():
        kin_r = sensing.min_sensing_power(quick, q)
        dyn_r = sensing.min_sensing_power(dyn, q)
        assert sensing.known_sensing(dyn, q) is dyn_r
        assert sensing.known_sensing(quick, q) is kin_r
    assert_allclose(dyn_r.gamma_max, kin_r.gamma_max, rtol=1e-7)
    a = ch.steering(np.asarray(q, float), dyn.targets_m, dyn.M, dyn.spacing_wavelengths,
                    dyn.altitude_m)
    d2 = ch.distances(np.asarray(q, float), dyn.targets_m, dyn.altitude_m) ** 2
    assert_allclose((ch.quadratic_forms(a, dyn_r.R_unit) / d2).min(), 1.0, rtol=1e-9)


def test_a_slots_warm_start_that_misses_its_sensing_rows_is_linearised_as_it_is(paper):
    """optimize_beams(linearise_warm=True) (the slots of a dynamics-aware plan's trial rounds):
    the last round's beams 8 m away miss this position's sensing rows; the first SCA step is
    linearised at them as they are (counted in ``iterations``), the result meets power and
    sensing by the channel model with an objective at least the repaired start's SCA's within
    its stop, and the objective history never decreases. Beams that meet every row are not
    touched (the same floats as without)."""
    from isac_mission.beams.fast import unrepaired_warm
    from isac_mission.beams.location import location_data

    q1, q2 = np.array([500.0, 500.0]), np.array([508.0, 497.0])
    a = bf.optimize_beams(paper, q1, rtol=1e-4)
    ld = location_data(paper, q2, paper.gamma)
    assert unrepaired_warm(ld, (a.w, a.R), paper.max_power_w) is not None   # misses a row
    plain = bf.optimize_beams(paper, q2, warm=(a.w, a.R), rtol=1e-4)
    lin = bf.optimize_beams(paper, q2, warm=(a.w, a.R), rtol=1e-4, linearise_warm=True)
    assert lin.objective >= plain.objective * (1 - 1e-3)
    assert lin.iterations >= 2 and np.all(np.diff(lin.history) >= 0)
    _check_constraints(paper, lin)
    own = (plain.w, plain.R)
    assert unrepaired_warm(ld, own, paper.max_power_w) is None
    x = bf.optimize_beams(paper, q2, warm=own, rtol=1e-4, linearise_warm=True)
    y = bf.optimize_beams(paper, q2, warm=own, rtol=1e-4)
    assert np.array_equal(x.w, y.w) and np.array_equal(x.R, y.R) and x.iterations == y.iterations
