"""Command line ``isac-mission`` (docs/design.md "Command line").

Exit codes: 0 ok; 2 bad input (invalid file or option, infeasible problem); 3 link failure (no
heartbeat, timeout, NACK, verification mismatch, a competing writer); 130 interrupted; 1 a bug
(a plain traceback and where to report it). User errors print one line, never a traceback.
"""

from __future__ import annotations

import contextlib
import enum
import functools
import math
import os
import socket
import subprocess
import sys
import time
import traceback
from pathlib import Path
from typing import Optional

import click
import typer
from rich.console import Console
from rich.markup import escape

from .errors import InfeasibleProblem, LinkError, PlanFileError, ScenarioError, SolverFailed

# pretty_exceptions_enable=False: rich's traceback highlights pymavlink's generated source (~25 s
# of CPU per traceback); a bug prints Python's plain traceback instead (see main()).
app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Plan UAV trajectories and ISAC beams (Lyu, Zhu, Xu), emit MAVLink missions, "
                       "fly them on an autopilot and record everything in rerun.")
# soft_wrap: paths and URLs in messages stay on one line, whatever the terminal width.
err = Console(stderr=True, soft_wrap=True)
out = Console(soft_wrap=True)


class Mode(str, enum.Enum):
    mobile = "mobile"
    hover = "hover"


class DesignChoice(str, enum.Enum):
    isac = "isac"
    comm_only = "comm-only"
    sensing_only = "sensing-only"
    straight = "straight"
    fly_hover_fly = "fly-hover-fly"


class MethodChoice(str, enum.Enum):
    auto = "auto"
    fast = "fast"
    sdr = "sdr"
    columns = "columns"


class Acceptance(str, enum.Enum):
    reoptimised = "reoptimised"
    fixed_beams = "fixed-beams"


class SweepKind(str, enum.Enum):
    gamma = "gamma"
    antennas = "antennas"



def _resolved(method: MethodChoice, sc) -> str:
    """The method a plan or check runs (``auto`` decided by the scenario's M), so that
    summary.json records it."""
    from .beams.location import resolve_method
    return resolve_method(method.value, sc.M)


def _fail(code: int, message: str) -> None:
    # The message is plain text (it quotes file content: "[min, max]", "[/x]", ":smile:"),
    # never rich markup or emoji codes.
    from rich.text import Text
    err.print(Text.assemble(("error:", "bold red"), " ", message), highlight=False, soft_wrap=True)
    raise typer.Exit(code)


#: Link timeouts above this [s] are refused (a day: anything longer is a typo).
MAX_TIMEOUT_S = 86400.0


def _check_seconds(flag: str, value: float | None) -> None:
    """A link timeout option: a finite number of seconds in (0, MAX_TIMEOUT_S]; exit 2 otherwise."""
    if value is None:
        return
    if not (math.isfinite(value) and 0.0 < value <= MAX_TIMEOUT_S):
        _fail(2, f"{flag}: must be a number of seconds > 0 and <= {MAX_TIMEOUT_S:g}, got {value:g}")


#: pymavlink's network connection strings, ``PREFIX:HOST:PORT``.
_NETWORK_PREFIXES = ("udp", "udpin", "udpout", "udpbcast", "tcp", "tcpin")


def _check_connect(connect: str) -> None:
    """A malformed ``--connect`` is bad input (exit 2), before any socket is opened: a network
    string needs HOST:PORT with a port 1..65535 (pymavlink lets 99999 through to a sendto()
    OverflowError), and a regular file is not a link (pymavlink would replay it as a log and
    the heartbeat wait never returns)."""
    if not connect.strip():
        _fail(2, "--connect: empty; give e.g. udpout:127.0.0.1:14550 or a serial device")
    prefix, _, rest = connect.partition(":")
    if prefix in _NETWORK_PREFIXES:
        host, _, port = rest.rpartition(":")
        if not host or not port.isdigit() or not 1 <= int(port) <= 65535:
            _fail(2, f"--connect {connect}: expected {prefix}:HOST:PORT with a port 1..65535")
    elif os.path.isfile(connect.split(",")[0]):
        _fail(2, f"--connect {connect}: is a regular file, not a serial device or a "
                 f"udp/tcp address (e.g. udpout:127.0.0.1:14550)")


def _check_link_options(*, retries: int, source_system: int, source_component: int,
                        connect: str | None = None, **seconds: float | None) -> None:
    if connect is not None:
        _check_connect(connect)
    for name, value in seconds.items():
        _check_seconds("--" + name.replace("_", "-"), value)
    if not 0 <= retries <= 1000:
        _fail(2, f"--retries: must be 0..1000, got {retries}")
    if not 1 <= source_system <= 255:
        _fail(2, f"--source-system: a MAVLink system id is 1..255, got {source_system}")
    if not 1 <= source_component <= 255:
        _fail(2, f"--source-component: a MAVLink component id is 1..255, got {source_component}")


