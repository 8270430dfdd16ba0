"""Disturbances in sitl-mock: steady wind, gusts, GPS error of the estimate, and PX4's
position/velocity loops with finite bandwidth, so that wind shows up as tracking error.

Pure-vehicle tests step :class:`sitl_mock.vehicle.Vehicle` in simulated time; the link tests run
a real sitl-mock subprocess over UDP on 127.0.0.1.
"""

from __future__ import annotations

import math
import random
import subprocess
import sys
import time

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from conftest_sitl import HOME, Gcs, free_udp_port, sitl  # noqa: F401
from conftest_sitl import mavlink
from sitl_mock.control import constrain_xy
from sitl_mock.disturbance import Disturbances, GaussMarkov, dryden_tau_s, wind_from
from sitl_mock.geo import LocalFrame
from sitl_mock.params import Params
from sitl_mock.vehicle import Vehicle

FRAME = LocalFrame(*HOME)
DT = 0.02


def hovering(params: Params, seed: int = 0, alt: float = 20.0) -> Vehicle:
    """A vehicle that took off in still air and holds at ``alt`` (AUTO.LOITER)."""
    v = Vehicle(FRAME, params, seed=seed)
    v.arm()
    assert v.takeoff(alt)[0] == mavlink.MAV_RESULT_ACCEPTED
    while v.t < 60.0:
        v.step(DT)
    assert abs(v.pos[2] - alt) < 1.0 and not v.on_ground
    return v


def fly(v: Vehicle, seconds: float) -> np.ndarray:
    """Step ``v``; returns rows (t, true e, true n, estimated e, estimated n)."""
    rows = []
    for _ in range(int(round(seconds / DT))):
        v.step(DT)
        rows.append((v.t, v.true_pos[0], v.true_pos[1], v.pos[0], v.pos[1]))
    return np.array(rows)


# ----------------------------------------------------------------------------- the processes
def test_gauss_markov_has_its_stated_deviation_and_correlation_time():
    gm = GaussMarkov(random.Random(3), dims=1)
    tau, dt, sigma = 1.0, 0.1, 2.0
    x = np.array([gm.step(dt, tau, sigma)[0] for _ in range(200_000)])
    assert_allclose(x.std(), sigma, rtol=0.03)
    lag = int(tau / dt)
    rho = np.corrcoef(x[:-lag], x[lag:])[0, 1]
    assert_allclose(rho, math.exp(-1.0), atol=0.02)


def test_wind_direction_is_where_it_blows_from_as_px4_sih():
    # from the east: SIH_WIND_E = +5 (SIH adds the wind to the ground velocity to get the
    # apparent one), the air moves west
    n, e = wind_from(5.0, 90.0)
    assert_allclose((n, e), (0.0, 5.0), atol=1e-12)
    p = Params(SIH_WIND_N=n, SIH_WIND_E=e)
    assert_allclose(Disturbances(p).steady_enu(), (-5.0, 0.0), atol=1e-12)
    assert_allclose(wind_from(8.0, 225.0), (-8 / math.sqrt(2), -8 / math.sqrt(2)), atol=1e-12)


def test_dryden_time_constant_is_the_mil_spec_length_over_airspeed():
    # h = 100 m = 328.084 ft: L_u = h / (0.177 + 0.000823 h)^1.2 = 862.6 ft = 262.9 m (by hand)
    h_ft = 100.0 / 0.3048
    l_u_m = h_ft / (0.177 + 0.000823 * h_ft) ** 1.2 * 0.3048
    assert_allclose(l_u_m, 262.9, rtol=1e-3)
    assert_allclose(dryden_tau_s(100.0, 10.0), l_u_m / 10.0, rtol=1e-12)


def test_gps_error_has_the_stated_deviation():
    p = Params(MOCK_GPS_NOISE=0.5)
    d = Disturbances(p, seed=7)
    err = []
    for _ in range(250_000):  # 5000 s: ~80 bias correlation times
        d.step(DT, 20.0, (0.0, 0.0))
        err.append(d.gps_err_en)
    err = np.array(err)
    assert_allclose(err.std(axis=0), [0.5, 0.5], rtol=0.15)


def test_disturbances_are_seeded_and_deterministic():
    p = Params(SIH_WIND_N=4.0, MOCK_GUST_SPD=3.0, MOCK_GPS_NOISE=0.5)
    a = fly(hovering(p, seed=11), 30.0)
    b = fly(hovering(Params(SIH_WIND_N=4.0, MOCK_GUST_SPD=3.0, MOCK_GPS_NOISE=0.5), seed=11), 30.0)
    c = fly(hovering(Params(SIH_WIND_N=4.0, MOCK_GUST_SPD=3.0, MOCK_GPS_NOISE=0.5), seed=12), 30.0)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a[:, 1:] - c[:, 1:]).max() > 0.05


# ----------------------------------------------------------------------------- the loops
def test_constrain_xy_gives_the_position_term_priority():
    assert_allclose(constrain_xy((3.0, 0.0), (0.0, 4.0), 10.0), (3.0, 4.0))
    assert_allclose(constrain_xy((3.0, 0.0), (0.0, 8.0), 5.0), (3.0, 4.0))  # |(3, 8 s)| = 5 -> s = 1/2
    assert_allclose(constrain_xy((12.0, 0.0), (0.0, 8.0), 5.0), (5.0, 0.0))


