"""MAVLink ground-station client: connect, upload / download / verify, arm, start, monitor.

Built on pymavlink. One :class:`MavlinkClient` talks to one autopilot (the first non-GCS system
whose HEARTBEAT arrives); a background thread sends our own GCS HEARTBEAT at 1 Hz while it is
connected (system 255, component 190 = MAV_COMP_ID_MISSIONPLANNER, as QGroundControl does).

Mission protocol (https://mavlink.io/en/services/mission.html), mission_type set everywhere:

* upload: MISSION_COUNT -> answer every MISSION_REQUEST_INT (or legacy MISSION_REQUEST) with
  MISSION_ITEM_INT, in whatever order and as often as the autopilot asks -> MISSION_ACK. On a
  silent link (``item_timeout_s``, default 1.5 s) the last message is resent, at most
  ``retries`` (default 5) times in a row (any request from the autopilot resets the count;
  an overall limit bounds an autopilot that never stops asking).
* download: MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT per item ->
  MISSION_ITEM_INT -> our final MISSION_ACK; same timeouts and retries.
* :func:`verify` compares item by item with :meth:`MissionItem.differences` tolerances.

Failures raise :class:`~isac_mission.errors.LinkError` with a one-line reason, e.g.
``no heartbeat from udpout:127.0.0.1:14550 after 10 s``, ``item 3 not requested after 5 retries
(waiting for MISSION_REQUEST_INT)``, ``mission rejected: MAV_MISSION_NO_SPACE``,
``verification mismatch at item 4: z sent 100.0, read back 90.0``.

Interrupts (Ctrl-C; SIGTERM via :func:`sigterm_as_interrupt`) by phase:

* before the vehicle may move (connecting, upload, read-back): the transfer is cancelled
  (MISSION_ACK MAV_MISSION_OPERATION_CANCELLED), the vehicle keeps its previous mission;
* from the arm command on, :meth:`MavlinkClient.make_safe` judges the vehicle's *own* state
  (HEARTBEAT armed flag and custom mode, EXTENDED_SYS_STATE landed state): on the ground it is
  disarmed; in the air it is sent to RTL (default, or AUTO.LOITER); either is confirmed by
  COMMAND_ACK and then by a HEARTBEAT showing the mode (or the disarm). A second Ctrl-C while
  this runs is deferred (the procedure is bounded, ~10 s at most).

Either way :class:`FlightInterrupted` (a KeyboardInterrupt) carries a one-line ``action``. A
start that fails (arming, mode switch or mission start refused or unanswered) runs the same
make-safe procedure (the vehicle is disarmed on the ground) before the LinkError is raised.

One writer: the client's system/component id is configurable (default 255/190). A transfer
refused with MAV_MISSION_DENIED, mission traffic between the vehicle and another ground
station during ours, or a read-back that differs, is reported as a competing writer.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import struct
import threading
import time
from pathlib import Path
from typing import Any, Callable, Sequence

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn  # noqa: E402

from ..errors import LinkError  # noqa: E402
from .mission import (MAX_MISSION_ITEMS, MissionItem, command_name, estimated_duration_s,  # noqa: E402
                      read_mission)

MAV = mavutil.mavlink

GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = MAV.MAV_COMP_ID_MISSIONPLANNER   # 190
DEFAULT_ITEM_TIMEOUT_S = 1.5
DEFAULT_RETRIES = 5
DEFAULT_HEARTBEAT_TIMEOUT_S = 10.0
#: No message at all from the vehicle for this long during a flight -> LinkError.
LINK_LOST_S = 5.0
#: Disarmed on the ground this long [s, wall] with the mission unfinished -> LinkError.
DISARM_GRACE_S = 3.0
#: After landing, follow telemetry until the vehicle disarms, at most this long [s, wall].
SETTLE_S = 3.0

# PX4 custom modes (px4_custom_mode.h): main mode AUTO = 4, sub modes LOITER = 3, MISSION = 4,
# RTL = 5, LAND = 6; HEARTBEAT.custom_mode = main << 16 | sub << 24.
PX4_MAIN_AUTO = 4
PX4_SUB_LOITER = 3
PX4_SUB_MISSION = 4
PX4_SUB_RTL = 5
PX4_SUB_LAND = 6
#: What an interrupt in the air commands: RTL (default; see README "Interrupts") or loiter.
SAFE_ACTIONS = ("rtl", "loiter")
#: Wait this long [s] for a HEARTBEAT that confirms a mode change or a disarm.
CONFIRM_S = 3.0


def px4_mode(custom_mode: int) -> tuple[int, int]:
    """HEARTBEAT.custom_mode -> PX4 (main, sub); sub is 0 outside AUTO."""
    main, sub = (int(custom_mode) >> 16) & 0xFF, (int(custom_mode) >> 24) & 0xFF
    return main, (sub if main == PX4_MAIN_AUTO else 0)


def px4_mode_name(mode: tuple[int, int]) -> str:
    names = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED"}
    subs = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND"}
    main, sub = mode
    if main == PX4_MAIN_AUTO:
        return f"AUTO.{subs.get(sub, sub)}"
    return names.get(main, f"MODE({main},{sub})")

def mission_result_name(value: int) -> str:
    e = MAV.enums["MAV_MISSION_RESULT"].get(int(value))
    return e.name if e is not None else f"MAV_MISSION_RESULT({value})"


def command_result_name(value: int) -> str:
    e = MAV.enums["MAV_RESULT"].get(int(value))
    return e.name if e is not None else f"MAV_RESULT({value})"


# --------------------------------------------------------------------------- records
@dataclasses.dataclass(frozen=True)
class TelemetrySample:
    """One telemetry sample, emitted per (new) GLOBAL_POSITION_INT.

    time_s          autopilot time since boot [s] (time_boot_ms / 1000; simulated time on a mock)
    lat_deg, lon_deg
    rel_alt_m       altitude above home [m]
    roll_rad, pitch_rad, yaw_rad    latest ATTITUDE
    current_seq     latest MISSION_CURRENT.seq (-1 before the first)
    vx_mps, vy_mps, vz_mps          ground speed, NED as in GLOBAL_POSITION_INT:
                                    x north, y east, z down [m/s]
    """

    time_s: float
    lat_deg: float
    lon_deg: float
    rel_alt_m: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    current_seq: int
    vx_mps: float
    vy_mps: float
    vz_mps: float


@dataclasses.dataclass(frozen=True)
class FlightResult:
    """Outcome of :func:`upload_and_fly` (and of :meth:`MavlinkClient.fly`).

    items_uploaded      number of mission items the autopilot accepted
    verified            the mission read back equals what was sent
    started             the mission was started (``start=True``)
    flight_completed    mission finished and the vehicle landed
    flight_time_s       autopilot time from start to landing [s] (None without a flight)
    last_position       (lat_deg, lon_deg, rel_alt_m) of the last sample (None without one)
    items_reached       sequence numbers reported by MISSION_ITEM_REACHED, in order
    samples             telemetry samples delivered to ``on_sample``
    """

    items_uploaded: int
    verified: bool
    started: bool = False
    flight_completed: bool = False
    flight_time_s: float | None = None
    last_position: tuple[float, float, float] | None = None
    items_reached: tuple[int, ...] = ()
    samples: int = 0


class FlightInterrupted(KeyboardInterrupt):
    """Ctrl-C during an upload or a flight; ``action`` says what the vehicle was told to do."""

    def __init__(self, action: str) -> None:
        super().__init__(action)
        self.action = action


@contextlib.contextmanager
def sigterm_as_interrupt():
    """Within the block SIGTERM raises KeyboardInterrupt, so ``kill`` makes the vehicle safe as
    Ctrl-C does (main thread only; elsewhere a no-op)."""
    def handler(signum, frame):
        raise KeyboardInterrupt
    try:
        old = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


@contextlib.contextmanager
def _interrupts_deferred():
    """Ctrl-C / SIGTERM are noted, not raised, while the vehicle is being made safe: a second
    Ctrl-C must not abandon a half-commanded vehicle (the procedure is bounded in time)."""
    def note(signum, frame):
        os.write(2, b"still making the vehicle safe (a few seconds at most)...\n")
    old = {}
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, note)
    except ValueError:  # not the main thread: nothing to defer
        pass
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


@dataclasses.dataclass
class VehicleState:
    """What the vehicle last said about itself (kept up to date by a pymavlink message hook).

    armed / custom_mode   from its HEARTBEAT (None before the first)
    landed_state          MAV_LANDED_STATE_* from EXTENDED_SYS_STATE (UNDEFINED if never sent)
    heartbeats            HEARTBEATs received so far (to wait for the next one)
    heartbeat_at          time.monotonic() of the last one
    """

    armed: bool | None = None
    custom_mode: int | None = None
    landed_state: int = MAV.MAV_LANDED_STATE_UNDEFINED
    heartbeats: int = 0
    heartbeat_at: float = -1e9

    @property
    def mode(self) -> tuple[int, int] | None:
        return None if self.custom_mode is None else px4_mode(self.custom_mode)

    @property
    def airborne(self) -> bool:
        """Armed and not on the ground by the vehicle's own landed detector."""
        return bool(self.armed) and self.landed_state in (
            MAV.MAV_LANDED_STATE_IN_AIR, MAV.MAV_LANDED_STATE_TAKEOFF, MAV.MAV_LANDED_STATE_LANDING)