def user_errors(fn):
    """Map typed failures to exit codes with a one-line message."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        from .flight.mission import MissionFileError
        try:
            return fn(*args, **kwargs)
        except (ScenarioError, PlanFileError, InfeasibleProblem, MissionFileError) as exc:
            _fail(2, str(exc))
        except LinkError as exc:
            _fail(3, f"link: {exc}")
        except SolverFailed as exc:
            _fail(1, f"solver: {exc}")
        except KeyboardInterrupt as exc:
            action = getattr(exc, "action", None)
            err.print(f"interrupted{': ' + str(action) if action else ''}", markup=False,
                      highlight=False, soft_wrap=True)
            raise typer.Exit(130)
    return wrapper


def _load(path: Path):
    from .model.scenario import load_scenario
    return load_scenario(path)


def _mid_slots(n: int) -> list[int]:
    return sorted({0, (n - 1) // 2, n - 1})


def write_plan_outputs(sol, sc, out_dir: Path, *, scenario_text: str | None,
                       gamma_map=None, report: list | None = None, compiled=None,
                       workers: int | None = 1) -> list[Path]:
    """solution.npz, summary.json, mission files, plan.rrd and the figures for one Solution,
    written as one set with manifest.json last (isac_mission.outputs): a failure or an interrupt
    part way leaves the folder's previous set as it was.

    ``report`` (a list) receives the compiler's lines on flying a dynamics-aware plan in PX4's
    mission mode (flight/compiler.py); ``compiled`` = the mission already compiled for ``sol``;
    ``workers`` > 1 draws the figures in worker processes while this one writes plan.rrd."""
    from .outputs import OutputSet

    try:
        with OutputSet(out_dir) as staged:
            _write_plan_files(sol, sc, staged.staging, scenario_text=scenario_text,
                              gamma_map=gamma_map, report=report, compiled=compiled,
                              workers=workers)
    except OSError as exc:      # disk full, quota, read-only: the place given, not our bug
        raise ScenarioError(f"{out_dir}: cannot write the outputs ({exc.strerror or exc}); "
                            f"the folder's previous files are unchanged") from None
    return staged.committed


def _figures(job) -> list[Path]:
    """The figures of a plan's outputs, ``(solution, [(name, path, keywords), ...])``: one job,
    so that one process imports matplotlib."""
    from .analysis import plots

    sol, figures = job
    out = []
    for name, path, kw in figures:
        if name == "hover_map":
            out.append(plots.plot_hover_map(sol, path, **kw))
        elif name == "trajectory":
            out.append(plots.plot_trajectory({sol.design: sol}, path))
        elif name == "convergence":
            out.append(plots.plot_convergence(sol, path))
        else:
            out.append(plots.plot_beampattern_slot(sol, kw["slot"], path))
    return out


def _write_plan_files(sol, sc, out_dir: Path, *, scenario_text: str | None, gamma_map,
                      report: list | None = None, compiled=None, workers: int | None = 1) -> None:
    from .flight import compiler
    from .parallel import pmap_beside

    sol.save(out_dir)
    written = [out_dir / "solution.npz", out_dir / "summary.json"]
    # kinematic: one waypoint per optimiser slot (plan_q); dynamics-aware: compiled for PX4
    paths, compiled = compiler.write_mission(sol, out_dir, compiled=compiled)
    written += paths
    if compiled is not None and report is not None:
        report += compiler.report_lines(compiled, sol)
    if sol.mode == "hover":
        kw = dict(optima_m=[p.tolist() for p in sol.hover_points_m])
        if gamma_map is not None:
            kw.update(grid_x_m=gamma_map.xs, grid_y_m=gamma_map.ys,
                      gamma_max_map=gamma_map.gamma_max, scenario_gamma=sc.gamma)
        figures = [("hover_map", out_dir / "hover_map.png", kw)]
    else:
        figures = [("trajectory", out_dir / "trajectory.png", {}),
                   ("convergence", out_dir / "convergence.png", {})]
        figures += [("beampattern", out_dir / f"beampattern_slot_{n + 1}.png", {"slot": n})
                    for n in _mid_slots(sol.N)]

    def record():
        from .flight import recording
        return recording.record_plan(sol, out_dir / "plan.rrd", scenario_text=scenario_text)

    # the figures in a worker process while this one writes plan.rrd (both seconds long)
    rrd, (pngs,) = pmap_beside(_figures, [(sol, figures)], record, workers=workers)
    written += [rrd] + pngs


@app.command()
@user_errors
def plan(scenario: Path = typer.Argument(..., help="scenario TOML file"),
         out_dir: Optional[Path] = typer.Option(None, "--out", help="output folder (default out/<name>)"),
         mode: Mode = typer.Option(Mode.mobile, help="mobile (P2) or hover (P1)"),
         design: DesignChoice = typer.Option(DesignChoice.isac, help="proposed design or a benchmark"),
         method: MethodChoice = typer.Option(MethodChoice.auto, help="beamforming method (sdr = the paper's reference; auto = fast below 24 antennas, columns from 24)"),
         workers: Optional[int] = typer.Option(None, min=1, help="processes (default: all cores)"),
         exhaustive: bool = typer.Option(False, help="hover: evaluate every search.step_m grid point"),
         acceptance: Acceptance = typer.Option(
             Acceptance.reoptimised, help="mobile: judge trajectory steps with re-optimised beams, "
                                          "or with the current beams as the paper's Algorithm 1"),
         sub_slots: Optional[int] = typer.Option(
             None, "--sub-slots", min=0,
             help="mobile: beam sets per slot of the saved beam schedule (0 = none; default: "
                  "automatic when uav.max_accel_mps2 is set, none otherwise)"),
         robust_m: float = typer.Option(
             0.0, "--robust-m", help="mobile, with a beam schedule: the schedule's beams maximise "
                                     "the rate averaged over a per-axis position error of this "
                                     "standard deviation [m], sensing over its points (0 = nominal)"),
         ) -> None:
    """Plan beams and a hover point or trajectory; write solution, mission files, plan.rrd, figures."""
    if not (math.isfinite(robust_m) and 0.0 <= robust_m <= 10.0):
        raise ScenarioError(f"--robust-m: must be in [0, 10] m, got {robust_m:g}")
    if robust_m > 0 and (mode is Mode.hover or sub_slots == 0):
        raise ScenarioError("--robust-m: needs a mobile plan with a beam schedule")
    sc = _load(scenario)
    scenario_text = scenario.read_text()
    from .outputs import prepare_out_dir, safe_component
    # the scenario name is one path component: no write outside out/ (README "Output folder")
    out_dir = prepare_out_dir(out_dir or Path("out") / safe_component(sc.name))
    from .flight.compiler import check_scenario
    t0 = time.perf_counter()
    gamma_map = None
    if mode is Mode.hover:
        check_scenario(sc)        # a limit PX4 cannot be set to: exit 2 now, not after planning
        from .planning.placement import HOVER_DESIGNS
        if design.value not in HOVER_DESIGNS:
            _fail(2, f"--design {design.value} is a mobile benchmark; hover designs are "
                     f"{', '.join(HOVER_DESIGNS)}")
        from .planning.feasibility import gamma_max_map
        from .planning.placement import plan_hover
        sol = plan_hover(sc, design.value, method=_resolved(method, sc), exhaustive=exhaustive,
                         workers=workers)
        gamma_map = gamma_max_map(sc, method=_resolved(method, sc), workers=workers)
    else:
        from .planning.feasibility import require_reachable
        from .planning.trajectory import plan_mobile
        require_reachable(sc)     # an end out of reach: the shortest feasible duration first
        check_scenario(sc)        # a limit PX4 cannot be set to: exit 2 now, not after planning
        # dynamics-aware: the beam schedule is solved along the predicted PX4 flight only
        # (compiler.prepare), not first along the optimiser's own path
        later = sc.max_accel_mps2 is not None and design.value != "sensing-only"
        sol = plan_mobile(sc, design.value, method=_resolved(method, sc), workers=workers,
                          acceptance=acceptance.value, sub_slots=0 if later else sub_slots)
    # dynamics-aware: the saved plan is its predicted flight in PX4's mission mode
    from .flight import compiler
    sol, compiled = compiler.prepare(sol, workers=workers, method=_resolved(method, sc),
                                     sub_slots=sub_slots)
    if robust_m > 0:
        if "sub_slots" not in sol.diagnostics:
            raise ScenarioError("--robust-m: needs a beam schedule (uav.max_accel_mps2 or --sub-slots)")
        from .beams.robust import robust_schedule
        sol = robust_schedule(sol, robust_m, workers=workers)
        compiled = None             # its prediction was of the nominal beams: compiled again
        err.print(f"robust beams (sigma {robust_m:g} m): nominal rate {sol.avg_weighted_sum_rate:.4f} "
                  f"vs {sol.diagnostics['nominal_avg_weighted_sum_rate']:.4f} bps/Hz for the nominal "
                  f"schedule", highlight=False)
    flight_report: list[str] = []
    files = write_plan_outputs(sol, sc, out_dir, scenario_text=scenario_text, gamma_map=gamma_map,
                               report=flight_report, compiled=compiled, workers=workers)
    err.print(f"{sol.mode} {sol.design}: average weighted sum rate "
              f"{sol.avg_weighted_sum_rate:.4f} bps/Hz over {sol.N} slot(s), "
              f"{sol.iterations} iterations, {time.perf_counter() - t0:.1f} s", highlight=False)
    if sol.mode == "hover":
        opt = ", ".join(f"({x:.1f}, {y:.1f})" for x, y in sol.hover_points_m)
        err.print(f"hover location(s): {opt} m", highlight=False)
    if "plan_q" in sol.diagnostics:
        d = sol.diagnostics
        err.print(f"beam schedule: {d.get('beam_sub_slots', d['sub_slots'])} beam sets per slot "
                  f"({d['sub_slots']} points per slot, {d.get('rate_points', 1)} per beam set); the "
                  f"optimiser's {len(sol.diagnostics['plan_q'])} slots average "
                  f"{sol.diagnostics['plan_avg_weighted_sum_rate']:.4f} bps/Hz", highlight=False,
                  soft_wrap=True)
    from .analysis.delivered import report_lines
    for line in report_lines(sol) + flight_report:
        err.print(line, highlight=False, soft_wrap=True, markup=False)
    err.print(f"wrote {len(files)} files to {out_dir}/", highlight=False, markup=False, emoji=False)


@app.command()
@user_errors
def check(scenario: Path = typer.Argument(..., help="scenario TOML file"),
          method: MethodChoice = typer.Option(MethodChoice.auto, help="beamforming method (auto = fast below 24 antennas, columns from 24)"),
          workers: Optional[int] = typer.Option(None, min=1, help="processes (default: all cores)"),
          plan_dir: Optional[Path] = typer.Option(
              None, "--plan", help="also report what this plan folder's solution delivers in "
                                   "continuous time along its own trajectory")) -> None:
    """Feasibility report: Gamma_max over the search area, start and end, reachability (FP2)."""
    from .flight.compiler import check_scenario as check_px4_limits
    from .planning.feasibility import check_scenario
    sc = _load(scenario)
    check_px4_limits(sc)          # what `plan` refuses for PX4 (uav.max_accel_mps2): exit 2 here too
    plan_sol = None if plan_dir is None else _load_plan_set(plan_dir)
    report, _ = check_scenario(sc, method=_resolved(method, sc), workers=workers)
    for line in report.lines():
        out.print(line, highlight=False)
    if plan_sol is not None:
        from .analysis.delivered import report_lines
        for line in report_lines(plan_sol):
            out.print(f"plan {plan_dir}: {line}", highlight=False, soft_wrap=True)
    if not (report.start_feasible and report.end_feasible and report.feasible_fraction > 0):
        raise typer.Exit(2)


def _first_waypoint_seq(plan_path: Path) -> int | None:
    from pymavlink import mavutil

    from .flight.mission import read_mission
    for it in read_mission(plan_path).items:
        if it.command == mavutil.mavlink.MAV_CMD_NAV_WAYPOINT:
            return it.seq
    return None


class BeamsChoice(str, enum.Enum):
    schedule = "schedule"
    nearest = "nearest"
    online = "online"


class OnInterrupt(str, enum.Enum):
    rtl = "rtl"
    loiter = "loiter"


def fly_mission(plan_path: Path, connect: str, *, start: bool, record: Path | None,
                timeout_s: float | None = None, retries: int = 5, item_timeout_s: float = 1.5,
                heartbeat_timeout_s: float = 10.0, on_interrupt: str = "rtl",
                source_system: int = 255, source_component: int = 190, verbose: bool = False,
                beams=None, replan_opts: dict | None = None, plan=None):
    """Upload (and fly) a mission; with ``record``, log the telemetry to a flight .rrd
    (with ``beams``, an started :class:`~isac_mission.beams.online.OnlineBeams`, in force);
    with ``replan_opts``, re-plan the rest in flight (:mod:`flight.replan_mission`). ``plan()``,
    when given, is the plan folder's Solution already checked (``fly``), not read again.

    SIGTERM is handled as Ctrl-C (the vehicle is made safe once it may move)."""
    from .flight.link import sigterm_as_interrupt, upload_and_fly
    from .flight.mission import read_mission
    from .outputs import verify_set
    # beside a manifest the mission is part of a plan's set: a stale or changed file is refused
    # (a lone file, e.g. from QGroundControl, has no manifest and is not checked)
    verify_set(plan_path.parent)
    from .flight.params import params_path_for, read_params
    read_mission(plan_path)  # bad files fail here, before anything else (exit 2)
    params_file = params_path_for(plan_path)
    params = read_params(params_file) if params_file.is_file() else None
    recorder = None
    if record is not None:
        from .flight.recording import FlightRecorder
        from .solution import Solution
        sol_dir = plan_path.parent
        if not (sol_dir / "solution.npz").exists():
            raise ScenarioError(f"--record needs the plan's solution: {sol_dir / 'solution.npz'} "
                                f"is missing (run `isac-mission plan` into {sol_dir})")
        recorder = FlightRecorder(record, plan() if plan is not None else Solution.load(sol_dir),
                                  start_item_seq=_first_waypoint_seq(plan_path), beams=beams)

    def phase(text: str) -> None:
        if verbose:
            err.print(text, markup=False, highlight=False, soft_wrap=True)

    with sigterm_as_interrupt(), recorder if recorder is not None else contextlib.nullcontext():
        loop = _mission_replan_loop(plan_path, recorder, replan_opts, phase) if replan_opts else None

        def on_sample(s) -> None:
            if recorder is not None:
                recorder.log_sample(s)
            if loop is not None:
                loop.on_sample(s)

        def on_item_reached(seq: int, t: float) -> None:
            if recorder is not None:
                recorder.log_item_reached(seq, t)
            if loop is not None:
                loop.on_item_reached(seq, t)

        hooked = recorder is not None or loop is not None
        try:
            res = upload_and_fly(
                plan_path, connect, start=start,
                on_sample=on_sample if hooked else None,
                on_item_reached=on_item_reached if hooked else None,
                on_tick=loop.on_tick if loop is not None else None,
                timeout_s=timeout_s, retries=retries, item_timeout_s=item_timeout_s,
                heartbeat_timeout_s=heartbeat_timeout_s, console=err, on_interrupt=on_interrupt,
                source_system=source_system, source_component=source_component, on_phase=phase,
                tlog=record.with_suffix(".tlog") if record is not None else None,
                params=params)
        finally:
            if loop is not None:
                loop.stop()
        if recorder is not None:  # a simulator's ground truth, if the vehicle sent any
            recorder.log_truth_from_tlog(record.with_suffix(".tlog"))
    if loop is not None:
        err.print(_replan_summary(loop.events), highlight=False)
    return res


def _replan_summary(events: list[dict]) -> str:
    """One line: how many re-plans, how many applied, and per re-plan its plan time, status,
    predicted gain [bps/Hz], trust-region rounds and solve time."""
    n_applied = sum(ev["applied"] for ev in events)
    per = "; ".join(
        f"t {ev.get('plan_clock_s', ev['time_s']):.1f} s {ev.get('status')}"
        + (f" {ev['predicted_gain']:+.4f} bps/Hz" if math.isfinite(ev.get("predicted_gain", math.nan))
           else "")
        + f", {ev.get('rounds', 0)} rounds, {ev.get('solve_s', math.nan):.2f} s"
        + (", applied" if ev["applied"] else "") for ev in events)
    return f"re-plans: {len(events)}, applied {n_applied}" + (f" ({per})" if per else "")


def _mission_replan_loop(plan_path: Path, recorder, opts: dict, say):
    """The MissionReplanLoop of ``fly --replan`` in mission mode."""
    from .flight.replan_mission import MissionReplanLoop
    from .solution import Solution
    if not (plan_path.parent / "solution.npz").exists():
        raise ScenarioError(f"--replan needs the plan's solution: {plan_path.parent / 'solution.npz'} "
                            f"is missing")
    seq = _first_waypoint_seq(plan_path)
    sol = recorder.solution if recorder is not None else Solution.load(plan_path.parent)
    if seq is None or sol.mode != "mobile" or getattr(sol, "max_accel_mps2", None) is None:
        raise ScenarioError("--replan in mission mode needs a dynamics-aware mobile plan "
                            "(max_accel_mps2 set), compiled for PX4's mission mode")
    return MissionReplanLoop(sol, start_item_seq=seq, recorder=recorder, say=say, **opts)


_SOURCE_SYSTEM = typer.Option(255, help="our MAVLink system id (255 as QGroundControl; give a second "
                                         "ground station its own)")
_SOURCE_COMPONENT = typer.Option(190, help="our MAVLink component id (190 = MAV_COMP_ID_MISSIONPLANNER)")


@app.command()
@user_errors
def upload(plan_file: Path = typer.Argument(..., help="mission.plan or mission.waypoints"),
           connect: str = typer.Option("udpout:127.0.0.1:14550", help="pymavlink connection string"),
           start: bool = typer.Option(False, help="arm, start the mission and follow it to landing"),
           record: Optional[Path] = typer.Option(None, help="write the flight to this .rrd"),
           timeout: Optional[float] = typer.Option(None, help="flight timeout [s] (default 3x planned + 120)"),
           retries: int = typer.Option(5, help="retries per mission message"),
           item_timeout: float = typer.Option(1.5, help="timeout per mission message [s]"),
           heartbeat_timeout: float = typer.Option(10.0, help="wait this long for a heartbeat [s]"),
           on_interrupt: OnInterrupt = typer.Option(
               OnInterrupt.rtl, help="Ctrl-C in the air: rtl (return and land) or loiter (hold "
                                     "position); on the ground the vehicle is disarmed"),
           source_system: int = _SOURCE_SYSTEM,
           source_component: int = _SOURCE_COMPONENT,
           verbose: bool = typer.Option(False, "--verbose", "-v", help="print each step (connect, "
                                                                        "upload, verify, arm, start)")) -> None:
    """Upload a mission, read it back and verify it item by item; optionally fly and record it."""
    _check_link_options(connect=connect, retries=retries, source_system=source_system, source_component=source_component,
                        timeout=timeout, item_timeout=item_timeout, heartbeat_timeout=heartbeat_timeout)
    res = fly_mission(plan_file, connect, start=start, record=record, timeout_s=timeout,
                      retries=retries, item_timeout_s=item_timeout,
                      heartbeat_timeout_s=heartbeat_timeout, on_interrupt=on_interrupt.value,
                      source_system=source_system, source_component=source_component, verbose=verbose)
    _report_upload(plan_file, connect, res, start=start, record=record)


def _report_upload(plan_file: Path, connect: str, res, *, start: bool, record: Path | None) -> None:
    from .flight.params import params_path_for
    if params_path_for(plan_file).is_file():
        err.print(f"set and verified the parameters of {params_path_for(plan_file)}", markup=False,
                  highlight=False)
    err.print(f"uploaded and verified {res.items_uploaded} items on {connect}", markup=False, highlight=False)
    if start:
        err.print(f"flight {'completed' if res.flight_completed else 'ended'} in "
                  f"{res.flight_time_s or 0:.1f} s (autopilot time), {res.samples} telemetry samples",
                  highlight=False)
    if record is not None:
        err.print(f"flight recorded to {record} (raw MAVLink: {record.with_suffix('.tlog')})",
                  markup=False, highlight=False)


@app.command()
@user_errors
def fly(plan_dir: Path = typer.Argument(..., help="a plan directory (mission.plan, solution.npz)"),
        connect: str = typer.Option("udpout:127.0.0.1:14550", help="pymavlink connection string"),
        offboard: bool = typer.Option(False, help="stream the time-parameterised plan in PX4 OFFBOARD "
                                                  "(default: upload and fly the mission, as upload --start)"),
        record: Optional[Path] = typer.Option(None, help="write the flight to this .rrd (and a .tlog beside it)"),
        rate_hz: float = typer.Option(25.0, help="OFFBOARD set-point rate [Hz, wall clock], >= 20"),
        timeout: Optional[float] = typer.Option(None, help="bound on each wait [s]"),
        heartbeat_timeout: float = typer.Option(10.0, help="wait this long for a heartbeat [s]"),
        source_system: int = _SOURCE_SYSTEM, source_component: int = _SOURCE_COMPONENT,
        beams: BeamsChoice = typer.Option(BeamsChoice.schedule, help="beams in force: the plan's "
                                          "schedule by plan time, nearest (the schedule point nearest "
                                          "the filtered telemetry position), or online (nearest, and "
                                          "re-optimised there when predicted better); both need --record"),
        beams_rate_hz: float = typer.Option(4.0, help="--beams online: solves per second of plan time"),
        robust_m: float = typer.Option(0.0, help="--beams online: sensing held over a circle of this "
                                                 "radius [m] around the estimate"),
        replan: bool = typer.Option(False, help="re-plan the rest in flight (offboard: stream it; "
                                                "mission mode: upload it in flight)"),
        replan_threshold: float = typer.Option(0.02, help="re-plan when the predicted rate of the "
                                                          "rest is this far below the plan's (relative; 0 = off)"),
        replan_cadence: Optional[float] = typer.Option(None, help="also re-plan every this many "
                                                                  "seconds of plan time"),
        replan_budget: float = typer.Option(2.0, help="time budget of one re-plan [s, wall]"),
        replan_timeout: Optional[float] = typer.Option(None, help="give up waiting for a re-plan "
                                                                  "after this long [s, wall] (default 2 x budget + 5)"),
        verbose: bool = typer.Option(False, "--verbose", "-v", help="print each step")) -> None:
    """Fly a plan: mission mode (upload, verify, start) or, with --offboard, PX4 OFFBOARD on the plan's clock."""
    _check_link_options(connect=connect, retries=5, source_system=source_system, source_component=source_component,
                        timeout=timeout, item_timeout=1.5, heartbeat_timeout=heartbeat_timeout)
    if offboard and not (math.isfinite(rate_hz) and 20.0 <= rate_hz <= 200.0):
        raise ScenarioError(f"--rate-hz: must be in [20, 200] Hz, got {rate_hz:g}")
    replan_opts = None
    if replan:
        _check_replan_options(offboard, replan_threshold, replan_cadence, replan_budget,
                              replan_timeout)
        replan_opts = dict(threshold=replan_threshold or None, cadence_s=replan_cadence,
                           budget_s=replan_budget, timeout_s=replan_timeout)
    # --offboard and --beams online/nearest both need the plan's Solution: checked and read once
    plan = functools.cache(lambda: _load_plan_set(plan_dir))
    with _online_beams(plan, beams.value, beams_rate_hz, robust_m, record, verbose) as online:
        _fly(plan_dir, plan, connect, offboard, record, rate_hz, timeout, heartbeat_timeout,
             source_system, source_component, verbose, online, replan_opts)
    if online is not None and not online.solve:
        err.print(f"beams by position: {online.nearest_changes} changes", highlight=False)
    elif online is not None:
        s = online.summary()
        err.print(f"online beams: {s['solves']} solves (median {1e3 * (s['solve_s_median'] or 0):.0f} ms "
                  f"wall), {s['late_ticks']} late ticks, {s['failed']} failed, {s['kept_schedule']} kept "
                  f"the schedule's, {s['expired']} expired, {s['nearest_changes']} by position",
                  highlight=False, soft_wrap=True)


