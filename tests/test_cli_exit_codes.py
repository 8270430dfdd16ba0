"""Exit codes of the installed ``isac-mission`` console script, run as a user runs it: 2 for bad
input, 3 for link failures (timeout after retries, NACK), 130 for Ctrl-C; every error is one
line on stderr, never a traceback (README "Usage")."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

# MAVLink 2 before pymavlink is first imported (in this pytest process, for every test module)
os.environ.setdefault("MAVLINK20", "1")

import psutil  # noqa: E402
import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from conftest import ISAC_MISSION, MISSIONS, one_error_line, run_isac_mission  # noqa: E402
from conftest_sitl import free_udp_port, sitl  # noqa: E402,F401

MAV = mavutil.mavlink
QUICK = MISSIONS / "quick.toml"



def wait_until(cond, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, f"timed out after {timeout_s:g} s waiting for {what}"
        time.sleep(0.05)


# --------------------------------------------------------------------------------- exit 2
def test_check_with_an_infeasible_start_exits_2(tmp_path):
    text = QUICK.read_text()
    assert "start_m = [450.0, 525.0]" in text
    bad = tmp_path / "infeasible-start.toml"
    bad.write_text(text.replace("start_m = [450.0, 525.0]", "start_m = [300.0, 250.0]"))
    r = run_isac_mission("check", bad, "--workers", "2")
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr + r.stdout
    start = [ln for ln in r.stdout.splitlines() if ln.strip().startswith("start:")]
    assert len(start) == 1 and "infeasible" in start[0].lower(), r.stdout


@pytest.mark.parametrize("name, content, says", [
    ("mission.plan", "{not json", "mission.plan"),
    ("mission.plan", json.dumps({"fileType": "Plan", "mission": {"items": [{"type": "SimpleItem"}]}}),
     "mission.plan"),
    ("mission.waypoints", "QGC WPL 110\n0\t1\t0\t16\n", "mission.waypoints"),
])
def test_upload_of_a_bad_mission_file_exits_2_naming_the_file(tmp_path, name, content, says):
    bad = tmp_path / name
    bad.write_text(content)
    port = free_udp_port()          # nobody listens: the file must be refused before any link
    r = run_isac_mission("upload", bad, "--connect", f"udpout:127.0.0.1:{port}",
                         "--heartbeat-timeout", "1", timeout=60)
    assert r.returncode == 2, r.stderr
    assert says in one_error_line(r)


def test_review_of_a_missing_recording_exits_2(tmp_path):
    missing = tmp_path / "nope.rrd"
    r = run_isac_mission("review", missing, "--text")
    assert r.returncode == 2
    assert one_error_line(r) == f"error: {missing}: no such recording"


# --------------------------------------------------------------------------------- exit 3
class HeartbeatOnly(threading.Thread):
    """An autopilot that sends PX4 heartbeats on udpin:127.0.0.1:port and ignores everything
    else, so an upload never gets a MISSION_REQUEST."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1,
                                               source_component=1)
        self.stop_event = threading.Event()
        self.counts = 0

    def run(self) -> None:
        next_hb = 0.0
        while not self.stop_event.is_set():
            if time.monotonic() >= next_hb and self.conn.port is not None:
                next_hb = time.monotonic() + 0.2
                self.conn.mav.heartbeat_send(MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_PX4,
                                             MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0,
                                             MAV.MAV_STATE_STANDBY)
            msg = self.conn.recv_match(blocking=True, timeout=0.02)
            if msg is not None and msg.get_type() == "MISSION_COUNT":
                self.counts += 1

    def stop(self) -> None:
        self.stop_event.set()
        self.join(timeout=3)
        self.conn.close()


def test_upload_timeout_after_retries_exits_3_naming_item_message_and_retries(quick_plan_dir):
    port = free_udp_port()
    ap = HeartbeatOnly(port)
    ap.start()
    try:
        r = run_isac_mission("upload", quick_plan_dir / "mission.plan", "--connect",
                             f"udpout:127.0.0.1:{port}", "--item-timeout", "0.3", "--retries", "2",
                             "--heartbeat-timeout", "10", timeout=120)
    finally:
        ap.stop()
    assert r.returncode == 3, r.stderr
    assert one_error_line(r) == ("error: link: item 0 not requested after 2 retries "
                                 "(waiting for MISSION_REQUEST_INT)")
    assert ap.counts == 3                     # the MISSION_COUNT and its 2 retries