#: Mission messages a ground station sends while writing a mission.
_WRITER_MSGS = ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_CLEAR_ALL")
#: Mission messages a vehicle sends to the ground station writing its mission.
_VEHICLE_TO_WRITER = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")


def verify(sent: Sequence[MissionItem], received: Sequence[MissionItem]) -> None:
    """Raise LinkError at the first item that differs (tolerances of MissionItem.differences)."""
    if len(sent) != len(received):
        raise LinkError(f"verification mismatch: sent {len(sent)} items, read back {len(received)}")
    for a, b in zip(sent, received):
        diffs = a.differences(b)
        if diffs:
            field, x, y = diffs[0]
            raise LinkError(f"verification mismatch at item {a.seq}: {field} sent {x}, read back {y}")


# --------------------------------------------------------------------------- client
class MavlinkClient:
    """A connection to one autopilot. Create it with :func:`connect`; use as a context manager."""

    def __init__(self, conn: Any, conn_str: str, *, item_timeout_s: float = DEFAULT_ITEM_TIMEOUT_S,
                 retries: int = DEFAULT_RETRIES, console: Console | None = None) -> None:
        self.conn = conn
        self.conn_str = conn_str
        self.item_timeout_s = float(item_timeout_s)
        self.retries = int(retries)
        self.console = console if console is not None else Console(stderr=True, soft_wrap=True)
        self.target_system = 0
        self.target_component = 0
        self.autopilot = MAV.MAV_AUTOPILOT_INVALID
        self.vehicle_type = MAV.MAV_TYPE_GENERIC
        self.last_heard = 0.0
        #: The vehicle's own view of itself (HEARTBEAT, EXTENDED_SYS_STATE), from every message read.
        self.vehicle = VehicleState()
        #: Set when the arm command is about to be sent: from then on the vehicle may move, and an
        #: interrupt makes it safe instead of just cancelling.
        self.may_move = False
        #: Mission-writing traffic between the vehicle and another ground station (first seen).
        self.foreign_writer: str | None = None
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._hb_thread: threading.Thread | None = None
        self._closed = False
        self._tlog = None
        self._tlog_lock = threading.Lock()
        hooks = getattr(conn, "message_hooks", None)
        if hooks is not None:
            hooks.append(self._observe)

    @property
    def source(self) -> tuple[int, int]:
        """Our (system, component) id."""
        return int(self.conn.mav.srcSystem), int(self.conn.mav.srcComponent)

    # ---- lifecycle
    def __enter__(self) -> "MavlinkClient":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        """Stop the heartbeat thread and close the connection (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._hb_thread is not None and self._hb_thread.ident is not None:  # started
            self._hb_thread.join(timeout=2.0)
        try:
            self.conn.close()
        except Exception:  # noqa: BLE001 - closing a broken link must not raise
            pass
        with self._tlog_lock:
            if self._tlog is not None:
                self._tlog.close()
                self._tlog = None

    def start_tlog(self, path: str | Path) -> None:
        """Log every message received and sent to ``path`` in pymavlink's timestamped log format
        (the record mavutil's ``setup_logfile`` writes: 8-byte big-endian microseconds since
        the epoch, then the raw message), which mavlogdump.py and MAVExplorer read.  Done here
        because pymavlink's UDP connection (``mavudp.recv_msg``) never writes ``setup_logfile``'s
        file, and it would not log what we send."""
        self._tlog = open(path, "wb")
        self.conn.message_hooks.append(lambda conn, msg: self._tlog_write(msg))

    def _tlog_write(self, msg: Any) -> None:
        if msg.get_type() == "BAD_DATA":
            return
        with self._tlog_lock:
            if self._tlog is not None:
                usec = int(time.time() * 1.0e6) & ~3  # as mavutil.recv_msg stamps it
                self._tlog.write(struct.pack(">Q", usec) + msg.get_msgbuf())

    def _start_heartbeat(self) -> None:
        self.send_heartbeat()
        thread = threading.Thread(target=self._heartbeat_loop, name="gcs-heartbeat", daemon=True)
        thread.start()
        self._hb_thread = thread  # only once started: an interrupt in between leaves None

    def _heartbeat_loop(self) -> None:
        while not self._stop.wait(1.0):
            self.send_heartbeat()

    def send_heartbeat(self) -> None:
        self.send(MAV.MAVLink_heartbeat_message(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0,
                                                MAV.MAV_STATE_ACTIVE, 3))

    def send(self, msg: Any) -> None:
        """Send one message (thread safe)."""
        with self._send_lock:
            try:
                self.conn.mav.send(msg)
            except OSError:
                pass  # UDP: a failed send is a lost packet; the protocol retries
            if self._tlog is not None:
                self._tlog_write(msg)

    # ---- receiving
    def _observe(self, conn: Any, msg: Any) -> None:
        """pymavlink message hook: every message read, whatever the caller waits for."""
        if not self.target_system:
            return
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        vehicle = (self.target_system, self.target_component)
        if src == vehicle:
            if kind == "HEARTBEAT":
                st = self.vehicle
                st.armed = bool(msg.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
                st.custom_mode = int(msg.custom_mode)
                st.heartbeats += 1
                st.heartbeat_at = time.monotonic()
            elif kind == "EXTENDED_SYS_STATE":
                self.vehicle.landed_state = int(msg.landed_state)
            elif kind in _VEHICLE_TO_WRITER and self.foreign_writer is None:
                to = (int(getattr(msg, "target_system", 0)), int(getattr(msg, "target_component", 0)))
                if to != (0, 0) and to != self.source:
                    self.foreign_writer = (f"the vehicle sent {kind} to {to[0]}/{to[1]}, "
                                           f"another ground station")
        elif kind in _WRITER_MSGS and src != self.source and self.foreign_writer is None:
            if int(getattr(msg, "target_system", 0)) in (0, self.target_system):
                self.foreign_writer = f"{kind} from {src[0]}/{src[1]}, another ground station"

    def _from_target(self, msg: Any) -> bool:
        if msg.get_srcSystem() != self.target_system:
            return False
        if getattr(msg, "target_system", 0) not in (0, self.conn.mav.srcSystem):
            return False
        return getattr(msg, "target_component", 0) in (0, self.conn.mav.srcComponent)

    def recv(self, types: Sequence[str], timeout_s: float,
             pred: Callable[[Any], bool] | None = None) -> Any | None:
        """Next message of one of ``types`` from the target (and for us) within ``timeout_s``."""
        deadline = time.monotonic() + max(0.0, timeout_s)
        types = list(types)
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            try:
                msg = self.conn.recv_match(type=types, blocking=True, timeout=min(remaining, 0.25))
            except OSError as exc:
                raise LinkError(f"link {self.conn_str} failed: {exc}") from None
            if msg is None or not self._from_target(msg):
                continue
            self.last_heard = time.monotonic()
            if pred is None or pred(msg):
                return msg

    def _wait_heartbeat(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                msg = self.conn.recv_match(type="HEARTBEAT", blocking=True,
                                           timeout=min(0.25, max(0.0, deadline - time.monotonic())))
            except OSError as exc:
                raise LinkError(f"link {self.conn_str} failed: {exc}") from None
            if msg is None:
                continue
            if msg.type == MAV.MAV_TYPE_GCS or msg.autopilot == MAV.MAV_AUTOPILOT_INVALID:
                continue
            self.target_system = msg.get_srcSystem()
            self.target_component = msg.get_srcComponent()
            self.autopilot = int(msg.autopilot)
            self.vehicle_type = int(msg.type)
            self.last_heard = time.monotonic()
            self._observe(self.conn, msg)
            return
        raise LinkError(f"no heartbeat from {self.conn_str} after {timeout_s:g} s")

    def _next_heartbeat(self, timeout_s: float) -> bool:
        """Wait for a HEARTBEAT from the vehicle newer than now; True if one arrived."""
        seen = self.vehicle.heartbeats
        self.recv(["HEARTBEAT"], timeout_s, lambda m: self.vehicle.heartbeats > seen)
        return self.vehicle.heartbeats > seen

    # ---- mission protocol
    def _transfer_limit_s(self, count: int) -> float:
        """Overall bound on one upload / download (every step may use all its retries)."""
        return self.item_timeout_s * (self.retries + 1) * (count + 2)

    def _mission_msg(self, mission_type: int) -> Callable[[Any], bool]:
        return lambda m: int(getattr(m, "mission_type", 0) or 0) == mission_type

    def _competitor(self, what: str) -> LinkError:
        me = "{}/{}".format(*self.source)
        return LinkError(f"another ground station is writing the vehicle's mission: {what} "
                         f"(we are {me}; --source-system/--source-component choose our id)")

    def upload(self, items: Sequence[MissionItem], *, mission_type: int = MAV.MAV_MISSION_TYPE_MISSION,
               progress: Callable[[int, int], None] | None = None) -> int:
        """Upload ``items`` (seq must be 0..n-1, 1 <= n <= MAX_MISSION_ITEMS); returns the count
        accepted by the autopilot. Clearing a mission is :meth:`clear_mission`, never an upload
        of nothing."""
        items = [it if it.mission_type == mission_type else it.replace(mission_type=mission_type)
                 for it in items]
        if not 1 <= len(items) <= MAX_MISSION_ITEMS:
            raise ValueError(f"{len(items)} items: a mission has 1 to {MAX_MISSION_ITEMS} items "
                             f"(clear_mission() clears one)")
        for i, it in enumerate(items):
            if it.seq != i:
                raise ValueError(f"item {i} has seq {it.seq}; items must be numbered 0..n-1")
        count = len(items)
        ts, tc = self.target_system, self.target_component
        count_msg = MAV.MAVLink_mission_count_message(ts, tc, count, mission_type)
        limit_s = self._transfer_limit_s(count)
        deadline = time.monotonic() + limit_s
        self.foreign_writer = None
        try:
            self.send(count_msg)
            highest, last_sent, timeouts = -1, None, 0
            types = ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"]
            while True:
                if self.foreign_writer is not None:
                    self.send(MAV.MAVLink_mission_ack_message(ts, tc, MAV.MAV_MISSION_OPERATION_CANCELLED,
                                                              mission_type))
                    raise self._competitor(f"{self.foreign_writer}, during our upload (ours cancelled)")
                if time.monotonic() > deadline:
                    raise LinkError(f"upload did not finish within {limit_s:g} s "
                                    f"({highest + 1} of {count} items requested)")
                msg = self.recv(types, self.item_timeout_s, self._mission_msg(mission_type))
                if msg is None:
                    timeouts += 1
                    if timeouts > self.retries:
                        if highest + 1 >= count:
                            raise LinkError(f"upload not acknowledged after {self.retries} retries "
                                            f"(waiting for MISSION_ACK)")
                        raise LinkError(f"item {highest + 1} not requested after {self.retries} retries "
                                        f"(waiting for MISSION_REQUEST_INT)")
                    self.send(count_msg if last_sent is None else items[last_sent].to_message(ts, tc))
                    continue
                if msg.get_type() == "MISSION_ACK":
                    if msg.type == MAV.MAV_MISSION_DENIED:
                        raise self._competitor("MISSION_ACK MAV_MISSION_DENIED to our MISSION_COUNT (the "
                                               "vehicle serves one writer at a time; it keeps its mission)")
                    if msg.type == MAV.MAV_MISSION_ERROR and highest >= 0:
                        me = "{}/{}".format(*self.source)
                        raise LinkError(f"mission rejected: MAV_MISSION_ERROR after {highest + 1} of our "
                                        f"{count} items (a vehicle ends a transfer this way when a second "
                                        f"ground station with our id {me} writes at the same time)")
                    if msg.type != MAV.MAV_MISSION_ACCEPTED:
                        raise LinkError(f"mission rejected: {mission_result_name(msg.type)}")
                    if highest == count - 1:
                        return count
                    if highest >= 0:
                        # accepted while we still had items to send: the vehicle finished a
                        # transfer that was not ours (a ground station using our own id)
                        raise self._competitor(f"MISSION_ACK ACCEPTED after {highest + 1} of our "
                                               f"{count} items")
                    continue  # a stale ACK (duplicate of an earlier transaction)
                seq = int(msg.seq)
                if not 0 <= seq < count:
                    self.send(MAV.MAVLink_mission_ack_message(ts, tc, MAV.MAV_MISSION_INVALID_SEQUENCE,
                                                              mission_type))
                    raise LinkError(f"autopilot requested item {seq} of a {count}-item mission "
                                    f"(is another ground station with our id uploading?)")
                self.send(items[seq].to_message(ts, tc))
                # Retries count *consecutive* silent periods: an autopilot that answers, even by
                # asking for the same item again, is not silent (the overall limit bounds that).
                last_sent, timeouts = seq, 0
                if seq > highest:
                    highest = seq
                    if progress is not None:
                        progress(seq + 1, count)
        except KeyboardInterrupt:
            self.send(MAV.MAVLink_mission_ack_message(ts, tc, MAV.MAV_MISSION_OPERATION_CANCELLED,
                                                      mission_type))
            raise FlightInterrupted("upload cancelled (the autopilot keeps its previous mission)") from None

    def _mission_count(self, mission_type: int) -> int:
        ts, tc = self.target_system, self.target_component
        req = MAV.MAVLink_mission_request_list_message(ts, tc, mission_type)
        for attempt in range(self.retries + 1):
            self.send(req)
            msg = self.recv(["MISSION_COUNT", "MISSION_ACK"], self.item_timeout_s, self._mission_msg(mission_type))
            if msg is None:
                continue
            if msg.get_type() == "MISSION_ACK":
                if msg.type != MAV.MAV_MISSION_ACCEPTED:
                    raise LinkError(f"mission download rejected: {mission_result_name(msg.type)}")
                continue
            count = int(msg.count)
            if count > MAX_MISSION_ITEMS:
                raise LinkError(f"the vehicle announced {count} mission items, more than the "
                                f"{MAX_MISSION_ITEMS} a mission may have (MAX_MISSION_ITEMS); not read")
            return count
        raise LinkError(f"mission count not received after {self.retries} retries "
                        f"(waiting for MISSION_COUNT)")

    def download(self, *, mission_type: int = MAV.MAV_MISSION_TYPE_MISSION,
                 progress: Callable[[int, int], None] | None = None,
                 expected: int | None = None) -> list[MissionItem]:
        """Read the autopilot's mission back (with ``expected``, a different count is a
        mismatch at once, before any item is read)."""
        ts, tc = self.target_system, self.target_component
        is_ours = self._mission_msg(mission_type)
        count = self._mission_count(mission_type)
        if expected is not None and count != expected:
            raise LinkError(f"verification mismatch: sent {expected} items, the vehicle holds {count}"
                            + self._writer_hint())
        out: list[MissionItem] = []
        limit_s = self._transfer_limit_s(count)
        deadline = time.monotonic() + limit_s
        for seq in range(count):
            rq = MAV.MAVLink_mission_request_int_message(ts, tc, seq, mission_type)
            self.send(rq)
            tries, got = 0, None
            while got is None:
                if time.monotonic() > deadline:
                    raise LinkError(f"download did not finish within {limit_s:g} s "
                                    f"({seq} of {count} items read)")
                msg = self.recv(["MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_ACK"], self.item_timeout_s, is_ours)
                if msg is None:
                    tries += 1
                    if tries > self.retries:
                        raise LinkError(f"item {seq} not received after {self.retries} retries "
                                        f"(waiting for MISSION_ITEM_INT)")
                    self.send(rq)
                elif msg.get_type() == "MISSION_ACK":
                    if msg.type != MAV.MAV_MISSION_ACCEPTED:
                        raise LinkError(f"mission download rejected: {mission_result_name(msg.type)}")
                elif int(msg.seq) == seq:
                    got = MissionItem.from_message(msg)
            out.append(got)
            if progress is not None:
                progress(seq + 1, count)
        self.send(MAV.MAVLink_mission_ack_message(ts, tc, MAV.MAV_MISSION_ACCEPTED, mission_type))
        return out

    def _writer_hint(self) -> str:
        if self.foreign_writer is not None:
            return f" (another ground station wrote it: {self.foreign_writer})"
        return " (another ground station may have written the vehicle's mission)"

    def upload_verified(self, items: Sequence[MissionItem], *,
                        progress: Callable[[int, int], None] | None = None) -> list[MissionItem]:
        """:meth:`upload`, :meth:`download`, :func:`verify`; returns the items read back.

        A read-back that differs names the first difference and says that another ground
        station may have written the mission in between."""
        self.upload(items, progress=progress)
        return self.verify_upload(items)

    def verify_upload(self, items: Sequence[MissionItem]) -> list[MissionItem]:
        """The read-back half of :meth:`upload_verified`."""
        back = self.download(expected=len(items))
        try:
            verify(list(items), back)
        except LinkError as exc:
            raise LinkError(f"{exc}{self._writer_hint()}") from None
        if self.foreign_writer is not None:
            raise self._competitor(f"{self.foreign_writer}, after our upload was verified")
        return back

    def clear_mission(self, *, mission_type: int = MAV.MAV_MISSION_TYPE_MISSION) -> None:
        """MISSION_CLEAR_ALL (with retries) until MISSION_ACK, then check the vehicle reports 0 items."""
        ts, tc = self.target_system, self.target_component
        msg_out = MAV.MAVLink_mission_clear_all_message(ts, tc, mission_type)
        for _ in range(self.retries + 1):
            self.send(msg_out)
            ack = self.recv(["MISSION_ACK"], self.item_timeout_s, self._mission_msg(mission_type))
            if ack is None:
                continue
            if ack.type == MAV.MAV_MISSION_DENIED:
                raise self._competitor("MISSION_ACK MAV_MISSION_DENIED to our MISSION_CLEAR_ALL")
            if ack.type != MAV.MAV_MISSION_ACCEPTED:
                raise LinkError(f"mission clear rejected: {mission_result_name(ack.type)}")
            break
        else:
            raise LinkError(f"mission clear not acknowledged after {self.retries} retries "
                            f"(waiting for MISSION_ACK)")
        n = self._mission_count(mission_type)
        if n != 0:
            raise LinkError(f"mission clear acknowledged but the vehicle still holds {n} items")

    # ---- commands
    def command(self, command: int, *params: float, timeout_s: float | None = None,
                retries: int | None = None) -> int:
        """COMMAND_LONG with retries (confirmation counts up); returns the MAV_RESULT.

        IN_PROGRESS acks extend the wait. Raises LinkError when no COMMAND_ACK arrives.
        """
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        timeout_s = self.item_timeout_s if timeout_s is None else timeout_s
        retries = self.retries if retries is None else retries
        for attempt in range(retries + 1):
            self.send(MAV.MAVLink_command_long_message(self.target_system, self.target_component,
                                                       int(command), attempt, *p))
            while True:
                ack = self.recv(["COMMAND_ACK"], timeout_s, lambda m: int(m.command) == int(command))
                if ack is None:
                    break
                if ack.result == MAV.MAV_RESULT_IN_PROGRESS:
                    continue
                return int(ack.result)
        raise LinkError(f"no COMMAND_ACK for {command_name(command)} after {retries} retries")

    def arm(self) -> None:
        self.may_move = True  # the arm command may reach the vehicle even if its ACK never does
        res = self.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if res != MAV.MAV_RESULT_ACCEPTED:
            raise LinkError(f"arming refused: {command_result_name(res)}")

    def set_px4_mode(self, main: int, sub: int = 0, **kw: Any) -> int:
        """MAV_CMD_DO_SET_MODE with a PX4 custom (main, sub) mode; returns the MAV_RESULT."""
        return self.command(MAV.MAV_CMD_DO_SET_MODE, MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub, **kw)

    def start(self, on_phase: Callable[[str], None] | None = None) -> str:
        """Arm, then AUTO.MISSION (DO_SET_MODE) or, failing that, MAV_CMD_MISSION_START."""
        say = on_phase or (lambda text: None)
        say("arming")
        self.arm()
        say("armed")
        try:
            res = self.set_px4_mode(PX4_MAIN_AUTO, PX4_SUB_MISSION)
        except LinkError:
            res = None
        if res == MAV.MAV_RESULT_ACCEPTED:
            say("mission started (AUTO.MISSION)")
            return "AUTO.MISSION"
        res2 = self.command(MAV.MAV_CMD_MISSION_START, 0, 0)
        if res2 != MAV.MAV_RESULT_ACCEPTED:
            first = "no ack" if res is None else command_result_name(res)
            raise LinkError(f"mission start refused: DO_SET_MODE {first}, MISSION_START "
                            f"{command_result_name(res2)}")
        say("mission started (MISSION_START)")
        return "MISSION_START"

    # ---- making the vehicle safe
    def make_safe(self, action: str = "rtl") -> str:
        """Leave the vehicle in a confirmed safe state, judged from its own state; returns one
        sentence saying what was confirmed (or that nothing could be).

        * disarmed, on the ground or landed state unknown: disarm (PX4 refuses a disarm in the
          air), confirmed by COMMAND_ACK and a HEARTBEAT without the armed flag;
        * in the air (or the disarm refused): ``action`` (``"rtl"``: NAV_RETURN_TO_LAUNCH ->
          AUTO.RTL; ``"loiter"``: DO_SET_MODE AUTO.LOITER), confirmed by COMMAND_ACK and a
          HEARTBEAT showing that mode; if it is not confirmed, the other one is tried.
          A vehicle already in AUTO.RTL or AUTO.LAND is left there (confirmed by HEARTBEAT).

        Interrupts are deferred while this runs (bounded: a few short command exchanges).
        """
        if action not in SAFE_ACTIONS:
            raise ValueError(f"action must be one of {SAFE_ACTIONS}, got {action!r}")
        with _interrupts_deferred():
            return self._make_safe(action)

    def _short(self) -> dict:
        return {"timeout_s": min(self.item_timeout_s, 1.0), "retries": 2}

    def _confirm(self, ok: Callable[[VehicleState], bool]) -> bool:
        """True once a HEARTBEAT received from now on satisfies ``ok`` (within CONFIRM_S)."""
        deadline = time.monotonic() + CONFIRM_S
        while time.monotonic() < deadline:
            if self._next_heartbeat(deadline - time.monotonic()) and ok(self.vehicle):
                return True
        return False

    def _make_safe(self, action: str) -> str:
        st = self.vehicle
        # judge from a HEARTBEAT sent after the interrupt: an older one may predate the arm
        self._next_heartbeat(CONFIRM_S)
        mode = st.mode
        if st.armed and mode in ((PX4_MAIN_AUTO, PX4_SUB_RTL), (PX4_MAIN_AUTO, PX4_SUB_LAND)):
            return f"vehicle already in {px4_mode_name(mode)} (confirmed by HEARTBEAT)"
        notes = []
        if not st.airborne:
            try:
                res = self.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, **self._short())
            except LinkError:
                res = None
            if res == MAV.MAV_RESULT_ACCEPTED:
                if self._confirm(lambda s: s.armed is False):
                    return "vehicle disarmed (confirmed by COMMAND_ACK and HEARTBEAT)"
                notes.append("disarm accepted but no HEARTBEAT showed it disarmed")
            else:
                notes.append("disarm " + ("unanswered" if res is None else
                                          command_result_name(res).removeprefix("MAV_RESULT_").lower()))
        order = [action] + [a for a in SAFE_ACTIONS if a != action]
        for act in order:
            if act == "rtl":
                want, send = (PX4_MAIN_AUTO, PX4_SUB_RTL), lambda: self.command(
                    MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH, **self._short())
            else:
                want, send = (PX4_MAIN_AUTO, PX4_SUB_LOITER), lambda: self.set_px4_mode(
                    PX4_MAIN_AUTO, PX4_SUB_LOITER, **self._short())
            name = px4_mode_name(want)
            try:
                res = send()
            except LinkError:
                notes.append(f"{name} unanswered")
                continue
            if res != MAV.MAV_RESULT_ACCEPTED:
                notes.append(f"{name} {command_result_name(res).removeprefix('MAV_RESULT_').lower()}")
                continue
            if self._confirm(lambda s: s.mode == want):
                prefix = f" ({'; '.join(notes)})" if notes else ""
                return f"vehicle in {name} (confirmed by COMMAND_ACK and HEARTBEAT){prefix}"
            notes.append(f"{name} accepted but no HEARTBEAT showed it")
        if st.armed is False and time.monotonic() - st.heartbeat_at <= CONFIRM_S:
            return f"vehicle disarmed (HEARTBEAT; {'; '.join(notes)})"
        return (f"could not confirm a safe state ({'; '.join(notes)}): the vehicle may still be "
                f"armed or flying, take control of it")

    # ---- flight
    def monitor(self, n_items: int, *, timeout_s: float,
                on_sample: Callable[[TelemetrySample], None] | None = None,
                on_item_reached: Callable[[int, float], None] | None = None,
                progress: Callable[[int, int], None] | None = None,
                on_interrupt: str = "rtl",
                on_phase: Callable[[str], None] | None = None,
                on_tick: Callable[["MavlinkClient", "_FlightState"], None] | None = None) -> FlightResult:
        """Follow the flight until the mission completes and the vehicle has landed.

        ``on_tick(client, state)`` runs in this thread after every message read (or silent
        wait): it may talk to the vehicle (e.g. upload a re-planned rest in flight, which reads
        this connection too) and change ``state.n_items`` when the mission changes.

        Ctrl-C: :meth:`make_safe` then :class:`FlightInterrupted`. A flight that times out is
        made safe too before its LinkError."""
        st = _FlightState(n_items, self.target_component)
        deadline = time.monotonic() + timeout_s
        types = ["HEARTBEAT", "MISSION_CURRENT", "MISSION_ITEM_REACHED", "GLOBAL_POSITION_INT",
                 "ATTITUDE", "EXTENDED_SYS_STATE"]
        self.last_heard = time.monotonic()
        settle_until: float | None = None
        try:
            while True:
                now = time.monotonic()
                if settle_until is not None and (now > settle_until or now > deadline
                                                 or now - self.last_heard > LINK_LOST_S):
                    return st.result()
                if now > deadline:
                    outcome = self.make_safe(on_interrupt)
                    raise LinkError(f"flight did not complete within {timeout_s:g} s "
                                    f"(current item {st.current_seq} of {n_items}); {outcome}")
                if now - self.last_heard > LINK_LOST_S:
                    raise LinkError(f"lost link to {self.conn_str}: nothing heard for {LINK_LOST_S:g} s "
                                    f"(the vehicle's own link-loss failsafe applies)")
                msg = self.recv(types, min(0.5, max(0.01, deadline - now)))
                if on_tick is not None:
                    on_tick(self, st)
                if msg is None:
                    continue
                event = st.update(msg)
                if event is None:
                    continue
                kind, value = event
                if kind == "sample" and on_sample is not None:
                    on_sample(value)
                elif kind == "reached":
                    if on_phase is not None:
                        on_phase(f"reached item {value}")
                    if on_item_reached is not None:
                        on_item_reached(value, st.time_s)
                    if progress is not None:
                        progress(max(st.reached) + 1, n_items)
                if st.failed:
                    raise LinkError(f"vehicle landed before the mission completed "
                                    f"(current item {st.current_seq} of {n_items})")
                if st.done:
                    if settle_until is None:
                        # landed: keep listening briefly for the touchdown samples and the disarm
                        settle_until = time.monotonic() + SETTLE_S
                        if progress is not None:
                            progress(n_items, n_items)
                    if st.armed is False or time.monotonic() > settle_until:
                        return st.result()
        except KeyboardInterrupt:
            raise FlightInterrupted(self.make_safe(on_interrupt)) from None

    def fly(self, n_items: int, *, timeout_s: float, on_sample=None, on_item_reached=None,
            progress=None, on_interrupt: str = "rtl",
            on_phase: Callable[[str], None] | None = None, on_tick=None) -> FlightResult:
        """:meth:`start` then :meth:`monitor`. An interrupt from the arm command on makes the
        vehicle safe (:meth:`make_safe`); a failed start makes it safe (disarms it on the
        ground) and raises the LinkError with what was confirmed appended."""
        try:
            self.start(on_phase)
        except KeyboardInterrupt:
            if not self.may_move:
                raise FlightInterrupted("interrupted before arming: the vehicle was not started") from None
            raise FlightInterrupted(self.make_safe(on_interrupt)) from None
        except LinkError as exc:
            if not self.may_move:
                raise
            raise LinkError(f"{exc}; {self.make_safe(on_interrupt)}") from None
        return self.monitor(n_items, timeout_s=timeout_s, on_sample=on_sample,
                            on_item_reached=on_item_reached, progress=progress, on_interrupt=on_interrupt,
                            on_phase=on_phase, on_tick=on_tick)


class _FlightState:
    """Telemetry bookkeeping for :meth:`MavlinkClient.monitor` (duplicates are dropped)."""

    def __init__(self, n_items: int, component: int | None = None) -> None:
        self.n_items = n_items
        self.component = component
        self.current_seq = -1
        self.reached: list[int] = []
        self.time_ms = -1
        self.time_s = 0.0
        self.t_first: float | None = None
        self.attitude = (0.0, 0.0, 0.0)
        self.landed_state = MAV.MAV_LANDED_STATE_UNDEFINED
        self.armed: bool | None = None
        self.airborne = False
        self.was_armed = False
        self.disarmed_since: float | None = None
        self.mission_active = False
        self.mission_complete = False
        self.last_sample: TelemetrySample | None = None
        self.samples = 0

    @property
    def landed_now(self) -> bool:
        return self.landed_state == MAV.MAV_LANDED_STATE_ON_GROUND or (self.was_armed and self.armed is False)

    @property
    def finished(self) -> bool:
        """Mission complete: MISSION_CURRENT says so, the last item was reached, or the last
        item is current and the vehicle is on the ground (robust to lost packets)."""
        return (self.mission_complete or (self.n_items - 1) in self.reached
                or (self.current_seq >= self.n_items - 1 and self.landed_now))

    @property
    def done(self) -> bool:
        return self.airborne and self.landed_now and self.finished

    @property
    def failed(self) -> bool:
        """Landed and disarmed for a while (DISARM_GRACE_S) with the mission unfinished."""
        return (self.airborne and not self.finished and self.disarmed_since is not None
                and time.monotonic() - self.disarmed_since > DISARM_GRACE_S)

    def update(self, msg: Any) -> tuple[str, Any] | None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if (msg.type == MAV.MAV_TYPE_GCS or msg.autopilot == MAV.MAV_AUTOPILOT_INVALID
                    or (self.component is not None and msg.get_srcComponent() != self.component)):
                return None  # another component of the vehicle (camera, gimbal, ...)
            self.armed = bool(msg.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
            self.was_armed |= self.armed
            if self.armed:
                self.disarmed_since = None
            elif self.was_armed and self.disarmed_since is None:
                self.disarmed_since = time.monotonic()
            return ("heartbeat", None)
        if kind == "MISSION_CURRENT":
            self.current_seq = int(msg.seq)
            state = int(getattr(msg, "mission_state", 0) or 0)
            if state == MAV.MISSION_STATE_ACTIVE:
                self.mission_active = True
            elif state == MAV.MISSION_STATE_COMPLETE and (self.mission_active or self.reached):
                self.mission_complete = True
            return ("current", self.current_seq)
        if kind == "MISSION_ITEM_REACHED":
            seq = int(msg.seq)
            if seq in self.reached:
                return None
            self.reached.append(seq)
            return ("reached", seq)
        if kind == "ATTITUDE":
            self.attitude = (float(msg.roll), float(msg.pitch), float(msg.yaw))
            return None
        if kind == "EXTENDED_SYS_STATE":
            self.landed_state = int(msg.landed_state)
            if self.landed_state in (MAV.MAV_LANDED_STATE_IN_AIR, MAV.MAV_LANDED_STATE_TAKEOFF,
                                     MAV.MAV_LANDED_STATE_LANDING):
                self.airborne = True
            return ("landed_state", self.landed_state)
        if kind == "GLOBAL_POSITION_INT":
            t = int(msg.time_boot_ms)
            if t <= self.time_ms:
                return None  # duplicate or reordered
            self.time_ms = t
            self.time_s = t / 1000.0
            if self.t_first is None:
                self.t_first = self.time_s
            rel = msg.relative_alt / 1000.0
            if rel > 1.0:
                self.airborne = True
            roll, pitch, yaw = self.attitude
            s = TelemetrySample(time_s=self.time_s, lat_deg=msg.lat / 1e7, lon_deg=msg.lon / 1e7,
                                rel_alt_m=rel, roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw,
                                current_seq=self.current_seq, vx_mps=msg.vx / 100.0,
                                vy_mps=msg.vy / 100.0, vz_mps=msg.vz / 100.0)
            self.last_sample = s
            self.samples += 1
            return ("sample", s)
        return None

    def result(self) -> FlightResult:
        s = self.last_sample
        return FlightResult(
            items_uploaded=self.n_items, verified=True, started=True, flight_completed=self.done,
            flight_time_s=(self.time_s - self.t_first) if self.t_first is not None else None,
            last_position=(s.lat_deg, s.lon_deg, s.rel_alt_m) if s is not None else None,
            items_reached=tuple(self.reached), samples=self.samples)


# --------------------------------------------------------------------------- entry points
def connect(conn_str: str, *, heartbeat_timeout_s: float = DEFAULT_HEARTBEAT_TIMEOUT_S,
            item_timeout_s: float = DEFAULT_ITEM_TIMEOUT_S, retries: int = DEFAULT_RETRIES,
            console: Console | None = None, source_system: int = GCS_SYSTEM_ID,
            source_component: int = GCS_COMPONENT_ID, tlog: str | Path | None = None) -> MavlinkClient:
    """Open ``conn_str`` (any pymavlink connection string) and wait for the autopilot's heartbeat.

    ``tlog``: log every message received and sent to this file (:meth:`MavlinkClient.start_tlog`).

    GCS heartbeats (MAV_TYPE_GCS or MAV_AUTOPILOT_INVALID) are ignored. Our own GCS heartbeat
    goes out at once (so ``udpout`` peers learn our address) and then at 1 Hz, from
    ``source_system``/``source_component`` (default 255/190, as QGroundControl: give a second
    ground station its own id so the vehicle can tell the two apart).
    """
    if not (1 <= int(source_system) <= 255 and 1 <= int(source_component) <= 255):
        raise ValueError("source system and component ids are 1..255")
    try:
        conn = mavutil.mavlink_connection(conn_str, source_system=int(source_system),
                                          source_component=int(source_component))
    except Exception as exc:  # noqa: BLE001 - pymavlink raises anything from OSError to ValueError
        raise LinkError(f"cannot open {conn_str}: {exc}") from None
    client = MavlinkClient(conn, conn_str, item_timeout_s=item_timeout_s, retries=retries, console=console)
    if tlog is not None:
        client.start_tlog(tlog)
    try:
        client._start_heartbeat()
        client._wait_heartbeat(heartbeat_timeout_s)
    except BaseException:
        client.close()
        raise
    return client


class _Bars:
    """Rich progress bars on a terminal, nothing otherwise."""

    def __init__(self, console: Console) -> None:
        self.progress = None
        if console.is_terminal:
            self.progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                     TimeElapsedColumn(), console=console, transient=False)
        self.tasks: dict[str, Any] = {}

    def __enter__(self) -> "_Bars":
        if self.progress is not None:
            self.progress.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.progress is not None:
            self.progress.stop()

    def callback(self, name: str, total: int) -> Callable[[int, int], None] | None:
        if self.progress is None:
            return None
        task = self.progress.add_task(name, total=total)

        def update(done: int, total_: int) -> None:
            self.progress.update(task, completed=done, total=total_)
        return update


def upload_and_fly(plan_path: str | Path | Sequence[MissionItem], conn_str: str, *, start: bool,
                   on_sample: Callable[[TelemetrySample], None] | None = None,
                   on_item_reached: Callable[[int, float], None] | None = None,
                   timeout_s: float | None = None, retries: int = DEFAULT_RETRIES,
                   item_timeout_s: float = DEFAULT_ITEM_TIMEOUT_S,
                   heartbeat_timeout_s: float = DEFAULT_HEARTBEAT_TIMEOUT_S,
                   on_interrupt: str = "rtl", console: Console | None = None,
                   source_system: int = GCS_SYSTEM_ID, source_component: int = GCS_COMPONENT_ID,
                   on_phase: Callable[[str], None] | None = None,
                   tlog: str | Path | None = None, params: dict | None = None,
                   on_tick: Callable[["MavlinkClient", "_FlightState"], None] | None = None) -> FlightResult:
    """Upload a mission file (``.plan`` / ``.waypoints``, or a list of items), verify it and,
    with ``start=True``, arm, start and follow the flight until landing.

    ``timeout_s`` bounds the flight (default: 3 x the planned duration + 120 s, real time).
    ``on_phase(text)`` is told each step ("connecting to ...", "uploading N items", "verified",
    "arming", "armed", "mission started (...)").
    ``params`` ``{NAME: (value, MAV_PARAM_TYPE)}`` (a ``mission.params``, :mod:`params`) are set
    and verified before the upload; a refused or unconfirmed one raises LinkError naming it.
    ``on_tick`` is :meth:`MavlinkClient.monitor`'s hook (re-planning in flight).
    Raises LinkError (CLI exit code 3) and MissionFileError for an unreadable file (exit 2);
    an interrupt raises :class:`FlightInterrupted`: before arming the transfer is cancelled,
    from the arm command on the vehicle is made safe first (:meth:`MavlinkClient.make_safe`).
    """
    if on_interrupt not in SAFE_ACTIONS:
        raise ValueError(f"on_interrupt must be one of {SAFE_ACTIONS}, got {on_interrupt!r}")
    say = on_phase or (lambda text: None)
    items = list(read_mission(plan_path).items) if isinstance(plan_path, (str, Path)) else list(plan_path)
    console = console if console is not None else Console(stderr=True, soft_wrap=True)
    if timeout_s is None:
        timeout_s = 3.0 * estimated_duration_s(items) + 120.0
    try:
        say(f"connecting to {conn_str}")
        client = connect(conn_str, heartbeat_timeout_s=heartbeat_timeout_s,
                         item_timeout_s=item_timeout_s, retries=retries, console=console,
                         source_system=source_system, source_component=source_component, tlog=tlog)
    except KeyboardInterrupt:
        raise FlightInterrupted("interrupted while connecting: nothing was sent") from None
    with client, _Bars(console) as bars:
        if params:
            from .params import set_and_verify
            try:
                say(f"setting {len(params)} parameters: {', '.join(params)}")
                set_and_verify(client, params)
                say("parameters set and read back")
            except KeyboardInterrupt:
                raise FlightInterrupted("interrupted while setting parameters: the mission was "
                                        "not sent") from None
        try:
            say(f"connected to system {client.target_system}; uploading {len(items)} items")
            client.upload(items, progress=bars.callback("upload", len(items)))
        except FlightInterrupted:
            raise
        except KeyboardInterrupt:  # before the first MISSION_COUNT: nothing was sent
            raise FlightInterrupted("upload cancelled (the autopilot keeps its previous mission)") from None
        try:
            say("uploaded; reading the mission back")
            client.verify_upload(items)
            say(f"verified {len(items)} items")
        except KeyboardInterrupt:
            raise FlightInterrupted("interrupted during the mission read-back: the new mission is on "
                                    "the vehicle, unverified; it was not started") from None
        if not start:
            return FlightResult(items_uploaded=len(items), verified=True)
        res = client.fly(len(items), timeout_s=timeout_s, on_sample=on_sample,
                         on_item_reached=on_item_reached, progress=bars.callback("flight", len(items)),
                         on_interrupt=on_interrupt, on_phase=say, on_tick=on_tick)
        return dataclasses.replace(res, items_uploaded=len(items), verified=True)


def clear_mission(conn_str: str, *, retries: int = DEFAULT_RETRIES,
                  item_timeout_s: float = DEFAULT_ITEM_TIMEOUT_S,
                  heartbeat_timeout_s: float = DEFAULT_HEARTBEAT_TIMEOUT_S,
                  source_system: int = GCS_SYSTEM_ID, source_component: int = GCS_COMPONENT_ID) -> None:
    """Clear the vehicle's mission (MISSION_CLEAR_ALL) and check it holds no items."""
    try:
        client = connect(conn_str, heartbeat_timeout_s=heartbeat_timeout_s, item_timeout_s=item_timeout_s,
                         retries=retries, source_system=source_system, source_component=source_component)
    except KeyboardInterrupt:
        raise FlightInterrupted("interrupted while connecting: nothing was sent") from None
    with client:
        try:
            client.clear_mission()
        except KeyboardInterrupt:
            raise FlightInterrupted("interrupted: the clear may or may not have reached the "
                                    "vehicle (download its mission to check)") from None


__all__ = ["TelemetrySample", "FlightResult", "FlightInterrupted", "MavlinkClient", "VehicleState",
           "connect", "verify", "upload_and_fly", "clear_mission", "sigterm_as_interrupt",
           "mission_result_name", "command_result_name", "SAFE_ACTIONS", "px4_mode", "px4_mode_name"]
