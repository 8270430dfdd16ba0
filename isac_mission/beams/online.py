"""Beams that follow the vehicle: P3 re-solved in flight at the position the vehicle reports.

A real ISAC transmitter knows its own position only through its navigation estimate, so the
online beams are optimised at the *telemetry* position (GPS noise included), while the delivered
rate is judged at the true one (:mod:`analysis.flown`).

Each solve (:func:`solve_online`) is P3 (eqs 7-10) with the fast method at a centre ``c``,
warm-started from the schedule's beams nearest in plan time, with the sensing constraint (10a)
imposed from every point of a small set (virtual targets, :func:`schedule.segment_scenario`):

* the *segment* the beams will be in force over, and where the vehicle is now: the positions
  predicted (:meth:`OnlineBeams.predict_m`: the plan ahead plus the estimate's current offset
  from it) over [0, latency + 2 periods] (:data:`SEGMENT_POINTS` points), as the
  dense schedule imposes sensing on each beam's segment; ``c`` is the position predicted at the
  middle of the expected time in force, latency + period / 2 (the latency is the running mean
  of the plan time from a job's submission to its collection);
* with ``robust_m`` = r > 0, also the :data:`ROBUST_DIRECTIONS` points c + r (cos phi, sin phi)
  of a circle of radius r around ``c`` (the error ellipse of a per-axis error of r / sqrt(2)
  ... r; with a ULA the gains depend on the distance only, eq. 5, so the circle's points bound
  the gain toward every target over the disc's extreme distances). The rate (eq. 8) stays at
  ``c``: it is the beams' objective; robustness buys the sensing margin, not the rate.

Each solve is then compared (:func:`predict`, :func:`prefer_online`) with the schedule's beams on
the positions predicted over the expected time in force: the
online beams come into force only when predicted better (smaller sensing shortfall, then a
higher rate); otherwise the schedule's beams by plan time are (back) in force. Measured why: with
good tracking the schedule (points every 2-3 m, each optimised for its own point) beats beams
held for a whole solve period.

:class:`OnlineBeams` runs the solves in one worker *process* (the set-point stream and the
telemetry loop never wait on a solve, and the GIL is not shared): every ``1 / rate_hz`` of plan
time a job is submitted with the latest estimate if the worker is idle; if it is still busy the
tick is *late* and the beams in force stay (counted and logged). A finished solve comes into
force at the plan time it is collected and stays in force until a newer one, or until half a
period past the time it was solved for (latency + 1.5 periods; then the schedule's beams are
back; a solve collected after that is discarded as stale).
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing as mp
import time
from concurrent.futures import Future, ProcessPoolExecutor

import numpy as np

from ..model.scenario import Scenario
from .schedule import segment_scenario

#: Points on the robust circle (every 360 / n degrees, from east).
ROBUST_DIRECTIONS = 8
#: Points of the segment that carry the sensing rows (from the estimate to a period past the
#: expected end of the beams' time in force).
SEGMENT_POINTS = 4
#: SCA iterations per online solve: warm from the schedule's beams a few steps track the optimum
#: (benchmarks/RESULTS.md, issue 18: online beams).
ONLINE_MAX_ITER = 10
#: Predicted positions over the time in force at which online and schedule beams are compared.
COMPARE_POINTS = 4
#: Default solve rate [Hz of plan time].
DEFAULT_RATE_HZ = 4.0


def uncertainty_points(center_m, radius_m: float, n: int = ROBUST_DIRECTIONS) -> np.ndarray:
    """(n, 2) points c + r (cos phi_i, sin phi_i), phi_i = 2 pi i / n; (0, 2) for r = 0."""
    if radius_m <= 0:
        return np.zeros((0, 2))
    phi = 2.0 * np.pi * np.arange(int(n)) / int(n)
    return np.asarray(center_m, float).reshape(1, 2) + radius_m * np.column_stack([np.cos(phi), np.sin(phi)])


def sensing_set(center_m, segment_m: np.ndarray, radius_m: float) -> np.ndarray:
    """Every position the sensing rows are imposed from: the segment and the robust circle."""
    seg = np.asarray(segment_m, float).reshape(-1, 2)
    return np.vstack([seg, uncertainty_points(center_m, radius_m)])


#: Plan-time window [s] either side of now in which :func:`nearest_point` looks (a path that
#: comes back near itself later is not confused with now).
NEAREST_WINDOW_S = 2.0
#: Time constant [s] of :class:`PositionFilter`'s correction toward the raw estimate.
FILTER_TAU_S = 1.0
#: :meth:`OnlineBeams.ahead` schedules the baseline's switches this far [s of plan time] past a
#: telemetry sample (the next sample cancels what it has not reached): the telemetry (10 Hz)
#: is slower than the schedule's points (18 a second on paper_px4), and beams held from one
#: sample to the next lost 1.5-3 points of the rate (benchmarks/diag_wind_loss.py).
AHEAD_S = 0.5


def nearest_point(q_m: np.ndarray, slot_s: float, tau_s: float, pos_m,
                  window_s: float = NEAREST_WINDOW_S) -> int:
    """The schedule point (index into ``q_m`` (P, 2), point i at i ``slot_s``) nearest to
    ``pos_m`` among those within ``window_s`` of plan time ``tau_s``: beams by *position*.

    The channel (eqs 3-5) depends on the position only, so the beams the schedule chose for the
    point where the vehicle is are the schedule's best guess there, whenever it gets there; a
    vehicle that lags the plan by a few metres keeps the beams of where it is, not of where the
    plan is."""
    q = np.asarray(q_m, float)
    P = q.shape[0]
    lo = int(np.clip(math.floor((tau_s - window_s) / slot_s), 0, P - 1))
    hi = int(np.clip(math.ceil((tau_s + window_s) / slot_s), 0, P - 1))
    d = np.sum((q[lo:hi + 1] - np.asarray(pos_m, float).reshape(1, 2)) ** 2, axis=1)
    return lo + int(np.argmin(d))


class PositionFilter:
    """A complementary filter of the telemetry position: dead-reckoned with the telemetry
    velocity, corrected toward the raw position with time constant ``tau_s``.

    The position estimate carries fast noise (the mock's 0.2 s part) that the vehicle does not
    follow; the velocity estimate is smooth. The filter removes most of the fast part; a slow
    GNSS bias stays (nothing on board can see it)."""

    def __init__(self, tau_s: float = FILTER_TAU_S) -> None:
        self.tau_s = float(tau_s)
        self._t: float | None = None
        self._x: np.ndarray | None = None
        self._v: np.ndarray | None = None

    def update(self, t_s: float, pos_m, vel_mps) -> np.ndarray:
        """The filtered position (2,) [m] after the sample at time ``t_s`` [s]."""
        p = np.asarray(pos_m, float).reshape(2)
        self._v = np.asarray(vel_mps, float).reshape(2).copy()
        if self._x is None or self._t is None or t_s <= self._t or t_s - self._t > 5 * self.tau_s:
            self._t, self._x = float(t_s), p.copy()
            return self._x.copy()
        dt = float(t_s) - self._t
        pred = self._x + np.asarray(vel_mps, float).reshape(2) * dt
        k = 1.0 - math.exp(-dt / self.tau_s)
        self._t, self._x = float(t_s), pred + k * (p - pred)
        return self._x.copy()

    def predict(self, t_s) -> np.ndarray | None:
        """The filtered position dead-reckoned to time(s) ``t_s`` with the last velocity, (T, 2)."""
        if self._x is None or self._v is None:
            return None
        dt = np.atleast_1d(np.asarray(t_s, float)) - self._t
        return self._x[None, :] + dt[:, None] * self._v[None, :]


@dataclasses.dataclass(frozen=True)
class OnlineJob:
    """One solve: centre (2,) [m], the sensing positions (L, 2) [m], the warm start (w, R)."""

    center_m: np.ndarray
    sensing_m: np.ndarray
    warm: tuple[np.ndarray, np.ndarray]
    max_iter: int = ONLINE_MAX_ITER
    #: predicted positions (P, 2) over the beams' expected time in force, and the schedule's
    #: beams in force there (P, K, M), (P, M, M): the solve is compared with them
    compare_m: np.ndarray | None = None
    compare_w: np.ndarray | None = None
    compare_R: np.ndarray | None = None


@dataclasses.dataclass(frozen=True)
class OnlineResult:
    w: np.ndarray
    R: np.ndarray
    objective: float              # weighted sum rate at the centre [bps/Hz]
    solve_s: float                # wall-clock of the solve
    status: str
    use_schedule: bool = False    # the schedule's beams are predicted at least as good
    predicted: dict | None = None  # online / schedule: worst margin [dB], mean rate [bps/Hz]


def solve_online(sc: Scenario, job: OnlineJob) -> OnlineResult:
    """P3 at ``job.center_m`` with sensing from every ``job.sensing_m`` (module docstring)."""
    from .sca import optimize_beams

    t0 = time.perf_counter()
    s = sc if sc.gamma <= 0 or len(job.sensing_m) == 0 else \
        segment_scenario(sc, job.center_m, job.sensing_m)
    r = optimize_beams(s, job.center_m, method="fast", design="isac", warm=job.warm,
                       max_iter=int(job.max_iter))
    use_schedule, pred = False, None
    if job.compare_m is not None:
        P = len(job.compare_m)
        on = predict(sc, job.compare_m, np.repeat(r.w[None], P, 0), np.repeat(r.R[None], P, 0))
        sch = predict(sc, job.compare_m, job.compare_w, job.compare_R)
        use_schedule = not prefer_online(on, sch)
        pred = {"online": on, "schedule": sch}
    return OnlineResult(r.w, r.R, float(r.objective), time.perf_counter() - t0, str(r.status),
                        use_schedule, pred)


#: Margins within this much [dB] count as equal when online and schedule beams are compared.
COMPARE_TOL_DB = 0.05
#: A predicted sensing shortfall of the schedule's beams beyond this [dB] is fixed by online
#: beams whatever their rate (the flight goal is a worst margin >= -1 dB).
SHORTFALL_DB = 0.5


def predict(sc: Scenario, positions_m, w, R) -> tuple[float, float]:
    """(worst sensing margin [dB] over the positions and targets, mean weighted sum rate) of the
    beams w[p], R[p] at positions[p] (eqs 8-10a)."""
    ch, margins, rates = sc.channel, [], []
    for q, wp, Rp in zip(np.asarray(positions_m, float), w, R):
        rate, gain, thr = ch.evaluate(q, wp, Rp, sc.gamma)
        rates.append(float(rate @ sc.alpha))
        if sc.gamma > 0:
            margins.append(float(10 * np.log10(np.maximum(gain, 1e-300) / thr).min()))
    return (min(margins) if margins else math.inf), float(np.mean(rates))


def prefer_online(online: tuple[float, float], schedule: tuple[float, float]) -> bool:
    """Online beams replace the schedule's when predicted better: a higher rate without a larger
    sensing shortfall min(margin, 0) (within COMPARE_TOL_DB), or, when the schedule's is short by
    more than SHORTFALL_DB, a smaller shortfall. A small shortfall of the schedule is not worth
    beams held for a whole solve period (measured on paper_px4: they cost a third of the rate)."""
    so, ss = min(online[0], 0.0), min(schedule[0], 0.0)
    if ss < -SHORTFALL_DB and so > ss + COMPARE_TOL_DB:
        return True
    return online[1] > schedule[1] and so >= ss - COMPARE_TOL_DB


# ------------------------------------------------------------------ the worker process
_WORKER_SC: Scenario | None = None


def _init_worker(sc: Scenario) -> None:
    global _WORKER_SC
    _WORKER_SC = sc


def _work(job: OnlineJob) -> OnlineResult:
    return solve_online(_WORKER_SC, job)


@dataclasses.dataclass(frozen=True)
class BeamsInForce:
    """The beams in force from plan time ``applied_at_s`` on.

    source : "schedule" (the plan's beams by plan time) or "online"
    solved_for_s : plan time of the estimate the solve used (None for the schedule)
    center_m : where the rate was optimised (the schedule point for "schedule")
    solve_s : wall-clock solve time (0 for the schedule)
    index : the schedule point whose beams warm-started the solve (or are in force)
    """

    w: np.ndarray
    R: np.ndarray
    source: str
    applied_at_s: float
    solved_for_s: float | None
    center_m: np.ndarray
    solve_s: float
    index: int


class OnlineBeams:
    """Online beams for the schedule ``sol`` at ``rate_hz`` (plan clock); see the module doc.

    Call :meth:`start` before the plan (it starts the worker and times one solve), then
    :meth:`step` with every new estimate; it returns the beams that came into force, if any.
    ``events`` collects one line per late tick or failed solve (what the recorder logs).

    The baseline in force between solves is the schedule's beams *by position*: the beams of
    the schedule point nearest to the filtered estimate (:func:`nearest_point`,
    :class:`PositionFilter`; source "nearest"); ``by_position=False`` keeps the schedule's by
    plan time. ``solve=False``: the baseline only (no worker, no P3; ``fly --beams nearest``).
    """

    def __init__(self, sol, *, rate_hz: float = DEFAULT_RATE_HZ, robust_m: float = 0.0,
                 max_iter: int = ONLINE_MAX_ITER, solve: bool = True, by_position: bool = True,
                 filter_tau_s: float = FILTER_TAU_S) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be > 0, not {rate_hz!r}")
        if not (math.isfinite(robust_m) and robust_m >= 0):
            raise ValueError(f"robust_m must be >= 0, not {robust_m!r}")
        if not (solve or by_position):
            raise ValueError("OnlineBeams with neither solves nor beams by position is the schedule")
        self.sol, self.period_s, self.robust_m = sol, 1.0 / float(rate_hz), float(robust_m)
        self.max_iter = int(max_iter)
        self.rate_hz = float(rate_hz)
        self.solve = bool(solve)
        self.by_position = bool(by_position)
        self.filter = PositionFilter(filter_tau_s)
        self._q = np.asarray(sol.q, float)
        self._pool: ProcessPoolExecutor | None = None
        self._job: tuple[Future, float, OnlineJob, int, float] | None = None
        self._next_tick = -math.inf
        self._last_tau = -math.inf
        self.latency_s = 0.5 * self.period_s     # plan-clock latency estimate (running mean)
        self.solves = 0
        self.late = 0
        self.failed = 0
        self.kept_schedule = 0
        self.expired = 0
        self.nearest_changes = 0
        self._nearest: int | None = None        # the schedule point by position in force
        self._valid_until: float | None = None
        self.events: list[tuple[float, str]] = []
        self.solve_times_s: list[float] = []

    @property
    def kind(self) -> str:
        """What the recording's beams/mode says."""
        base = "by position (the schedule point nearest the filtered estimate)" if self.by_position \
            else "by plan time"
        if not self.solve:
            return f"nearest: the schedule's beams {base}"
        return (f"online: re-optimised at the filtered telemetry position at {self.rate_hz:g} Hz "
                f"(plan clock), robust radius {self.robust_m:g} m, warm-started from the schedule; "
                f"between solves the schedule's beams {base}")

    # ------------------------------------------------------------ lifecycle
    def start(self) -> float:
        """Start the worker and solve once at the schedule's first point (compiles the cvxpy
        problem there, not in flight). Returns that solve's wall-clock time (0 without solves)."""
        if not self.solve:
            return 0.0
        # spawn: the parent has threads (the set-point stream, rerun), which fork does not copy
        self._pool = ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"),
                                         initializer=_init_worker, initargs=(self.sol.scenario,))
        q0 = self._q[0]
        job = OnlineJob(q0, sensing_set(q0, q0[None], self.robust_m), (self.sol.w[0], self.sol.Rs[0]),
                        self.max_iter)
        return self._pool.submit(_work, job).result().solve_s

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> "OnlineBeams":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------ flight
    def schedule_index(self, tau_s: float) -> int:
        """The schedule point in force at plan time ``tau_s`` (round(tau / slot_s), clipped)."""
        return int(np.clip(math.floor(tau_s / self.sol.slot_s + 0.5), 0, self.sol.N - 1))

    def baseline_index(self, tau_s: float, pos_m) -> int:
        """The schedule point whose beams are the baseline at plan time ``tau_s`` with the
        (filtered) estimate ``pos_m``: the nearest by position, or by plan time."""
        if self.by_position:
            return nearest_point(self._q, self.sol.slot_s, tau_s, pos_m)
        return self.schedule_index(tau_s)

    def job_for(self, tau_s: float, pos_m, vel_mps) -> tuple[OnlineJob, int]:
        """The solve for an estimate (position (2,) [m]; the velocity (2,) [m/s] is not used: the
        prediction follows the plan, :meth:`predict_m`) at plan time ``tau_s``."""
        p = np.asarray(pos_m, float).reshape(2)
        # in force from about now + latency for a period (longer if the next solve is late):
        # the rate at the middle of that, the sensing rows from here to a period past its end
        mid = self.latency_s + 0.5 * self.period_s
        ahead = np.linspace(0.0, self.latency_s + 2.0 * self.period_s, SEGMENT_POINTS)
        seg = self.predict_m(tau_s, p, ahead)
        center = self.predict_m(tau_s, p, np.array([mid]))[0]
        i = self.baseline_index(tau_s + mid, center)
        during = self.latency_s + self.period_s * np.linspace(0.0, 1.0, COMPARE_POINTS)
        cmp_pos = self.predict_m(tau_s, p, during)
        # compared with the baseline that would be in force there instead
        cmp_idx = [self.baseline_index(tau_s + float(a), c) for a, c in zip(during, cmp_pos)]
        return OnlineJob(center, sensing_set(center, seg, self.robust_m),
                         (self.sol.w[i], self.sol.Rs[i]), self.max_iter,
                         cmp_pos, self.sol.w[cmp_idx], self.sol.Rs[cmp_idx]), i

    def plan_at(self, tau_s) -> np.ndarray:
        """The schedule's position(s) at plan time(s) ``tau_s`` (linear, held at the ends)."""
        t = np.arange(self.sol.N) * self.sol.slot_s
        tau = np.atleast_1d(np.asarray(tau_s, float))
        return np.column_stack([np.interp(tau, t, self._q[:, 0]), np.interp(tau, t, self._q[:, 1])])

    def predict_m(self, tau_s: float, pos_m, ahead_s: np.ndarray) -> np.ndarray:
        """Where the vehicle will be ``ahead_s`` after plan time ``tau_s``: the plan there plus
        today's offset from it (a tracking error in wind drifts slowly; a constant-velocity
        extrapolation over a solve's seconds of latency misses the plan's turns)."""
        offset = np.asarray(pos_m, float).reshape(2) - self.plan_at(tau_s)[0]
        return self.plan_at(tau_s + np.asarray(ahead_s, float)) + offset

    def _baseline(self, tau_s: float, pos_m, *, force: bool = False) -> BeamsInForce | None:
        """The baseline beams if they changed (or ``force``), else None."""
        if not self.by_position and not force:
            return None                # the recorder applies the schedule by plan time itself
        j = self.baseline_index(tau_s, pos_m)
        if not force and j == self._nearest:
            return None
        self._nearest = j
        if not self.by_position:
            return BeamsInForce(self.sol.w[j], self.sol.Rs[j], "schedule", tau_s, None,
                                self._q[j], 0.0, j)
        self.nearest_changes += 1
        return BeamsInForce(self.sol.w[j], self.sol.Rs[j], "nearest", tau_s, None, self._q[j], 0.0, j)

    def ahead(self, tau_s: float, horizon_s: float = AHEAD_S) -> list[BeamsInForce]:
        """The baseline's switches after plan time ``tau_s`` (a sample just given to
        :meth:`step`) up to ``horizon_s`` later, from the filtered estimate dead-reckoned with
        the last velocity, at twice the schedule's point rate; [] while online beams are in
        force or without beams by position. They are tentative: the caller puts each in force
        at its time unless a newer sample came first, and calls :meth:`commit` for it."""
        if not self.by_position or self._valid_until is not None:
            return []
        step = 0.5 * self.sol.slot_s
        s = np.arange(step, float(horizon_s) + 1e-9, step)
        pos = self.filter.predict(tau_s + s)
        if pos is None:
            return []
        out, last = [], self._nearest
        for si, p in zip(s, pos):
            j = nearest_point(self._q, self.sol.slot_s, tau_s + float(si), p)
            if j != last:
                out.append(BeamsInForce(self.sol.w[j], self.sol.Rs[j], "nearest", tau_s + float(si),
                                        None, self._q[j], 0.0, j))
                last = j
        return out

    def commit(self, b: BeamsInForce) -> None:
        """``b`` (from :meth:`ahead`) came into force."""
        if b.source == "nearest" and self._valid_until is None:
            self._nearest = b.index
            self.nearest_changes += 1

    def step(self, tau_s: float, pos_m, vel_mps) -> BeamsInForce | None:
        """Filter the estimate, collect a finished solve (returned: in force from ``tau_s``),
        else move the baseline to the nearest point; then submit a new solve if a tick is due.
        Never waits for the worker."""
        out = None
        if tau_s < self._last_tau:        # the plan clock was restarted: tick from here
            self._next_tick = -math.inf
        self._last_tau = tau_s
        pos = self.filter.update(tau_s, pos_m, vel_mps)
        if self._job is not None and self._job[0].done():
            fut, t_sub, job, i, horizon = self._job
            self._job = None
            try:
                res = fut.result()
                if tau_s > horizon:
                    raise TimeoutError(f"collected at t = {tau_s:.2f} s, after the {horizon:.2f} s "
                                       f"its sensing rows cover (stale)")
            except Exception as exc:          # infeasible here, solver failure: keep the beams
                self.failed += 1
                self.events.append((tau_s, f"online solve for t = {t_sub:.2f} s failed "
                                           f"({type(exc).__name__}: {exc}); previous beams stay"))
            else:
                self.solves += 1
                self.solve_times_s.append(res.solve_s)
                self.latency_s = 0.7 * self.latency_s + 0.3 * max(tau_s - t_sub, 0.0)
                if res.use_schedule:
                    if self._valid_until is not None:     # online beams were in force
                        out = self._baseline(tau_s, pos, force=True)
                    self._valid_until = None
                else:
                    out = BeamsInForce(res.w, res.R, "online", tau_s, t_sub, job.center_m,
                                       res.solve_s, i)
                    self._valid_until = horizon
                    self._nearest = None
                self.kept_schedule += int(res.use_schedule)
        if out is None and self._valid_until is not None and tau_s > self._valid_until:
            # past the positions its sensing rows cover: the baseline is back
            self.expired += 1
            self.events.append((tau_s, f"online beams expired at t = {self._valid_until:.2f} s "
                                       f"(no newer solve): the schedule's beams are back"))
            self._valid_until = None
            out = self._baseline(tau_s, pos, force=True)
        if out is None and self._valid_until is None:
            out = self._baseline(tau_s, pos)
        if self.solve and tau_s >= self._next_tick:
            if math.isfinite(self._next_tick):
                ticks = math.floor((tau_s - self._next_tick) / self.period_s) + 1
                self._next_tick += ticks * self.period_s
            else:                          # the first tick (or the first after a restart)
                ticks, self._next_tick = 1, tau_s + self.period_s
            if self._job is not None:
                self.late += ticks
                self.events.append((tau_s, f"online solve for t = {self._job[1]:.2f} s still "
                                           f"running at the tick: previous beams stay"))
            else:
                if ticks > 1:       # ticks skipped while the loop was away
                    self.late += ticks - 1
                if self._pool is None:
                    raise RuntimeError("OnlineBeams.start() was not called")
                job, i = self.job_for(tau_s, pos, vel_mps)
                # in force at most to half a period past the time they were solved for
                horizon = tau_s + self.latency_s + 1.5 * self.period_s
                self._job = (self._pool.submit(_work, job), tau_s, job, i, horizon)
        return out

    def summary(self) -> dict:
        st = np.asarray(self.solve_times_s, float)
        return {"rate_hz": self.rate_hz, "robust_m": self.robust_m, "solves": self.solves,
                "late_ticks": self.late, "failed": self.failed, "kept_schedule": self.kept_schedule,
                "expired": self.expired, "nearest_changes": self.nearest_changes,
                "by_position": self.by_position, "solve": self.solve,
                "solve_s_median": float(np.median(st)) if st.size else None,
                "solve_s_max": float(st.max()) if st.size else None,
                "latency_plan_s": self.latency_s}