@contextlib.contextmanager
def _online_beams(plan, beams: str, rate_hz: float, robust_m: float, record, verbose: bool):
    """The started OnlineBeams of ``fly --beams online`` (None for the schedule), closed after;
    ``plan()`` gives the plan folder's Solution (:func:`_load_plan_set`)."""
    if not (math.isfinite(robust_m) and robust_m >= 0):
        raise ScenarioError(f"--robust-m: must be a radius >= 0 m, got {robust_m:g}")
    if not (math.isfinite(rate_hz) and 0 < rate_hz <= 50):
        raise ScenarioError(f"--beams-rate-hz: must be in (0, 50] Hz, got {rate_hz:g}")
    if beams == "schedule":
        if robust_m > 0:
            raise ScenarioError("--robust-m: applies to --beams online only")
        yield None
        return
    if beams == "nearest" and robust_m > 0:
        raise ScenarioError("--robust-m: applies to --beams online only")
    if record is None:
        raise ScenarioError(f"--beams {beams}: needs --record (the beams in force are recorded there)")
    from .beams.online import OnlineBeams
    with OnlineBeams(plan(), rate_hz=rate_hz, robust_m=robust_m,
                     solve=beams == "online") as ob:
        first = ob.start()
        if verbose:
            err.print(f"online beams: worker started, first solve {1e3 * first:.0f} ms", highlight=False)
        yield ob


