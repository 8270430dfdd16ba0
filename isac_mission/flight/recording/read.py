"""Reading recordings back (``rerun.chunk.RrdReader``), the review summary, the viewer."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from .common import FLIGHT_TIMELINE


@dataclasses.dataclass(frozen=True)
class Series:
    """One scalar series: ``times`` on ``timeline`` (int for sequences, float seconds for
    durations / timestamps; empty timeline name for static data) and ``values``."""

    timeline: str
    times: np.ndarray
    values: np.ndarray


class RecordingData:
    """An ``.rrd`` file read back with ``rerun.chunk.RrdReader`` (all chunks in memory).

    ``entities`` are the entity paths without the leading ``/`` (``world/users``, ...), rerun's
    own ``__properties`` excluded.
    """

    def __init__(self, path: str | Path) -> None:
        from rerun.chunk import RrdReader

        self.path = Path(path)
        reader = RrdReader(self.path)
        recs = reader.recordings()
        if not recs:
            raise ValueError(f"{self.path}: no recording in this file")
        self.application_id = recs[0].application_id
        self.recording_id = recs[0].recording_id
        # the first recording store is read (the file may also hold a blueprint store)
        # entity -> list of (timelines {name: np.ndarray}, components {name: list of row values})
        self._rows: dict[str, list[tuple[dict[str, np.ndarray], dict[str, list]]]] = {}
        for chunk in reader.stream():
            entity = chunk.entity_path.lstrip("/")
            if entity.startswith("__"):
                continue
            batch = chunk.to_record_batch()
            times: dict[str, np.ndarray] = {}
            comps: dict[str, list] = {}
            for i, field in enumerate(batch.schema):
                meta = field.metadata or {}
                kind = meta.get(b"rerun:kind", b"").decode()
                col = batch.column(i)
                if kind == "index":
                    times[meta.get(b"rerun:index_name", field.name.encode()).decode()] = _index_values(col)
                elif kind == "data":
                    comps[meta.get(b"rerun:component", field.name.encode()).decode()] = col.to_pylist()
            self._rows.setdefault(entity, []).append((times, comps))

    @property
    def entities(self) -> list[str]:
        return sorted(self._rows)

    @property
    def timelines(self) -> list[str]:
        return sorted({t for chunks in self._rows.values() for times, _ in chunks for t in times})

    def components(self, entity: str) -> list[str]:
        return sorted({c for _, comps in self._rows.get(entity.lstrip("/"), []) for c in comps})

    def component(self, entity: str, component: str,
                  timeline: str | None = None) -> list[tuple[Any, Any]]:
        """All rows of ``component`` (e.g. ``"Points3D:positions"``, ``"Scalars:scalars"``,
        ``"gain_db"`` for AnyValues) on ``entity`` as ``(time, value)`` sorted by time.

        ``time`` is on ``timeline`` (default: the entity's first timeline, else None = static);
        ``value`` is the row's list of component instances (python lists). Null rows (other
        components logged alone) are skipped.
        """
        out = []
        for times, comps in self._rows.get(entity.lstrip("/"), []):
            if component not in comps:
                continue
            tl = timeline if timeline is not None else (sorted(times)[0] if times else None)
            if tl is not None and tl not in times:
                continue
            tv = times[tl] if tl is not None else [None] * len(comps[component])
            out += [(t, v) for t, v in zip(tv, comps[component]) if v is not None]
        if out and out[0][0] is not None:
            out.sort(key=lambda tv: tv[0])
        return out

    def static(self, entity: str, component: str) -> Any:
        """The last static value of ``component`` on ``entity`` (None if absent)."""
        vals = [v for times, comps in self._rows.get(entity.lstrip("/"), []) if not times
                for v in comps.get(component, []) if v is not None]
        return vals[-1] if vals else None

    def text(self, entity: str) -> str | None:
        """A static TextDocument's text."""
        v = self.static(entity, "TextDocument:text")
        return v[0] if v else None

    def scalars(self, entity: str, timeline: str | None = None) -> Series:
        """The Scalars series of ``entity`` (first scalar of each row), sorted by time."""
        rows = self.component(entity, "Scalars:scalars", timeline)
        if timeline is None:
            for times, comps in self._rows.get(entity.lstrip("/"), []):
                if "Scalars:scalars" in comps and times:
                    timeline = sorted(times)[0]
                    break
        t = np.array([r[0] for r in rows]) if rows else np.array([])
        v = np.array([r[1][0] if r[1] else np.nan for r in rows], dtype=float)
        return Series(timeline or "", t, v)

    def scalar_entities(self, prefix: str = "") -> list[str]:
        return [e for e in self.entities if e.startswith(prefix)
                and "Scalars:scalars" in self.components(e)]


