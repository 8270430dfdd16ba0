"""Fly a plan in PX4 OFFBOARD: stream SET_POSITION_TARGET_LOCAL_NED on the plan's own clock.

The set-points come from the time-parameterised plan in ``solution.npz``: positions ``q[i]`` at
``i slot_s`` (linear in between), velocity and acceleration feed-forward from second-order
central differences of the positions (``numpy.gradient``; zero at both ends, where the plan is
at rest), all at altitude H.  The plan is in the local frame of the scenario origin; PX4's
LOCAL_NED is around the vehicle's home, so every point goes origin ENU -> geodetic -> home NED
(pymap3d).

Sequence (as PX4 requires, the stream runs before the mode switch): stream a climb set-point
at the current position, DO_SET_MODE OFFBOARD (anything but ACCEPTED is a LinkError naming the
COMMAND_ACK result, exit 3), arm, climb to H, fly to the plan's start, run the plan clock on the
autopilot's time (``time_boot_ms``, simulated time on sitl-mock, so any speed-up works), then
NAV_LAND and wait for the disarm.  The stream rate is wall-clock (default 25 Hz), so at a
speed-up X the vehicle sees 25 / X set-points per simulated second: keep it above PX4's 2 Hz.

The telemetry loop only reads messages and updates the set-point: each telemetry sample goes to
``on_sample`` (the recorder, online beams) through a queue served by its own thread
(:class:`_Sink`), so a slow recorder never makes the loop fall behind the autopilot's clock
(measured: with the recorder inline, a loaded machine let the UDP backlog grow until the
set-points trailed the plan by tens of metres).
"""

from __future__ import annotations

import dataclasses
import threading
import time
from typing import Callable

import numpy as np
import pymap3d

from ..errors import LinkError
from .link import MAV, FlightResult, MavlinkClient, TelemetrySample, _FlightState, command_result_name