def _load_plan_set(plan_dir: Path):
    """The Solution of a plan folder whose set matches its manifest (exit 2 naming the file
    otherwise: missing, stale or truncated), checked before any link is opened."""
    from .outputs import verify_set
    from .solution import Solution
    if not (plan_dir / "solution.npz").exists():
        raise ScenarioError(f"{plan_dir / 'solution.npz'}: missing (run `isac-mission plan` into {plan_dir})")
    verify_set(plan_dir)
    return Solution.load(plan_dir)


def _fly(plan_dir, plan, connect, offboard, record, rate_hz, timeout, heartbeat_timeout, source_system,
         source_component, verbose, online, replan_opts=None) -> None:
    if not offboard:     # mission mode, as `upload --start` (the link options are checked by fly)
        plan_file = plan_dir / "mission.plan"
        res = fly_mission(plan_file, connect, start=True, record=record, timeout_s=timeout,
                          heartbeat_timeout_s=heartbeat_timeout, source_system=source_system,
                          source_component=source_component, verbose=verbose, beams=online,
                          replan_opts=replan_opts, plan=plan if online is not None else None)
        _report_upload(plan_file, connect, res, start=True, record=record)
        return
    from .flight.link import connect as link_connect, sigterm_as_interrupt
    from .flight.offboard import fly_offboard
    sol = plan()
    from .flight.params import params_path_for, read_params, set_and_verify
    pf = params_path_for(plan_dir / "mission.plan")
    params = read_params(pf) if pf.is_file() else None
    recorder = None
    if record is not None:
        from .flight.recording import FlightRecorder
        recorder = FlightRecorder(record, sol, beams=online)

    def phase(text: str) -> None:
        if verbose:
            err.print(text, markup=False, highlight=False, soft_wrap=True)

    loop = None
    with sigterm_as_interrupt(), recorder if recorder is not None else contextlib.nullcontext():
        with link_connect(connect, heartbeat_timeout_s=heartbeat_timeout, console=err,
                          source_system=source_system, source_component=source_component,
                          tlog=record.with_suffix(".tlog") if record is not None else None) as client:
            if params is not None:   # the plan's speed and acceleration limits hold in OFFBOARD too
                phase(f"setting {len(params)} parameters: {', '.join(params)}")
                set_and_verify(client, params)
            if replan_opts is not None:
                from .flight.replan_loop import ReplanLoop
                loop = ReplanLoop(sol, **replan_opts, recorder=recorder, say=phase)
            res = fly_offboard(client, sol, rate_hz=rate_hz, timeout_s=timeout, on_phase=phase,
                               on_sample=recorder.log_sample if recorder else None,
                               on_plan_start=recorder.mark_mission_start if recorder else None,
                               replan=loop)
        if recorder is not None:
            recorder.log_truth_from_tlog(record.with_suffix(".tlog"))
    err.print(f"offboard flight completed in {res.flight_time_s or 0:.1f} s (autopilot time), "
              f"{res.samples} telemetry samples", highlight=False)
    if loop is not None:
        err.print(_replan_summary(loop.events), highlight=False)
    if record is not None:
        err.print(f"flight recorded to {record} (raw MAVLink: {record.with_suffix('.tlog')})",
                  markup=False, highlight=False)


