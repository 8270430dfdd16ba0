"""Helpers and fixtures for the sitl_mock loopback tests (import them explicitly).

* :func:`free_udp_port` – a free UDP port on 127.0.0.1;
* :func:`sitl` fixture – ``sitl(*args)`` starts ``python -m sitl_mock`` as a subprocess
  (stderr to a log file), waits until its link is open and stops it when the test ends;
  returns a :class:`MockProc`;
* :class:`Gcs` – a small pymavlink ground station with bounded waits and a retrying uploader;
* :func:`sample_mission` / :func:`write_plan` / :func:`write_waypoints` – a ~6-item mission
  around the reference home written as QGroundControl ``.plan`` and ``QGC WPL 110`` files;
* :func:`read_plan_items` / :func:`read_waypoints_rows` – the items of such files (e.g. the ones
  ``isac-mission plan`` writes), parsed with json / str.split, not with isac_mission.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

HOME = (22.5960, 113.9930, 0.0)
ALT = 100.0


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ---------------------------------------------------------------------------- the mock process
@dataclass
class MockProc:
    proc: subprocess.Popen
    port: int
    log_path: Path

    def log(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def alive(self) -> bool:
        return self.proc.poll() is None

    def wait_ready(self, timeout: float = 30.0) -> "MockProc":
        """Wait for the start-up line, which the mock prints once its link is open."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if "sitl-mock: " in self.log():
                return self
            if not self.alive():
                raise AssertionError(f"sitl-mock exited with {self.proc.returncode}:\n{self.log()[-3000:]}")
            time.sleep(0.02)
        raise AssertionError("sitl-mock did not start")

    def stop(self, timeout: float = 5.0) -> int | None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        return self.proc.returncode


def start_mock(tmp_path: Path, *args: str, port: int | None = None, connect: str | None = None) -> MockProc:
    """Start ``python -m sitl_mock --connect udpin:127.0.0.1:PORT ARGS...``."""
    port = port or free_udp_port()
    connect = connect or f"udpin:127.0.0.1:{port}"
    log_path = tmp_path / f"sitl-mock-{port}.log"
    fh = open(log_path, "wb")
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl_mock", "--connect", connect, *args],
        stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
    )
    fh.close()
    return MockProc(proc, port, log_path)


@pytest.fixture
def sitl(tmp_path):
    """``sitl(*args, connect=None)`` -> MockProc; every mock started is stopped at teardown."""
    procs: list[MockProc] = []

    def factory(*args: str, connect: str | None = None, port: int | None = None) -> MockProc:
        mp = start_mock(tmp_path, *args, port=port, connect=connect)
        procs.append(mp)
        return mp.wait_ready()

    yield factory
    for mp in procs:
        rc = mp.stop()
        assert rc == 0, f"sitl-mock exited with {rc}:\n{mp.log()[-3000:]}"


