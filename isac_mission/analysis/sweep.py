"""Parameter sweeps of the paper's section VI: sum rate against Gamma and against M.

``isac-mission sweep gamma|antennas SCENARIO [--values ...] [--mode hover|mobile]`` plans, at every
swept value, the proposed ISAC design and its benchmarks:

=========  ==========================================  ==========================================
mode       designs (CSV order)                          figures
=========  ==========================================  ==========================================
hover      isac, comm-only, sensing-only  (P1, P9)      ``sweep_<kind>.png`` (Fig. 3 for gamma),
                                                        ``hover_locations.png`` (Fig. 2, gamma)
mobile     isac, fly-hover-fly, straight,              ``sweep_<kind>.png`` (Figs 10 and 11)
           comm-only  (P2, FHF, SF, P2 at Gamma = 0)
=========  ==========================================  ==========================================

The scenario is swept exactly as given: only ``radio.gamma_db`` (kind ``gamma``, dB, ``-inf`` =
no sensing constraint) or ``radio.antennas`` (kind ``antennas``) changes from point to point.
The paper's own settings differ between figures, so to reproduce them edit the scenario first:

* Fig. 3 (hover, rate vs Gamma) and Fig. 2 (hover locations): the defaults of section VI,
  M = 12 (``missions/paper.toml`` as it is);
* Fig. 10 (mobile, rate vs Gamma): M = 16 -> set ``radio.antennas = 16``;
* Fig. 11 (mobile, rate vs M): Gamma = -60 dB -> set ``radio.gamma_db = -60.0``.

The default M axis is the paper's 8..20 and then 24, 28, 32 (the columns method, via ``auto``).

:func:`run_sweep` notes such differences in :meth:`SweepResult.lines`, it never changes them.

Output folder
-------------
``points/<kind>=<value>_<mode>_<design>.json``
    one file per point and design, written as soon as the point is done (atomically). A re-run
    into the same folder skips every point whose file exists and matches the sweep (same kind,
    mode, method and scenario apart from the swept field: the file's ``fingerprint``; ``auto``
    counts as the method it resolves to at the point's M, so fast points are shared); points that
    raised something other than :class:`~isac_mission.errors.InfeasibleProblem` (``status`` =
    ``"error"``) are retried. Content: ``format``, ``version``, ``fingerprint``, ``status``
    (``ok`` | ``infeasible`` | ``error``), ``row`` (the CSV row below, JSON types, non-finite
    floats as the strings ``"-inf"``/``"inf"``/``"nan"``), ``q_m`` (the planned hover point or
    trajectory, (N, 2)), ``computed_at`` (the swept value at which the planner actually ran: the
    Gamma-independent designs comm-only and sensing-only are planned once per antenna count in a
    gamma sweep and their result copied to every Gamma), ``scenario`` (the solved scenario's TOML
    tables), ``continuation`` (once the continuation pass checked the point: the neighbour's
    value and rate it started from), ``isac_start`` (comm-only points, once started from the
    ISAC solution: its value and rate) and, for errors, ``traceback``.
``points/<name>.npz``
    the point's solution arrays ``q``, ``w``, ``Rs`` (the start of the neighbour's
    continuation, :mod:`continuation`); copied GAMMA_FREE points have none.
``sweep.csv``
    rebuilt from all matching point files: one row per point and design, sorted by value then
    design, columns :data:`COLUMNS`. Floats are written with ``repr`` precision (``-inf``/``inf``),
    booleans as ``true``/``false``, missing values empty. Every column except the trailing
    ``solve_s`` (wall time) is a function of the inputs only, so runs on a local pool and on a
    Dask cluster agree byte for byte after :func:`strip_timing`.
``sweep_gamma.png`` / ``sweep_antennas.png``
    average sum rate per design against the swept value (:func:`plots.plot_sweep`); infeasible
    points are marked, not dropped. Sensing-only has no communication objective (its rate is 0
    by construction) and is left out of this figure (it is in the CSV).
``hover_locations.png``
    (hover mode, gamma sweeps) every hover optimum of the ISAC design per Gamma, plus comm-only
    as Gamma = 0 (:func:`plots.plot_hover_locations`).

Execution
---------
Points run on a local process pool (``workers``, default all cores; one point per process, the
planner inside a point then uses ``workers=1``: pools are never nested), or, with
``dask_address``, on an existing Dask distributed cluster: each point is submitted as
``solve_point(task)`` where ``task`` is a plain dict holding the (picklable) :class:`Scenario`;
results come back as plain dicts. A point that raises is a row with ``feasible = false`` and
the reason (the :class:`InfeasibleProblem` message, else ``"<ExceptionType>: <message>"``); the
other points continue. A single pending point runs in this process with the planner using
``workers`` processes itself.

Determinism: a point's result is a function of its inputs only, not of the points its process
solved before (:func:`isac_mission.conic.solve_checked` solves with ``warm_start=False``; with
cvxpy's default warm start, Clarabel's cached solver made results depend on solve history by
~1e-7 in the rates), hence the byte-for-byte agreement of pool and Dask runs.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import time
import traceback
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InfeasibleProblem, LinkError, ScenarioError
from ..parallel import Progress, default_workers
from ..model.scenario import Scenario

KINDS = ("gamma", "antennas")
MODES = ("hover", "mobile")
#: Designs planned per point, in CSV order (the proposed design first).
DEFAULT_DESIGNS = {"hover": ("isac", "comm-only", "sensing-only"),
                   "mobile": ("isac", "fly-hover-fly", "straight", "comm-only")}
#: Every design the planners accept, in CSV order (``designs=`` may pick any of them).
ALL_DESIGNS = {"hover": ("isac", "comm-only", "sensing-only"),
               "mobile": ("isac", "fly-hover-fly", "straight", "comm-only", "sensing-only")}
#: Designs whose result does not depend on Gamma (planned once per antenna count).
GAMMA_FREE = frozenset({"comm-only", "sensing-only"})
#: Designs left out of the rate figure (no communication objective).
NOT_PLOTTED = frozenset({"sensing-only"})
DEFAULT_VALUES = {"gamma": (-70.0, -60.0, -50.0, -45.0, -43.0, -40.0, -37.0),
                  "antennas": (8, 10, 12, 14, 16, 18, 20, 24, 28, 32)}
#: The paper's settings per figure (section VI), for the notes in :meth:`SweepResult.lines`.
PAPER_SETTINGS = {("gamma", "hover"): ("Fig. 3", "antennas", 12),
                  ("gamma", "mobile"): ("Fig. 10", "antennas", 16),
                  ("antennas", "hover"): (None, "gamma_db", -43.0),
                  ("antennas", "mobile"): ("Fig. 11", "gamma_db", -60.0)}

#: CSV columns, in order. ``value`` is the swept value; ``gamma_db``/``antennas`` the point's
#: scenario (for comm-only the threshold actually enforced is 0). ``min_sensing_gain_db`` is
#: min over slots and sensing points of a^H G a / d^2 [dB] (>= gamma_db when sensing holds).
#: ``x_m, y_m``: the hover point (hover designs; fly-hover-fly: where it hovers); ``optima_m``
#: every hover optimum found, "x y;x y". ``start``: ``cold`` (the planner's own start) or
#: ``continued from <value>`` (the neighbour's solution won, :mod:`continuation`).
#: ``reason`` is empty when the point was solved.
COLUMNS = ("kind", "value", "gamma_db", "antennas", "mode", "design", "method", "feasible",
           "avg_weighted_sum_rate", "iterations", "min_sensing_gain_db", "x_m", "y_m",
           "optima_m", "start", "reason", "solve_s")
#: Columns that depend on timing, not only on the inputs.
TIMING_COLUMNS = ("solve_s",)

POINT_FORMAT = "isac-mission sweep point"
POINT_VERSION = 1


# ------------------------------------------------------------------------------ values
def parse_values(kind: str, text: str | None) -> list:
    """``"-70,-60,-inf"`` -> ``[-70.0, -60.0, -inf]`` (gamma, dB) or ``"8,12"`` -> ``[8, 12]``.

    ``None`` or empty gives :data:`DEFAULT_VALUES`. Duplicates are dropped, order is kept.

    Raises
    ------
    ScenarioError
        unknown kind, a value that is not a number (gamma: finite or ``-inf``) or not an
        integer >= 1 (antennas).
    """
    if kind not in KINDS:
        raise ScenarioError(f"sweep kind must be one of {KINDS}, not {kind!r}")
    if text is None or not text.strip():
        return list(DEFAULT_VALUES[kind])
    out: list = []
    for part in text.split(","):
        s = part.strip()
        if not s:
            continue
        if kind == "gamma":
            try:
                v = float(s)
            except ValueError:
                raise ScenarioError(f"--values: {s!r} is not a number (Gamma in dB, or -inf)") from None
            if math.isnan(v) or v == math.inf:
                raise ScenarioError(f"--values: Gamma must be finite dB or -inf, not {s!r}")
        else:
            try:
                f = float(s)
            except ValueError:
                raise ScenarioError(f"--values: {s!r} is not an antenna count") from None
            if not (math.isfinite(f) and f == int(f) and f >= 1):
                raise ScenarioError(f"--values: antenna counts are integers >= 1, not {s!r}")
            v = int(f)
        if v not in out:
            out.append(v)
    if not out:
        raise ScenarioError("--values: no values given")
    return out


def value_token(kind: str, value: Any) -> str:
    """The value as written in point file names: ``-43``, ``-42.5``, ``-inf``, ``16``."""
    if kind == "antennas":
        return str(int(value))
    v = float(value)
    if v == -math.inf:
        return "-inf"
    return str(int(v)) if v == int(v) else repr(v)


def point_name(kind: str, value: Any, mode: str, design: str) -> str:
    """``gamma=-43_hover_isac`` (the point file is ``points/<name>.json``)."""
    return f"{kind}={value_token(kind, value)}_{mode}_{design}"


def _point_scenario(sc: Scenario, kind: str, value: Any) -> Scenario:
    return sc.replace(gamma_db=float(value)) if kind == "gamma" else sc.replace(antennas=int(value))


def fingerprint(sc: Scenario, kind: str, mode: str, method: str) -> str:
    """sha256 of the sweep's identity: kind, mode, method, scenario without the swept field."""
    data = sc.to_dict()
    data["radio"] = dict(data["radio"])
    data["radio"].pop("gamma_db" if kind == "gamma" else "antennas", None)
    blob = json.dumps({"kind": kind, "mode": mode, "method": method, "scenario": data},
                      sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


# ------------------------------------------------------------------------------ one point
def _min_sensing_gain_db(sol) -> float:
    d2 = ((sol.q[:, None, :] - sol.targets[None, :, :]) ** 2).sum(axis=-1) + sol.altitude_m ** 2
    g = float(np.min(sol.gains / d2)) if sol.gains.size else math.nan
    return 10.0 * math.log10(g) if g > 0 else (-math.inf if g == g else math.nan)


def _hover_xy(sol) -> tuple[float | None, float | None, list]:
    if sol.mode == "hover":
        optima = [p.tolist() for p in sol.hover_points_m]
        return float(sol.q[0, 0]), float(sol.q[0, 1]), [[float(a), float(b)] for a, b in optima]
    p = sol.diagnostics.get("hover_point_m")
    if sol.design == "fly-hover-fly" and p is not None:
        optima = sol.diagnostics.get("hover_optima_m") or [p]
        return float(p[0]), float(p[1]), [[float(a), float(b)] for a, b in optima]
    return None, None, []


def solve_point(task: Mapping[str, Any]) -> dict:
    """Plan one design at one point; never raises (except KeyboardInterrupt).

    ``task``: ``scenario`` (:class:`Scenario`), ``mode``, ``design``, ``method``, ``workers``
    (the planner's processes), ``kind`` and ``value`` (labels only). Returns a plain dict:
    ``status``, ``row`` (CSV fields other than kind/value), ``q_m``, ``traceback``, ``scenario``.
    Runs anywhere the package imports: a local worker process or a Dask worker.
    """
    sc: Scenario = task["scenario"]
    mode, design, method = task["mode"], task["design"], task["method"]
    workers = task.get("workers", 1)
    row: dict[str, Any] = {"gamma_db": sc.gamma_db, "antennas": sc.antennas, "mode": mode,
                           "design": design, "method": method, "feasible": False,
                           "avg_weighted_sum_rate": math.nan, "iterations": None,
                           "min_sensing_gain_db": math.nan, "x_m": None, "y_m": None,
                           "optima_m": [], "start": "cold", "reason": "",
                           "solve_s": math.nan}
    out: dict[str, Any] = {"status": "error", "row": row, "q_m": None, "traceback": None,
                           "scenario": sc.to_dict()}
    t0 = time.perf_counter()
    try:
        if mode == "hover":
            from ..planning.placement import plan_hover
            sol = plan_hover(sc, design, method=method, workers=workers)
        elif mode == "mobile":
            from ..planning.trajectory import plan_mobile
            sol = plan_mobile(sc, design, method=method, workers=workers)
        else:
            raise ValueError(f"mode must be one of {MODES}, not {mode!r}")
    except InfeasibleProblem as exc:
        out["status"] = "infeasible"
        row["reason"] = str(exc) or "infeasible"
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # noqa: BLE001 - a failed point must not stop the sweep
        row["reason"] = f"{type(exc).__name__}: {exc}"
        out["traceback"] = traceback.format_exc()
    else:
        x, y, optima = _hover_xy(sol)
        row.update(feasible=bool(sol.feasible), avg_weighted_sum_rate=sol.avg_weighted_sum_rate,
                   iterations=int(sol.iterations), min_sensing_gain_db=_min_sensing_gain_db(sol),
                   x_m=x, y_m=y, optima_m=optima, solve_s=float(sol.solve_s))
        out["q_m"] = sol.q.tolist()
        out["arrays"] = {"q": np.asarray(sol.q), "w": np.asarray(sol.w), "Rs": np.asarray(sol.Rs)}
        if sol.feasible:
            out["status"] = "ok"
        else:
            out["status"] = "infeasible"
            row["reason"] = "the planner returned a solution marked infeasible"
        return out
    row["solve_s"] = time.perf_counter() - t0
    return out


# ------------------------------------------------------------------------------ files
def _to_json(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _to_json(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_to_json(x) for x in v]
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return f if math.isfinite(f) else ("nan" if f != f else ("-inf" if f < 0 else "inf"))
    if isinstance(v, np.integer):
        return int(v)
    return v


_FLOAT_FIELDS = ("value", "gamma_db", "avg_weighted_sum_rate", "min_sensing_gain_db", "x_m",
                 "y_m", "solve_s")


def _row_from_json(row: Mapping[str, Any]) -> dict:
    r = dict(row)
    for k in _FLOAT_FIELDS:
        v = r.get(k)
        if isinstance(v, str):
            r[k] = float(v)
    if r.get("kind") == "antennas" and r.get("value") is not None:
        r["value"] = int(r["value"])
    r["optima_m"] = [[float(a), float(b)] for a, b in r.get("optima_m") or []]
    r["feasible"] = bool(r.get("feasible"))
    r.setdefault("start", "cold")
    return r


def _write_json_atomic(path: Path, data: Any) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(_to_json(data), indent=1, sort_keys=True, allow_nan=False) + "\n")
    os.replace(tmp, path)


def read_point(path: str | Path) -> dict | None:
    """A point file's content (row decoded), or None if it is missing, unreadable or foreign."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("format") != POINT_FORMAT \
            or data.get("version") != POINT_VERSION or not isinstance(data.get("row"), dict):
        return None
    data["row"] = _row_from_json(data["row"])
    return data


def _fmt(col: str, v: Any) -> str:
    if v is None:
        return ""
    if col == "optima_m":
        return ";".join(f"{float(a)!r} {float(b)!r}" for a, b in v)
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        f = float(v)
        if f != f:
            return ""
        return repr(f) if math.isfinite(f) else ("-inf" if f < 0 else "inf")
    return str(v)


def _design_rank(mode: str, design: str) -> int:
    order = ALL_DESIGNS.get(mode, ())
    return order.index(design) if design in order else len(order)


def sort_rows(rows: Iterable[Mapping[str, Any]]) -> list[dict]:
    """Rows sorted by (kind, mode, value, design in CSV order, design name)."""
    return sorted((dict(r) for r in rows),
                  key=lambda r: (str(r["kind"]), str(r["mode"]), float(r["value"]),
                                 _design_rank(str(r["mode"]), str(r["design"])), str(r["design"])))


def csv_text(rows: Iterable[Mapping[str, Any]], *, timing: bool = True) -> str:
    """The sweep.csv content for ``rows`` (sorted here); ``timing=False`` drops ``solve_s``."""
    cols = [c for c in COLUMNS if timing or c not in TIMING_COLUMNS]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in sort_rows(rows):
        w.writerow([_fmt(c, r.get(c)) for c in cols])
    return buf.getvalue()


def write_csv(rows: Iterable[Mapping[str, Any]], path: str | Path) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
    tmp.write_text(csv_text(rows))
    os.replace(tmp, p)
    return p


def read_csv(path: str | Path) -> list[dict]:
    """Rows of a sweep.csv with typed values (float, int, bool, None for empty)."""
    out = []
    with open(path, newline="") as fh:
        for rec in csv.DictReader(fh):
            r: dict[str, Any] = {}
            for k, s in rec.items():
                if k == "optima_m":
                    r[k] = [[float(t) for t in p.split()] for p in s.split(";") if p.strip()]
                elif k in ("feasible",):
                    r[k] = s == "true"
                elif k in ("antennas", "iterations"):
                    r[k] = int(s) if s else None
                elif k in _FLOAT_FIELDS:
                    r[k] = float(s) if s else (math.nan if k in ("avg_weighted_sum_rate",
                                                                 "min_sensing_gain_db", "solve_s")
                                               else None)
                else:
                    r[k] = s
            if r.get("kind") == "antennas" and r.get("value") is not None:
                r["value"] = int(r["value"])
            out.append(r)
    return out


def strip_timing(text: str) -> str:
    """sweep.csv text without the timing columns (for byte-for-byte comparisons)."""
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:
        return text
    keep = [i for i, c in enumerate(rows[0]) if c not in TIMING_COLUMNS]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    for r in rows:
        w.writerow([r[i] for i in keep])
    return buf.getvalue()


# ------------------------------------------------------------------------------ result
@dataclasses.dataclass
class SweepResult:
    """What :func:`run_sweep` did.

    ``rows``: every row of sweep.csv (typed, sorted); ``computed``/``reused``: point names
    planned in this run / taken from existing point files (or copied from the same
    Gamma-independent result); ``plans_run``: planner calls made (a Gamma-independent design
    feeds several points); ``wall_s``: wall time of this run; ``notes``: remarks (paper
    settings, ignored files, lost points).
    """

    kind: str
    mode: str
    out_dir: Path
    rows: list[dict]
    csv_path: Path
    figure_paths: list[Path]
    computed: list[str]
    reused: list[str]
    wall_s: float
    backend: str
    plans_run: int = 0
    notes: list[str] = dataclasses.field(default_factory=list)

    @property
    def failed(self) -> list[dict]:
        return [r for r in self.rows if not r["feasible"]]

    def lines(self) -> list[str]:
        """A short table for the terminal: value, design, rate, feasible (+ reason)."""
        unit = " [dB]" if self.kind == "gamma" else ""
        out = [f"{'Gamma' if self.kind == 'gamma' else 'M':>8}{unit}  {'design':<14} "
               f"{'rate [bps/Hz]':>13}  feasible"]
        for r in self.rows:
            rate = r["avg_weighted_sum_rate"]
            rs = f"{rate:13.4f}" if isinstance(rate, float) and math.isfinite(rate) else f"{'-':>13}"
            line = f"{value_token(self.kind, r['value']):>8}{' ' * len(unit)}  {r['design']:<14} {rs}  " \
                   f"{'yes' if r['feasible'] else 'no'}"
            if not r["feasible"] and r.get("reason"):
                reason = r["reason"]
                line += f"  ({reason if len(reason) <= 100 else reason[:97] + '...'})"
            out.append(line)
        out.append(f"{len(self.rows)} rows: {len(self.computed)} point(s) from {self.plans_run} "
                   f"planner run(s), {len(self.reused)} reused, {len(self.failed)} "
                   f"infeasible/failed; {self.wall_s:.1f} s on {self.backend}")
        out += [f"note: {n}" for n in self.notes]
        out.append(f"wrote {self.csv_path}" + "".join(f", {p}" for p in self.figure_paths))
        return out


# ------------------------------------------------------------------------------ the sweep
@dataclasses.dataclass
class _Task:
    key: tuple
    design: str
    value: Any            # the swept value the planner runs at
    scenario: Scenario
    names: list[str]      # point names fed by this task
    values: list[Any]     # their swept values


def _row_for(kind: str, value: Any, res: Mapping[str, Any], sc: Scenario) -> dict:
    row = dict(res["row"])
    psc = _point_scenario(sc, kind, value)
    row.update(kind=kind, value=float(value) if kind == "gamma" else int(value),
               gamma_db=psc.gamma_db, antennas=psc.antennas)
    return row


def _point_record(kind: str, value: Any, res: Mapping[str, Any], sc: Scenario, fp: str,
                  computed_at: Any) -> dict:
    return {"format": POINT_FORMAT, "version": POINT_VERSION, "fingerprint": fp,
            "status": res["status"], "row": _row_for(kind, value, res, sc), "q_m": res.get("q_m"),
            "computed_at": computed_at, "scenario": res.get("scenario"),
            **({"traceback": res["traceback"]} if res.get("traceback") else {})}


def _run_local(tasks: list[_Task], payloads: list[dict], workers: int, on_done) -> str:
    if len(tasks) == 1 or workers == 1:
        with Progress("sweep points", len(tasks)) as bar:
            for t, p in zip(tasks, payloads):
                on_done(t, solve_point(p))
                bar.advance()
        return "this process"
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else None
    n = min(workers, len(tasks))
    pool = ProcessPoolExecutor(max_workers=n, mp_context=ctx)
    try:
        with Progress("sweep points", len(tasks)) as bar:
            futs = {pool.submit(solve_point, p): t for t, p in zip(tasks, payloads)}
            for fut in as_completed(futs):
                t = futs[fut]
                try:
                    res = fut.result()
                except Exception as exc:  # the worker process died (BrokenProcessPool, ...)
                    res = _lost(payloads[tasks.index(t)], exc)
                on_done(t, res)
                bar.advance()
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    return f"a local pool of {n} process{'es' if n > 1 else ''}"


def _lost(payload: Mapping[str, Any], exc: BaseException) -> dict:
    """A point whose worker never returned: reported, but no point file (retried on resume)."""
    sc = payload["scenario"]
    return {"status": "lost", "q_m": None, "traceback": None, "scenario": sc.to_dict(),
            "row": {"gamma_db": sc.gamma_db, "antennas": sc.antennas, "mode": payload["mode"],
                    "design": payload["design"], "method": payload["method"], "feasible": False,
                    "avg_weighted_sum_rate": math.nan, "iterations": None,
                    "min_sensing_gain_db": math.nan, "x_m": None, "y_m": None, "optima_m": [],
                    "start": "cold", "reason": f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__,
                    "solve_s": math.nan}}


def _run_dask(tasks: list[_Task], payloads: list[dict], address: str, on_done,
              timeout_s: float) -> str:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ScenarioError("--dask needs dask.distributed: pip install 'isac-mission[dask]'") from None
    try:
        client = Client(address, timeout=f"{timeout_s}s", set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise LinkError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
    try:
        token = hashlib.sha256(f"{time.time_ns()}-{os.getpid()}".encode()).hexdigest()[:10]
        with Progress("sweep points (dask)", len(tasks)) as bar:
            futs = {}
            for t, p in zip(tasks, payloads):
                key = f"isac-sweep-{t.names[0]}-{token}"
                futs[client.submit(solve_point, p, key=key, pure=False, retries=0)] = (t, p)
            for fut in as_completed(list(futs), loop=client.loop):
                t, p = futs[fut]
                try:
                    res = fut.result()
                except Exception as exc:  # worker lost, KilledWorker, unpicklable result, ...
                    res = _lost(p, exc)
                on_done(t, res)
                bar.advance()
        n = len(client.nthreads())
    finally:
        client.close()
    return f"Dask cluster {address} ({n} workers)"


def run_sweep(sc: Scenario, kind: str, values: Sequence[Any], *, mode: str = "mobile",
              out_dir: str | Path, method: str = "auto", workers: int | None = None,
              dask_address: str | None = None, designs: Sequence[str] | None = None,
              retry_errors: bool = True, figures: bool = True,
              dask_timeout_s: float = 20.0, continuation: bool = True) -> SweepResult:
    """Plan every (value, design) point not already in ``out_dir``; write CSV and figures.

    Parameters
    ----------
    sc : the scenario, swept exactly as given apart from the swept field
    kind : "gamma" (values in dB, -inf allowed) or "antennas" (integers)
    values : the swept values (see :func:`parse_values`)
    mode : "hover" (P1) or "mobile" (P2)
    designs : default :data:`DEFAULT_DESIGNS` of the mode; any of :data:`ALL_DESIGNS`
    method : beamforming method; "auto" resolves per point (fast below 24 antennas, columns
        from 24) and each point file records the method it used
    workers : local processes (None: all cores); ignored with ``dask_address``
    dask_address : "tcp://HOST:PORT" of a running Dask scheduler
    retry_errors : re-plan points whose file records an unexpected error (not infeasibility)
    figures : write the PNG figures (the CSV is always written)
    dask_timeout_s : how long to try to reach the Dask scheduler
    continuation : after the cold points, continue the optimised designs along the sweep
        (:mod:`continuation`: M ascending from the M - 2 solution padded with zeros, Gamma
        descending from the larger Gamma's solution), keeping the better result per point;
        runs in this process, the planner using ``workers`` processes

    Raises
    ------
    ScenarioError : bad kind, mode, design or values
    LinkError : the Dask scheduler cannot be reached
    """
    t0 = time.perf_counter()
    if kind not in KINDS:
        raise ScenarioError(f"sweep kind must be one of {KINDS}, not {kind!r}")
    if mode not in MODES:
        raise ScenarioError(f"sweep mode must be one of {MODES}, not {mode!r}")
    from ..beams.location import METHODS, resolve_method
    if method not in METHODS:
        raise ScenarioError(f"method must be one of {', '.join(METHODS)}, not {method!r}")
    designs = tuple(DEFAULT_DESIGNS[mode] if designs is None else designs)
    bad = [d for d in designs if d not in ALL_DESIGNS[mode]]
    if bad:
        raise ScenarioError(f"{mode} sweeps plan designs {ALL_DESIGNS[mode]}, not {bad}")
    if values is None:
        values = parse_values(kind, None)
    else:
        values = list(values)
        if not values:
            raise ScenarioError("sweep: no values given")
        values = parse_values(kind, ",".join(repr(float(v)) if kind == "gamma" else str(v)
                                             for v in values))

    def point_method(v) -> str:
        # ``auto`` is recorded as the method it resolves to at the point's M: an auto sweep's
        # points below 24 antennas are fast points (same fingerprint, reused both ways).
        return resolve_method(method, int(v) if kind == "antennas" else sc.M)

    def fp_of(v) -> str:
        return fingerprint(sc, kind, mode, point_method(v))

    out = Path(out_dir)
    pdir = out / "points"
    pdir.mkdir(parents=True, exist_ok=True)
    notes: list[str] = []

    # -- what is already there
    existing: dict[str, dict] = {}
    foreign = 0
    for f in sorted(pdir.glob("*.json")):
        data = read_point(f)
        if data is None or data.get("fingerprint") != fp_of(
                data["row"].get("antennas", 0) if kind == "antennas" else None):
            foreign += 1
            continue
        existing[f.stem] = data

    def usable(data: dict | None) -> bool:
        if data is None:
            return False
        return data["status"] in ("ok", "infeasible") or not retry_errors

    # -- tasks for the missing points (Gamma-independent designs: once per antenna count)
    tasks: dict[tuple, _Task] = {}
    reused: list[str] = []
    shared_done: dict[tuple, dict] = {}
    for name, data in existing.items():
        r = data["row"]
        if kind == "gamma" and r["design"] in GAMMA_FREE and usable(data):
            shared_done.setdefault((r["design"], None), data)
    for v in values:
        for d in designs:
            name = point_name(kind, v, mode, d)
            if usable(existing.get(name)):
                reused.append(name)
                continue
            key = (d, None) if kind == "gamma" and d in GAMMA_FREE else (d, v)
            if key in shared_done:          # same result already computed at another Gamma
                src = shared_done[key]
                res = {"status": src["status"], "row": src["row"], "q_m": src.get("q_m"),
                       "scenario": src.get("scenario"), "traceback": src.get("traceback")}
                rec = _point_record(kind, v, res, sc, fp_of(v), src.get("computed_at"))
                _write_json_atomic(pdir / f"{name}.json", rec)
                existing[name] = read_point(pdir / f"{name}.json")
                reused.append(name)
                continue
            if key not in tasks:  # a shared (Gamma-free) task runs at the first value needing it
                tasks[key] = _Task(key=key, design=d, value=v, scenario=_point_scenario(sc, kind, v),
                                   names=[], values=[])
            tasks[key].names.append(name)
            tasks[key].values.append(v)

    todo = list(tasks.values())
    parallel = dask_address is not None or (len(todo) > 1 and (workers is None or workers > 1))
    nworkers = default_workers() if workers is None else max(1, int(workers))
    inner = 1 if parallel else nworkers
    payloads = [{"scenario": t.scenario, "mode": mode, "design": t.design,
                 "method": point_method(t.value),
                 "workers": inner, "kind": kind, "value": t.value} for t in todo]
    computed: list[str] = []
    lost: list[dict] = []

    def on_done(task: _Task, res: dict) -> None:
        for name, v in zip(task.names, task.values):
            rec = _point_record(kind, v, res, sc, fp_of(v), task.value)
            if res["status"] == "lost":
                lost.append(rec["row"])
                continue
            _write_json_atomic(pdir / f"{name}.json", rec)
            if res.get("arrays") is not None:
                _write_npz_atomic(pdir / f"{name}.npz", res["arrays"])
            existing[name] = read_point(pdir / f"{name}.json")
            computed.append(name)

    if not todo:
        backend = "nothing to plan (all points present)"
    elif dask_address is not None:
        backend = _run_dask(todo, payloads, dask_address, on_done, dask_timeout_s)
    else:
        backend = _run_local(todo, payloads, nworkers, on_done)

    if continuation:
        _continue_sweep(sc, kind, values, mode, method, designs, pdir, existing, nworkers, notes)

    # -- CSV and figures from all matching point files (+ points whose worker was lost)
    rows = sort_rows([d["row"] for d in existing.values()] + lost)
    csv_path = write_csv(rows, out / "sweep.csv")
    figure_paths = _figures(rows, out, kind, mode, sc) if figures else []

    if foreign:
        notes.append(f"{foreign} file(s) in {pdir} belong to another sweep (different scenario, "
                     f"mode or method) or are unreadable: ignored")
    if lost:
        notes.append(f"{len(lost)} point(s) lost their worker; re-run to retry them")
    fig_name, field, paper_value = PAPER_SETTINGS[(kind, mode)]
    have = sc.antennas if field == "antennas" else sc.gamma_db
    if fig_name and not math.isclose(have, paper_value, rel_tol=0.0, abs_tol=1e-9):
        what = "M" if field == "antennas" else "Gamma"
        unit = "" if field == "antennas" else " dB"
        notes.append(f"the paper's {fig_name} uses {what} = {paper_value:g}{unit}; this sweep used "
                     f"{what} = {have:g}{unit} from the scenario (set radio.{field} = "
                     f"{paper_value!r} to reproduce it)")
    return SweepResult(kind=kind, mode=mode, out_dir=out, rows=rows, csv_path=csv_path,
                       figure_paths=figure_paths, computed=computed, reused=reused,
                       wall_s=time.perf_counter() - t0, backend=backend, plans_run=len(todo),
                       notes=notes)


def _write_npz_atomic(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
    np.savez(tmp, **{k: np.asarray(v) for k, v in arrays.items()})
    os.replace(tmp, path)


def _read_npz(path: Path) -> dict | None:
    try:
        with np.load(path) as z:
            return {k: z[k] for k in ("q", "w", "Rs")}
    except (OSError, KeyError, ValueError):
        return None


def _comm_only_arrays(pdir: Path, kind: str, v, values, mode: str,
                      existing: dict) -> tuple[dict | None, float | None]:
    """The comm-only plan of the point's M (gamma sweeps: planned once, at any value) and its
    rate (the continuation mark: a better comm-only plan re-runs the ISAC continuation)."""
    for u in ([v] if kind == "antennas" else values):
        name = point_name(kind, u, mode, "comm-only")
        arrays = _read_npz(pdir / f"{name}.npz")
        if arrays is not None and name in existing and existing[name]["row"]["feasible"]:
            return arrays, float(existing[name]["row"]["avg_weighted_sum_rate"])
    return None, None


def _comm_only_from_isac(sc: Scenario, kind: str, seq: list, mode: str, method: str,
                         pdir: Path, existing: dict, workers: int, notes: list[str]) -> None:
    """comm-only also starts from the ISAC solution, which is feasible for it (comm-only is
    ISAC with Gamma = 0, a relaxation): comm-only >= ISAC at every point by construction.

    Gamma sweeps: comm-only is planned once (Gamma-free), so it starts from the best ISAC
    solution of the sweep and every copy of the comm-only point is updated when that start wins.
    M sweeps: at every M, from the ISAC solution of the same M (before comm-only's own
    continuation along M, which then carries the improvement to larger M)."""
    if kind == "gamma":
        isac = [(existing[n]["row"]["avg_weighted_sum_rate"], v) for v in seq
                if (n := point_name(kind, v, mode, "isac")) in existing
                and existing[n]["row"]["feasible"]]
        comm = [point_name(kind, v, mode, "comm-only") for v in seq
                if point_name(kind, v, mode, "comm-only") in existing]
        groups = [(max(isac)[1], comm)] if isac and comm else []
    else:
        groups = [(v, [point_name(kind, v, mode, "comm-only")]) for v in seq
                  if point_name(kind, v, mode, "comm-only") in existing]
    won = []
    for v_i, comm in groups:
        if _comm_only_from_isac_at(sc, kind, v_i, comm, mode, method, pdir, existing, workers):
            won.append(value_token(kind, v_i))
    if won:
        notes.append(f"comm-only: improved by starting from the ISAC solution at "
                     f"{', '.join(won)}")


#: Point-file keys kept when a point is rewritten by the continuation pass.
_RECORD_KEYS = ("format", "version", "fingerprint", "status", "row", "q_m", "computed_at",
                "scenario", "continuation", "isac_start", "traceback")


def _comm_only_from_isac_at(sc: Scenario, kind: str, v_i, comm: list[str], mode: str,
                            method: str, pdir: Path, existing: dict, workers: int) -> bool:
    """Plan comm-only from the ISAC solution at ``v_i`` and update the comm-only points
    ``comm`` if it (or the start itself) beats them. The point's ``isac_start`` mark
    {"from", "from_rate"} skips the work on a re-run while that ISAC result is unchanged.
    Returns whether the ISAC start won."""
    from . import continuation as cont

    name_i = point_name(kind, v_i, mode, "isac")
    data_i = existing.get(name_i)
    if data_i is None or not data_i["row"]["feasible"]:
        return False
    rate_i = float(data_i["row"]["avg_weighted_sum_rate"])
    prev = _read_npz(pdir / f"{name_i}.npz")
    tag = f"isac at {value_token(kind, v_i)}"
    first = existing[comm[0]]
    # (point files of Gamma sweeps from before the ``isac_start`` key kept it in ``continuation``)
    mark = first.get("isac_start") or first.get("continuation") or {}
    if prev is None or (mark.get("from") == tag and mark.get("from_rate") == rate_i):
        return False
    t0 = time.perf_counter()
    start, sol = cont.continued_solution(_point_scenario(sc, kind, v_i), prev, mode,
                                         "comm-only", method, workers)
    row = first["row"]
    best, best_rate = None, row["avg_weighted_sum_rate"] if row["feasible"] else -math.inf
    if not math.isfinite(best_rate):
        best_rate = -math.inf
    for cand in (start, sol):
        if cand is not None and cand.feasible and cont.better(cand.avg_weighted_sum_rate,
                                                              best_rate):
            best, best_rate = cand, cand.avg_weighted_sum_rate
    for name in comm:
        data = existing[name]
        if best is not None:
            x, y, optima = _hover_xy(best)
            new_row = dict(data["row"], feasible=True, avg_weighted_sum_rate=best_rate,
                           iterations=int(best.iterations),
                           min_sensing_gain_db=_min_sensing_gain_db(best), x_m=x, y_m=y,
                           optima_m=optima, reason="", start=f"continued from {tag}",
                           solve_s=float(data["row"].get("solve_s") or 0.0)
                           + time.perf_counter() - t0)
            _write_npz_atomic(pdir / f"{name}.npz", {"q": best.q, "w": best.w, "Rs": best.Rs})
            data = dict(data, status="ok", row=new_row, q_m=best.q.tolist())
        data["isac_start"] = {"from": tag, "from_rate": rate_i}
        rec = {k: data[k] for k in _RECORD_KEYS if k in data}
        _write_json_atomic(pdir / f"{name}.json", rec)
        existing[name] = read_point(pdir / f"{name}.json")
    return best is not None


def _continue_sweep(sc: Scenario, kind: str, values: list, mode: str, method: str,
                    designs: Sequence[str], pdir: Path, existing: dict, workers: int,
                    notes: list[str]) -> None:
    """The continuation pass (:mod:`continuation`): for each optimised design, in continuation
    order, plan every point again from its neighbour's final solution and keep the better.

    A point file records ``continuation`` = {"from", "from_rate"} once checked, so a re-run
    repeats the check only when the neighbour's result changed."""
    from . import continuation as cont

    seq = cont.order(kind, list(values))
    timing = []     # where the pass's time goes (a note of the sweep): (step, re-plans, s)
    for design in designs:
        if design == "comm-only" and "isac" in designs:
            t_step = time.perf_counter()
            _comm_only_from_isac(sc, kind, seq, mode, method, pdir, existing, workers, notes)
            timing.append(("comm-only from isac", None, time.perf_counter() - t_step))
        if design not in cont.CONTINUED[mode] or (kind == "gamma" and design in GAMMA_FREE):
            continue
        t_step, replans = time.perf_counter(), 0
        prev = prev_value = prev_rate = None
        for v in seq:
            name = point_name(kind, v, mode, design)
            data = existing.get(name)
            if data is None:
                prev = None
                continue
            row = data["row"]
            arrays = _read_npz(pdir / f"{name}.npz")
            mark = data.get("continuation") or {}
            comm = comm_rate = None
            if mode == "mobile" and design == "isac":
                comm, comm_rate = _comm_only_arrays(pdir, kind, v, values, mode, existing)
            if prev is not None and not (mark.get("from") == value_token(kind, prev_value)
                                         and mark.get("from_rate") == prev_rate
                                         and mark.get("comm_rate") == comm_rate):
                psc = _point_scenario(sc, kind, v)
                t0 = time.perf_counter()
                extra = {"comm-only": comm["q"]} if comm is not None else None
                start, sol = cont.continued_solution(psc, prev, mode, design, method, workers,
                                                     extra_starts=extra)
                replans += 1
                best, best_rate = None, (row["avg_weighted_sum_rate"] if row["feasible"]
                                         else -math.inf)
                if not math.isfinite(best_rate):
                    best_rate = -math.inf
                for cand in (start, sol):
                    if cand is not None and cand.feasible and cont.better(
                            cand.avg_weighted_sum_rate, best_rate):
                        best, best_rate = cand, cand.avg_weighted_sum_rate
                if best is not None:
                    x, y, optima = _hover_xy(best)
                    how = f"continued from {value_token(kind, prev_value)}"
                    if best is sol and str(sol.extra.get("init", {}).get("method", "")
                                           ).startswith("comm-only"):
                        how = "from the comm-only plan"
                    row = dict(row, feasible=True, avg_weighted_sum_rate=best_rate,
                               iterations=int(best.iterations),
                               min_sensing_gain_db=_min_sensing_gain_db(best), x_m=x, y_m=y,
                               optima_m=optima, reason="",
                               start=how,
                               solve_s=float(row.get("solve_s") or 0.0)
                               + time.perf_counter() - t0)
                    arrays = {"q": best.q, "w": best.w, "Rs": best.Rs}
                    _write_npz_atomic(pdir / f"{name}.npz", arrays)
                    data = dict(data, status="ok", row=row, q_m=best.q.tolist())
                data["continuation"] = {"from": value_token(kind, prev_value),
                                        "from_rate": prev_rate}
                if comm_rate is not None:
                    data["continuation"]["comm_rate"] = comm_rate
                rec = {k: data[k] for k in _RECORD_KEYS if k in data}
                _write_json_atomic(pdir / f"{name}.json", rec)
                existing[name] = read_point(pdir / f"{name}.json")
            if row["feasible"] and arrays is not None:
                prev, prev_value, prev_rate = arrays, v, float(row["avg_weighted_sum_rate"])
            else:
                prev = None
        timing.append((f"{design} along the sweep", replans, time.perf_counter() - t_step))
        won = [r for r in (existing[point_name(kind, v, mode, design)]["row"] for v in seq
                           if point_name(kind, v, mode, design) in existing)
               if r.get("start", "cold") != "cold"]
        if won:
            notes.append(f"{design}: {len(won)} point(s) improved by continuation along the "
                         f"sweep ({', '.join(value_token(kind, r['value']) for r in won)})")
    if timing:
        notes.append("continuation pass: " + "; ".join(
            f"{step} {t:.1f} s" + ("" if n is None else f" ({n} re-plan(s))")
            for step, n, t in timing))


def _sensing_box(sc: Scenario):
    area = (sc.source.get("sensing") or {}).get("area_m")
    if area:
        return (float(area["x"][0]), float(area["x"][1])), (float(area["y"][0]), float(area["y"][1]))
    lo, hi = sc.targets_m.min(axis=0), sc.targets_m.max(axis=0)
    return (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))


def _figures(rows: list[dict], out: Path, kind: str, mode: str, sc: Scenario) -> list[Path]:
    from . import plots

    x = "gamma_db" if kind == "gamma" else "antennas"
    xlabel = "sensing threshold Γ [dB]" if kind == "gamma" else "number of antennas M"
    plot_rows = [r for r in rows if r["design"] not in NOT_PLOTTED] or rows
    paths = [plots.plot_sweep(plot_rows, out / f"sweep_{kind}.png", x=x, xlabel=xlabel)]
    if mode == "hover" and kind == "gamma":
        loc_rows = []
        comm = None
        for r in rows:
            if not r["feasible"]:
                continue
            if r["design"] == "isac":
                loc_rows += [{"gamma_db": r["gamma_db"], "x_m": a, "y_m": b}
                             for a, b in (r["optima_m"] or [[r["x_m"], r["y_m"]]])]
            elif r["design"] == "comm-only" and comm is None:
                comm = [{"gamma_db": -math.inf, "x_m": a, "y_m": b}
                        for a, b in (r["optima_m"] or [[r["x_m"], r["y_m"]]])]
        paths.append(plots.plot_hover_locations(loc_rows + (comm or []),
                                                out / "hover_locations.png", users_m=sc.users_m,
                                                sensing_area_m=_sensing_box(sc)))
    return paths