def _check_replan_options(offboard: bool, threshold: float, cadence: float | None,
                          budget: float, timeout: float | None) -> None:
    """One-line errors (exit 2) for the --replan options."""
    if not (math.isfinite(threshold) and 0.0 <= threshold < 1.0):
        raise ScenarioError(f"--replan-threshold: must be in [0, 1), got {threshold:g}")
    if cadence is not None and not (math.isfinite(cadence) and cadence > 0):
        raise ScenarioError(f"--replan-cadence: must be > 0 s, got {cadence:g}")
    if threshold == 0 and cadence is None:
        raise ScenarioError("--replan: needs --replan-threshold > 0 or --replan-cadence")
    if not (math.isfinite(budget) and budget > 0):
        raise ScenarioError(f"--replan-budget: must be > 0 s, got {budget:g}")
    if timeout is not None and not (math.isfinite(timeout) and timeout > 0):
        raise ScenarioError(f"--replan-timeout: must be > 0 s, got {timeout:g}")


@app.command()
@user_errors
def clear(connect: str = typer.Option("udpout:127.0.0.1:14550", help="pymavlink connection string"),
          retries: int = typer.Option(5, help="retries per mission message"),
          item_timeout: float = typer.Option(1.5, help="timeout per mission message [s]"),
          heartbeat_timeout: float = typer.Option(10.0, help="wait this long for a heartbeat [s]"),
          source_system: int = _SOURCE_SYSTEM,
          source_component: int = _SOURCE_COMPONENT) -> None:
    """Clear the vehicle's mission (MISSION_CLEAR_ALL) and check that it holds no items."""
    from .flight.link import clear_mission
    _check_link_options(connect=connect, retries=retries, source_system=source_system, source_component=source_component,
                        item_timeout=item_timeout, heartbeat_timeout=heartbeat_timeout)
    clear_mission(connect, retries=retries, item_timeout_s=item_timeout,
                  heartbeat_timeout_s=heartbeat_timeout, source_system=source_system,
                  source_component=source_component)
    err.print(f"cleared the mission on {connect} (the vehicle reports 0 items)", markup=False, highlight=False)