def _index_values(col: Any) -> np.ndarray:
    import pyarrow as pa

    if pa.types.is_duration(col.type) or pa.types.is_timestamp(col.type):
        unit = col.type.unit
        per_s = {"s": 1.0, "ms": 1e3, "us": 1e6, "ns": 1e9}[unit]
        return col.cast(pa.int64()).to_numpy(zero_copy_only=False).astype(float) / per_s
    return col.to_numpy(zero_copy_only=False)


def read_rrd(path: str | Path) -> RecordingData:
    """Read an ``.rrd`` file written by this module (or any rerun 0.41 recording)."""
    return RecordingData(path)


def summarize(path: str | Path) -> dict:
    """Key numbers of a plan or flight recording.

    Keys: ``path``, ``kind`` ("plan" / "flight"), ``design``, ``mode``, ``entities``,
    ``timelines``, ``slots`` (plan: slots recorded; flight: distinct slots flown through),
    ``avg_sum_rate`` [bps/Hz] (mean of ``rates/sum`` over slots, or over telemetry samples),
    ``worst_margin_db`` (min over time and points of gain_db - threshold_db; None without
    thresholds), ``worst_margin_point``, ``worst_margin_time``, ``heatmap_frames``,
    ``objective`` (plan: the solver history); for flights also ``samples``, ``flight_time_s``
    (last - first sample time) and ``max_tracking_error_m``.
    """
    data = read_rrd(path)
    info: dict[str, Any] = {}
    doc = data.text("summary")
    if doc:
        try:
            info = json.loads(doc)
        except json.JSONDecodeError:
            info = {}
    kind = info.get("kind") or ("flight" if FLIGHT_TIMELINE in data.timelines else "plan")
    out: dict[str, Any] = {"path": str(path), "kind": kind, "design": info.get("design"),
                           "mode": info.get("mode"), "entities": data.entities,
                           "timelines": data.timelines}
    sums = data.scalars("rates/sum")
    out["avg_sum_rate"] = float(np.mean(sums.values)) if sums.values.size else None
    worst, worst_j, worst_t = math.inf, None, None
    for e in data.scalar_entities("beampattern/"):
        if not e.endswith("/threshold_db"):
            continue
        base = e[: -len("/threshold_db")]
        thr = data.scalars(e)
        gain = data.scalars(base + "/gain_db")
        g_at = dict(zip(gain.times.tolist(), gain.values.tolist()))
        for t, v in zip(thr.times.tolist(), thr.values.tolist()):
            if t in g_at and g_at[t] - v < worst:
                worst, worst_j, worst_t = g_at[t] - v, int(base.rsplit("_", 1)[1]), t
    out["worst_margin_db"] = None if worst_j is None else float(worst)
    out["worst_margin_point"] = worst_j
    out["worst_margin_time"] = worst_t
    out["heatmap_frames"] = len(data.component("world/beampattern", "Mesh3D:vertex_colors"))
    if kind == "flight":
        out["samples"] = int(sums.values.size)
        flown = data.component("world/uav/flown", "Points3D:positions", FLIGHT_TIMELINE)
        ft = [t for t, _ in flown]
        out["flight_time_s"] = float(ft[-1] - ft[0]) if ft else 0.0
        err = data.scalars("tracking/error_m")
        out["max_tracking_error_m"] = float(np.max(err.values)) if err.values.size else None
        slots = data.scalars("mission/slot")
        out["slots"] = int(np.unique(slots.values).size) if slots.values.size else 0
        # The planned mission window: plan clock in [0, N slot_s]; takeoff and landing excluded.
        out["planned_avg_sum_rate"] = info.get("avg_weighted_sum_rate")
        window = float(info.get("slots", 0)) * float(info.get("slot_s", 0.0))
        pt = data.scalars("mission/plan_time_s")
        in_window = {t for t, v in zip(pt.times.tolist(), np.ravel(pt.values).tolist())
                     if 0.0 <= v <= window}
        vals = [v for t, v in zip(sums.times.tolist(), np.ravel(sums.values).tolist())
                if t in in_window]
        out["mission_avg_sum_rate"] = float(np.mean(vals)) if vals else None
    else:
        out["slots"] = int(np.unique(sums.times).size) if sums.times.size else 0
        obj = data.scalars("solver/objective")
        out["objective"] = obj.values.tolist()
    return out


