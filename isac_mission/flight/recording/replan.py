"""Re-plans in ``flight.rrd`` (timeline ``flight_time``, at the telemetry time of the decision).

==================================  ==========================================================
entity                              content
==================================  ==========================================================
``replan/events``                   TextLog, one line per re-plan: reason, status, applied or
                                    not (and why), predicted gain, solve time
``replan/record``                   TextDocument (JSON) of the same event, the latest one
``replan/predicted_gain``           Scalars [bps/Hz]: re-planned rest - continuing the plan
``replan/solve_s``                  Scalars [s], wall time of the re-plan
``replan/applied``                  Scalars 1 / 0
``world/uav/replanned``             LineStrips3D, the re-planned rest at altitude H (applied
                                    re-plans only)
``replan/beams``                    AnyValues, the beams along the applied re-plan from its
                                    switch on (:meth:`FlightRecorder.log_replan_beams`)
==================================  ==========================================================
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import rerun as rr

from .common import FLIGHT_TIMELINE

_REPLAN_RGB = (255, 120, 0)


def replan_event(time_s: float, reason: str, result: Any, applied: bool, note: str = "") -> dict:
    """The record of one re-plan: ``reason`` (the trigger), ``applied``, ``note`` and, from
    ``result`` (a :class:`~isac_mission.planning.replan.ReplanResult`, or None when it never came
    back, e.g. a timeout), its fields with its own reason as ``result``."""
    rec = {"time_s": float(time_s), "reason": str(reason), "applied": bool(applied),
           "note": str(note)}
    if result is not None:
        d = result.as_dict()
        d["result"] = d.pop("reason")          # how the re-plan ended; "reason" is the trigger
        rec.update(d)
    else:
        rec.update(status="no result", predicted_gain=math.nan, solve_s=math.nan)
    return rec


def _num(x: float) -> str:
    return "nan" if not math.isfinite(x) else f"{x:.4g}"


def log_replan(recorder, event: dict, rest_q_m: np.ndarray | None = None) -> None:
    """Log one :func:`replan_event` into a :class:`~.flight.FlightRecorder` (thread-safe).

    ``rest_q_m`` (P, 2) is the re-planned path, logged when the re-plan was applied.
    """
    with recorder._lock:                  # the recorder's own lock: one writer at a time
        if recorder._closed:
            return
        rec = recorder._rec
        rec.set_time(FLIGHT_TIMELINE, duration=float(event["time_s"]))
        line = (f"re-plan ({event['reason']}): {event.get('status')}, "
                f"{'applied' if event['applied'] else 'not applied'}"
                f"{'; ' + event['note'] if event.get('note') else ''}; predicted gain "
                f"{_num(float(event.get('predicted_gain', math.nan)))} bps/Hz, solve "
                f"{_num(float(event.get('solve_s', math.nan)))} s")
        rec.log("replan/events", rr.TextLog(line))
        rec.log("replan/record", rr.TextDocument(json.dumps(event, default=str),
                                                 media_type=rr.MediaType.TEXT))
        gain = float(event.get("predicted_gain", math.nan))
        if math.isfinite(gain):
            rec.log("replan/predicted_gain", rr.Scalars(gain))
        solve = float(event.get("solve_s", math.nan))
        if math.isfinite(solve):
            rec.log("replan/solve_s", rr.Scalars(solve))
        rec.log("replan/applied", rr.Scalars(1.0 if event["applied"] else 0.0))
        if event["applied"] and rest_q_m is not None:
            q = np.asarray(rest_q_m, dtype=float)
            pts = np.column_stack([q, np.full(len(q), recorder.solution.altitude_m)])
            rec.log("world/uav/replanned", rr.LineStrips3D([pts], colors=_REPLAN_RGB, radii=1.0))