@app.command()
@user_errors
def review(rrd: Path = typer.Argument(..., help="plan.rrd or flight.rrd"),
           text: bool = typer.Option(False, "--text", help="print the summary, never open a viewer")) -> None:
    """Open a recording in the rerun viewer where a display exists, else print a text summary."""
    from .flight import recording
    from .outputs import verify_set
    if not rrd.exists():
        raise ScenarioError(f"{rrd}: no such recording")
    verify_set(rrd.parent)        # a plan folder's set must match its manifest
    recording.check_rrd(rrd)      # a truncated or corrupt file: exit 2, before a viewer starts
    if not text and recording.open_viewer(rrd):
        err.print(f"opened {rrd} in the rerun viewer", highlight=False)
        return
    out.print(recording.review_text(rrd), highlight=False)
    sol_dir = rrd.parent
    if (sol_dir / "solution.npz").is_file() and (sol_dir / "summary.json").is_file():
        from .analysis.delivered import report_lines
        from .solution import Solution
        sol = Solution.load(sol_dir)
        if recording.summarize(rrd)["kind"] == "flight" and sol.mode == "mobile":
            from .analysis.flown import review_flight
            try:
                lines = review_flight(sol, rrd).lines()
            except ValueError as exc:
                lines = [f"delivered vs planned: n/a ({exc})"]
            for line in lines:
                out.print(f"  {line}", highlight=False, soft_wrap=True, markup=False)
        for line in report_lines(sol):
            out.print(f"  {line}", highlight=False, soft_wrap=True)