def review_text(path: str | Path) -> str:
    """The human summary printed by ``isac-mission review`` without a display."""
    s = summarize(path)
    head = f"{Path(path).name}: {s['kind']} recording"
    if s.get("design"):
        head += f" (design {s['design']}, mode {s['mode']})"
    lines = [head]
    if s["kind"] == "flight":
        lines.append(f"  telemetry samples:      {s['samples']}")
        lines.append(f"  flight time:            {s['flight_time_s']:.1f} s")
        lines.append(f"  slots:                  {s['slots']} flown through")
    else:
        lines.append(f"  slots:                  {s['slots']}")
    rate = s["avg_sum_rate"]
    if s["kind"] == "flight":
        m, p = s.get("mission_avg_sum_rate"), s.get("planned_avg_sum_rate")
        lines.append("  sum rate, plan window:  " + ("n/a" if m is None else f"{m:.3f} bps/Hz")
                     + ("" if p is None else f" flown vs {p:.3f} bps/Hz planned"))
        lines.append("  sum rate, all samples:  " + ("n/a" if rate is None else f"{rate:.3f} bps/Hz")
                     + " (takeoff and landing included)")
    else:
        lines.append("  average sum rate:       " + ("n/a" if rate is None else f"{rate:.3f} bps/Hz"))
    if s["worst_margin_db"] is None:
        lines.append("  worst sensing margin:   n/a (no sensing threshold)")
    else:
        where = "slot" if s["kind"] == "plan" else "t ="
        t = s["worst_margin_time"]
        ts = f"{t:.1f} s" if s["kind"] == "flight" else f"{t}"
        lines.append(f"  worst sensing margin:   {s['worst_margin_db']:+.2f} dB "
                     f"(point {s['worst_margin_point']}, {where} {ts})")
    if s["kind"] == "flight":
        e = s["max_tracking_error_m"]
        lines.append("  largest tracking error: " + ("n/a" if e is None else f"{e:.2f} m"))
    elif s.get("objective"):
        obj = s["objective"]
        lines.append(f"  solver:                 {len(obj)} iterations, final objective {obj[-1]:.4g}")
    return "\n".join(lines)


def check_rrd(path: str | Path) -> None:
    """Raise ScenarioError (one line, exit 2) unless ``path`` is a complete, readable recording.

    Every chunk is decoded, and the footer rerun writes when it finalizes a file must be there:
    a file cut at a frame boundary decodes but has none (rerun only warns about that).
    """
    import warnings

    from rerun.chunk import RrdReader

    from ...errors import ScenarioError
    hint = "write it again (isac-mission plan, or upload --record)"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            reader = RrdReader(Path(path))
            recs = reader.recordings()
            for _ in reader.stream():
                pass
        except Exception as exc:  # noqa: BLE001 - rerun raises RuntimeError/OSError/ValueError
            why = (str(exc).strip().splitlines() or [type(exc).__name__])[-1]
            why = why.split(": ", 1)[-1] if why.startswith("Failed to read RRD") else why
            raise ScenarioError(f"{path}: not a complete rerun recording ({why}); {hint}") from None
    if any("no footer" in str(w.message) for w in caught):
        raise ScenarioError(f"{path}: truncated rerun recording (no footer); {hint}")
    if not recs:
        raise ScenarioError(f"{path}: no recording in this file; {hint}")


def open_viewer(path: str | Path) -> bool:
    """Open ``path`` in the rerun viewer if a display exists; False (nothing started) if not."""
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return False
    try:
        subprocess.Popen([sys.executable, "-m", "rerun_cli", str(path)],
                         stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, start_new_session=True)
    except OSError:
        return False
    return True
