"""The per-location problem (P3) shared by the beamforming methods: scaled data, results,
the feasibility repair and the starting point.

Everything is in scaled units: channels g_k = h_k sqrt(P_max) / sigma (noise 1), beams
w / sqrt(P_max), R_s / P_max (power budget 1), thresholds Gamma d^2 / P_max.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import numpy as np

from ..conic import SOLVER_ATTEMPTS, UNREFINED_FIRST_ATTEMPTS, psd_part
from ..model import channel
from ..model.scenario import Scenario


def solver_attempts(sc: Scenario) -> tuple[dict, ...]:
    """The conic solver's settings for the beam problems at scenario ``sc`` (the SCA steps of
    :mod:`fast` and :mod:`segment`, the sensing SDP of :mod:`sensing`).

    Dynamics-aware plans (``max_accel_mps2`` set) use
    :data:`conic.UNREFINED_FIRST_ATTEMPTS`: their plan time is a goal (issue 13) and the
    beams they fly are re-optimised along the predicted flight anyway. The paper's kinematic
    model keeps :data:`conic.SOLVER_ATTEMPTS`, the settings its figures and reference numbers
    (benchmarks/figures, tests/data) were computed with, so that they reproduce to the float.
    """
    return UNREFINED_FIRST_ATTEMPTS if sc.max_accel_mps2 is not None else SOLVER_ATTEMPTS


#: A beamforming method (``--method``): see :mod:`isac_mission.beams.sca`; ``auto`` is resolved
#: by :func:`resolve_method` (the one place that decides).
Method = Literal["fast", "sdr", "columns", "auto"]
METHODS = ("fast", "sdr", "columns", "auto")
#: ``auto`` uses the columns method (:mod:`beams.columns`) from this many antennas on and fast
#: below: measured crossover (benchmarks/RESULTS.md "Large arrays"); M <= 20 (the paper's
#: range) keeps the fast method's numbers unchanged.
AUTO_COLUMNS_FROM_M = 24


def resolve_method(method: str, antennas: int) -> str:
    """``auto`` -> "columns" for antennas >= AUTO_COLUMNS_FROM_M, else "fast"; others as given."""
    if method == "auto":
        return "columns" if antennas >= AUTO_COLUMNS_FROM_M else "fast"
    return method
#: A per-location design: P3 with Gamma, P3 with Gamma = 0, P9 (R_s only).
Design = Literal["isac", "comm-only", "sensing-only"]
#: The designs of one location's beams; the hover designs of P1 too.
BEAM_DESIGNS = ("isac", "comm-only", "sensing-only")

#: Thresholds are enforced this much tighter inside the solver, so that its feasibility
#: tolerance never shows up as a violation when constraints are recomputed.
THRESHOLD_MARGIN = 1e-7
#: A repair aims this much (relative) above the thresholds (see ``_repair``).
REPAIR_MARGIN = 1e-9


# ---------------------------------------------------------------------------------------------
# Location data (scaled)
# ---------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True, eq=False)
class LocationData:
    """Everything the per-location problems need, in scaled units.

    g : (K, M) complex   h_k sqrt(P_max) / sigma
    a : (J, M) complex   steering vectors toward the sensing points
    d2 : (J,) float      squared distances d^2(q, m_j) [m^2]
    t : (J,) float       scaled thresholds Gamma d^2 / P_max (0 without sensing)
    alpha : (K,) float
    """

    q: np.ndarray
    g: np.ndarray
    a: np.ndarray
    d2: np.ndarray
    t: np.ndarray
    alpha: np.ndarray
    gamma: float
    max_power_w: float

    @property
    def sensing(self) -> bool:
        return self.gamma > 0


def location_data(sc: Scenario, q, gamma: float | None = None) -> LocationData:
    """Scaled problem data at horizontal location ``q`` (2,) [m]."""
    q = np.asarray(q, dtype=float).reshape(2)
    gamma = sc.gamma if gamma is None else float(gamma)
    h = sc.channel.user_channels(q)
    a = sc.channel.target_steering(q)
    d2 = sc.channel.target_distances(q) ** 2
    g = h * math.sqrt(sc.max_power_w / sc.noise_w)
    return LocationData(q=q, g=g, a=a, d2=d2, t=gamma * d2 / sc.max_power_w,
                        alpha=sc.alpha.astype(float), gamma=gamma, max_power_w=sc.max_power_w)


def scaled_objective(ld: LocationData, w: np.ndarray, R: np.ndarray) -> float:
    """sum_k alpha_k r_k [bps/Hz] for scaled beams (the objective of P3)."""
    return float(ld.alpha @ channel.rates(ld.g, w, R, 1.0))


# ---------------------------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True, eq=False)
class BeamResult:
    """Beams at one location (physical units) and how the iteration went.

    w : (K, M) complex [sqrt(W)];  R : (M, M) complex [W]
    objective : weighted sum rate [bps/Hz] (P9 value for sensing-only)
    history : objective after each iteration, history[0] = starting point
    status : "converged" | "max_iterations" | "stalled" (the solver could not improve further)
    """

    q: np.ndarray
    w: np.ndarray
    R: np.ndarray
    objective: float
    history: tuple
    iterations: int
    converged: bool
    status: str
    method: str
    design: str
    gamma: float
    gamma_max: float
    solve_s: float
    #: Multipliers of the sensing constraints a_j^H G a_j - Gamma d_j^2 >= 0 at the returned
    #: beams (J,) [bps/Hz per W], from the last SCA solve (at a converged point, the KKT
    #: multipliers of P3); None without sensing constraints. dV/dq of the optimal value adds
    #: sum_j lambda_j d(a_j^H G a_j - Gamma d_j^2)/dq to the fixed-beam gradient.
    sensing_dual: np.ndarray | None = None


# ---------------------------------------------------------------------------------------------
# Feasibility helpers (scaled units)
# ---------------------------------------------------------------------------------------------

def within_power(w: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Scaled beams (w, R) with R made PSD and scaled down to power <= 1 (the first part of
    :func:`_repair`, which the sensing rows then check)."""
    R = psd_part(R)
    p = channel.transmit_power(w, R)
    if p > 1.0:
        w, R = w / math.sqrt(p), R / p
    return w, R