@app.command()
@user_errors
def sweep(kind: SweepKind = typer.Argument(..., help="gamma or antennas"),
          scenario: Path = typer.Argument(..., help="scenario TOML file"),
          values: Optional[str] = typer.Option(None, help="comma-separated values (gamma in dB)"),
          mode: Mode = typer.Option(Mode.mobile),
          out_dir: Optional[Path] = typer.Option(None, "--out", help="output folder"),
          method: MethodChoice = typer.Option(MethodChoice.auto, help="beamforming method (auto = fast below 24 antennas, columns from 24)"),
          workers: Optional[int] = typer.Option(None, min=1, help="local processes (default: all cores)"),
          dask: Optional[str] = typer.Option(None, help="run on this Dask scheduler (tcp://HOST:PORT)")) -> None:
    """Parameter sweeps of the paper's section VI (Figs 2, 3, 10, 11)."""
    from .analysis import sweep as sw
    sc = _load(scenario)
    vals = sw.parse_values(kind.value, values)
    from .outputs import prepare_out_dir, safe_component
    out_dir = prepare_out_dir(out_dir or Path("out") / safe_component(
        f"{sc.name}-sweep-{kind.value}-{mode.value}"))
    res = sw.run_sweep(sc, kind.value, vals, mode=mode.value, out_dir=out_dir,
                       method=method.value, workers=workers, dask_address=dask)
    for line in res.lines():
        err.print(line, highlight=False)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@app.command()