# ---------------------------------------------------------------------------- ground station
class Gcs:
    """A pymavlink ground station talking to the mock on 127.0.0.1:port (bounded waits)."""

    def __init__(self, port: int, sysid: int = 255, compid: int = 190):
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid,
                                               source_component=compid)
        self.mav = self.conn.mav

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> "Gcs":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def heartbeat(self) -> None:
        self.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def recv(self, types=None, timeout: float = 1.0, cond=None):
        """Next message of ``types`` (a name or list) satisfying ``cond``, or None after ``timeout``."""
        if isinstance(types, str):
            types = [types]
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            m = self.conn.recv_match(type=types, blocking=True, timeout=min(left, 0.2))
            if m is None or m.get_type() == "BAD_DATA":
                continue
            if cond is None or cond(m):
                return m

    def connect(self, timeout: float = 10.0):
        """Send heartbeats until the mock's heartbeat arrives."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.heartbeat()
            hb = self.recv("HEARTBEAT", timeout=0.5, cond=lambda m: m.get_srcSystem() == 1)
            if hb is not None:
                return hb
        raise AssertionError("no heartbeat from the mock")

    def drain(self) -> None:
        while self.conn.recv_match(blocking=False) is not None:
            pass

    def command(self, command: int, *params: float, timeout: float = 1.0, retries: int = 5,
                use_int: bool = False, frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
        """Send COMMAND_LONG (or COMMAND_INT) and return its COMMAND_ACK (None if never acked)."""
        p = list(params) + [0.0] * (7 - len(params))
        for _ in range(retries):
            if use_int:
                self.mav.command_int_send(1, 1, frame, command, 0, 0, p[0], p[1], p[2], p[3],
                                          int(p[4]), int(p[5]), p[6])
            else:
                self.mav.command_long_send(1, 1, command, 0, *p)
            ack = self.recv("COMMAND_ACK", timeout=timeout, cond=lambda m: m.command == command)
            if ack is not None:
                return ack
        return None

    def upload(self, items: list, mission_type: int = 0, timeout: float = 0.3, retries: int = 60) -> int:
        """Upload MISSION_ITEM_INT messages with retries; returns the MISSION_ACK type."""
        n = len(items)
        last_sent = None
        misses = 0
        self.mav.mission_count_send(1, 1, n, mission_type)
        while misses < retries:
            m = self.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], timeout=timeout,
                          cond=lambda m: getattr(m, "mission_type", 0) == mission_type)
            if m is None:
                misses += 1
                if last_sent is None:
                    self.mav.mission_count_send(1, 1, n, mission_type)
                else:
                    self.mav.send(last_sent)
                continue
            if m.get_type() == "MISSION_ACK":
                if last_sent is None and m.type == 0 and n > 0:
                    continue  # a stale ACK from an earlier transfer
                return m.type
            if not 0 <= m.seq < n:
                continue
            it = items[m.seq]
            last_sent = mavlink.MAVLink_mission_item_int_message(
                1, 1, m.seq, it.frame, it.command, 0, it.autocontinue, it.param1, it.param2, it.param3,
                it.param4, it.x, it.y, it.z, mission_type)
            self.mav.send(last_sent)
        raise AssertionError("upload did not finish")

    def download(self, mission_type: int = 0, timeout: float = 0.3, retries: int = 60, use_int: bool = True) -> list:
        """Download a list with MISSION_REQUEST_LIST / MISSION_REQUEST_INT (with retries)."""
        count = None
        for _ in range(retries):
            self.mav.mission_request_list_send(1, 1, mission_type)
            m = self.recv("MISSION_COUNT", timeout=timeout, cond=lambda m: m.mission_type == mission_type)
            if m is not None:
                count = m.count
                break
        assert count is not None, "no MISSION_COUNT"
        items = []
        kind = "MISSION_ITEM_INT" if use_int else "MISSION_ITEM"
        misses = 0
        while len(items) < count and misses < retries:
            seq = len(items)
            if use_int:
                self.mav.mission_request_int_send(1, 1, seq, mission_type)
            else:
                self.mav.mission_request_send(1, 1, seq, mission_type)
            m = self.recv(kind, timeout=timeout, cond=lambda m: m.seq == seq and m.mission_type == mission_type)
            if m is None:
                misses += 1
                continue
            items.append(m)
        assert len(items) == count, "download did not finish"
        self.mav.mission_ack_send(1, 1, 0, mission_type)
        return items


# ---------------------------------------------------------------------------- mission files
@dataclass(frozen=True)
class Item:
    """A mission item as written to a .plan / .waypoints file (degrees, frame 3 or 2)."""

    command: int
    frame: int
    params: tuple  # param1..4
    lat: float
    lon: float
    alt: float
    autocontinue: int = 1

    @property
    def x(self) -> int:
        return round(self.lat * 1e7) if self.frame != 2 else int(self.lat)

    @property
    def y(self) -> int:
        return round(self.lon * 1e7) if self.frame != 2 else int(self.lon)

    @property
    def z(self) -> float:
        return self.alt

    param1 = property(lambda s: s.params[0])
    param2 = property(lambda s: s.params[1])
    param3 = property(lambda s: s.params[2])
    param4 = property(lambda s: s.params[3])


def offset(east_m: float, north_m: float, home=HOME) -> tuple[float, float]:
    """Lat/lon (deg) of a point east/north (m) of home (local flat approximation, fine for tests)."""
    import pymap3d

    lat, lon, _ = pymap3d.enu2geodetic(east_m, north_m, 0.0, home[0], home[1], home[2])
    return round(float(lat), 7), round(float(lon), 7)


def sample_mission(alt: float = ALT, legs=((300.0, 0.0, 10.0, 0.0), (300.0, 300.0, 20.0, 3.0), (0.0, 300.0, 30.0, 0.0)),
                   end: str = "land", radius: float = 2.0, start=(0.0, 0.0)) -> list[Item]:
    """Takeoff at ``start`` to ``alt``; per leg (east, north, speed, hold): DO_CHANGE_SPEED if the
    speed changes, NAV_WAYPOINT; then NAV_LAND at the last waypoint (or RTL)."""
    nan = float("nan")
    lat, lon = offset(*start)
    items = [Item(mavlink.MAV_CMD_NAV_TAKEOFF, 3, (0.0, 0.0, 0.0, nan), lat, lon, alt)]
    speed = None
    for e, n, v, hold in legs:
        if v != speed:
            items.append(Item(mavlink.MAV_CMD_DO_CHANGE_SPEED, 3, (1.0, v, -1.0, 0.0), 0.0, 0.0, 0.0))
            speed = v
        la, lo = offset(e, n)
        items.append(Item(mavlink.MAV_CMD_NAV_WAYPOINT, 3, (hold, radius, 0.0, nan), la, lo, alt))
    last = items[-1]
    if end == "land":
        items.append(Item(mavlink.MAV_CMD_NAV_LAND, 3, (0.0, 0.0, 0.0, nan), last.lat, last.lon, 0.0))
    else:
        items.append(Item(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, 3, (0.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0))
    return items


def _json_num(v: float):
    return None if isinstance(v, float) and math.isnan(v) else v


def write_plan(path: Path, items: list[Item], home=HOME, cruise: float = 10.0) -> Path:
    """QGroundControl .plan (fileType Plan, version 1, mission version 2, PX4 quadrotor)."""
    plan = {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "QGroundControl",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "mission": {
            "version": 2,
            "firmwareType": 12,
            "vehicleType": 2,
            "cruiseSpeed": cruise,
            "hoverSpeed": 5,
            "plannedHomePosition": [home[0], home[1], home[2]],
            "items": [
                {
                    "type": "SimpleItem",
                    "autoContinue": bool(it.autocontinue),
                    "command": it.command,
                    "doJumpId": i + 1,
                    "frame": it.frame,
                    "params": [_json_num(p) for p in (*it.params, it.lat, it.lon, it.alt)],
                }
                for i, it in enumerate(items)
            ],
        },
    }
    path.write_text(json.dumps(plan, indent=2))
    return path


def write_waypoints(path: Path, items: list[Item], home=HOME) -> Path:
    """QGC WPL 110 text; line 0 is home (frame 0, AMSL), as QGroundControl writes it."""
    rows = ["QGC WPL 110", f"0\t1\t0\t16\t0\t0\t0\t0\t{home[0]:.8f}\t{home[1]:.8f}\t{home[2]:.6f}\t1"]
    for i, it in enumerate(items, start=1):
        ps = "\t".join(f"{p:.8g}" for p in it.params)
        rows.append(f"{i}\t0\t{it.frame}\t{it.command}\t{ps}\t{it.lat:.8f}\t{it.lon:.8f}\t{it.alt:.6f}\t{it.autocontinue}")
    path.write_text("\n".join(rows) + "\n")
    return path


def read_plan_items(path: Path) -> tuple[list[Item], tuple[float, float, float]]:
    """The items and planned home of a QGroundControl ``.plan`` file, parsed here with ``json``
    (independently of isac_mission's reader), as the peers under test must see them."""
    doc = json.loads(Path(path).read_text())
    nan = float("nan")
    items = []
    for it in doc["mission"]["items"]:
        p = [nan if v is None else float(v) for v in it["params"]]
        items.append(Item(int(it["command"]), int(it["frame"]), tuple(p[:4]), p[4], p[5], p[6],
                          int(bool(it["autoContinue"]))))
    home = tuple(float(v) for v in doc["mission"]["plannedHomePosition"])
    return items, home


def read_waypoints_rows(path: Path) -> list[Item]:
    """Every row of a ``QGC WPL 110`` file (row 0 = home), parsed here from the tab-separated
    text (independently of isac_mission's reader)."""
    lines = Path(path).read_text().splitlines()
    assert lines[0] == "QGC WPL 110"
    rows = []
    for line in lines[1:]:
        f = line.split("\t")
        assert len(f) == 12, line
        p = [float(v) for v in f[4:11]]
        rows.append(Item(int(f[3]), int(f[2]), tuple(p[:4]), p[4], p[5], p[6], int(f[11])))
    return rows


def same_item(a, b, xy_tol: int = 0) -> bool:
    """Compare two items (MAVLink messages, Items or MAVSDK items) field by field, NaN == NaN."""

    def eq(u, v):
        u, v = float(u), float(v)
        return (math.isnan(u) and math.isnan(v)) or abs(u - v) <= 1e-4 * max(1.0, abs(u))

    return (
        int(a.command) == int(b.command)
        and int(a.frame) == int(b.frame)
        and all(eq(getattr(a, f), getattr(b, f)) for f in ("param1", "param2", "param3", "param4", "z"))
        and abs(int(a.x) - int(b.x)) <= xy_tol
        and abs(int(a.y) - int(b.y)) <= xy_tol
    )


def schedule(items: list[Item], accel: float = 3.0, vel_max: float = 12.0, jerk: float = 4.0,
             cruise: float = 5.0, home=HOME):
    """PX4 bounds on when each NAV_WAYPOINT after the takeoff is reached: [(seq, t_lo, t_hi)].

    Times are seconds from takeoff complete.  Each leg is flown at most at its speed
    v = min(DO_CHANGE_SPEED, MPC_XY_VEL_MAX), so ``t_lo`` is the sum of leg / v and the holds up
    to and including this waypoint's (MISSION_ITEM_REACHED follows the hold), less the acceptance
    radius (reached R early).  A waypoint costs at most a
    full stop and restart against that: braking from v takes v / (2a) + 2a / j seconds more than
    cruising through the braking distance v^2 / 2a + 2av / j, and reaching v from rest takes
    v / a + a / j for v^2 / 2a + va / 2j metres; ``t_hi`` adds both per waypoint (+ 20 Hz cycles).
    """
    import numpy as np
    import pymap3d

    def enu(it):
        e, n, _ = pymap3d.geodetic2enu(it.lat, it.lon, home[2], *home)
        return np.array([e, n])

    assert items[0].command == mavlink.MAV_CMD_NAV_TAKEOFF
    pos = enu(items[0])
    speed = cruise
    t = 0.0
    extra = 0.0
    out = []
    for i, it in enumerate(items[1:], start=1):
        if it.command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            speed = it.param2 if it.param2 > 0 else cruise
            continue
        if it.command != mavlink.MAV_CMD_NAV_WAYPOINT:
            break
        v = min(speed, vel_max)
        wp = enu(it)
        t += float(np.linalg.norm(wp - pos)) / v
        extra += v / (2 * accel) + 2 * accel / jerk + v / accel + accel / jerk + 0.1
        radius = it.param2 if it.param2 and it.param2 == it.param2 else 2.0
        t += it.param1 if it.param1 == it.param1 else 0.0  # reported reached after its hold
        out.append((i, t - radius / v - 0.1, t + extra))
        pos = wp
    return out
