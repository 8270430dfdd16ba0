"""Interrupt safety and one writer per vehicle, end to end.

The real ``isac-mission upload -v`` console script runs in a subprocess against a real
``sitl-mock`` subprocess over UDP on 127.0.0.1. The test waits for the client's phase line
(``-v`` prints each step), sends SIGINT (or SIGTERM) at that moment, and checks the exit code,
the final one-line message and then, independently over MAVLink with its own ground station
(system 250), the vehicle's state: armed flag, PX4 mode, landed state and the stored mission.
The message must say exactly what the vehicle shows.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest_sitl import Gcs, free_udp_port, same_item, sample_mission, sitl, write_plan  # noqa: F401
from sitl_mock._mavlink import mavlink

PX4_RTL = (4, 5)
PX4_LOITER = (4, 3)
ALT_M = 20.0
CLIENT_TIMEOUT_S = 60.0

MODE_NAMES = {PX4_RTL: "AUTO.RTL", PX4_LOITER: "AUTO.LOITER"}


def _cli() -> list[str]:
    exe = Path(sys.executable).with_name("isac-mission")
    return [str(exe)] if exe.exists() else [shutil.which("isac-mission") or "isac-mission"]


class Client:
    """``isac-mission upload -v ...`` as a subprocess; stderr read line by line."""

    def __init__(self, *args: str) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen([*_cli(), "upload", "-v", *args], stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True, env=env)
        self.lines: list[str] = []

    def wait_line(self, prefix: str, timeout_s: float = CLIENT_TIMEOUT_S) -> None:
        """Read stderr until a line starting with ``prefix`` (blocking reads; the client is
        bounded by its own timeouts, and a dead client ends the stream)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            line = self.proc.stderr.readline()
            if not line:
                raise AssertionError(f"client ended before {prefix!r}:\n" + "".join(self.lines))
            self.lines.append(line)
            if line.startswith(prefix):
                return
        raise AssertionError(f"no {prefix!r} line within {timeout_s} s:\n" + "".join(self.lines))

    def finish(self, timeout_s: float = CLIENT_TIMEOUT_S) -> tuple[int, str]:
        """Exit code and the last stderr line."""
        _, rest = self.proc.communicate(timeout=timeout_s)
        self.lines += rest.splitlines(keepends=True)
        text = [ln.rstrip("\n") for ln in self.lines if ln.strip()]
        assert "Traceback" not in "".join(self.lines), "".join(self.lines)
        return self.proc.returncode, text[-1] if text else ""


def vehicle_state(port: int) -> dict:
    """The vehicle's state read by a ground station of our own (system 250)."""
    with Gcs(port, sysid=250) as gcs:
        gcs.connect()
        hb = gcs.recv("HEARTBEAT", timeout=3, cond=lambda m: m.get_srcSystem() == 1)
        ess = gcs.recv("EXTENDED_SYS_STATE", timeout=3)
        mission = gcs.download()
    assert hb is not None and ess is not None
    mode = ((hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF)
    return {"armed": bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED), "mode": mode,
            "landed": ess.landed_state, "mission": mission}


#: File frame -> the *_INT frame isac-mission sends (a Gcs upload sends the file frame as is).
WIRE = {0: 5, 3: 6, 10: 11}


def mission_is(got, items) -> bool:
    """``got`` (MISSION_ITEM_INT read back) is ``items``, whichever of the two frames was sent."""
    if len(got) != len(items):
        return False
    return all(same_item(m, it, xy_tol=1) or same_item(m, dataclasses.replace(it, frame=WIRE.get(it.frame, it.frame)),
                                                       xy_tol=1)
               for m, it in zip(got, items))


def assert_message_matches_vehicle(message: str, st: dict) -> None:
    """The message names a confirmed safe state and the vehicle is in exactly that state."""
    assert message.startswith("interrupted: vehicle "), message
    assert "(confirmed by COMMAND_ACK and HEARTBEAT)" in message, message
    if message.startswith("interrupted: vehicle disarmed"):
        assert not st["armed"] and st["landed"] == mavlink.MAV_LANDED_STATE_ON_GROUND, st
    else:
        name = MODE_NAMES[st["mode"]]
        assert message.startswith(f"interrupted: vehicle in {name}"), (message, st)
        assert_in_mode(st, st["mode"])


def assert_in_mode(st: dict, mode: tuple[int, int]) -> None:
    """In ``mode``; in loiter still armed in the air; in RTL armed, or already back on the
    ground (a short mission near home returns within a second or two at speed-up 5)."""
    assert st["mode"] == mode, st
    if mode == PX4_LOITER:
        assert st["armed"] and st["landed"] != mavlink.MAV_LANDED_STATE_ON_GROUND, st
    else:
        assert st["armed"] or st["landed"] == mavlink.MAV_LANDED_STATE_ON_GROUND, st


@pytest.fixture
def mission(tmp_path):
    items = sample_mission(alt=ALT_M, legs=((200.0, 0.0, 10.0, 0.0), (200.0, 200.0, 10.0, 0.0)))
    return items, write_plan(tmp_path / "mission.plan", items)


