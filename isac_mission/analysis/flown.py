"""Delivered vs planned for a recorded flight (``isac-mission review``, issue 14).

*Delivered* is the time average over the plan window of the weighted sum rate at the flown
position with the beams in force (point i's beams while round(t / slot_s) = i on the plan clock),
:func:`analysis.delivered.along_track`. The plan clock is the recorder's (``mission/plan_time_s``
in ``flight.rrd``): its 0 is the MISSION_ITEM_REACHED of the waypoint at q[0], i.e. where the
plan's t = 0 is flown (the motion leaves q[0]; for a beam schedule its first instant). The
slot-time position error is |flown(t_i) - q[i]| at the schedule's instants t_i = i slot_s.

*Flown position*: the simulator's truth (``world/uav/true_position``, sitl-mock's TRUE_NED) when
the recording has it -- what the users get -- else the telemetry estimate; ``position_source``
says which. *Beams in force*: the schedule's, or from each ``beams/in_force`` row on (online
beams, :mod:`beams.online`) at the telemetry time it was logged; ``delivered_schedule`` is the
schedule's beams along the same track (the paired comparison: beams do not move the vehicle).
After each applied re-plan (``replan/beams``, :meth:`FlightRecorder.log_replan_beams`) the
re-planned rest's beams are in force in place of the schedule's (its point k while
round((plan_t - offset) / its slot_s) = k); online beams, when in force, take precedence.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from . import delivered as dl


@dataclasses.dataclass(frozen=True)
class FlownReport:
    planned: float                 # the plan's reported average [bps/Hz]
    delivered: float               # along the flown track, plan window
    worst_margin_db: float         # over the plan window
    max_slot_error_m: float
    median_slot_error_m: float
    mission_start_s: float         # telemetry time of the plan clock's 0
    position_source: str = "telemetry"   # "true" (simulator) or "telemetry" (the estimate)
    beams_source: str = "schedule"       # "schedule" or "online"
    delivered_schedule: float | None = None        # the schedule's beams on the same track
    worst_margin_schedule_db: float | None = None
    online_updates: int = 0
    schedule_updates: int = 0          # online solves that left (or put back) the schedule's
    replans_applied: int = 0           # re-plans whose beams came into force

    @property
    def ratio(self) -> float:
        return self.delivered / self.planned

    def lines(self) -> list[str]:
        where = "true" if self.position_source == "true" else "telemetry (estimated)"
        out = [f"delivered vs planned:   {self.delivered:.3f} vs {self.planned:.3f} bps/Hz "
               f"({100 * self.ratio:.1f} %; time average over the plan window at the {where} "
               f"position, {self.beams_source} beams in force)",
               f"worst sensing margin over the plan window: {self.worst_margin_db:+.2f} dB"]
        if self.delivered_schedule is not None and self.beams_source != "schedule":
            what = []
            if self.online_updates or self.schedule_updates:
                what.append(f"{self.online_updates} online beam updates, {self.schedule_updates} "
                            f"back to the schedule's")
            if self.replans_applied:
                what.append(f"{self.replans_applied} re-plans applied")
            out.append(f"the schedule's beams on the same track: {self.delivered_schedule:.3f} bps/Hz "
                       f"({100 * self.delivered_schedule / self.planned:.1f} %), worst margin "
                       f"{self.worst_margin_schedule_db:+.2f} dB ({'; '.join(what)})")
        out.append(f"slot-time position error: max {self.max_slot_error_m:.2f} m, median "
                   f"{self.median_slot_error_m:.2f} m")
        return out


def flown_track(rrd) -> tuple[np.ndarray, np.ndarray, float]:
    """Telemetry times [s], local positions (T, 3) [m] and the plan clock's 0 from a flight.rrd
    (a path, or a recording already read back with ``recording.read_rrd``).

    Raises ValueError when the recording has no telemetry or the plan clock never started."""
    from ..flight.recording.common import FLIGHT_TIMELINE
    from ..flight.recording.read import read_rrd

    data = read_rrd(rrd) if isinstance(rrd, (str, Path)) else rrd
    rows = data.component("world/uav/flown", "Points3D:positions", FLIGHT_TIMELINE)
    if not rows:
        raise ValueError(f"{rrd}: no telemetry")
    t = np.array([r[0] for r in rows], dtype=float)
    pos = np.array([r[1][0] for r in rows], dtype=float)
    pt = data.scalars("mission/plan_time_s", FLIGHT_TIMELINE)
    if pt.values.size == 0:
        raise ValueError(f"{rrd}: the plan clock never started (the waypoint at q[0] was not reached)")
    t0 = float(np.median(pt.times - pt.values))     # every sample: time - plan time = t0
    return t, pos, t0


def true_track(data) -> tuple[np.ndarray, np.ndarray] | None:
    """Times [s] and true local positions (T, 3) [m] from a read-back recording, or None."""
    from ..flight.recording.common import FLIGHT_TIMELINE

    rows = data.component("world/uav/true_position", "Points3D:positions", FLIGHT_TIMELINE)
    if not rows:
        return None
    return (np.array([r[0] for r in rows], dtype=float),
            np.array([r[1][0] for r in rows], dtype=float))


@dataclasses.dataclass(frozen=True)
class LoggedBeams:
    """Beams that came into force at telemetry times ``times_s`` (U,): w (U, K, M), R (U, M, M)."""

    times_s: np.ndarray
    w: np.ndarray
    R: np.ndarray
    sources: tuple

    @classmethod
    def none(cls, sol) -> "LoggedBeams":
        K, M = sol.w.shape[1:]
        return cls(np.zeros(0), np.zeros((0, K, M), complex),
                   np.zeros((0, M, M), complex), ())


def logged_beams(data, sol) -> LoggedBeams:
    """The ``beams/in_force`` rows of a read-back flight recording (:mod:`recording.flight`)."""
    from ..flight.recording.common import FLIGHT_TIMELINE

    def col(name):
        return data.component("beams/in_force", name, FLIGHT_TIMELINE)

    rows = col("w_re")
    if not rows:
        return LoggedBeams.none(sol)
    K, M = sol.w.shape[1:]
    t = np.array([r[0] for r in rows], dtype=float)
    w = np.array([r[1] for r in rows], float) + 1j * np.array([r[1] for r in col("w_im")], float)
    R = np.array([r[1] for r in col("R_re")], float) + 1j * np.array([r[1] for r in col("R_im")], float)
    src = tuple(r[1][0] if isinstance(r[1], list) else r[1] for r in col("source"))
    return LoggedBeams(t, w.reshape(-1, K, M), R.reshape(-1, M, M), src)


@dataclasses.dataclass(frozen=True)
class LoggedReplans:
    """Re-plans whose beams came into force at telemetry times ``times_s`` (U,): each one's
    beams ``w[u]`` (P_u, K, M), ``R[u]`` (P_u, M, M), point spacing ``slot_s[u]`` and the plan
    clock ``offset_s[u]`` of its t = 0."""

    times_s: np.ndarray
    w: tuple
    R: tuple
    slot_s: np.ndarray
    offset_s: np.ndarray

    @classmethod
    def none(cls) -> "LoggedReplans":
        return cls(np.zeros(0), (), (), np.zeros(0), np.zeros(0))


def logged_replans(data) -> LoggedReplans:
    """The ``replan/beams`` rows of a read-back flight recording (:mod:`recording.flight`)."""
    from ..flight.recording.common import FLIGHT_TIMELINE

    def col(name):
        return data.component("replan/beams", name, FLIGHT_TIMELINE)

    rows = col("w_re")
    if not rows:
        return LoggedReplans.none()
    t = np.array([r[0] for r in rows], dtype=float)
    shapes = [tuple(int(x) for x in r[1]) for r in col("shape")]
    w = tuple((np.array(a[1], float) + 1j * np.array(b[1], float)).reshape(sh)
              for a, b, sh in zip(rows, col("w_im"), shapes))
    R = tuple((np.array(a[1], float) + 1j * np.array(b[1], float)).reshape(sh[0], sh[2], sh[2])
              for a, b, sh in zip(col("R_re"), col("R_im"), shapes))
    one = lambda r: float(r[1][0] if isinstance(r[1], list) else r[1])   # noqa: E731
    return LoggedReplans(t, w, R, np.array([one(r) for r in col("slot_s")]),
                         np.array([one(r) for r in col("offset_s")]))


class _WithBeams:
    """``sol`` with its beams replaced by ``w``, ``Rs`` (for :func:`delivered.evaluate`)."""

    def __init__(self, sol, w, Rs):
        self._sol, self.w, self.Rs = sol, w, Rs

    def __getattr__(self, name):
        return getattr(self._sol, name)


def along_track_in_force(sol, times_s, positions_m, altitudes_m, *, mission_start_s: float,
                         beams: LoggedBeams, replans: LoggedReplans | None = None,
                         nodes_per_piece: int = 4) -> dl.Delivered:
    """:func:`delivered.along_track` with ``beams`` in force from their times on (before the
    first, without any, and from a row whose source is "schedule", the schedule's by plan
    time, or after an applied re-plan of ``replans`` that re-plan's by its own clock). The
    window is cut at the schedule's and the re-plans' switches, the path samples and every
    logged change, so no piece straddles a change."""
    t0 = float(mission_start_s)
    replans = LoggedReplans.none() if replans is None else replans
    t = np.asarray(times_s, dtype=float) - t0
    keep = np.concatenate([[True], np.diff(t) > 0])
    pt = t[keep]
    pq = np.asarray(positions_m, float)[keep, :2]
    alt = np.asarray(altitudes_m, float)[keep]
    lo, hi = dl.schedule_window_s(sol)
    sw = np.asarray(beams.times_s, float) - t0
    rw = np.asarray(replans.times_s, float) - t0
    rest_switches = [off + (np.arange(len(w) - 1) + 0.5) * dt
                     for w, dt, off in zip(replans.w, replans.slot_s, replans.offset_s)]
    inner = np.concatenate([(np.arange(sol.N - 1) + 0.5) * sol.slot_s, pt, sw, rw,
                            *rest_switches])
    breaks = np.unique(np.concatenate([[lo, hi], inner[(inner > lo) & (inner < hi)]]))
    tn, wn, piece = dl._nodes(breaks, nodes_per_piece)
    mids = 0.5 * (breaks[:-1] + breaks[1:])
    k = np.searchsorted(sw, mids, side="right") - 1         # the last change at or before
    back = np.array([s == "schedule" for s in beams.sources], dtype=bool)   # schedule again
    online = (k >= 0) & ~back[np.maximum(k, 0)] if back.size else k >= 0
    base = dl.beams_in_force(sol, mids)                     # the schedule's ...
    r = np.searchsorted(rw, mids, side="right") - 1         # ... or the last applied re-plan's
    first = sol.N + len(beams.w) + np.concatenate([[0], np.cumsum([len(w) for w in replans.w])])
    for u in range(len(replans.w)):
        sel = r == u
        pu = len(replans.w[u])
        ku = np.clip(np.floor((mids[sel] - replans.offset_s[u]) / replans.slot_s[u] + 0.5),
                     0, pu - 1).astype(int)
        base[sel] = first[u] + ku
    idx = np.where(online, sol.N + k, base)[piece]
    allb = _WithBeams(sol, np.concatenate([sol.w, beams.w, *replans.w]),
                      np.concatenate([sol.Rs, beams.R, *replans.R]))
    pos = np.column_stack([np.interp(tn, pt, pq[:, 0]), np.interp(tn, pt, pq[:, 1])])
    rate, margin = dl.evaluate(allb, idx, pos, np.interp(tn, pt, alt))
    j = int(np.argmin(margin))
    return dl.Delivered(avg_weighted_sum_rate=float(wn @ rate / (hi - lo)),
                        sample_avg_rate=float(sol.avg_weighted_sum_rate),
                        worst_margin_db=float(margin[j]), worst_margin_time_s=float(tn[j]),
                        window_s=(lo, hi), motion=dl.path_motion(pt, pq), times_s=tn,
                        weights_s=wn, sum_rate=rate, margin_db=margin)


def review_flight(sol, rrd: str | Path, *, use_truth: bool = True) -> FlownReport:
    """:class:`FlownReport` of the flight in ``rrd`` against its plan ``sol`` (module docstring).

    ``use_truth=False`` judges at the telemetry estimate even when the truth was recorded."""
    from ..flight.recording.read import read_rrd

    data = read_rrd(rrd)
    t, pos, t0 = flown_track(data)
    truth = true_track(data) if use_truth else None
    source = "telemetry"
    if truth is not None and truth[0].size >= 2:
        t, pos = truth
        source = "true"
    order = np.argsort(t, kind="stable")
    t, pos = t[order], pos[order]
    keep = np.concatenate([[True], np.diff(t) > 0])
    t, pos = t[keep], pos[keep]
    alt = np.maximum(pos[:, 2], 1.0)
    logged = logged_beams(data, sol)
    replans = logged_replans(data)
    d = along_track_in_force(sol, t, pos, alt, mission_start_s=t0, beams=logged, replans=replans)
    d_sched = d if not (logged.times_s.size or replans.times_s.size) else \
        along_track_in_force(sol, t, pos, alt, mission_start_s=t0, beams=LoggedBeams.none(sol))
    beams_source = "online" if logged.times_s.size else "schedule"
    if replans.times_s.size:
        beams_source = "online + re-plan" if logged.times_s.size else "re-plan"
    ts = t0 + np.arange(sol.N) * sol.slot_s
    flown = np.column_stack([np.interp(ts, t, pos[:, 0]), np.interp(ts, t, pos[:, 1])])
    err = np.linalg.norm(flown - np.asarray(sol.q, float), axis=1)
    return FlownReport(float(sol.avg_weighted_sum_rate), d.avg_weighted_sum_rate,
                       d.worst_margin_db, float(err.max()), float(np.median(err)), t0,
                       position_source=source,
                       beams_source=beams_source,
                       delivered_schedule=d_sched.avg_weighted_sum_rate,
                       worst_margin_schedule_db=d_sched.worst_margin_db,
                       online_updates=int(sum(s == "online" for s in logged.sources)),
                       schedule_updates=int(sum(s == "schedule" for s in logged.sources)),
                       replans_applied=int(replans.times_s.size))