@user_errors
def demo(scenario: Path = typer.Option(Path("missions/quick_px4.toml"),
                                       help="scenario to plan (default: quick.toml with PX4 dynamics)"),
         out_dir: Path = typer.Option(Path("out/demo"), "--out", help="output folder"),
         mode: Mode = typer.Option(Mode.mobile),
         speedup: float = typer.Option(10.0, help="sitl-mock time speed-up"),
         accel: Optional[float] = typer.Option(
             None, help="sitl-mock MPC_ACC_HOR [m/s^2] (default: PX4's 3; a dynamics-aware "
                        "plan's mission.params sets it to the plan's limit on upload)"),
         workers: Optional[int] = typer.Option(None, min=1, help="processes (default: all cores)")) -> None:
    """Plan a scenario, start sitl-mock, upload, verify, fly with a speed-up, record, stop the mock."""
    import pymap3d

    sc = _load(scenario)
    from .flight.compiler import check_scenario
    check_scenario(sc)            # a limit PX4 cannot be set to: exit 2 before planning
    from .outputs import prepare_out_dir
    prepare_out_dir(out_dir)
    t0 = time.perf_counter()
    err.print(f"[1/4] planning {scenario} ({mode.value}, isac)", highlight=False)
    gamma_map = None
    if mode is Mode.hover:
        from .planning.feasibility import gamma_max_map
        from .planning.placement import plan_hover
        sol = plan_hover(sc, "isac", workers=workers)
        gamma_map = gamma_max_map(sc, workers=workers)
    else:
        from .planning.trajectory import plan_mobile
        # dynamics-aware: its beam schedule solved along the predicted flight (compiler.prepare)
        sol = plan_mobile(sc, "isac", workers=workers,
                          sub_slots=0 if sc.max_accel_mps2 is not None else None)
    from .flight import compiler
    sol, compiled = compiler.prepare(sol, workers=workers)
    flight_report: list[str] = []
    write_plan_outputs(sol, sc, out_dir, scenario_text=scenario.read_text(), gamma_map=gamma_map,
                       report=flight_report, compiled=compiled, workers=workers)
    err.print(f"      average weighted sum rate {sol.avg_weighted_sum_rate:.3f} bps/Hz "
              f"({time.perf_counter() - t0:.1f} s)", highlight=False)
    for line in flight_report:
        err.print(f"      {line}", highlight=False, soft_wrap=True, markup=False)

    start = sol.start_m if sol.mode == "hover" else sol.q[0]
    lat, lon, alt = pymap3d.enu2geodetic(float(start[0]), float(start[1]), 0.0, *sc.origin)
    port = _free_udp_port()
    log_path = out_dir / "sitl-mock.log"
    err.print(f"[2/4] starting sitl-mock on udpin:127.0.0.1:{port} (speed-up {speedup:g}x)",
              highlight=False)
    with open(log_path, "w") as log, subprocess.Popen(
            [sys.executable, "-m", "sitl_mock", "--connect", f"udpin:127.0.0.1:{port}",
             f"--home={lat:.7f},{lon:.7f},{alt:.2f}", "--speedup", str(speedup),
             *(() if sc.max_accel_mps2 is not None else ("--max-speed-mps", str(sc.max_speed_mps))),
             *(() if accel is None else ("--max-accel-mps2", str(accel)))],
            stdout=log, stderr=subprocess.STDOUT) as mock:
        try:
            time.sleep(0.3)
            if mock.poll() is not None:
                raise LinkError(f"sitl-mock exited at start (code {mock.returncode}); see {log_path}")
            err.print("[3/4] uploading, verifying and flying the mission", highlight=False)
            res = fly_mission(out_dir / "mission.plan", f"udpout:127.0.0.1:{port}", start=True,
                              record=out_dir / "flight.rrd")
        finally:
            mock.terminate()
            try:
                mock.wait(timeout=5)
            except subprocess.TimeoutExpired:
                mock.kill()
    err.print(f"[4/4] flight completed={res.flight_completed} in {res.flight_time_s or 0:.1f} s "
              f"simulated ({res.samples} samples); sitl-mock stopped", highlight=False)
    from .flight.recording import review_text
    out.print(review_text(out_dir / "flight.rrd"), highlight=False, soft_wrap=True)
    if sol.mode == "mobile":
        from .analysis.flown import review_flight
        for line in review_flight(sol, out_dir / "flight.rrd").lines():
            out.print(f"  {line}", highlight=False, soft_wrap=True, markup=False)
    out.print(f"\nEverything is in {out_dir}/:\n"
              f"  solution.npz, summary.json      the plan (numbers)\n"
              f"  mission.plan, mission.waypoints load into QGroundControl / MAVProxy\n"
              f"  plan.rrd, flight.rrd            open with: isac-mission review {out_dir}/flight.rrd\n"
              f"                                  (or: rerun {out_dir}/plan.rrd)\n"
              f"  *.png                           figures", highlight=False, soft_wrap=True)
    if not res.flight_completed:
        raise typer.Exit(3)


def _click_errors(name: str) -> tuple[type, ...]:
    """``name`` from click and from the copy of click that typer >= 0.2x vendors."""
    mods = [click.exceptions]
    try:
        from typer._click import exceptions as vendored
        mods.append(vendored)
    except ImportError:
        pass
    return tuple({getattr(m, name) for m in mods if hasattr(m, name)})


REPORT = ("this is a bug in isac-mission: please report it, with the command line and the "
          "traceback above, to the isac-mission maintainers")


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point.

    Usage errors (a bad option value) print one line and exit 2; a bug prints Python's plain
    traceback (fast: no source highlighting) and where to report it, and exits 1.
    """
    os.environ.setdefault("MAVLINK20", "1")
    try:
        code = app(args=argv, standalone_mode=False)
    except _click_errors("NoArgsIsHelpError") as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except _click_errors("ClickException") as exc:
        where = exc.ctx.command_path if getattr(exc, "ctx", None) is not None else "isac-mission"
        err.print(f"[bold red]error:[/] {escape(exc.format_message())} (see: {escape(where)} --help)",
                  highlight=False, soft_wrap=True)
        sys.exit(exc.exit_code)
    except (*_click_errors("Abort"), KeyboardInterrupt):
        err.print("interrupted", markup=False, highlight=False)
        sys.exit(130)
    except Exception:  # noqa: BLE001 - a bug: say so plainly, once
        traceback.print_exc(file=sys.stderr)
        print(f"isac-mission: {REPORT}", file=sys.stderr)
        sys.exit(1)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":  # pragma: no cover
    main()
