"""What plan and flight recordings share: constants, streams, blueprints, the scene and the
ground heat map, and the evaluation of planned beams at a position."""

from __future__ import annotations

import json
import uuid
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ...model import channel, trigpoly
from ...analysis.plots import heatmap_grid, to_db
from ...solution import Solution


APPLICATION_ID = "isac-mission"
PLAN_TIMELINE = "slot"
FLIGHT_TIMELINE = "flight_time"
ITERATION_TIMELINE = "iteration"
#: z of the ground heat map mesh [m], slightly below the users / sensing points at z = 0.
HEATMAP_Z_M = -0.5
HEATMAP_RANGE_DB = 40.0
#: Length of the vehicle's body axes arrows [m].
BODY_AXES_M = 15.0

_USER_RGB = (194, 24, 91)
_SENSING_RGB = (230, 30, 30)
_UAV_RGB = (0, 170, 0)
_FLOWN_RGB = (30, 120, 255)


@runtime_checkable
class TelemetryLike(Protocol):
    """What :class:`FlightRecorder` needs from a telemetry sample (``link.TelemetrySample``).

    ``time_s`` [s] on any monotonic clock; geodetic position (WGS84 degrees) and altitude
    relative to home [m]; attitude [rad] (aerospace roll/pitch/yaw, yaw from north, clockwise);
    the current mission item; velocity [m/s] (only the horizontal magnitude is used).
    """

    @property
    def time_s(self) -> float: ...
    @property
    def lat_deg(self) -> float: ...
    @property
    def lon_deg(self) -> float: ...
    @property
    def rel_alt_m(self) -> float: ...
    @property
    def roll_rad(self) -> float: ...
    @property
    def pitch_rad(self) -> float: ...
    @property
    def yaw_rad(self) -> float: ...
    @property
    def current_seq(self) -> int: ...
    @property
    def vx_mps(self) -> float: ...
    @property
    def vy_mps(self) -> float: ...
    @property
    def vz_mps(self) -> float: ...


def _new_stream(path: str | Path, blueprint: Any | None) -> rr.RecordingStream:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4())
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    rec.save(p, default_blueprint=blueprint)
    return rec


def _close_stream(rec: rr.RecordingStream) -> None:
    """Flush everything and finalize the file (footer written) before returning."""
    rec.flush()
    rec.disconnect()


def _db(x: np.ndarray) -> np.ndarray:
    """10 log10(x); x <= 0 -> -inf (callers do not log those)."""
    x = np.asarray(x, dtype=float)
    with np.errstate(divide="ignore"):
        return np.where(x > 0, 10.0 * np.log10(np.where(x > 0, x, 1.0)), -np.inf)


def _blueprint(kind: str) -> rrb.Blueprint:
    timeline = PLAN_TIMELINE if kind == "plan" else FLIGHT_TIMELINE
    series = [rrb.TimeSeriesView(origin="rates", name="rates [bps/Hz]"),
              rrb.TimeSeriesView(origin="beampattern", name="beampattern gain / threshold [dB]")]
    if kind == "plan":
        series.append(rrb.TimeSeriesView(origin="solver", name="solver objective"))
        extra = [rrb.TextDocumentView(origin="scenario", name="scenario")]
    else:
        series.append(rrb.TimeSeriesView(origin="tracking", name="tracking error [m]"))
        extra = [rrb.TimeSeriesView(origin="mission", name="mission item / slot")]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="world (x east, y north, z up)"),
            rrb.Vertical(*series, *extra),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=timeline),
        collapse_panels=False,
    )


