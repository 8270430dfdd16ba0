"""``isac-mission upload --start --record DIR/flight.rrd`` also writes DIR/flight.tlog: every
message received and sent, in pymavlink's timestamped log format (mavutil ``setup_logfile``), which
pymavlink, mavlogdump.py and MAVExplorer read back.  Real sitl-mock subprocess over UDP."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from pymavlink import mavutil

from conftest import run_isac_mission
from conftest_sitl import free_udp_port, read_plan_items, sitl  # noqa: F401

MAVLOGDUMP = Path(sys.executable).with_name("mavlogdump.py")


def test_upload_record_writes_a_tlog_pymavlink_reads_back(sitl, quick_plan_dir, tmp_path):
    plan = quick_plan_dir / "mission.plan"
    items, home = read_plan_items(plan)
    mock = sitl("--speedup", "20", f"--home={home[0]:.7f},{home[1]:.7f},{home[2]:.2f}", "--max-speed-mps", "30")
    rec = tmp_path / "flight.rrd"
    t0 = time.time()
    r = run_isac_mission("upload", plan, "--connect", f"udpout:127.0.0.1:{mock.port}", "--start",
                         "--record", rec, timeout=300)
    t1 = time.time()
    assert r.returncode == 0, r.stderr
    tlog = tmp_path / "flight.tlog"
    assert str(tlog) in r.stderr
    log = mavutil.mavlink_connection(str(tlog))
    counts: dict[str, int] = {}
    reached = []
    stamps = []
    truth = 0
    while (m := log.recv_match()) is not None:
        kind = m.get_type()
        counts[kind] = counts.get(kind, 0) + 1
        stamps.append(m._timestamp)
        if kind == "MISSION_ITEM_REACHED":
            reached.append(m.seq)
        if kind == "DEBUG_VECT" and m.name == "TRUE_NED":
            truth += 1
    assert counts.get("HEARTBEAT", 0) >= 2
    assert counts.get("GLOBAL_POSITION_INT", 0) > 20
    assert sorted(set(reached)) == list(range(len(items))), "every item reached, as the vehicle said"
    assert truth > 20, "the mock's ground truth is in the log, labelled TRUE_NED"
    assert counts.get("MISSION_COUNT", 0) >= 1 and counts.get("COMMAND_LONG", 0) >= 1, "what we sent is logged too"
    # the timestamps are the wall clock of reception, in order, within the run
    assert stamps == sorted(stamps)
    assert t0 - 1.0 <= stamps[0] and stamps[-1] <= t1 + 1.0
    # the recorder took the truth from it, labelled as such
    from isac_mission.flight.recording import read_rrd
    data = read_rrd(rec)
    assert "/world/uav/true_position" in data.entities or "world/uav/true_position" in data.entities
    true_err = data.scalars("tracking/true_error_m")
    assert len(true_err.values) > 10
    assert np.nanmax(true_err.values) < 1e3
    # mavlogdump.py reads it too
    out = subprocess.run([sys.executable, str(MAVLOGDUMP), "--types", "MISSION_ITEM_REACHED", str(tlog)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert sum("MISSION_ITEM_REACHED" in line for line in out.stdout.splitlines()) == len(reached)
