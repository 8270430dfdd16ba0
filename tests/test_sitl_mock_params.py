"""PX4's parameter protocol on sitl-mock: raw pymavlink, MAVSDK's param plugin and MAVProxy.

PARAM_REQUEST_LIST / PARAM_REQUEST_READ (by name and by index) / PARAM_SET, each answered with
PARAM_VALUE carrying PX4's type (REAL32, or INT32 encoded bytewise as PX4 does) and a correct
param_count / param_index.  A refused value changes nothing, is answered with the unchanged
PARAM_VALUE and a STATUSTEXT naming the parameter and the reason; an unknown name gets the
STATUSTEXT only.  A value set over the wire changes how the vehicle flies.
"""

from __future__ import annotations

import asyncio
import math
import shutil
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from numpy.testing import assert_allclose

from conftest_sitl import Gcs, free_udp_port, sample_mission, sitl  # noqa: F401
from conftest_sitl import mavlink
from sitl_mock.params import DEFS, NAMES, ParamError, Params

NAN = float("nan")


def int_bits(value: int) -> float:
    return struct.unpack("<f", struct.pack("<i", value))[0]


def as_int(wire: float) -> int:
    return struct.unpack("<i", struct.pack("<f", wire))[0]


def read(gcs: Gcs, name: str | None = None, index: int = -1, timeout: float = 3.0):
    gcs.mav.param_request_read_send(1, 1, (name or "").encode(), index)
    want = name
    return gcs.recv("PARAM_VALUE", timeout, cond=lambda m: want is None or m.param_id == want)


def set_param(gcs: Gcs, name: str, wire: float, ptype=mavlink.MAV_PARAM_TYPE_REAL32):
    gcs.mav.param_set_send(1, 1, name.encode(), wire, ptype)


# ----------------------------------------------------------------------------- the table
def test_table_has_px4_defaults_and_ranges():
    p = Params()
    expected = {"MPC_XY_CRUISE": 5.0, "MPC_XY_VEL_MAX": 12.0, "MPC_ACC_HOR": 3.0, "MPC_ACC_HOR_MAX": 5.0,
                "MPC_JERK_AUTO": 4.0, "MPC_XY_TRAJ_P": 0.5, "MPC_XY_ERR_MAX": 2.0, "MPC_Z_V_AUTO_UP": 3.0,
                "MPC_Z_V_AUTO_DN": 1.5, "MPC_TKO_SPEED": 1.5, "MPC_LAND_SPEED": 0.7, "MPC_LAND_ALT2": 5.0,
                "NAV_ACC_RAD": 2.0, "NAV_MC_ALT_RAD": 0.8, "MIS_YAW_ERR": 12.0, "COM_OF_LOSS_T": 1.0,
                "COM_OBL_RC_ACT": 0.0, "MPC_XY_P": 0.95}
    for name, value in expected.items():
        assert p[name] == value, name
    assert DEFS["COM_OBL_RC_ACT"].type == mavlink.MAV_PARAM_TYPE_INT32
    assert (DEFS["MPC_XY_VEL_MAX"].min, DEFS["MPC_XY_VEL_MAX"].max) == (0.0, 20.0)
    for bad in (NAN, math.inf, -1.0, 20.5):
        with pytest.raises(ParamError, match="MPC_XY_VEL_MAX"):
            p.set("MPC_XY_VEL_MAX", bad)
    with pytest.raises(ParamError, match="COM_OBL_RC_ACT"):
        p.set("COM_OBL_RC_ACT", 2.5)
    assert p["MPC_XY_VEL_MAX"] == 12.0 and p["COM_OBL_RC_ACT"] == 0.0