def _viridis(values_db: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """RGBA uint8 colours of ``values_db`` on viridis over [lo, hi]."""
    from matplotlib import colormaps

    t = np.clip((np.asarray(values_db, float) - lo) / max(hi - lo, 1e-9), 0.0, 1.0)
    return (colormaps["viridis"](t) * 255).astype(np.uint8)


def _grid_mesh(xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (row-major over (ny, nx)) and triangle indices of a ground grid mesh."""
    gx, gy = np.meshgrid(xs, ys)
    verts = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, HEATMAP_Z_M)])
    nx, ny = len(xs), len(ys)
    i = np.arange(ny - 1)[:, None] * nx + np.arange(nx - 1)[None, :]
    i = i.ravel()
    tris = np.concatenate([np.column_stack([i, i + 1, i + nx]),
                           np.column_stack([i + 1, i + nx + 1, i + nx])])
    return verts.astype(np.float32), tris.astype(np.uint32)


def _ground_gains(sol: Solution, n: int, pts: np.ndarray, q: np.ndarray, H: float) -> np.ndarray:
    # a^H G a (eq. 9) as the beampattern polynomial P_G(w) = rho_0 + 2 Re sum_l rho_l e^{j l w}
    # (model/trigpoly: the same value as basis(w) . theta), by Horner's rule in z = e^{j w}: one
    # complex exponential per grid point instead of M complex exponentials and a 3-operand
    # einsum (channel.beampattern_gains) or 2 (M - 1) cosines and sines (trigpoly.basis), which
    # took most of plan.rrd's time
    om = trigpoly.phase(channel.cos_aod(np.asarray(q, float), pts, H), sol.spacing_wavelengths)
    G = channel.total_covariance(sol.w[n], sol.Rs[n])
    M = sol.antennas
    th = trigpoly.autocorrelation(G)
    rho = th[1:M] + 1j * th[M:]                   # rho_l, l = 1 .. M - 1
    if M == 1:                                    # one antenna: no lag terms, the same gain everywhere
        return np.full(np.shape(om), float(th[0]))
    z = np.exp(1j * om)
    acc = np.full(z.shape, rho[-1])
    for r in rho[-2::-1]:
        acc = acc * z + r
    return th[0] + 2.0 * (acc * z).real


def evaluate_at(sol: Solution, n: int, position_m: Iterable[float],
                altitude_m: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rates (K,), gains (J,), thresholds (J,)) of slot ``n``'s planned beams with the UAV at
    horizontal ``position_m`` and ``altitude_m`` (default H): :meth:`Solution.evaluate`."""
    q = np.asarray(list(position_m), dtype=float)[:2]
    return sol.evaluate(q, sol.w[n], sol.Rs[n], altitude_m)


class _Heatmap:
    """The ground grid of a recording, its mesh and colour scale."""

    def __init__(self, sol: Solution, extent_m: Any, step_m: float | None) -> None:
        self.sol = sol
        self.xs, self.ys = heatmap_grid(sol, extent_m, step_m)
        gx, gy = np.meshgrid(self.xs, self.ys)
        self.pts = np.column_stack([gx.ravel(), gy.ravel()])
        # one colour scale for the whole recording: the planned slots' maximum (their grids
        # kept for the plan recording's frames, which are at the planned positions)
        self._planned = [to_db(_ground_gains(sol, n, self.pts, sol.q[n], sol.altitude_m))
                         for n in range(sol.N)]
        top = max(float(np.max(g)) for g in self._planned)
        self.hi = top
        self.lo = top - HEATMAP_RANGE_DB

    def log_static(self, rec: rr.RecordingStream) -> None:
        verts, tris = _grid_mesh(self.xs, self.ys)
        rec.log("world/beampattern", rr.Mesh3D(vertex_positions=verts, triangle_indices=tris),
                rr.AnyValues(grid_x_m=self.xs.astype(np.float64), grid_y_m=self.ys.astype(np.float64),
                             color_range_db=np.array([self.lo, self.hi])),
                static=True)

    def log_frame(self, rec: rr.RecordingStream, n: int, q: np.ndarray, H: float) -> None:
        if H == self.sol.altitude_m and np.array_equal(np.asarray(q, float), self.sol.q[n]):
            gdb = self._planned[n]
        else:
            gdb = to_db(_ground_gains(self.sol, n, self.pts, q, H))
        rec.log("world/beampattern",
                rr.Mesh3D.from_fields(vertex_colors=_viridis(gdb, self.lo, self.hi)),
                rr.AnyValues(gain_db=gdb.astype(np.float32)))


def _log_scene(rec: rr.RecordingStream, sol: Solution) -> None:
    """Static layout: axes, users, sensing points and area, planned trajectory."""
    H = sol.altitude_m
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    users = np.column_stack([sol.users, np.zeros(sol.K)])
    rec.log("world/users", rr.Points3D(users, labels=[f"user {k}" for k in range(sol.K)],
                                       colors=_USER_RGB, radii=4.0), static=True)
    if sol.J:
        tg = np.column_stack([sol.targets, np.zeros(sol.J)])
        rec.log("world/sensing_points", rr.Points3D(tg, labels=[f"m {j}" for j in range(sol.J)],
                                                    colors=_SENSING_RGB, radii=2.5), static=True)
    if sol.scenario.sensing_area_m is not None:
        (x0, x1), (y0, y1) = sol.scenario.sensing_area_m
        rect = [[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0], [x0, y0, 0.0]]
        rec.log("world/sensing_area", rr.LineStrips3D([rect], colors=_SENSING_RGB, radii=1.0),
                static=True)
    path3 = np.column_stack([sol.q, np.full(sol.N, H)])
    rec.log("world/uav/trajectory", rr.LineStrips3D([path3], colors=(20, 20, 20), radii=1.0,
                                                    labels=[f"{sol.design} ({sol.mode})"]),
            static=True)
    ends = np.array([[*sol.start_m, H], [*sol.end_m, H]], dtype=float)
    rec.log("world/uav/endpoints", rr.Points3D(ends, labels=["start", "end"], colors=(0, 0, 0),
                                               radii=3.0), static=True)


def _summary_doc(sol: Solution, kind: str, **extra: Any) -> str:
    s = sol.summary()
    s.pop("scenario", None)
    return json.dumps({"kind": kind, **s, "slots": sol.N, "slot_s": sol.slot_s, **extra},
                      indent=2, sort_keys=True, default=str)