def _mock_holding(sitl, items):
    """A fresh sitl-mock that already holds ``items`` (uploaded by a raw pymavlink GCS)."""
    mock = sitl()
    with Gcs(mock.port) as gcs:
        gcs.connect()
        assert gcs.upload(items) == mavlink.MAV_MISSION_ACCEPTED
    return mock


def _flying_client(sitl, plan: Path, *extra: str):
    mock = sitl("--speedup", "5")
    return mock, Client(str(plan), "--connect", f"udpout:127.0.0.1:{mock.port}", "--start",
                        "--item-timeout", "0.5", "--heartbeat-timeout", "15", *extra)


# ----------------------------------------------------------------------------- before moving
def test_sigint_before_upload_sends_nothing(sitl, mission):
    items, plan = mission
    mock = _mock_holding(sitl, items)
    # the client listens on a port nobody sends to: it is still waiting for a heartbeat
    c = Client(str(plan), "--connect", f"udpin:127.0.0.1:{free_udp_port()}", "--start")
    c.wait_line("connecting to")
    c.proc.send_signal(signal.SIGINT)
    code, last = c.finish()
    assert code == 130 and last == "interrupted: interrupted while connecting: nothing was sent"
    st = vehicle_state(mock.port)
    assert not st["armed"] and mission_is(st["mission"], items)