# ----------------------------------------------------------------------------- raw pymavlink
def test_param_protocol_over_pymavlink(sitl):
    mock = sitl()
    with Gcs(mock.port) as gcs:
        gcs.connect()
        gcs.mav.param_request_list_send(1, 1)
        seen = {}
        deadline = time.monotonic() + 10
        while len(seen) < len(NAMES) and time.monotonic() < deadline:
            m = gcs.recv("PARAM_VALUE", 1.0)
            if m is not None:
                seen[m.param_id] = m
        assert sorted(seen) == sorted(NAMES)
        assert all(m.param_count == len(NAMES) for m in seen.values())
        assert sorted(m.param_index for m in seen.values()) == list(range(len(NAMES)))
        assert seen["MPC_XY_VEL_MAX"].param_type == mavlink.MAV_PARAM_TYPE_REAL32
        assert seen["COM_OBL_RC_ACT"].param_type == mavlink.MAV_PARAM_TYPE_INT32
        # by index and by name
        idx = seen["MPC_JERK_AUTO"].param_index
        m = read(gcs, index=idx)
        assert m.param_id == "MPC_JERK_AUTO" and m.param_value == pytest.approx(4.0) and m.param_index == idx
        assert read(gcs, "NAV_ACC_RAD").param_value == pytest.approx(2.0)
        # set a float and an INT32 (bytewise, as PX4)
        set_param(gcs, "MPC_XY_VEL_MAX", 17.5)
        m = gcs.recv("PARAM_VALUE", 3, cond=lambda m: m.param_id == "MPC_XY_VEL_MAX")
        assert m.param_value == pytest.approx(17.5) and m.param_index == seen["MPC_XY_VEL_MAX"].param_index
        set_param(gcs, "COM_OBL_RC_ACT", int_bits(3), mavlink.MAV_PARAM_TYPE_INT32)
        m = gcs.recv("PARAM_VALUE", 3, cond=lambda m: m.param_id == "COM_OBL_RC_ACT")
        assert m.param_type == mavlink.MAV_PARAM_TYPE_INT32 and as_int(m.param_value) == 3
        assert read(gcs, "MPC_XY_VEL_MAX").param_value == pytest.approx(17.5)


@pytest.mark.parametrize("name, wire, reason", [
    ("MPC_XY_VEL_MAX", -1.0, "outside"),
    ("MPC_XY_VEL_MAX", 25.0, "outside"),
    ("MPC_ACC_HOR", NAN, "not finite"),
    ("MPC_JERK_AUTO", math.inf, "not finite"),
    ("COM_OBL_RC_ACT", int_bits(9), "outside"),
    ("NO_SUCH_PARAM", 1.0, "unknown"),
])
def test_bad_param_set_changes_nothing(sitl, name, wire, reason):
    mock = sitl()
    with Gcs(mock.port) as gcs:
        gcs.connect()
        before = read(gcs, name) if name in NAMES else None
        ptype = DEFS[name].type if name in DEFS else mavlink.MAV_PARAM_TYPE_REAL32
        set_param(gcs, name, wire, ptype)
        text = gcs.recv("STATUSTEXT", 3, cond=lambda m: name in m.text)
        assert text is not None and reason in text.text, text
        if before is not None:
            after = gcs.recv("PARAM_VALUE", 3, cond=lambda m: m.param_id == name)
            assert after is not None and struct.pack("<f", after.param_value) == struct.pack("<f", before.param_value)
            again = read(gcs, name)
            assert struct.pack("<f", again.param_value) == struct.pack("<f", before.param_value)
        else:
            assert read(gcs, name, timeout=1.0) is None
    assert f"PARAM_SET refused: {name}" in mock.log()


def test_param_set_changes_the_flight(sitl):
    """MPC_XY_VEL_MAX set over the wire caps a DO_CHANGE_SPEED 20 m/s leg at the new value."""
    mock = sitl("--speedup", "20")
    items = sample_mission(alt=20.0, legs=((0.0, 600.0, 20.0, 0.0),))
    with Gcs(mock.port) as gcs:
        gcs.connect()
        set_param(gcs, "MPC_XY_VEL_MAX", 8.0)
        assert gcs.recv("PARAM_VALUE", 3, cond=lambda m: m.param_id == "MPC_XY_VEL_MAX").param_value == 8.0
        assert gcs.upload(items) == mavlink.MAV_MISSION_ACCEPTED
        assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
        assert gcs.command(mavlink.MAV_CMD_MISSION_START, 0, 0).result == 0
        peak = 0.0
        deadline = time.monotonic() + 30
        done = False
        while time.monotonic() < deadline and not done:
            m = gcs.recv(["LOCAL_POSITION_NED", "MISSION_CURRENT"], 1.0)
            if m is None:
                continue
            if m.get_type() == "LOCAL_POSITION_NED":
                peak = max(peak, math.hypot(m.vx, m.vy))
            else:
                done = m.mission_state == mavlink.MISSION_STATE_COMPLETE
        assert done
    assert_allclose(peak, 8.0, atol=1e-3)


# ----------------------------------------------------------------------------- MAVSDK
async def _mavsdk_params(port: int) -> dict:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.param import ParamAsync

    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        drone = await sdk.first_autopilot(timeout_s=15.0)
        assert drone is not None
        param = ParamAsync(drone)
        out = {"cruise": await param.get_param_float("MPC_XY_CRUISE"),
               "action": await param.get_param_int("COM_OBL_RC_ACT")}
        await param.set_param_float("MPC_XY_VEL_MAX", 19.0)
        await param.set_param_int("COM_OBL_RC_ACT", 4)
        out["vel_max"] = await param.get_param_float("MPC_XY_VEL_MAX")
        out["action_after"] = await param.get_param_int("COM_OBL_RC_ACT")
        try:
            await param.set_param_float("MPC_XY_VEL_MAX", -5.0)
            out["refused"] = False
        except Exception:  # MAVSDK reports a PARAM_VALUE that does not match what it set
            out["refused"] = True
        out["vel_max_final"] = await param.get_param_float("MPC_XY_VEL_MAX")
        everything = await param.get_all_params()
        out["names"] = sorted(p.name for p in everything.float_params + everything.int_params)
        return out


