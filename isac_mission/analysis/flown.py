"""Delivered vs planned for a recorded flight (``isac-mission review``, issue 14).

*Delivered* is the time average over the plan window of the weighted sum rate at the flown
position with the beams in force (point i's beams while round(t / slot_s) = i on the plan clock),
:func:`analysis.delivered.along_track`. The plan clock is the recorder's (``mission/plan_time_s``
in ``flight.rrd``): its 0 is the MISSION_ITEM_REACHED of the waypoint at q[0], i.e. where the
plan's t = 0 is flown (the motion leaves q[0]; for a beam schedule its first instant). The
slot-time position error is |flown(t_i) - q[i]| at the schedule's instants t_i = i slot_s.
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

    @property
    def ratio(self) -> float:
        return self.delivered / self.planned

    def lines(self) -> list[str]:
        return [f"delivered vs planned:   {self.delivered:.3f} vs {self.planned:.3f} bps/Hz "
                f"({100 * self.ratio:.1f} %; time average over the plan window at the flown "
                f"position, beams in force)",
                f"worst sensing margin over the plan window: {self.worst_margin_db:+.2f} dB",
                f"slot-time position error: max {self.max_slot_error_m:.2f} m, median "
                f"{self.median_slot_error_m:.2f} m"]


def flown_track(rrd: str | Path) -> tuple[np.ndarray, np.ndarray, float]:
    """Telemetry times [s], local positions (T, 3) [m] and the plan clock's 0 from a flight.rrd.

    Raises ValueError when the recording has no telemetry or the plan clock never started."""
    from ..flight.recording.common import FLIGHT_TIMELINE
    from ..flight.recording.read import read_rrd

    data = read_rrd(rrd)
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


def review_flight(sol, rrd: str | Path) -> FlownReport:
    """:class:`FlownReport` of the flight in ``rrd`` against its plan ``sol`` (module docstring)."""
    t, pos, t0 = flown_track(rrd)
    keep = np.concatenate([[True], np.diff(t) > 0])
    t, pos = t[keep], pos[keep]
    d = dl.along_track(sol, t, pos[:, :2], np.maximum(pos[:, 2], 1.0), mission_start_s=t0)
    ts = t0 + np.arange(sol.N) * sol.slot_s
    flown = np.column_stack([np.interp(ts, t, pos[:, 0]), np.interp(ts, t, pos[:, 1])])
    err = np.linalg.norm(flown - np.asarray(sol.q, float), axis=1)
    return FlownReport(float(sol.avg_weighted_sum_rate), d.avg_weighted_sum_rate,
                       d.worst_margin_db, float(err.max()), float(np.median(err)), t0)
