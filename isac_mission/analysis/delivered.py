"""What a schedule delivers in continuous time: rate, sensing margin and acceleration (issue 13).

A *schedule* is P points q[i] at the instants t_i = t0 + i * slot_s with beams w[i], R_s[i]
(a :class:`~isac_mission.solution.Solution`, on its own clock: t0 = 0 unless given). The beams
of point i are in force while round((t - t0) / slot_s) = i, so the schedule's window is
[t0 - slot_s / 2, t0 + (P - 1/2) slot_s] (P slots, T for a plan) and each point owns one slot
of it. The UAV moves along a *path* (times, positions): for a plan its
own points, linearly interpolated (at rest at q[0] before t0 and at q[P-1] after the last
instant, :mod:`dynamics`); for a flight the telemetry.

Delivered rate = (1 / window) int sum_k alpha_k r_k(p(t), beams in force at t) dt, eqs 7-8 at
the path position. The integrand is smooth between the beam switches and the path's
breakpoints, so the window is cut at all of them and each piece is integrated by
Gauss-Legendre (exact pieces, no slot straddles a switch); the worst sensing margin
min_{t, j} 10 log10(zeta_j / (Gamma d_j^2)) (eqs 9, 10a) is taken over the same nodes and both
ends of every piece. A hover (constant position) gives exactly the sample average.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..model import channel, dynamics

#: Gauss-Legendre nodes per smooth piece (convergence is checked in tests/test_delivered.py).
NODES_PER_PIECE = 16
#: Quadrature nodes evaluated at once (memory bound: nodes x M^2 complex).
_CHUNK = 4096


@dataclasses.dataclass(frozen=True, eq=False)
class Delivered:
    """Continuous-time performance of a schedule along a path.

    avg_weighted_sum_rate : time average over the window [bps/Hz]
    sample_avg_rate : the schedule's own average over its points (what a plan reports)
    worst_margin_db : min over time and sensing points of gain / (Gamma d^2) [dB]; +inf without
        a sensing constraint
    worst_margin_time_s : where it occurs
    window_s : (start, end) [s]
    motion : speeds and accelerations of the path (:class:`dynamics.Motion`)
    times_s, weights_s, sum_rate, margin_db : the quadrature nodes (weights sum to the window)
    """

    avg_weighted_sum_rate: float
    sample_avg_rate: float
    worst_margin_db: float
    worst_margin_time_s: float
    window_s: tuple
    motion: dynamics.Motion
    times_s: np.ndarray
    weights_s: np.ndarray
    sum_rate: np.ndarray
    margin_db: np.ndarray

    @property
    def rate_ratio(self) -> float:
        """Delivered / sample average."""
        return self.avg_weighted_sum_rate / self.sample_avg_rate

    def time_fraction_short(self, db: float) -> float:
        """Fraction of the window in which the margin is below -``db`` (node weights)."""
        w = self.weights_s
        return float(np.sum(w[self.margin_db < -db]) / np.sum(w))


def schedule_window_s(sol, t0_s: float | None = None) -> tuple[float, float]:
    """[t0 - slot_s / 2, t0 + (P - 1/2) slot_s]."""
    t0 = 0.0 if t0_s is None else float(t0_s)
    return (t0 - 0.5 * sol.slot_s, t0 + (sol.N - 0.5) * sol.slot_s)


def beams_in_force(sol, times_s: np.ndarray, t0_s: float | None = None) -> np.ndarray:
    """Index i of the beams in force at each time: clip(round((t - t0) / slot_s), 0, P - 1)."""
    t0 = 0.0 if t0_s is None else float(t0_s)
    t = np.asarray(times_s, dtype=float)
    return np.clip(np.floor((t - t0) / sol.slot_s + 0.5).astype(int), 0, sol.N - 1)


def evaluate(sol, index: np.ndarray, positions_m: np.ndarray,
             altitude_m: np.ndarray | float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Weighted sum rate (T,) and worst sensing margin [dB] (T,) of the beams ``index`` (T,) at
    horizontal ``positions_m`` (T, 2) and altitude (scalar or (T,); default H), with
    :mod:`channel` (eqs 3-10)."""
    pos = np.asarray(positions_m, dtype=float).reshape(-1, 2)
    idx = np.asarray(index, dtype=int).reshape(-1)
    H = sol.altitude_m if altitude_m is None else altitude_m
    H = np.broadcast_to(np.asarray(H, dtype=float), idx.shape)
    rate = np.empty(idx.shape)
    margin = np.empty(idx.shape)
    for lo in range(0, idx.size, _CHUNK):
        sl = slice(lo, lo + _CHUNK)
        p, i, h_alt = pos[sl], idx[sl], H[sl][:, None]
        w, R = sol.w[i], sol.Rs[i]
        d_u = channel.distances(p, sol.users, h_alt)                    # (T, K), eq. 3
        h = (np.sqrt(sol.ref_gain) / d_u)[..., None] * channel.steering_by_powers(
            h_alt / d_u, sol.antennas, sol.spacing_wavelengths)
        # eqs 7-9 as batched matrix products (channel's einsum forms, summed in another
        # order: the same values to round-off, ~10x faster on thousands of instants)
        hc = h.conj()
        powers = np.abs(hc @ np.swapaxes(w, -1, -2)) ** 2              # (T, K receiver, beam)
        signal = np.einsum("...kk->...k", powers)
        interference = powers.sum(axis=-1) - signal + np.sum((hc @ R) * h, axis=-1).real
        rate[sl] = np.log2(1.0 + signal / (interference + sol.noise_w)) @ sol.alpha
        if sol.gamma > 0:
            a = channel.steering_by_powers(channel.cos_aod(p, sol.targets, h_alt),
                                           sol.antennas, sol.spacing_wavelengths)
            G = np.swapaxes(w, -1, -2) @ w.conj() + R                    # sum_k w_k w_k^H + R_s
            g = np.sum((a.conj() @ G) * a, axis=-1).real
            thr = channel.sensing_thresholds(p, sol.targets, h_alt, sol.gamma)
            with np.errstate(divide="ignore"):
                margin[sl] = 10.0 * np.log10(np.maximum(g, 0.0) / thr).min(axis=1)
        else:
            margin[sl] = np.inf
    return rate, margin


