"""Seeded, deterministic disturbances: steady wind, gusts, and the GPS error of the estimate.

Everything is a function of *simulated* time and the seed: two runs with the same seed and the
same parameters draw the same sequence at every physics step, whatever the wall clock does.

Wind (horizontal, ENU)
    Steady part from PX4 SIH's parameters ``SIH_WIND_N`` / ``SIH_WIND_E`` (m/s).  As in PX4's
    ``simulator_sih`` (``_v_apparent_N = _v_N + _v_wind_N``) they are the components of the
    direction the wind blows *from*: ``SIH_WIND_N = 5`` is a 5 m/s northerly, the air moving
    south.  ``sitl-mock --wind-mps S --wind-dir-deg D`` (D = the direction it blows from,
    degrees from north, clockwise) sets ``SIH_WIND_N = S cos D``, ``SIH_WIND_E = S sin D``.

Gusts (mock-only parameters; PX4 v1.14-v1.16 has no gust parameter)
    ``MOCK_GUST_SPD`` (m/s, the standard deviation of each horizontal gust component) and
    ``MOCK_GUST_MODEL``: 0 = first-order Gauss-Markov with correlation time ``MOCK_GUST_TAU``
    (s); 1 = Dryden, whose longitudinal spectrum is exactly a first-order process with time
    constant L_u / V (MIL-F-8785C low altitude: L_u = h / (0.177 + 0.000823 h)^1.2, h and L_u
    in feet, h clamped to [10, 1000] ft; V the airspeed, at least 1 m/s), applied to both
    horizontal axes.  Discretisation is exact for a first-order process:
    x <- a x + sigma sqrt(1 - a^2) xi, a = exp(-dt / tau), xi ~ N(0, 1).

GPS error of the position estimate (mock-only parameter ``MOCK_GPS_NOISE``, m)
    Per horizontal axis, the estimate = truth + slow bias + fast noise, each a first-order
    Gauss-Markov process of standard deviation ``MOCK_GPS_NOISE / sqrt(2)`` (so the total error
    has standard deviation ``MOCK_GPS_NOISE``), with time constants ``GPS_BIAS_TAU_S`` (60 s, the
    slow GNSS bias random walk) and ``GPS_NOISE_TAU_S`` (0.2 s, GPS noise after the
    estimator's filtering; white noise at every physics step would be nothing an EKF
    outputs).  The vertical estimate is exact (baro-aided; not modelled).
"""

from __future__ import annotations

import math
import random

#: Gust model names and their MOCK_GUST_MODEL values.
GUST_MODELS = {"gauss-markov": 0, "dryden": 1}
GPS_BIAS_TAU_S = 60.0
GPS_NOISE_TAU_S = 0.2
FT = 0.3048


def wind_from(speed_mps: float, from_deg: float) -> tuple[float, float]:
    """(SIH_WIND_N, SIH_WIND_E) of a wind of ``speed_mps`` blowing from ``from_deg`` (from north)."""
    d = math.radians(from_deg)
    return speed_mps * math.cos(d), speed_mps * math.sin(d)


def dryden_tau_s(alt_m: float, airspeed_mps: float) -> float:
    """Time constant L_u / V of the Dryden longitudinal gust (MIL-F-8785C, low altitude)."""
    h_ft = min(max(alt_m / FT, 10.0), 1000.0)
    l_u_m = h_ft / (0.177 + 0.000823 * h_ft) ** 1.2 * FT
    return l_u_m / max(airspeed_mps, 1.0)


class GaussMarkov:
    """First-order Gauss-Markov process, per axis, exactly discretised; stationary from the start."""

    def __init__(self, rng: random.Random, dims: int = 2):
        self._rng = rng
        self._z = [rng.gauss(0.0, 1.0) for _ in range(dims)]  # in units of sigma

    def step(self, dt: float, tau_s: float, sigma: float) -> list[float]:
        a = math.exp(-dt / max(tau_s, 1e-6))
        b = math.sqrt(max(1.0 - a * a, 0.0))
        self._z = [a * z + b * self._rng.gauss(0.0, 1.0) for z in self._z]
        return [sigma * z for z in self._z]


class Disturbances:
    """Wind (steady + gusts) and GPS error, advanced once per physics step.

    ``wind_enu`` is the velocity of the air (where it blows *to*), east and north, m/s;
    ``gps_err_en`` the error of the position estimate, east and north, m.  Each process has its
    own generator derived from the seed, so changing one parameter does not change the others'
    draws."""

    def __init__(self, params, seed: int | None = None):
        self.params = params
        s = 0 if seed is None else int(seed)
        self._gust = GaussMarkov(random.Random(f"sitl-mock gust {s}"))
        self._bias = GaussMarkov(random.Random(f"sitl-mock gps bias {s}"))
        self._noise = GaussMarkov(random.Random(f"sitl-mock gps noise {s}"))
        self.gust_enu = [0.0, 0.0]
        self.gps_err_en = [0.0, 0.0]
        self.wind_enu = list(self.steady_enu())

    def steady_enu(self) -> tuple[float, float]:
        """The steady wind's air velocity (east, north), m/s."""
        p = self.params
        return -p["SIH_WIND_E"], -p["SIH_WIND_N"]

    @property
    def active(self) -> bool:
        p = self.params
        return any(p[n] != 0.0 for n in ("SIH_WIND_N", "SIH_WIND_E", "MOCK_GUST_SPD", "MOCK_GPS_NOISE"))

    def step(self, dt: float, alt_m: float, vel_en: tuple[float, float]) -> None:
        p = self.params
        steady = self.steady_enu()
        sigma = p["MOCK_GUST_SPD"]
        if int(p["MOCK_GUST_MODEL"]) == GUST_MODELS["dryden"]:
            air = math.hypot(vel_en[0] - steady[0], vel_en[1] - steady[1])
            tau = dryden_tau_s(alt_m, air)
        else:
            tau = p["MOCK_GUST_TAU"]
        self.gust_enu = self._gust.step(dt, tau, sigma)
        self.wind_enu = [steady[0] + self.gust_enu[0], steady[1] + self.gust_enu[1]]
        s = p["MOCK_GPS_NOISE"] / math.sqrt(2.0)
        bias = self._bias.step(dt, GPS_BIAS_TAU_S, s)
        noise = self._noise.step(dt, GPS_NOISE_TAU_S, s)
        self.gps_err_en = [bias[0] + noise[0], bias[1] + noise[1]]