def test_sigint_during_upload_cancels_and_keeps_the_previous_mission(sitl, mission, tmp_path):
    items, _ = mission
    mock = _mock_holding(sitl, items)
    big = sample_mission(alt=ALT_M, legs=[(float(k % 50), float(k // 50), 5.0, 0.0) for k in range(1, 990)])
    assert len(big) == 992                                   # under the mock's 1000-item store
    c = Client(str(write_plan(tmp_path / "big.plan", big)), "--connect", f"udpout:127.0.0.1:{mock.port}")
    c.wait_line("connected to system 1; uploading 992 items")
    # interrupt only once the vehicle has seen MISSION_COUNT: the transfer is then really open
    deadline = time.monotonic() + 20.0
    while "upload of 992 items from (255, 190) started" not in mock.log():
        assert time.monotonic() < deadline, mock.log()
        time.sleep(0.005)
    c.proc.send_signal(signal.SIGINT)
    code, last = c.finish()
    assert code == 130
    assert last == "interrupted: upload cancelled (the autopilot keeps its previous mission)"
    st = vehicle_state(mock.port)
    assert not st["armed"] and mission_is(st["mission"], items)


# ----------------------------------------------------------------------------- the vehicle may move
@pytest.mark.parametrize("phase", ["armed", "mission started"])
def test_sigint_at_arm_or_mode_switch_leaves_a_confirmed_safe_vehicle(sitl, mission, phase):
    """Right after the arm / the mode switch the vehicle is on the ground or just lifting off:
    the client judges which from the vehicle's own state (disarm, or RTL once airborne)."""
    items, plan = mission
    mock, c = _flying_client(sitl, plan)
    c.wait_line(phase)
    c.proc.send_signal(signal.SIGINT)
    code, last = c.finish()
    assert code == 130
    st = vehicle_state(mock.port)
    assert_message_matches_vehicle(last, st)
    assert mission_is(st["mission"], items)


@pytest.mark.parametrize("sig, extra, mode", [(signal.SIGINT, (), PX4_RTL),
                                              (signal.SIGINT, ("--on-interrupt", "loiter"), PX4_LOITER),
                                              (signal.SIGTERM, (), PX4_RTL)])
def test_interrupt_in_flight_confirms_the_safe_mode(sitl, mission, sig, extra, mode):
    items, plan = mission
    mock, c = _flying_client(sitl, plan, *extra)
    c.wait_line("reached item 0")                            # the takeoff is done: in the air
    c.proc.send_signal(sig)
    code, last = c.finish()
    assert code == 130
    assert last == f"interrupted: vehicle in {MODE_NAMES[mode]} (confirmed by COMMAND_ACK and HEARTBEAT)"
    st = vehicle_state(mock.port)
    assert_in_mode(st, mode)
    assert mission_is(st["mission"], items)


# ----------------------------------------------------------------------------- one writer
def test_second_writer_is_reported_and_the_mission_is_unchanged(sitl, mission, tmp_path):
    """Another ground station (250/190) has an upload open: our upload exits 3 naming it."""
    items, plan = mission
    mock = sitl("--mission-timeout-s", "60")                 # the stalled upload stays open
    with Gcs(mock.port, sysid=250) as other:
        other.connect()
        assert other.upload(items) == mavlink.MAV_MISSION_ACCEPTED
        other.mav.mission_count_send(1, 1, 5, 0)             # ... and opens a second one, stalled
        assert other.recv("MISSION_REQUEST_INT", timeout=2) is not None
        new = sample_mission(alt=ALT_M + 5)
        r = subprocess.run([*_cli(), "upload", str(write_plan(tmp_path / "new.plan", new)), "--connect",
                            f"udpout:127.0.0.1:{mock.port}", "--item-timeout", "0.5"],
                           capture_output=True, text=True, timeout=CLIENT_TIMEOUT_S)
        # the other station gives up its transfer (a vehicle may refuse downloads meanwhile)
        other.mav.mission_ack_send(1, 1, mavlink.MAV_MISSION_OPERATION_CANCELLED, 0)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 3 and len(lines) == 1, r.stderr
    assert lines[0].startswith("error: link: another ground station is writing the vehicle's mission: ")
    assert "250/190" in lines[0] or "MAV_MISSION_DENIED" in lines[0]
    assert mission_is(vehicle_state(mock.port)["mission"], items)


def test_clear_is_explicit_and_an_empty_file_is_refused(sitl, mission, tmp_path):
    items, _ = mission
    mock = _mock_holding(sitl, items)
    empty = write_plan(tmp_path / "empty.plan", [])
    r = subprocess.run([*_cli(), "upload", str(empty), "--connect", f"udpout:127.0.0.1:{mock.port}"],
                       capture_output=True, text=True, timeout=CLIENT_TIMEOUT_S)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "the mission has no items" in r.stderr and "isac-mission clear" in r.stderr
    assert mission_is(vehicle_state(mock.port)["mission"], items)
    r = subprocess.run([*_cli(), "clear", "--connect", f"udpout:127.0.0.1:{mock.port}"],
                       capture_output=True, text=True, timeout=CLIENT_TIMEOUT_S)
    assert r.returncode == 0, r.stderr
    assert vehicle_state(mock.port)["mission"] == []


# ----------------------------------------------------------------------------- options and bugs
@pytest.mark.parametrize("flag, value", [("--item-timeout", "inf"), ("--item-timeout", "nan"),
                                         ("--heartbeat-timeout", "-1"), ("--heartbeat-timeout", "0"),
                                         ("--timeout", "inf"), ("--timeout", "1e300"), ("--retries", "-1"),
                                         ("--source-system", "0"), ("--source-component", "256")])
def test_bad_link_options_exit_2_naming_the_flag(capsys, flag, value):
    from isac_mission import cli
    plan = Path(__file__).resolve().parent / "data" / "golden_quick.plan"
    with pytest.raises(SystemExit) as info:
        cli.main(["upload", str(plan), "--connect", "udpout:127.0.0.1:9", flag, value])
    lines = capsys.readouterr().err.strip().splitlines()
    assert info.value.code == 2 and len(lines) == 1, lines
    assert lines[0].startswith(f"error: {flag}: "), lines


def test_a_bug_prints_a_plain_traceback_and_where_to_report_it(capsys, monkeypatch):
    from isac_mission import cli
    from isac_mission.flight import mission as M

    def broken(path):
        raise RuntimeError("simulated bug")
    monkeypatch.setattr(M, "read_mission", broken)
    t0 = time.process_time()
    with pytest.raises(SystemExit) as info:
        cli.main(["upload", "x.plan"])
    cpu_s = time.process_time() - t0
    err = capsys.readouterr().err
    assert info.value.code == 1
    assert err.startswith("Traceback (most recent call last):") and "RuntimeError: simulated bug" in err
    assert err.strip().splitlines()[-1] == f"isac-mission: {cli.REPORT}"
    assert "isac-mission maintainers" in cli.REPORT
    assert cpu_s < 5.0  # a plain traceback (the rich one took ~25 s of CPU); a bound, not a benchmark


def test_two_uploads_with_the_same_id_never_both_claim_success(sitl, tmp_path):
    """Two `isac-mission upload` processes at once, both 255/190 (QGroundControl's id too): the
    vehicle cannot tell them apart, so each ends with exit 0 and a verified mission only if it
    did not overlap the other; otherwise exit 3 naming a competing writer (or a mismatch). The
    vehicle ends with one of the two missions or its previous one: never a mix."""
    prev = sample_mission(alt=ALT_M)
    mock = _mock_holding(sitl, prev)
    missions = [sample_mission(alt=ALT_M + 10 * (k + 1), legs=[(float(j), float(k), 5.0, 0.0) for j in range(1, 900)])
                for k in range(2)]
    procs = [subprocess.Popen([*_cli(), "upload", str(write_plan(tmp_path / f"m{k}.plan", m)), "--connect",
                               f"udpout:127.0.0.1:{mock.port}", "--item-timeout", "0.5"],
                              stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
             for k, m in enumerate(missions)]
    results = [(p.wait(timeout=CLIENT_TIMEOUT_S), p.stderr.read().strip()) for p in procs]
    for code, err in results:
        assert "Traceback" not in err and len(err.splitlines()) == 1, err
        assert code in (0, 3), err
        if code == 3:
            assert ("another ground station" in err or "second ground station" in err
                    or "verification mismatch" in err), err
    held = vehicle_state(mock.port)["mission"]
    assert any(mission_is(held, m) for m in missions + [prev])          # never a mix of the two
    if [code for code, _ in results] == [0, 0]:                         # they did not overlap
        assert any(mission_is(held, m) for m in missions)