def test_steady_wind_step_matches_the_linear_closed_loop():
    """A northerly of 6 m/s switched on in a hover pushes the vehicle south; the peak error and
    its decay match the continuous-time closed loop of PX4's P position / PID velocity loops
    with linear drag, integrated independently by scipy."""
    p = Params()
    v = hovering(p)
    n0 = v.true_pos[1]
    p.set("SIH_WIND_N", 6.0)
    track = fly(v, 60.0)
    err_n = track[:, 2] - n0
    kp, kv, ki, kd, k = (p[n] for n in ("MPC_XY_P", "MPC_XY_VEL_P_ACC", "MPC_XY_VEL_I_ACC", "MPC_XY_VEL_D_ACC", "MOCK_DRAG"))
    w = -6.0  # the air moves south

    def rhs(t, s):
        x, vel, integ = s
        e = -kp * x - vel
        acc = (kv * e + integ + k * (w - vel)) / (1.0 + kd)  # D on the error: -kd * acc
        return [vel, acc, ki * e]

    sol = solve_ivp(rhs, (0.0, 61.0), [0.0, 0.0, 0.0], t_eval=track[:, 0] - track[0, 0] + DT, rtol=1e-9, atol=1e-12)
    peak = err_n.min()
    assert peak < -0.5, "the wind shows up as tracking error"
    assert_allclose(peak, sol.y[0].min(), rtol=0.03)
    assert_allclose(err_n, sol.y[0], atol=0.03)
    assert abs(err_n[-1]) < 0.1, "the integrator removes a steady wind's error"


def test_gusts_make_tracking_error_grow_with_intensity():
    rms = []
    for gust in (1.0, 3.0):
        v = hovering(Params())
        e0, n0 = v.true_pos[0], v.true_pos[1]
        v.params.set("MOCK_GUST_SPD", gust)
        tr = fly(v, 300.0)
        rms.append(math.sqrt(np.mean((tr[:, 1] - e0) ** 2 + (tr[:, 2] - n0) ** 2)))
    assert rms[0] > 0.05
    assert_allclose(rms[1] / rms[0], 3.0, rtol=0.15)  # a linear loop: error proportional to the gust


def test_telemetry_estimate_is_truth_plus_gps_error_and_the_loop_flies_the_estimate():
    p = Params()
    v = hovering(p)
    p.set("MOCK_GPS_NOISE", 1.0)
    e0 = v.pos[0]
    tr = fly(v, 120.0)
    assert_allclose(np.subtract(v.pos[:2], v.true_pos[:2]), v.dist.gps_err_en, atol=1e-12)
    assert np.abs(tr[:, 3] - tr[:, 1]).max() > 0.3, "the estimate is not the truth"
    # the controller holds the *estimate* near the set-point; the truth wanders with the bias
    assert np.abs(tr[-500:, 3] - e0).mean() < np.abs(tr[-500:, 1] - e0).mean()


# ----------------------------------------------------------------------------- command line and link
@pytest.mark.parametrize("args, field", [
    (["--wind-mps", "-1"], "--wind-mps"),
    (["--wind-mps", "nan"], "--wind-mps"),
    (["--gust-model", "von-karman"], "--gust-model"),
    (["--gps-noise-m", "inf"], "--gps-noise-m"),
])
def test_bad_disturbance_flags_exit_2_naming_the_flag(args, field):
    r = subprocess.run([sys.executable, "-m", "sitl_mock", "--connect", f"udpin:127.0.0.1:{free_udp_port()}", *args],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0], r.stderr


def test_flags_set_parameters_and_true_position_is_reported_labelled(sitl):
    mock = sitl("--wind-mps", "5", "--wind-dir-deg", "90", "--gps-noise-m", "3", "--seed", "4")
    with Gcs(mock.port) as gcs:
        gcs.connect()
        gcs.mav.param_request_read_send(1, 1, b"SIH_WIND_E", -1)
        m = gcs.recv("PARAM_VALUE", 3.0, cond=lambda m: m.param_id == "SIH_WIND_E")
        assert_allclose(m.param_value, 5.0, rtol=1e-6)
        gcs.mav.param_set_send(1, 1, b"MOCK_GUST_SPD", 2.5, mavlink.MAV_PARAM_TYPE_REAL32)
        m = gcs.recv("PARAM_VALUE", 3.0, cond=lambda m: m.param_id == "MOCK_GUST_SPD")
        assert_allclose(m.param_value, 2.5)
        truth = gcs.recv("DEBUG_VECT", 3.0, cond=lambda m: m.name == "TRUE_NED")
        est = gcs.recv("LOCAL_POSITION_NED", 3.0)
        assert truth is not None and est is not None
        assert_allclose((truth.x, truth.y, truth.z), (0.0, 0.0, 0.0), atol=1e-9)  # on the ground at home
        assert math.hypot(est.x, est.y) > 0.01, "telemetry reports the noisy estimate"
