"""Ground-station client (isac_mission.flight.link) over real UDP on 127.0.0.1.

Protocol edge cases run against :class:`FakeAutopilot`, a tiny pymavlink responder thread in
this module (duplicate / out-of-order / legacy requests, NACK, silence, corrupt read-back, a
scripted flight). The end-to-end tests at the bottom run the real mock autopilot ``sitl_mock``
as a subprocess.
"""

from __future__ import annotations

import importlib.util
import io
import math
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import pytest
from pymavlink import mavutil

from isac_mission.flight import link as L
from isac_mission.flight import mission as M
from isac_mission.errors import LinkError
from isac_mission.flight.mission import MissionItem

MAV = mavutil.mavlink
ROOT = Path(__file__).resolve().parent.parent
DATA = Path(__file__).resolve().parent / "data"
GOLDEN_PLAN = DATA / "golden_quick.plan"
HOME = (22.6007408, 113.9973765, 0.0)      # = plannedHomePosition of the golden plan


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(cond, timeout_s: float, what: str, period_s: float = 0.02) -> None:
    """Poll ``cond()`` until it holds; fail naming ``what`` after ``timeout_s`` (a deadline,
    not a sleep: the test goes on as soon as the condition holds)."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(period_s)


def golden_items() -> list[MissionItem]:
    return list(M.read_mission(GOLDEN_PLAN).items)


# --------------------------------------------------------------------------- fake autopilot
class FakeAutopilot(threading.Thread):
    """Minimal PX4-ish responder on udpin:127.0.0.1:port (system 1, component 1).

    Options
    -------
    order(count) -> list of seqs to request (duplicates / out of order allowed; all must appear)
    legacy          request with MISSION_REQUEST instead of MISSION_REQUEST_INT
    nack            MISSION_ACK result sent in answer to MISSION_COUNT (upload refused)
    ignore_counts   number of MISSION_COUNTs to ignore before answering
    stall_after     stop requesting after this many requests (the upload stalls)
    no_final_ack    never send the final MISSION_ACK
    corrupt         {seq: {field: value}} applied to items on download
    gcs_only        send only GCS heartbeats (so the client must not accept us)
    command_results {MAV_CMD: MAV_RESULT} (default ACCEPTED); None value = never acknowledge
    duplicate_telemetry   send every flight telemetry message twice
    announce_count  MISSION_COUNT to send on download, whatever the mission holds
    """

    def __init__(self, port: int, **opts) -> None:
        super().__init__(daemon=True)
        self.port = port
        self.opts = opts
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=1)
        self.stop_event = threading.Event()
        self.mission: list[MissionItem] = []
        self.commands: list[tuple[int, int, tuple]] = []
        self.requests_sent: list[int] = []
        self.counts_seen = 0
        self.acks_seen: list[int] = []
        self.gcs_heartbeats = 0
        self.armed = False
        self.custom_mode = 0       # PX4 main << 16 | sub << 24, as DO_SET_MODE / RTL leave it
        self.flying = False
        self._upload = None
        self._t_ms = 1000
        self._flight = None

    # ---- plumbing
    def send(self, msg) -> None:
        self.conn.mav.send(msg)

    def stop(self) -> None:
        self.stop_event.set()
        self.join(timeout=3)
        self.conn.close()

    def run(self) -> None:
        next_hb = 0.0
        next_tick = 0.0
        while not self.stop_event.is_set():
            now = time.monotonic()
            if now >= next_hb and self.conn.port is not None:
                next_hb = now + 0.2
                if self.opts.get("gcs_only"):
                    self.send(MAV.MAVLink_heartbeat_message(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
                else:
                    base = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
                    self.send(MAV.MAVLink_heartbeat_message(MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_PX4,
                                                            base, self.custom_mode, MAV.MAV_STATE_STANDBY, 3))
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.01)
            except OSError:
                break
            if msg is not None and msg.get_type() != "BAD_DATA":
                self.handle(msg)
            if self._flight is not None and now >= next_tick:
                next_tick = now + 0.01
                self.tick()

    # ---- mission protocol
    def request(self, seq: int) -> None:
        self.requests_sent.append(seq)
        if self.opts.get("legacy"):
            self.send(MAV.MAVLink_mission_request_message(255, 190, seq, 0))
        else:
            self.send(MAV.MAVLink_mission_request_int_message(255, 190, seq, 0))

    def handle(self, msg) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self.gcs_heartbeats += msg.type == MAV.MAV_TYPE_GCS
        elif kind == "MISSION_COUNT":
            self.counts_seen += 1
            if self.counts_seen <= self.opts.get("ignore_counts", 0):
                return
            if self.opts.get("nack") is not None:
                self.send(MAV.MAVLink_mission_ack_message(255, 190, self.opts["nack"], 0))
                return
            order = self.opts.get("order", lambda n: list(range(n)))(msg.count)
            self._upload = {"count": msg.count, "order": order, "i": 0, "items": {}}
            if msg.count == 0:
                self.mission = []
                self._upload = None
                self.send(MAV.MAVLink_mission_ack_message(255, 190, MAV.MAV_MISSION_ACCEPTED, 0))
                return
            self.request(order[0])
        elif kind == "MISSION_ITEM_INT":
            up = self._upload
            if up is None:
                if self.opts.get("no_final_ack"):
                    return
                self.send(MAV.MAVLink_mission_ack_message(255, 190, MAV.MAV_MISSION_ACCEPTED, 0))
                return
            if msg.seq != up["order"][up["i"]]:
                return
            up["items"][msg.seq] = MissionItem.from_message(msg)
            up["i"] += 1
            if up["i"] >= self.opts.get("stall_after", 10**9):
                return
            if up["i"] < len(up["order"]):
                self.request(up["order"][up["i"]])
            else:
                self.mission = [up["items"][k] for k in range(up["count"])]
                self._upload = None
                if not self.opts.get("no_final_ack"):
                    self.send(MAV.MAVLink_mission_ack_message(255, 190, MAV.MAV_MISSION_ACCEPTED, 0))
        elif kind == "MISSION_REQUEST_LIST":
            n = self.opts.get("announce_count", len(self.mission))
            self.send(MAV.MAVLink_mission_count_message(255, 190, n, 0))
        elif kind == "MISSION_REQUEST_INT":
            if msg.seq < len(self.mission):
                it = self.mission[msg.seq]
                changes = self.opts.get("corrupt", {}).get(msg.seq)
                if changes:
                    it = it.replace(**changes)
                self.send(it.to_message(255, 190))
        elif kind == "MISSION_ACK":
            self.acks_seen.append(msg.type)
        elif kind == "MISSION_CLEAR_ALL":
            self.mission = []
            self.send(MAV.MAVLink_mission_ack_message(255, 190, MAV.MAV_MISSION_ACCEPTED, 0))
        elif kind == "COMMAND_LONG":
            self.commands.append((msg.command, msg.confirmation, (msg.param1, msg.param2, msg.param3)))
            results = self.opts.get("command_results", {})
            res = results.get(msg.command, MAV.MAV_RESULT_ACCEPTED)
            in_air = self._flight is not None and self._flight["alt"] > 0
            if msg.command == MAV.MAV_CMD_COMPONENT_ARM_DISARM and msg.param1 == 0 and in_air:
                res = MAV.MAV_RESULT_DENIED           # as PX4: no disarm in the air
            if res is None:
                return
            if res == MAV.MAV_RESULT_ACCEPTED:
                self.command_accepted(msg)
            self.send(MAV.MAVLink_command_ack_message(msg.command, res))

    def command_accepted(self, msg) -> None:
        if msg.command == MAV.MAV_CMD_DO_SET_MODE:
            self.custom_mode = (int(msg.param2) << 16) | (int(msg.param3) << 24)
        elif msg.command == MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self.custom_mode = (4 << 16) | (5 << 24)
        if msg.command == MAV.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = msg.param1 == 1
        elif (msg.command == MAV.MAV_CMD_DO_SET_MODE and int(msg.param3) == 4) or msg.command == MAV.MAV_CMD_MISSION_START:
            if self.armed and self.mission and self._flight is None:
                self._flight = {"seq": 0, "ticks": 0, "alt": 0.0, "landed": False, "end_ticks": 0}
        elif msg.command == MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH and self._flight is not None:
            self._flight["seq"] = len(self.mission)          # abandon the mission, land

    # ---- scripted flight: 3 telemetry ticks per item, 100 ms autopilot time per tick
    def tick(self) -> None:
        f = self._flight
        self._t_ms += 100
        n = len(self.mission)
        if f["seq"] < n:
            f["alt"] = min(100.0, f["alt"] + 40.0)
            f["ticks"] += 1
            if f["ticks"] >= 3:
                self.emit(MAV.MAVLink_mission_item_reached_message(f["seq"]))
                f["seq"] += 1
                f["ticks"] = 0
            state = MAV.MISSION_STATE_ACTIVE
            landed = MAV.MAV_LANDED_STATE_IN_AIR
        else:
            f["alt"] = 0.0
            landed = MAV.MAV_LANDED_STATE_ON_GROUND
            state = MAV.MISSION_STATE_COMPLETE
            f["end_ticks"] += 1
            if f["end_ticks"] > 5:
                self.armed = False
            if f["end_ticks"] > 30:
                self._flight = None
                return
        seq = min(f["seq"], n - 1)
        it = self.mission[seq]
        lat, lon = (it.x, it.y) if it.is_global and it.x else (225960000, 1139930000)
        self.emit(MAV.MAVLink_mission_current_message(seq, n, state, 0))
        self.emit(MAV.MAVLink_attitude_message(self._t_ms, 0.01, -0.02, 1.5, 0, 0, 0))
        self.emit(MAV.MAVLink_global_position_int_message(self._t_ms, lat, lon, int(f["alt"] * 1000),
                                                          int(f["alt"] * 1000), 150, -20, 0, 9000))
        self.emit(MAV.MAVLink_extended_sys_state_message(0, landed))

    def emit(self, msg) -> None:
        self.send(msg)
        if self.opts.get("duplicate_telemetry"):
            self.send(msg)


@pytest.fixture
def fake():
    started: list[FakeAutopilot] = []

    def make(**opts) -> tuple[FakeAutopilot, str]:
        port = free_port()
        ap = FakeAutopilot(port, **opts)
        ap.start()
        started.append(ap)
        return ap, f"udpout:127.0.0.1:{port}"

    yield make
    for ap in started:
        ap.stop()


FAST = {"heartbeat_timeout_s": 5.0, "item_timeout_s": 0.3, "retries": 3}


# --------------------------------------------------------------------------- connect
def test_connect_and_gcs_heartbeat(fake):
    ap, conn = fake()
    with L.connect(conn, **FAST) as client:
        assert (client.target_system, client.target_component) == (1, 1)
        assert client.autopilot == MAV.MAV_AUTOPILOT_PX4
        assert client.conn.mav.srcSystem == 255 and client.conn.mav.srcComponent == 190
        # the immediate heartbeat + at least one from the 1 Hz thread
        wait_until(lambda: ap.gcs_heartbeats >= 2, 10.0, "two GCS heartbeats")


def test_no_heartbeat_bounded():
    port = free_port()
    t0 = time.monotonic()
    with pytest.raises(LinkError, match=rf"^no heartbeat from udpout:127.0.0.1:{port} after 1 s$"):
        L.connect(f"udpout:127.0.0.1:{port}", heartbeat_timeout_s=1.0)
    assert time.monotonic() - t0 < 10


def test_gcs_heartbeats_are_ignored(fake):
    _, conn = fake(gcs_only=True)
    with pytest.raises(LinkError, match="no heartbeat from"):
        L.connect(conn, heartbeat_timeout_s=1.0)


def test_bad_connection_string():
    with pytest.raises(LinkError, match="cannot open"):
        L.connect("udpout:127.0.0.1", heartbeat_timeout_s=0.5)


# --------------------------------------------------------------------------- upload / download
def test_upload_download_verify(fake):
    ap, conn = fake()
    items = golden_items()
    with L.connect(conn, **FAST) as client:
        seen = []
        back = client.upload_verified(items, progress=lambda d, n: seen.append((d, n)))
    assert len(ap.mission) == len(items) and all(a == b for a, b in zip(ap.mission, items))
    assert len(back) == len(items)
    assert seen[-1] == (len(items), len(items))
    assert ap.acks_seen == [MAV.MAV_MISSION_ACCEPTED]     # our final ACK of the download


def test_upload_duplicate_and_out_of_order_requests(fake):
    ap, conn = fake(order=lambda n: [0, 0, 2, 1, 1] + list(range(3, n)))
    items = golden_items()
    with L.connect(conn, **FAST) as client:
        client.upload_verified(items)
    assert ap.requests_sent[:5] == [0, 0, 2, 1, 1]
    assert all(a == b for a, b in zip(ap.mission, items))


def test_upload_legacy_requests(fake):
    ap, conn = fake(legacy=True)
    items = golden_items()
    with L.connect(conn, **FAST) as client:
        assert client.upload(items) == len(items)
    assert all(a == b for a, b in zip(ap.mission, items))


def test_upload_lost_count_is_resent(fake):
    ap, conn = fake(ignore_counts=2)
    with L.connect(conn, **FAST) as client:
        client.upload_verified(golden_items())
    assert ap.counts_seen == 3


def test_upload_nack(fake):
    _, conn = fake(nack=MAV.MAV_MISSION_NO_SPACE)
    with L.connect(conn, **FAST) as client:
        with pytest.raises(LinkError, match=r"^mission rejected: MAV_MISSION_NO_SPACE$"):
            client.upload(golden_items())


def test_upload_no_answer(fake):
    _, conn = fake(ignore_counts=10**6)
    with L.connect(conn, **FAST) as client:
        t0 = time.monotonic()
        with pytest.raises(LinkError, match=r"^item 0 not requested after 3 retries \(waiting for MISSION_REQUEST_INT\)$"):
            client.upload(golden_items())
        assert time.monotonic() - t0 < 10


def test_upload_stalls_mid_way(fake):
    _, conn = fake(stall_after=4)
    with L.connect(conn, **FAST) as client:
        with pytest.raises(LinkError, match=r"^item 4 not requested after 3 retries"):
            client.upload(golden_items())


def test_upload_final_ack_lost(fake):
    _, conn = fake(no_final_ack=True)
    with L.connect(conn, **FAST) as client:
        with pytest.raises(LinkError, match=r"not acknowledged after 3 retries \(waiting for MISSION_ACK\)"):
            client.upload(golden_items())


def test_upload_endless_rerequests_bounded(fake):
    # an autopilot that keeps asking for item 0: the upload still ends, with a reason. Its
    # re-requests are answers, not silence, so they must not use up the retries (CI once saw
    # "item 1 not requested after 1 retries" here, after two slow round trips in 3 s).
    _, conn = fake(order=lambda n: [0] * 10**6)
    with L.connect(conn, heartbeat_timeout_s=5, item_timeout_s=0.1, retries=2) as client:
        with pytest.raises(LinkError, match=r"^upload did not finish within 4.8 s \(1 of 14 items requested\)$"):
            client.upload(golden_items())


def test_ctrl_c_during_upload_cancels(fake):
    ap, conn = fake()

    def progress(done, total):
        if done == 3:
            raise KeyboardInterrupt

    with L.connect(conn, **FAST) as client:
        with pytest.raises(L.FlightInterrupted, match="upload cancelled"):
            client.upload(golden_items(), progress=progress)
        wait_until(lambda: MAV.MAV_MISSION_OPERATION_CANCELLED in ap.acks_seen, 5.0,
                   "the MISSION_ACK OPERATION_CANCELLED at the autopilot")
    assert ap.mission == []                                  # nothing replaced


def test_empty_upload_refused_and_clear_is_explicit(fake):
    ap, conn = fake()
    with L.connect(conn, **FAST) as client:
        client.upload_verified(golden_items())
        with pytest.raises(ValueError, match="clear_mission"):
            client.upload([])
        assert len(client.download()) == len(golden_items())      # untouched
        client.clear_mission()
        assert client.download() == []


def test_upload_rejects_bad_numbering(fake):
    _, conn = fake()
    items = golden_items()
    with L.connect(conn, **FAST) as client, pytest.raises(ValueError, match="seq"):
        client.upload(items[1:])


def test_verification_mismatch(fake):
    _, conn = fake(corrupt={3: {"z": 90.0}})
    with L.connect(conn, **FAST) as client:
        with pytest.raises(LinkError, match=r"^verification mismatch at item 3: z sent 100.0, read back 90.0 \(another ground station may have written the vehicle.s mission\)$"):
            client.upload_verified(golden_items())


def test_verify_function():
    items = golden_items()
    L.verify(items, [it.replace(current=1) for it in items])       # current is not compared
    with pytest.raises(LinkError, match=r"^verification mismatch: sent 14 items, read back 13$"):
        L.verify(items, items[:-1])
    bad = list(items)
    bad[3] = bad[3].replace(x=bad[3].x + 5)
    with pytest.raises(LinkError, match=r"at item 3: x sent \d+, read back \d+"):
        L.verify(items, bad)


def test_download_no_answer(fake):
    ap, conn = fake()
    with L.connect(conn, **FAST) as client:
        ap.handle = lambda msg: None        # the autopilot goes deaf
        with pytest.raises(LinkError, match=r"mission count not received after 3 retries \(waiting for MISSION_COUNT\)"):
            client.download()


# --------------------------------------------------------------------------- commands / flight
def test_command_retries_then_fails(fake):
    ap, conn = fake(command_results={MAV.MAV_CMD_COMPONENT_ARM_DISARM: None})
    with L.connect(conn, **FAST) as client:
        with pytest.raises(LinkError, match="no COMMAND_ACK for COMPONENT_ARM_DISARM after 3 retries"):
            client.arm()
    confirmations = [c for cmd, c, _ in ap.commands if cmd == MAV.MAV_CMD_COMPONENT_ARM_DISARM]
    assert confirmations == [0, 1, 2, 3]


def test_arming_refused(fake):
    _, conn = fake(command_results={MAV.MAV_CMD_COMPONENT_ARM_DISARM: MAV.MAV_RESULT_DENIED})
    with L.connect(conn, **FAST) as client, pytest.raises(LinkError, match="arming refused: MAV_RESULT_DENIED"):
        client.start()


def _fly(conn, **kw):
    samples, reached = [], []
    res = L.upload_and_fly(GOLDEN_PLAN, conn, start=True, on_sample=samples.append,
                           on_item_reached=lambda s, t: reached.append((s, t)), timeout_s=30, **FAST, **kw)
    return res, samples, reached


def test_upload_and_fly_fake(fake):
    ap, conn = fake(duplicate_telemetry=True)
    res, samples, reached = _fly(conn)
    n = len(golden_items())
    assert res.items_uploaded == n and res.verified and res.started and res.flight_completed
    assert [s for s, _ in reached] == list(range(n))          # duplicates dropped
    times = [s.time_s for s in samples]
    assert all(b > a for a, b in zip(times, times[1:]))        # strictly increasing, no duplicates
    assert res.samples == len(samples) and res.flight_time_s == pytest.approx(times[-1] - times[0])
    s = samples[0]
    assert isinstance(s, L.TelemetrySample)
    assert (s.roll_rad, s.pitch_rad, s.yaw_rad) == pytest.approx((0.01, -0.02, 1.5))
    assert (s.vx_mps, s.vy_mps, s.vz_mps) == pytest.approx((1.5, -0.2, 0.0))
    assert res.last_position[2] == 0.0
    cmds = [c for c, _, _ in ap.commands]
    assert cmds[:2] == [MAV.MAV_CMD_COMPONENT_ARM_DISARM, MAV.MAV_CMD_DO_SET_MODE]
    _, _, params = ap.commands[1]
    assert params == (MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 4)


def test_start_falls_back_to_mission_start(fake):
    ap, conn = fake(command_results={MAV.MAV_CMD_DO_SET_MODE: MAV.MAV_RESULT_UNSUPPORTED})
    res, _, _ = _fly(conn)
    assert res.flight_completed
    assert MAV.MAV_CMD_MISSION_START in [c for c, _, _ in ap.commands]


def test_upload_only(fake):
    ap, conn = fake()
    res = L.upload_and_fly(GOLDEN_PLAN, conn, start=False, **FAST)
    assert res == L.FlightResult(items_uploaded=len(golden_items()), verified=True)
    assert not ap.commands


def test_progress_only_on_terminal(fake):
    from rich.console import Console

    _, conn = fake()
    term = Console(file=io.StringIO(), force_terminal=True, width=100)
    L.upload_and_fly(GOLDEN_PLAN, conn, start=True, console=term, timeout_s=30, **FAST)
    out = term.file.getvalue()
    assert "upload" in out and "flight" in out and "14/14" in out
    _, conn = fake()
    plain = Console(file=io.StringIO(), force_terminal=False)
    L.upload_and_fly(GOLDEN_PLAN, conn, start=True, console=plain, timeout_s=30, **FAST)
    assert plain.file.getvalue() == ""


@pytest.mark.parametrize("action, command", [("rtl", MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH),
                                             ("loiter", MAV.MAV_CMD_DO_SET_MODE)])
def test_ctrl_c_makes_vehicle_safe(fake, action, command, capsys):
    ap, conn = fake()
    count = [0]

    def on_sample(sample):
        count[0] += 1
        if count[0] == 8:
            raise KeyboardInterrupt

    with pytest.raises(L.FlightInterrupted) as info:
        L.upload_and_fly(GOLDEN_PLAN, conn, start=True, on_sample=on_sample, timeout_s=30,
                         on_interrupt=action, **FAST)
    assert isinstance(info.value, KeyboardInterrupt)
    cmd, _, params = ap.commands[-1]
    assert cmd == command
    if action == "loiter":
        assert params == (MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3)
        assert info.value.action == "vehicle in AUTO.LOITER (confirmed by COMMAND_ACK and HEARTBEAT)"
    else:
        assert info.value.action == "vehicle in AUTO.RTL (confirmed by COMMAND_ACK and HEARTBEAT)"
    # judged airborne from the vehicle's own state: no disarm was even tried
    assert (MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0.0) not in [(c, p[0]) for c, _, p in ap.commands]


def test_flight_timeout_bounded(fake):
    # the vehicle accepts the start but never flies: monitor gives up after timeout_s
    ap, conn = fake()
    ap.command_accepted = lambda msg: None
    t0 = time.monotonic()
    with pytest.raises(LinkError, match=r"flight did not complete within 2 s"):
        L.upload_and_fly(GOLDEN_PLAN, conn, start=True, timeout_s=2, **FAST)
    assert time.monotonic() - t0 < 15


def test_bad_plan_file(tmp_path):
    p = tmp_path / "x.plan"
    p.write_text("{}")
    with pytest.raises(M.MissionFileError):
        L.upload_and_fly(p, "udpout:127.0.0.1:9", start=False, heartbeat_timeout_s=0.5)


# --------------------------------------------------------------------------- real sitl_mock
def _sitl_available() -> bool:
    return importlib.util.find_spec("sitl_mock.__main__") is not None


needs_sitl = pytest.mark.skipif(not _sitl_available(), reason="sitl_mock has no __main__ yet")


class Sitl:
    def __init__(self, *args: str, connect: str = "udpin") -> None:
        self.port = free_port()
        self.mock_conn = f"{connect}:127.0.0.1:{self.port}"
        ours = "udpout" if connect == "udpin" else "udpin"
        self.conn = f"{ours}:127.0.0.1:{self.port}"
        home = ",".join(str(v) for v in HOME)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sitl_mock", "--connect", self.mock_conn, "--home", home, *args],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)

    def close(self) -> str:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        return self.proc.stderr.read() if self.proc.stderr else ""


@pytest.fixture
def sitl():
    made: list[Sitl] = []

    def make(*args: str, connect: str = "udpin") -> Sitl:
        s = Sitl(*args, connect=connect)
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()


@needs_sitl
def test_sitl_upload_verified(sitl):
    s = sitl("--speedup", "20")
    res = L.upload_and_fly(GOLDEN_PLAN, s.conn, start=False, heartbeat_timeout_s=15)
    assert res.items_uploaded == len(golden_items()) and res.verified


@needs_sitl
def test_sitl_udpin_side(sitl):
    s = sitl("--speedup", "20", connect="udpout")
    res = L.upload_and_fly(GOLDEN_PLAN, s.conn, start=False, heartbeat_timeout_s=15)
    assert res.verified


@needs_sitl
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_sitl_lossy_link_still_verified(sitl, seed):
    # shorter per-message timeout than the 1.5 s default, to keep the test short
    s = sitl("--speedup", "20", "--loss", "0.2", "--duplicate", "0.05", "--seed", str(seed))
    res = L.upload_and_fly(GOLDEN_PLAN, s.conn, start=False, heartbeat_timeout_s=15,
                           item_timeout_s=0.4, retries=10)
    assert res.verified and res.items_uploaded == len(golden_items())


@needs_sitl
@pytest.mark.slow
def test_sitl_lossy_link_default_timeouts(sitl):
    s = sitl("--speedup", "20", "--loss", "0.2", "--duplicate", "0.05", "--seed", "7")
    res = L.upload_and_fly(GOLDEN_PLAN, s.conn, start=False, heartbeat_timeout_s=15)
    assert res.verified


@needs_sitl
@pytest.mark.slow
def test_sitl_lossy_fly_to_landing(sitl):
    s = sitl("--speedup", "20", "--loss", "0.1", "--duplicate", "0.05", "--seed", "5")
    samples = []
    res = L.upload_and_fly(GOLDEN_PLAN, s.conn, start=True, on_sample=samples.append,
                           heartbeat_timeout_s=15, item_timeout_s=0.5, retries=10, timeout_s=180)
    assert res.flight_completed
    times = [x.time_s for x in samples]
    assert all(b > a for a, b in zip(times, times[1:]))


@needs_sitl
def test_sitl_lossy_short_flight_to_landing(sitl):
    """Default-set representative of the slow lossy flight: the same plan and link faults, with a
    20 m/s climb and descent so the whole flight is about 1.5 s of wall time at 20x."""
    s = sitl("--speedup", "20", "--loss", "0.1", "--duplicate", "0.05", "--seed", "5",
             "--climb-rate-mps", "20", "--descent-rate-mps", "20")
    samples = []
    res = L.upload_and_fly(GOLDEN_PLAN, s.conn, start=True, on_sample=samples.append,
                           heartbeat_timeout_s=15, item_timeout_s=0.5, retries=10, timeout_s=180)
    assert res.verified and res.flight_completed
    times = [x.time_s for x in samples]
    assert len(samples) > 10 and all(b > a for a, b in zip(times, times[1:]))
    last_wp = [it for it in golden_items() if it.command == MAV.MAV_CMD_NAV_WAYPOINT][-1]
    end = samples[-1]
    d_lat = (end.lat_deg - last_wp.lat_deg) * 111_000
    d_lon = (end.lon_deg - last_wp.lon_deg) * 111_000 * math.cos(math.radians(end.lat_deg))
    assert math.hypot(d_lat, d_lon) < 5.0 and end.rel_alt_m < 1.0


@needs_sitl
def test_sitl_nobody_answers_bounded():
    # a port where nobody listens: LinkError with the reason, in bounded time
    port = free_port()
    t0 = time.monotonic()
    with pytest.raises(LinkError, match=rf"^no heartbeat from udpout:127.0.0.1:{port} after 2 s$"):
        L.upload_and_fly(GOLDEN_PLAN, f"udpout:127.0.0.1:{port}", start=True, heartbeat_timeout_s=2)
    assert time.monotonic() - t0 < 15


@needs_sitl
def test_sitl_fly_to_landing(sitl):
    s = sitl("--speedup", "20")
    samples, reached = [], []
    res = L.upload_and_fly(GOLDEN_PLAN, s.conn, start=True, on_sample=samples.append,
                           on_item_reached=lambda q, t: reached.append((q, t)),
                           heartbeat_timeout_s=15, timeout_s=120)
    items = golden_items()
    assert res.flight_completed and res.verified
    times = [x.time_s for x in samples]
    assert len(samples) > 10 and all(b > a for a, b in zip(times, times[1:]))
    last_wp = [it for it in items if it.command == MAV.MAV_CMD_NAV_WAYPOINT][-1]
    end = samples[-1]
    # ends on the ground near the last waypoint (NAV_LAND is there)
    d_lat = (end.lat_deg - last_wp.lat_deg) * 111_000
    d_lon = (end.lon_deg - last_wp.lon_deg) * 111_000 * math.cos(math.radians(end.lat_deg))
    assert math.hypot(d_lat, d_lon) < 5.0
    assert end.rel_alt_m < 1.0
    wp_seqs = [it.seq for it in items if it.command == MAV.MAV_CMD_NAV_WAYPOINT]
    assert set(wp_seqs) <= {q for q, _ in reached}
    assert max(x.rel_alt_m for x in samples) == pytest.approx(100.0, abs=2.0)


# --------------------------------------------------------------------------- issue 15 edge cases
def test_download_count_beyond_the_mission_limit_is_a_clear_error(fake):
    _, conn = fake(announce_count=65535)
    with L.connect(conn, **FAST) as client:
        t0 = time.monotonic()
        with pytest.raises(LinkError, match=r"^the vehicle announced 65535 mission items, more than the 65534"):
            client.download()
        assert time.monotonic() - t0 < 10
    _, conn = fake(announce_count=20)
    with L.connect(conn, **FAST) as client:
        # a read-back count that differs is a mismatch at once (no item is requested)
        with pytest.raises(LinkError, match=r"^verification mismatch: sent 14 items, the vehicle holds 20 "
                                            r"\(another ground station may have written"):
            client.upload_verified(golden_items())


def test_failed_start_disarms_and_confirms_before_the_error(fake):
    ap, conn = fake(command_results={MAV.MAV_CMD_DO_SET_MODE: MAV.MAV_RESULT_DENIED,
                                     MAV.MAV_CMD_MISSION_START: MAV.MAV_RESULT_DENIED})
    with pytest.raises(LinkError) as info:
        L.upload_and_fly(GOLDEN_PLAN, conn, start=True, timeout_s=30, **FAST)
    assert str(info.value) == ("mission start refused: DO_SET_MODE MAV_RESULT_DENIED, MISSION_START "
                               "MAV_RESULT_DENIED; vehicle disarmed (confirmed by COMMAND_ACK and HEARTBEAT)")
    assert not ap.armed
    arm_cmds = [p[0] for c, _, p in ap.commands if c == MAV.MAV_CMD_COMPONENT_ARM_DISARM]
    assert arm_cmds == [1.0, 0.0]


def test_unanswered_arm_is_made_safe_too(fake):
    # the arm may have reached the vehicle although its ACK did not: it is disarmed again
    ap, conn = fake()
    orig = ap.handle

    def arm_without_ack(msg):
        if msg.get_type() == "COMMAND_LONG" and msg.command == MAV.MAV_CMD_COMPONENT_ARM_DISARM and msg.param1 == 1:
            ap.armed = True
            return
        orig(msg)
    ap.handle = arm_without_ack
    with pytest.raises(LinkError, match=r"no COMMAND_ACK for COMPONENT_ARM_DISARM .*; vehicle disarmed \(confirmed"):
        L.upload_and_fly(GOLDEN_PLAN, conn, start=True, timeout_s=30, **FAST)
    assert not ap.armed


def test_mission_denied_names_the_competing_writer(fake):
    _, conn = fake(nack=MAV.MAV_MISSION_DENIED)
    with L.connect(conn, **FAST) as client:
        with pytest.raises(LinkError, match=r"^another ground station is writing the vehicle's mission: "
                                            r"MISSION_ACK MAV_MISSION_DENIED"):
            client.upload(golden_items())


def test_source_id_is_configurable(fake):
    ap, conn = fake()
    with L.connect(conn, source_system=42, source_component=191, **FAST) as client:
        assert client.source == (42, 191)
        assert client.conn.mav.srcSystem == 42
    with pytest.raises(ValueError, match="1..255"):
        L.connect(conn, source_system=0, **FAST)