def _repair(ld: LocationData, w: np.ndarray, R: np.ndarray,
            R_full: np.ndarray | None) -> tuple[np.ndarray, np.ndarray] | None:
    """Make (w, R) exactly feasible: R PSD, power <= 1, gains >= t. None if it cannot.

    Power is fixed by scaling; a gain shortfall by mixing with the full-power sensing covariance
    R_full (gains linear in (w w^H, R): (1 - theta) old + theta R_full meets every threshold for
    the smallest theta that fixes the worst point). Solver outputs need theta ~ 1e-8; warm starts
    from a neighbouring location may need more.
    """
    w, R = within_power(w, R)
    if not ld.sensing:
        return w, R
    gains = channel.beampattern_gains(ld.a, w, R)
    short = gains < ld.t
    if not np.any(short):
        return w, R
    if R_full is None:
        return None
    theta = _sensing_mix(gains, channel.quadratic_forms(ld.a, R_full), ld.t)
    if theta is None:
        return None
    w2, R2 = w * math.sqrt(1 - theta), (1 - theta) * R + theta * R_full
    if np.any(channel.beampattern_gains(ld.a, w2, R2) < ld.t):
        return None
    return w2, R2


def _sensing_mix(gains: np.ndarray, gains_full: np.ndarray, t: np.ndarray) -> float | None:
    """Smallest theta in (0, 1] with (1 - theta) gains + theta gains_full above every threshold
    t (J,) that ``gains`` misses; None if the full-power covariance cannot lift a short point."""
    # Aim a hair above the thresholds: evaluated in floating point, the mixture can land an ulp
    # below an exact target, and a repair that fails by round-off would stop the SCA.
    target = t * (1.0 + REPAIR_MARGIN)
    short = gains < target
    denom = gains_full - gains
    if np.any(denom[short] <= 0):
        return None
    return min(1.0, float(np.max((target[short] - gains[short]) / denom[short])))


def _initial_point(ld: LocationData, R_min: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """A feasible start serving every user.

    G0 = (cheapest sensing covariance) + (remaining power as MRT beams); then beams are carved
    out of G0 as w_k = G0 g_k / sqrt(K g_k^H G0 g_k) (the Prop. 1 construction, scaled by 1/K so
    that sum_k w_k w_k^H <= G0) and R_s = G0 - sum_k w_k w_k^H >= 0. Gains and power are those
    of G0, so the start is feasible, and no beam starts at zero (zero is a fixed point of MM).
    """
    K, M = ld.g.shape
    R0 = np.zeros((M, M), complex) if R_min is None else R_min
    rem = max(0.0, 1.0 - float(np.trace(R0).real))
    mrt = ld.g / np.linalg.norm(ld.g, axis=1, keepdims=True)
    G0 = R0 + (rem / K) * mrt.T @ mrt.conj()
    Gg = np.einsum("mn,kn->km", G0, ld.g)
    energy = np.einsum("km,km->k", ld.g.conj(), Gg).real
    w = Gg / np.sqrt(K * np.maximum(energy, 1e-300))[:, None]
    R = psd_part(G0 - w.T @ w.conj())
    return w, R


def initial_points(ld: LocationData, R_min: np.ndarray | None, R_full: np.ndarray | None,
                   count: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """``count`` feasible starts covering different local optima (multi-start), first the
    default :func:`_initial_point` (every user served).

    The SCA keeps the set of served users it starts from (a zero beam is a fixed point of the
    minorise-maximise step), so the starts differ in that set: the strongest users
    (alpha_k ||g_k||^2) alone, pairs, halves ...; then the full-power sensing covariance
    carved into beams (the Prop. 1 construction on R_full, no extra power: the sensing-only
    end of the trade-off). Each is made feasible the same way as the default start.
    """
    K = ld.g.shape[0]
    out = [_initial_point(ld, R_min)]
    strength = ld.alpha * np.sum(np.abs(ld.g) ** 2, axis=1)
    rank = np.argsort(-strength)
    sizes = [s for s in (1, 2, max(1, K // 2), K - 1) if 0 < s < K]
    seen = set()
    for s in sizes:
        if len(out) >= count:
            break
        if s in seen:
            continue
        seen.add(s)
        keep = np.zeros(K, bool)
        keep[rank[:s]] = True
        w, R = _initial_point(ld, R_min)
        # serve only ``keep``: the dropped beams' power moves to the served ones (scaled up)
        w = np.where(keep[:, None], w, 0.0)
        p_w = float(np.sum(np.abs(w) ** 2))
        spare = 1.0 - p_w - float(np.trace(R).real)
        if p_w > 0 and spare > 0:
            w = w * math.sqrt((p_w + spare) / p_w)
        out.append((w, R))
    if len(out) < count and R_full is not None:
        out.append(_initial_point(ld, R_full))
    return out[:count]
