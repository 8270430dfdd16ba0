"""``plan.rrd``: a Solution as a rerun recording (timeline ``slot``)."""

from __future__ import annotations

import json
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from ...outputs import write_bytes
from ...solution import Solution
from .common import (APPLICATION_ID, ITERATION_TIMELINE, PLAN_TIMELINE, _Heatmap, _UAV_RGB, _USER_RGB, _blueprint,
                     _db, _log_scene, _summary_doc)


def record_plan(solution: Solution, path: str | Path, *, scenario_text: str | None = None,
                heatmap_extent_m: Any = None, heatmap_step_m: float | None = None,
                blueprint: bool = True) -> Path:
    """Write ``solution`` as a rerun recording at ``path`` (e.g. ``DIR/plan.rrd``).

    The recording is built in memory, then written under a temporary name beside ``path`` and
    renamed (isac_mission.outputs): ``path`` is never a half-written recording, and a full disk
    raises OSError.

    Parameters
    ----------
    scenario_text : the scenario TOML text for the ``scenario`` document (else JSON of
        ``solution.scenario``).
    heatmap_extent_m : ``((x0, x1), (y0, y1))`` [m] of the ground heat map; default the
        scenario's search area (else the layout's bounding box + 100 m).
    heatmap_step_m : grid step [m]; default: at most 100 cells along the longer side.
    blueprint : store a default viewer layout (3D view + time series) in the file.

    Returns the path. See the module docstring for the entities.
    """
    # Recorded in memory and written by us (atomically): rerun's file sink only logs a failed
    # write and then blocks forever in flush()/disconnect() (seen on a full tmpfs).
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4())
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    mem = rec.memory_recording()
    try:
        if blueprint:
            rec.send_blueprint(_blueprint("plan"), make_active=False, make_default=True)
        _write_plan(solution, rec, scenario_text, heatmap_extent_m, heatmap_step_m)
        rec.flush()
        data = mem.drain_as_bytes()
    finally:
        rec.disconnect()
    return write_bytes(path, data)


def _write_plan(sol: Solution, rec: rr.RecordingStream, scenario_text: str | None,
                heatmap_extent_m: Any, heatmap_step_m: float | None) -> None:
    _log_scene(rec, sol)
    text = scenario_text if scenario_text is not None else json.dumps(
        sol.scenario.to_dict(), indent=2, sort_keys=True, default=str)
    rec.log("scenario", rr.TextDocument(text, media_type=rr.MediaType.TEXT), static=True)
    rec.log("summary", rr.TextDocument(_summary_doc(sol, "plan"), media_type=rr.MediaType.TEXT),
            static=True)

    slots = rr.TimeColumn(PLAN_TIMELINE, sequence=np.arange(sol.N))
    for k in range(sol.K):
        rec.log(f"rates/user_{k}", rr.SeriesLines(names=f"user {k}"), static=True)
        rec.send_columns(f"rates/user_{k}", indexes=[slots],
                         columns=rr.Scalars.columns(scalars=sol.rates[:, k]))
    rec.log("rates/sum", rr.SeriesLines(names="weighted sum", widths=2.5), static=True)
    rec.send_columns("rates/sum", indexes=[slots],
                     columns=rr.Scalars.columns(scalars=sol.weighted_sum_rates))
    rec.send_columns("power/total_w", indexes=[slots],
                     columns=rr.Scalars.columns(scalars=sol.power_w))
    gdb, tdb = _db(sol.gains), _db(sol.thresholds)
    for j in range(sol.J):
        base = f"beampattern/point_{j}"
        rec.log(f"{base}/gain_db", rr.SeriesLines(names=f"gain m{j}"), static=True)
        ok = np.isfinite(gdb[:, j])
        if ok.any():
            rec.send_columns(f"{base}/gain_db",
                             indexes=[rr.TimeColumn(PLAN_TIMELINE, sequence=np.flatnonzero(ok))],
                             columns=rr.Scalars.columns(scalars=gdb[ok, j]))
        ok = np.isfinite(tdb[:, j])
        if ok.any():
            rec.log(f"{base}/threshold_db", rr.SeriesLines(names=f"threshold m{j}",
                                                           colors=(255, 80, 80)), static=True)
            rec.send_columns(f"{base}/threshold_db",
                             indexes=[rr.TimeColumn(PLAN_TIMELINE, sequence=np.flatnonzero(ok))],
                             columns=rr.Scalars.columns(scalars=tdb[ok, j]))
    if len(sol.history):
        rec.send_columns("solver/objective",
                         indexes=[rr.TimeColumn(ITERATION_TIMELINE,
                                                sequence=np.arange(len(sol.history)))],
                         columns=rr.Scalars.columns(scalars=np.asarray(sol.history, float)))

    heat = _Heatmap(sol, heatmap_extent_m, heatmap_step_m)
    heat.log_static(rec)
    H = sol.altitude_m
    for n in range(sol.N):
        rec.set_time(PLAN_TIMELINE, sequence=n)
        uav = [sol.q[n, 0], sol.q[n, 1], H]
        rec.log("world/uav/planned", rr.Points3D([uav], labels=[f"slot {n}"], colors=_UAV_RGB,
                                                 radii=5.0))
        strips = [[uav, [u[0], u[1], 0.0]] for u in sol.users]
        rec.log("world/links", rr.LineStrips3D(
            strips, labels=[f"{r:.2f}" for r in sol.rates[n]], colors=_USER_RGB,
            radii=np.clip(0.2 + 0.3 * sol.rates[n], 0.2, 3.0)))
        heat.log_frame(rec, n, sol.q[n], H)
