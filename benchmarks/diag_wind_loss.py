"""Where the rate goes in wind (issue 18): decompose a recorded flight's loss, and price the levers
on the same true track.

From a ``flight.rrd`` recorded against sitl-mock (the true position TRUE_NED and the telemetry
estimate) and its plan folder, with the plan's position p(t), the estimate E(t) (what the
controller and the transmitter know) and the truth T(t):

* position errors at the telemetry samples inside the plan window: T - p (what the users get),
  split along / across the plan's direction of travel; E - p (the controller's own tracking
  error); E - T (the GPS error of the estimate);
* the rate with the schedule's beams by plan time (:func:`analysis.delivered.along_path`) on
  the plan itself, on T, on E, and on p - (E - T) (the GPS error alone: the vehicle on the plan
  by its estimate, so truly off it by the estimate's error), on p + along-track part of T - p
  and on p + cross-track part;
* levers, each on the *same* true track T (every ratio against the nominal plan's rate) (beams do not move the vehicle, so these are exact
  paired comparisons): the schedule point nearest to the estimate (beams by position, from the
  raw estimate and from a filtered one, :func:`beams.online.PositionFilter`), and a robust
  schedule given with ``--robust DIR`` (a plan folder whose solution has the same points).

    python benchmarks/diag_wind_loss.py out/bench-final/paper_px4_dyn FLIGHT.rrd [--robust DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _interp2(t, ts, q):
    return np.column_stack([np.interp(t, ts, q[:, 0]), np.interp(t, ts, q[:, 1])])


def _ratio(sol, t, q) -> tuple[float, float]:
    from isac_mission.analysis import delivered as dl
    d = dl.along_path(sol, t, q)
    return d.avg_weighted_sum_rate / sol.avg_weighted_sum_rate, d.worst_margin_db


def _with_index(sol, t_nodes, idx_nodes, truth_t, truth_q, *, dt: float, planned: float | None = None):
    """Rate / ``planned`` (default ``sol``'s) and worst margin with beams ``idx_nodes`` at times
    ``t_nodes`` (uniform grid of step ``dt``, midpoint rule) at the true track."""
    from isac_mission.analysis import delivered as dl
    pos = _interp2(t_nodes, truth_t, truth_q)
    rate, margin = dl.evaluate(sol, idx_nodes, pos)
    lo, hi = dl.schedule_window_s(sol)
    ref = sol.avg_weighted_sum_rate if planned is None else planned
    return float(rate.sum() * dt / (hi - lo)) / ref, float(margin.min())


def main() -> None:
    from benchmarks.common import load, provenance
    from isac_mission.analysis import delivered as dl
    from isac_mission.analysis.flown import flown_track, true_track
    from isac_mission.beams.online import PositionFilter, nearest_point
    from isac_mission.flight.recording.read import read_rrd
    from isac_mission.solution import Solution
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("plan", type=Path)
    ap.add_argument("rrd", type=Path)
    ap.add_argument("--robust", type=Path, action="append", default=[],
                    help="a plan folder with a robust schedule on the same points")
    ap.add_argument("--filter-tau", type=float, default=None, help="PositionFilter time constant [s]")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    sol = Solution.load(args.plan)
    data = read_rrd(args.rrd)
    te, pe, t0 = flown_track(data)
    tt, pt = true_track(data)
    te, tt = te - t0, tt - t0
    lo, hi = dl.schedule_window_s(sol)
    ts = np.arange(sol.N) * sol.slot_s
    q = np.asarray(sol.q, float)
    # samples in the plan window, the estimate and the truth at the same instants
    inside = (te >= lo) & (te <= hi)
    t = te[inside]
    E = pe[inside, :2]
    T = _interp2(t, tt, pt[:, :2])
    P = _interp2(t, ts, q)
    vel = np.gradient(q, ts, axis=0)
    v = _interp2(t, ts, vel)
    speed = np.linalg.norm(v, axis=1)
    u = np.where(speed[:, None] > 0.5, v / np.maximum(speed, 1e-9)[:, None], 0.0)
    n = np.column_stack([-u[:, 1], u[:, 0]])
    err = T - P
    along = np.sum(err * u, axis=1)
    cross = np.sum(err * n, axis=1)
    moving = speed > 0.5
    gps = E - T
    ctrl = E - P

    def stats(x):
        x = np.asarray(x, float)
        return {"rms": float(np.sqrt(np.mean(x ** 2))), "mean": float(np.mean(x)),
                "p95_abs": float(np.percentile(np.abs(x), 95)), "max_abs": float(np.max(np.abs(x)))}

    out = {"plan": str(args.plan), "rrd": str(args.rrd), "samples": int(t.size),
           "load": load(), "provenance": provenance(),
           "errors_m": {
               "true_minus_plan_norm": stats(np.linalg.norm(err, axis=1)),
               "true_minus_plan_along": stats(along[moving]),
               "true_minus_plan_cross": stats(cross[moving]),
               "estimate_minus_plan_norm": stats(np.linalg.norm(ctrl, axis=1)),
               "gps_error_per_axis": stats(gps.ravel()),
               "gps_error_norm": stats(np.linalg.norm(gps, axis=1))}}
    r = {}
    r["plan itself"] = _ratio(sol, ts, q)
    r["true track"] = _ratio(sol, t, T)
    r["estimate track"] = _ratio(sol, t, E)
    r["plan - GPS error (GPS alone)"] = _ratio(sol, t, P - gps)
    r["plan + controller error of the estimate"] = _ratio(sol, t, E)
    r["plan + along-track part"] = _ratio(sol, t, P + along[:, None] * u)
    r["plan + cross-track part"] = _ratio(sol, t, P + cross[:, None] * n)
    out["schedule_by_time"] = {k: {"ratio": v[0], "worst_margin_db": v[1]} for k, v in r.items()}

    # levers on the same true track, midpoint rule on a fine grid; each rule sees only the
    # estimate at the telemetry samples (held between them)
    dt = 0.005
    tn = np.arange(lo + 0.5 * dt, hi, dt)
    k = np.clip(np.searchsorted(t, tn, side="right") - 1, 0, t.size - 1)
    by_time = dl.beams_in_force(sol, tn)
    lev = {"schedule by plan time": _with_index(sol, tn, by_time, tt, pt[:, :2], dt=dt)}
    raw_idx = np.array([nearest_point(q, sol.slot_s, ti, ei) for ti, ei in zip(t, E)])
    lev["schedule point nearest the raw estimate"] = _with_index(sol, tn, raw_idx[k], tt, pt[:, :2], dt=dt)
    f = PositionFilter() if args.filter_tau is None else PositionFilter(args.filter_tau)
    # the mock reports the true velocity (its EKF's velocity is not perturbed)
    vt = np.gradient(pt[:, :2], tt, axis=0)
    V = _interp2(t, tt, vt)
    filt = np.array([f.update(ti, ei, vi) for ti, ei, vi in zip(t, E, V)])
    f_idx = np.array([nearest_point(q, sol.slot_s, ti, ei) for ti, ei in zip(t, filt)])
    lev["schedule point nearest the filtered estimate"] = _with_index(sol, tn, f_idx[k], tt, pt[:, :2], dt=dt)
    ext = filt[k] + V[k] * (tn - t[k])[:, None]
    x_idx = np.array([nearest_point(q, sol.slot_s, ti, ei) for ti, ei in zip(tn, ext)])
    lev["schedule point nearest the filtered estimate, extrapolated between samples"] = _with_index(
        sol, tn, x_idx, tt, pt[:, :2], dt=dt)
    true_idx = np.array([nearest_point(q, sol.slot_s, ti, ei) for ti, ei in zip(t, T)])
    lev["schedule point nearest the truth"] = _with_index(sol, tn, true_idx[k], tt, pt[:, :2], dt=dt)
    out["filtered_estimate_error_per_axis_m"] = stats((filt - T).ravel())
    for rd in args.robust:
        rs = Solution.load(rd)
        nom = sol.avg_weighted_sum_rate           # every ratio against the nominal plan
        lev[f"robust schedule {rd.name} by plan time"] = _with_index(
            rs, tn, dl.beams_in_force(rs, tn), tt, pt[:, :2], dt=dt, planned=nom)
        lev[f"robust schedule {rd.name} nearest the filtered estimate"] = _with_index(
            rs, tn, f_idx[k], tt, pt[:, :2], dt=dt, planned=nom)
        lev[f"robust schedule {rd.name} nearest the filtered estimate, extrapolated"] = _with_index(
            rs, tn, x_idx, tt, pt[:, :2], dt=dt, planned=nom)
        lev[f"robust schedule {rd.name}: own plan ratio"] = (
            rs.avg_weighted_sum_rate / sol.avg_weighted_sum_rate, float("nan"))
        out.setdefault("robust_planned", {})[rd.name] = rs.avg_weighted_sum_rate
    out["levers_on_true_track"] = {k2: {"ratio": v[0], "worst_margin_db": v[1]} for k2, v in lev.items()}
    print(json.dumps(out["errors_m"], indent=1))
    print(f"filtered estimate error per axis: {out['filtered_estimate_error_per_axis_m']}")
    for k2, v in {**r, **lev}.items():
        print(f"{k2:58s} {100 * v[0]:6.2f} %  {v[1]:+6.2f} dB")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