PX4_MAIN_OFFBOARD = 6
#: type_mask bits: position only / position + velocity + acceleration (yaw and yaw rate ignored).
_YAW = MAV.POSITION_TARGET_TYPEMASK_YAW_IGNORE | MAV.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
_VEL = (MAV.POSITION_TARGET_TYPEMASK_VX_IGNORE | MAV.POSITION_TARGET_TYPEMASK_VY_IGNORE
        | MAV.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
_ACC = (MAV.POSITION_TARGET_TYPEMASK_AX_IGNORE | MAV.POSITION_TARGET_TYPEMASK_AY_IGNORE
        | MAV.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
MASK_POSITION = _YAW | _VEL | _ACC
MASK_FULL = _YAW
DEFAULT_RATE_HZ = 25.0
ARRIVE_M = 1.0


@dataclasses.dataclass(frozen=True)
class OffboardPlan:
    """Set-points of a plan in the vehicle's LOCAL_NED (m, m/s, m/s^2) at plan times ``t_s``."""

    t_s: np.ndarray
    pos_ned: np.ndarray
    vel_ned: np.ndarray
    acc_ned: np.ndarray

    @classmethod
    def from_solution(cls, sol, home: tuple[float, float, float]) -> "OffboardPlan":
        """``home`` = (lat_deg, lon_deg, alt_amsl_m) of the vehicle's local frame."""
        q = np.asarray(sol.q, dtype=float)
        lat0, lon0, h0 = (float(v) for v in np.asarray(sol.origin, dtype=float)[:3])
        lat, lon, _ = pymap3d.enu2geodetic(q[:, 0], q[:, 1], np.zeros(len(q)), lat0, lon0, h0)
        n, e, _ = pymap3d.geodetic2ned(lat, lon, np.full(len(q), home[2]), home[0], home[1], home[2])
        pos = np.column_stack([n, e, np.full(len(q), -float(sol.altitude_m))])
        t = np.arange(len(q)) * float(sol.slot_s)
        if len(q) < 3:
            vel = np.zeros_like(pos)
            acc = np.zeros_like(pos)
        else:
            vel = np.gradient(pos, t, axis=0)
            vel[0] = vel[-1] = 0.0  # at rest at both ends
            acc = np.gradient(vel, t, axis=0)
        return cls(t, pos, vel, acc)

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, velocity, acceleration) at plan time ``t`` (held at the ends)."""
        if t <= self.t_s[0] or t >= self.t_s[-1]:
            p = self.pos_ned[0] if t <= self.t_s[0] else self.pos_ned[-1]
            return p.copy(), np.zeros(3), np.zeros(3)

        def f(a: np.ndarray) -> np.ndarray:
            return np.array([np.interp(t, self.t_s, a[:, k]) for k in range(3)])
        return f(self.pos_ned), f(self.vel_ned), f(self.acc_ned)


class _Stream:
    """SET_POSITION_TARGET_LOCAL_NED at ``rate_hz`` (wall clock) from a thread."""

    def __init__(self, client: MavlinkClient, rate_hz: float):
        self.client, self.period = client, 1.0 / float(rate_hz)
        self.lock = threading.Lock()
        self.sp: tuple | None = None
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="offboard-stream", daemon=True)

    def set(self, pos, vel=None, acc=None) -> None:
        with self.lock:
            if vel is None:
                self.sp = (MASK_POSITION, tuple(pos), (0.0,) * 3, (0.0,) * 3)
            else:
                self.sp = (MASK_FULL, tuple(pos), tuple(vel), tuple(acc))

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.ident is not None:
            self._thread.join(2.0)

    def _run(self) -> None:
        c = self.client
        # Absolute deadlines: a fixed wait after each send would stretch the period by the send
        # time and the scheduling delay, and PX4 judges the stream by its rate.
        next_s = time.monotonic()
        while not self._stop.is_set():
            with self.lock:
                sp = self.sp
            if sp is not None:
                mask, p, v, a = sp
                c.send(MAV.MAVLink_set_position_target_local_ned_message(
                    0, c.target_system, c.target_component, MAV.MAV_FRAME_LOCAL_NED, mask,
                    *p, *v, *a, 0.0, 0.0))
                self.sent += 1
            now_s = time.monotonic()
            next_s = max(next_s + self.period, now_s - self.period)  # late: catch up, no burst
            self._stop.wait(max(0.0, next_s - now_s))


class _Sink:
    """Calls ``fn(item)`` for every :meth:`put` item, in order, from one thread; :meth:`close`
    drains the queue and re-raises the first exception ``fn`` raised."""

    def __init__(self, fn: Callable) -> None:
        import queue
        self.fn, self.q = fn, queue.SimpleQueue()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="offboard-telemetry-sink", daemon=True)
        self._thread.start()

    def put(self, item) -> None:
        self.q.put(item)

    def _run(self) -> None:
        while (item := self.q.get()) is not _STOP:
            if self.error is None:
                try:
                    self.fn(item)
                except BaseException as exc:   # re-raised by close() in the caller's thread
                    self.error = exc

    def close(self) -> None:
        if self._thread.is_alive():
            self.q.put(_STOP)
            self._thread.join()
        if self.error is not None:
            err, self.error = self.error, None
            raise err


_STOP = object()


class _Telemetry:
    """The vehicle's local position and clock, and TelemetrySamples for a recorder."""

    def __init__(self, client: MavlinkClient, on_sample: Callable[[TelemetrySample], None] | None):
        self.client, self.on_sample = client, on_sample
        self.state = _FlightState(0, client.target_component)
        self.ned: np.ndarray | None = None
        self.vel_ned = np.zeros(3)
        self.time_s: float | None = None
        self.armed: bool | None = None
        self.landed_state: int | None = None

    def pump(self, timeout_s: float) -> None:
        msg = self.client.recv(["LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE", "HEARTBEAT",
                                "EXTENDED_SYS_STATE"], timeout_s)
        if msg is None:
            return
        kind = msg.get_type()
        if kind == "LOCAL_POSITION_NED":
            self.ned = np.array([msg.x, msg.y, msg.z], dtype=float)
            self.vel_ned = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
            self.time_s = msg.time_boot_ms / 1000.0
            return
        event = self.state.update(msg)
        if kind == "HEARTBEAT" and event is not None:
            self.armed = self.state.armed
        if kind == "EXTENDED_SYS_STATE":
            self.landed_state = int(msg.landed_state)
        if event is not None and event[0] == "sample" and self.on_sample is not None:
            self.on_sample(event[1])

    def until(self, cond: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > deadline:
                raise LinkError(f"offboard: timed out after {timeout_s:g} s waiting for {what}")
            self.pump(0.2)


def home_position(client: MavlinkClient, timeout_s: float = 5.0) -> tuple[float, float, float]:
    """(lat_deg, lon_deg, alt_amsl_m) from HOME_POSITION (requested with MAV_CMD_REQUEST_MESSAGE)."""
    client.command(MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_HOME_POSITION)
    msg = client.recv(["HOME_POSITION"], timeout_s)
    if msg is None:
        raise LinkError(f"offboard: no HOME_POSITION within {timeout_s:g} s")
    return msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0


def fly_offboard(client: MavlinkClient, sol, *, rate_hz: float = DEFAULT_RATE_HZ,
                 on_sample: Callable[[TelemetrySample], None] | None = None,
                 on_plan_start: Callable[[float], None] | None = None,
                 timeout_s: float | None = None,
                 on_phase: Callable[[str], None] | None = None,
                 replan=None) -> FlightResult:
    """Fly ``sol`` (a :class:`~isac_mission.solution.Solution`) in OFFBOARD; see the module doc.

    ``on_plan_start(time_s)`` is called with the autopilot time at which the plan clock starts.
    ``timeout_s`` bounds every wait (default: the plan's duration + 120 s, wall clock).
    An interrupt or a failure after arming makes the vehicle safe (RTL) first.

    ``replan`` (re-planning in flight, :class:`~isac_mission.flight.replan_loop.ReplanLoop`) is
    a hook: ``start(plan, home, t0)`` when the plan clock starts, ``setpoint(tau, ned, vel_ned)`` ->
    (p, v, a) in place of ``plan.at(tau)``, ``end_s`` (plan clock) in place of the plan's
    duration, ``stop()`` at the end."""
    say = on_phase or (lambda text: None)
    home = home_position(client)
    plan = OffboardPlan.from_solution(sol, home)
    wait_s = plan.duration_s + 120.0 if timeout_s is None else float(timeout_s)
    sink = _Sink(on_sample) if on_sample is not None else None
    tel = _Telemetry(client, sink.put if sink is not None else None)
    try:
        return _fly(client, plan, tel, rate_hz, wait_s, say, on_plan_start, replan, home)
    finally:
        if sink is not None:
            sink.close()


def _fly(client: MavlinkClient, plan: OffboardPlan, tel: "_Telemetry", rate_hz: float, wait_s: float,
         say: Callable[[str], None], on_plan_start: Callable[[float], None] | None,
         replan=None, home=None) -> FlightResult:
    tel.until(lambda: tel.ned is not None, 10.0, "LOCAL_POSITION_NED")
    alt = float(-plan.pos_ned[0, 2])
    stream = _Stream(client, rate_hz)
    here = tel.ned.copy()
    stream.set((here[0], here[1], -alt))
    stream.start()
    try:
        time.sleep(max(0.5, 10.0 / rate_hz))  # PX4 needs the stream before the switch
        res = client.set_px4_mode(PX4_MAIN_OFFBOARD, 0)
        if res != MAV.MAV_RESULT_ACCEPTED:
            raise LinkError(f"OFFBOARD refused: COMMAND_ACK {command_result_name(res)} "
                            f"(after {stream.sent} set-points)")
        say("OFFBOARD accepted; arming")
        try:
            client.arm()
            say(f"armed; climbing to {alt:g} m")
            tel.until(lambda: abs(tel.ned[2] + alt) < 0.5, wait_s, f"the climb to {alt:g} m")
            p0 = plan.pos_ned[0]
            stream.set(p0)
            tel.until(lambda: np.linalg.norm(tel.ned - p0) < ARRIVE_M, wait_s, "the plan's start")
            t0 = tel.time_s
            if on_plan_start is not None:
                on_plan_start(t0)
            say(f"flying the plan ({plan.duration_s:g} s on the autopilot's clock)")
            if replan is not None:
                replan.start(plan, home, t0)
            deadline = time.monotonic() + wait_s
            last_t = None
            while True:
                tel.pump(0.05)
                tau = tel.time_s - t0
                if tel.time_s != last_t:
                    last_t = tel.time_s
                    p, v, a = plan.at(tau) if replan is None else \
                        replan.setpoint(tau, tel.ned, tel.vel_ned)
                    stream.set(p, v, a)
                if tau > (plan.duration_s if replan is None else replan.end_s) + 1.0:
                    break
                if time.monotonic() > deadline:
                    raise LinkError(f"offboard: the plan did not finish within {wait_s:g} s")
            say("plan flown; landing")
            res = client.command(MAV.MAV_CMD_NAV_LAND, 0, 0, 0, float("nan"), float("nan"), float("nan"),
                                 float("nan"))
            if res != MAV.MAV_RESULT_ACCEPTED:
                raise LinkError(f"offboard: NAV_LAND refused: COMMAND_ACK {command_result_name(res)}")
            stream.stop()
            tel.until(lambda: tel.armed is False, wait_s, "landing and disarm")
        except KeyboardInterrupt:
            stream.stop()
            from .link import FlightInterrupted
            raise FlightInterrupted(client.make_safe("rtl")) from None
        except LinkError as exc:
            stream.stop()
            raise LinkError(f"{exc}; {client.make_safe('rtl')}") from None
    finally:
        stream.stop()
        if replan is not None:
            replan.stop()
    st = tel.state
    r = st.result()
    return dataclasses.replace(r, items_uploaded=0, verified=False, started=True, flight_completed=True)