def test_mavsdk_param_plugin(sitl):
    pytest.importorskip("mavsdk.asyncio")
    port = free_udp_port()
    sitl(connect=f"udpout:127.0.0.1:{port}")
    out = asyncio.run(asyncio.wait_for(_mavsdk_params(port), timeout=90.0))
    assert out["cruise"] == pytest.approx(5.0) and out["action"] == 0
    assert out["vel_max"] == pytest.approx(19.0) and out["action_after"] == 4
    assert out["refused"] and out["vel_max_final"] == pytest.approx(19.0)
    assert out["names"] == sorted(NAMES)


# ----------------------------------------------------------------------------- MAVProxy
MAVPROXY = shutil.which("mavproxy.py") or str(Path(sys.executable).with_name("mavproxy.py"))


@pytest.mark.skipif(not Path(MAVPROXY).exists(), reason="MAVProxy not installed")
def test_mavproxy_param_set_and_show(sitl, tmp_path):
    """MAVProxy fetches the table, ``param set`` changes a REAL32 and an INT32, ``param show``
    shows the new values; a negative speed is refused and shown unchanged."""
    mock = sitl()
    out_path = tmp_path / "mavproxy.out"
    with open(out_path, "wb") as out:
        proc = subprocess.Popen(
            [sys.executable, MAVPROXY, f"--master=udpout:127.0.0.1:{mock.port}", "--target-system=1",
             "--target-component=1", "--no-state", "--cmd=set param_ftp 0"],  # the mock has no MAVLink FTP
            stdin=subprocess.PIPE, stdout=out, stderr=subprocess.STDOUT, cwd=tmp_path)

    def wait_for(text: str, timeout: float = 30.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            got = out_path.read_text(errors="replace")
            if text in got:
                return got
            assert proc.poll() is None, got
            time.sleep(0.1)
        raise AssertionError(f"MAVProxy never printed {text!r}:\n{out_path.read_text(errors='replace')[-2000:]}")

    def cmd(line: str) -> None:
        proc.stdin.write((line + "\n").encode())
        proc.stdin.flush()

    try:
        # MAVProxy learns the PX4 (bytewise INT32) encoding from the heartbeat: fetch again once
        # the vehicle is detected, in case the first fetch finished before that
        wait_for("Detected vehicle", 40.0)
        done = f"Received {len(NAMES)} parameters"
        n0 = wait_for(done, 40.0).count(done)
        cmd("param fetch")
        deadline = time.monotonic() + 20
        while out_path.read_text(errors="replace").count(done) <= n0:
            assert time.monotonic() < deadline, out_path.read_text(errors="replace")[-2000:]
            time.sleep(0.1)
        cmd("param set MPC_XY_VEL_MAX 16.5")
        cmd("param set COM_OBL_RC_ACT 5")
        cmd("param set MPC_ACC_HOR -2")
        deadline = time.monotonic() + 10
        while "parameter MPC_ACC_HOR" not in mock.log() and "PARAM_SET refused: MPC_ACC_HOR" not in mock.log():
            assert time.monotonic() < deadline, mock.log()[-2000:]
            time.sleep(0.1)
        cmd("param show MPC_XY_VEL_MAX")
        cmd("param show COM_OBL_RC_ACT")
        cmd("param show MPC_ACC_HOR")
        wait_for("MPC_ACC_HOR ", 10.0)
        got = wait_for("COM_OBL_RC_ACT ", 10.0)
    finally:
        if proc.poll() is None:
            cmd("exit")
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
    shown = {}
    for line in got.splitlines():
        parts = line.replace(">", " ").split()
        if len(parts) >= 2 and parts[-2] in ("MPC_XY_VEL_MAX", "COM_OBL_RC_ACT", "MPC_ACC_HOR"):
            shown[parts[-2]] = float(parts[-1])
    assert shown == {"MPC_XY_VEL_MAX": 16.5, "COM_OBL_RC_ACT": 5.0, "MPC_ACC_HOR": 3.0}, got[-1500:]
    assert "parameter MPC_XY_VEL_MAX set to 16.5" in mock.log()
    assert "PARAM_SET refused: MPC_ACC_HOR: -2 outside [2, 15]" in mock.log()