def _nodes(breaks: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes on every piece [breaks[i], breaks[i+1]] plus both ends (weight 0).

    Returns times, weights, and the piece of each node (so that a piece's ends take its beams).
    """
    x, wx = np.polynomial.legendre.leggauss(n)
    a, b = breaks[:-1], breaks[1:]
    half, mid = 0.5 * (b - a), 0.5 * (a + b)
    t = np.concatenate([mid[:, None] + half[:, None] * x, a[:, None], b[:, None]], axis=1)
    w = np.concatenate([half[:, None] * wx, np.zeros((a.size, 2))], axis=1)
    piece = np.repeat(np.arange(a.size)[:, None], n + 2, axis=1)
    return t.ravel(), w.ravel(), piece.ravel()


def along_path(sol, path_t_s: np.ndarray, path_q_m: np.ndarray, *,
               path_alt_m: np.ndarray | None = None, t0_s: float | None = None,
               window_s: tuple[float, float] | None = None,
               nodes_per_piece: int = NODES_PER_PIECE) -> Delivered:
    """Continuous-time rate and margin of the schedule ``sol`` with the UAV on a path.

    path_t_s : (L,) increasing times [s] on the schedule's clock; path_q_m : (L, 2) [m]; the
    position is linear in between and held before the first / after the last sample.
    path_alt_m : (L,) altitudes (default: the plan's H).
    """
    t0 = 0.0 if t0_s is None else float(t0_s)
    lo, hi = schedule_window_s(sol, t0) if window_s is None else map(float, window_s)
    pt = np.asarray(path_t_s, dtype=float).reshape(-1)
    pq = np.asarray(path_q_m, dtype=float).reshape(-1, 2)
    if pt.size != pq.shape[0] or pt.size == 0 or np.any(np.diff(pt) <= 0):
        raise ValueError("path times must be increasing, one per position")
    switches = t0 + (np.arange(sol.N - 1) + 0.5) * sol.slot_s
    inner = np.concatenate([switches, pt])
    breaks = np.unique(np.concatenate([[lo, hi], inner[(inner > lo) & (inner < hi)]]))
    t, w, piece = _nodes(breaks, nodes_per_piece)
    mids = 0.5 * (breaks[:-1] + breaks[1:])
    idx = beams_in_force(sol, mids, t0)[piece]          # a piece's ends keep its own beams
    pos = np.column_stack([np.interp(t, pt, pq[:, 0]), np.interp(t, pt, pq[:, 1])])
    alt = None if path_alt_m is None else np.interp(t, pt, np.asarray(path_alt_m, float))
    rate, margin = evaluate(sol, idx, pos, alt)
    k = int(np.argmin(margin))
    return Delivered(avg_weighted_sum_rate=float(w @ rate / (hi - lo)),
                     sample_avg_rate=float(sol.avg_weighted_sum_rate),
                     worst_margin_db=float(margin[k]), worst_margin_time_s=float(t[k]),
                     window_s=(lo, hi), motion=path_motion(pt, pq), times_s=t, weights_s=w,
                     sum_rate=rate, margin_db=margin)


def along_plan(sol, *, nodes_per_piece: int = NODES_PER_PIECE) -> Delivered:
    """The schedule along its own trajectory (its points, linearly interpolated)."""
    t = np.arange(sol.N) * sol.slot_s
    return along_path(sol, t, sol.q, nodes_per_piece=nodes_per_piece)


def along_track(sol, times_s: np.ndarray, positions_m: np.ndarray,
                altitudes_m: np.ndarray | None = None, *, mission_start_s: float = 0.0,
                nodes_per_piece: int = 4) -> Delivered:
    """The plan's beams along a flown track (telemetry times and local positions).

    ``mission_start_s`` is the telemetry time of the plan clock's 0 (the start of the motion
    from q[0]; see :mod:`recording`). Outside the telemetry the position is held.
    """
    t = np.asarray(times_s, dtype=float) - float(mission_start_s)
    keep = np.concatenate([[True], np.diff(t) > 0])
    alt = None if altitudes_m is None else np.asarray(altitudes_m, float)[keep]
    return along_path(sol, t[keep], np.asarray(positions_m, float)[keep, :2], path_alt_m=alt,
                      nodes_per_piece=nodes_per_piece)


def path_motion(times_s: np.ndarray, positions_m: np.ndarray) -> dynamics.Motion:
    """Max speed and acceleration of a sampled path, by finite differences (rest at both ends:
    the path is held before its first and after its last sample)."""
    t = np.asarray(times_s, dtype=float)
    q = np.asarray(positions_m, dtype=float).reshape(-1, 2)
    if t.size < 2:
        return dynamics.Motion(0.0, 0.0, 0.0, 0.0)
    dt = np.diff(t)
    v = np.vstack([np.zeros(2), np.diff(q, axis=0) / dt[:, None], np.zeros(2)])
    # velocity changes at the samples, over the mean of the adjacent intervals
    span = np.concatenate([[dt[0]], 0.5 * (dt[:-1] + dt[1:]), [dt[-1]]])
    acc = np.linalg.norm(np.diff(v, axis=0), axis=1) / span
    return dynamics.Motion(float(np.linalg.norm(v, axis=1).max()), float(acc.max()),
                           float(acc[0]), float(acc[-1]))


def report_lines(sol) -> list[str]:
    """What ``isac-mission check --plan`` and ``review`` print about a plan (or schedule):
    its continuous-time rate along its own trajectory, the worst sensing margin over time and
    the acceleration it asks of the vehicle (the discrete model with the rests, :mod:`dynamics`)."""
    d = along_plan(sol)
    lines = [f"continuous-time rate along the plan: {d.avg_weighted_sum_rate:.3f} bps/Hz "
             f"({100 * d.rate_ratio:.2f} % of the reported {d.sample_avg_rate:.3f} bps/Hz; "
             f"{sol.N} point(s) every {sol.slot_s:g} s"
             + (f", the beams changing every {sol.diagnostics['rate_points']} points"
                if int(sol.diagnostics.get("rate_points", 1) or 1) > 1 else "") + ")"]
    if not np.isfinite(d.worst_margin_db):
        lines.append("worst sensing margin over time: n/a (no sensing threshold)")
    else:
        lines.append(f"worst sensing margin over time: {d.worst_margin_db:+.2f} dB at "
                     f"t = {d.worst_margin_time_s:.2f} s; more than 0.5 dB short "
                     f"{100 * d.time_fraction_short(0.5):.1f} % of the time")
    m = dynamics.measure(sol.q, sol.slot_s) if sol.mode == "mobile" else \
        dynamics.Motion(0.0, 0.0, 0.0, 0.0)
    limit = getattr(sol, "max_accel_mps2", None)
    lim = ("kinematic model, no limit" if limit is None else f"limit {limit:g} m/s^2")
    lines.append(f"acceleration used: {m.max_accel_mps2:.2f} m/s^2 ({lim}; departure "
                 f"{m.start_accel_mps2:.2f}, arrival {m.end_accel_mps2:.2f}), "
                 f"max speed {m.max_speed_mps:.2f} m/s")
    return lines
