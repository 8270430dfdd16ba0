"""MAVProxy (headless, non-interactive) loads the QGC WPL 110 ``mission.waypoints`` that
``isac-mission plan missions/quick.toml`` wrote (session fixture ``quick_plan_dir``) into
sitl-mock with ``wp load``; a pymavlink download then returns the same items, row for row (MAVProxy uploads
the home row 0 as item 0, ArduPilot style, and truncates lat/lon to degE7)."""

from __future__ import annotations

import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest_sitl import Gcs, read_waypoints_rows, same_item, sitl  # noqa: F401

MAVPROXY = shutil.which("mavproxy.py") or str(Path(sys.executable).with_name("mavproxy.py"))


ROW = re.compile(r"^(\d+) (\d+) (-?[\d.]+) (-?[\d.]+) (-?[\d.]+) p1=", re.M)


def _run_mavproxy(port: int, cmd: str, done, cwd: Path, timeout: float = 30.0) -> str:
    """Run MAVProxy headless with ``--cmd=cmd`` until ``done(output)`` (or ``timeout``), then stop it."""
    out_path = cwd / "mavproxy.out"
    with open(out_path, "wb") as out:
        proc = subprocess.Popen(
            [sys.executable, MAVPROXY, f"--master=udpout:127.0.0.1:{port}", "--target-system=1",
             "--target-component=1", "--non-interactive", "--no-state", f"--cmd={cmd}"],
            stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=cwd,
        )
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and proc.poll() is None:
            if done(out_path.read_text(errors="replace")):
                break
            time.sleep(0.1)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
    return out_path.read_text(errors="replace")


@pytest.mark.skipif(not Path(MAVPROXY).exists(), reason="MAVProxy not installed")
def test_mavproxy_wp_load_of_the_planned_mission_then_pymavlink_download(sitl, tmp_path,
                                                                          quick_plan_dir):
    # MAVProxy sends MISSION_COUNT once, before its main loop runs: on a loaded machine its
    # first answer can come late, so the mock waits longer than its 5 s default for it.
    mock = sitl("--mission-timeout-s", "20")
    wp_file = quick_plan_dir / "mission.waypoints"
    rows = read_waypoints_rows(wp_file)               # row 0 = home, then the mission items
    assert rows[0].command == 16 and rows[0].frame == 0 and len(rows) >= 8
    out = _run_mavproxy(mock.port, f"wp load {wp_file}", lambda o: "Got MISSION_ACK: TYPE_MISSION" in o, tmp_path)
    assert "Got MISSION_ACK: TYPE_MISSION: ACCEPTED" in out, out[-3000:]
    with Gcs(mock.port) as gcs:
        gcs.connect()
        got = gcs.download()
    assert len(got) == len(rows)
    for m, it in zip(got, rows):
        assert same_item(m, it, xy_tol=1), (m, it)
    assert [m.current for m in got].count(1) == 1
    # MAVProxy's own download: 5 pipelined MISSION_REQUEST_INTs at a time, no final ACK
    out = _run_mavproxy(mock.port, "wp list", lambda o: len(ROW.findall(o)) >= len(rows), tmp_path)
    listed = ROW.findall(out)
    assert [(int(c), int(f)) for c, f, *_ in listed] == [(it.command, it.frame) for it in rows], out[-3000:]
    assert "Traceback" not in mock.log()