def test_upload_nack_from_sitl_mock_exits_3_with_the_result_name(sitl, quick_plan_dir, tmp_path):
    """sitl-mock refuses an item above its 10 km altitude limit with MISSION_ACK
    MAV_MISSION_INVALID_PARAM7; the upload fails on that NACK."""
    doc = json.loads((quick_plan_dir / "mission.plan").read_text())
    items = doc["mission"]["items"]
    k = next(i for i, it in enumerate(items) if it["command"] == MAV.MAV_CMD_NAV_WAYPOINT)
    items[k]["params"][6] = 20_000.0          # altitude [m] relative to home
    bad = tmp_path / "mission.plan"
    bad.write_text(json.dumps(doc))
    mock = sitl()
    r = run_isac_mission("upload", bad, "--connect", f"udpout:127.0.0.1:{mock.port}",
                         "--heartbeat-timeout", "15", timeout=120)
    assert r.returncode == 3, r.stderr
    assert one_error_line(r) == "error: link: mission rejected: MAV_MISSION_INVALID_PARAM7"


# --------------------------------------------------------------------------------- exit 130
def _popen(*args, log: Path) -> tuple[subprocess.Popen, Path]:
    env = dict(os.environ, ISAC_NO_PROGRESS="1")
    fh = open(log, "w")
    proc = subprocess.Popen([str(ISAC_MISSION), *map(str, args)], stdout=subprocess.DEVNULL,
                            stderr=fh, stdin=subprocess.DEVNULL, env=env, text=True)
    fh.close()
    return proc, log


def _interrupt(proc: subprocess.Popen, timeout_s: float = 60.0) -> int:
    proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


def test_ctrl_c_during_a_plan_exits_130(tmp_path):
    out = tmp_path / "plan"
    proc, log = _popen("plan", QUICK, "--out", out, "--workers", "2", log=tmp_path / "err.txt")
    # Interrupt once both workers are computing: a SIGINT that lands while the parent is still
    # in os.fork's after-fork hooks is swallowed ("Exception ignored in _releaseLock") and the
    # plan runs to the end, so "the children exist" is not enough.
    def workers_busy() -> bool:
        kids = psutil.Process(proc.pid).children()
        return len(kids) == 2 and all(k.cpu_times().user > 0.2 for k in kids)

    wait_until(lambda: proc.poll() is not None or workers_busy(), 120.0,
               "the planner's two worker processes to compute")
    assert proc.poll() is None, log.read_text()
    rc = _interrupt(proc)
    err = log.read_text()
    assert rc == 130, err
    assert "Traceback" not in err
    assert [ln for ln in err.splitlines() if ln.strip()] == ["interrupted"], err
    assert not (out / "mission.plan").exists()


def test_ctrl_c_during_a_flight_on_sitl_mock_exits_130_and_returns_home(sitl, quick_plan_dir,
                                                                         tmp_path):
    doc = json.loads((quick_plan_dir / "mission.plan").read_text())
    home = doc["mission"]["plannedHomePosition"]
    mock = sitl("--speedup", "5", f"--home={home[0]:.7f},{home[1]:.7f},{home[2]:.2f}",
                "--max-speed-mps", "30")
    proc, log = _popen("upload", quick_plan_dir / "mission.plan", "--connect",
                       f"udpout:127.0.0.1:{mock.port}", "--start", "--heartbeat-timeout", "15",
                       log=tmp_path / "err.txt")
    # in the air, on the mission: the mock reports the takeoff item reached
    wait_until(lambda: proc.poll() is not None or "item 0 reached" in mock.log(), 120.0,
               "the takeoff to complete on sitl-mock")
    assert proc.poll() is None, log.read_text()
    rc = _interrupt(proc)
    err = log.read_text()
    assert rc == 130, err
    assert "Traceback" not in err
    # one line saying which safe mode the vehicle confirmed, and it is the last line
    said = [ln for ln in err.splitlines() if ln.startswith("interrupted")]
    assert said == [ln for ln in err.splitlines() if ln.strip()][-1:], err
    assert said[0] == "interrupted: vehicle in AUTO.RTL (confirmed by COMMAND_ACK and HEARTBEAT)", err
    wait_until(lambda: "RTL" in mock.log().split("item 0 reached", 1)[1], 10.0,
               "sitl-mock to switch to RTL")
