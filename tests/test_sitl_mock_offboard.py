"""OFFBOARD in sitl-mock as PX4 does it: the mode is refused (TEMPORARILY_REJECTED) without a
recent setpoint stream; SET_POSITION_TARGET_LOCAL_NED's type_mask says which of position,
velocity and acceleration feed-forward are controlled; PositionControl tracks them
(vel_sp = v_ff + MPC_XY_P (p_sp - p), no MPC_ACC_HOR smoothing); a stream lost for longer than
COM_OF_LOSS_T holds for COM_FAIL_ACT_T, then takes COM_OBL_RC_ACT's action.

Pure-vehicle tests, then raw pymavlink and MAVSDK's offboard plugin over UDP on 127.0.0.1.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from conftest_sitl import HOME, Gcs, free_udp_port, sitl  # noqa: F401
from conftest_sitl import mavlink
from sitl_mock import px4
from sitl_mock.geo import LocalFrame
from sitl_mock.params import Params
from sitl_mock.vehicle import Vehicle

FRAME = LocalFrame(*HOME)
DT = 0.02
NAN = float("nan")
OFFBOARD = (px4.MAIN_OFFBOARD, 0)
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED


def hovering(params: Params | None = None, alt: float = 20.0) -> Vehicle:
    v = Vehicle(FRAME, params or Params())
    v.arm()
    v.takeoff(alt)
    while v.t < 40.0:
        v.step(DT)
    return v


def run(v: Vehicle, seconds: float, setpoint=None) -> np.ndarray:
    """Step ``v`` for ``seconds``; ``setpoint(t)`` -> (pos, vel, acc) ENU is streamed every
    step when given.  Returns rows (t, e, n, u, ve, vn)."""
    rows = []
    for _ in range(int(round(seconds / DT))):
        if setpoint is not None:
            v.offboard_setpoint(*setpoint(v.t))
        v.step(DT)
        rows.append((v.t, *v.true_pos, v.vel[0], v.vel[1]))
    return np.array(rows)


# ----------------------------------------------------------------------------- pure vehicle
def test_offboard_refused_without_a_recent_stream():
    v = hovering()
    assert v.set_mode(OFFBOARD)[0] == REJECTED
    v.offboard_setpoint((NAN, NAN, NAN), (NAN, NAN, NAN), (0.0, 0.0, 0.0))
    assert v.set_mode(OFFBOARD)[0] == REJECTED, "acceleration alone controls neither position nor velocity"
    v.offboard_setpoint(tuple(v.pos), (NAN,) * 3, (NAN,) * 3)
    run(v, 1.2)  # older than COM_OF_LOSS_T = 1 s
    assert v.set_mode(OFFBOARD)[0] == REJECTED
    v.offboard_setpoint(tuple(v.pos), (NAN,) * 3, (NAN,) * 3)
    assert v.set_mode(OFFBOARD) == (ACCEPTED, "OFFBOARD")
    assert v.mode == OFFBOARD


def test_position_step_follows_px4_position_control_without_smoothing():
    """A 4 m position step east: vel_sp = MPC_XY_P * error, acc = PID; the response equals the
    closed loop integrated by scipy, and its first acceleration (kv kp 4 / (1 + kd) = 5.7 m/s^2)
    exceeds MPC_ACC_HOR = 3: no trajectory smoothing in OFFBOARD."""
    p = Params()
    v = hovering(p)
    e0, n0, u0 = v.true_pos
    target = ((e0 + 4.0, n0, u0), (NAN,) * 3, (NAN,) * 3)
    v.offboard_setpoint(*target)
    assert v.set_mode(OFFBOARD)[0] == ACCEPTED
    tr = run(v, 20.0, lambda t: target)
    kp, kv, ki, kd, k = (p[n] for n in ("MPC_XY_P", "MPC_XY_VEL_P_ACC", "MPC_XY_VEL_I_ACC", "MPC_XY_VEL_D_ACC", "MOCK_DRAG"))

    def rhs(t, s):
        x, vel, integ = s
        err = kp * (4.0 - x) - vel
        return [vel, (kv * err + integ - k * vel) / (1.0 + kd), ki * err]

    sol = solve_ivp(rhs, (0.0, 21.0), [0.0, 0.0, 0.0], t_eval=tr[:, 0] - tr[0, 0] + DT, rtol=1e-9, atol=1e-12)
    assert_allclose(tr[:, 1] - e0, sol.y[0], atol=0.03)
    acc0 = (tr[1, 4] - tr[0, 4]) / DT
    assert acc0 > p["MPC_ACC_HOR"] * 1.5
    assert abs(tr[-1, 1] - (e0 + 4.0)) < 0.02 and abs(tr[-1, 2] - n0) < 1e-6


def test_velocity_feedforward_removes_the_lag_of_position_only_setpoints():
    """A set-point moving east at 5 m/s: with its velocity fed forward the vehicle tracks it; with
    the position alone it lags by v / MPC_XY_P (5.26 m), PX4's P position loop."""
    p = Params()
    lags = []
    for with_ff in (True, False):
        v = hovering(p)
        e0, n0, u0 = v.true_pos
        t0 = v.t

        def sp(t):
            e = e0 + 5.0 * (t - t0)
            return (e, n0, u0), ((5.0, 0.0, 0.0) if with_ff else (NAN,) * 3), (NAN,) * 3

        v.offboard_setpoint(*sp(v.t))
        assert v.set_mode(OFFBOARD)[0] == ACCEPTED
        tr = run(v, 40.0, sp)
        lags.append(sp(tr[-1, 0])[0][0] - tr[-1, 1])
        assert_allclose(tr[-1, 4], 5.0, atol=0.02)
    assert abs(lags[0]) < 0.12
    assert_allclose(lags[1], 5.0 / p["MPC_XY_P"], rtol=0.02)


@pytest.mark.parametrize("action, final", [(3, px4.RTL), (4, px4.LAND), (5, px4.LOITER), (0, (px4.MAIN_POSCTL, 0))])
def test_stream_loss_holds_then_takes_com_obl_rc_act(action, final):
    p = Params(COM_OBL_RC_ACT=action, COM_FAIL_ACT_T=3.0)
    v = hovering(p)
    here = (tuple(v.pos), (NAN,) * 3, (NAN,) * 3)
    v.offboard_setpoint(*here)
    v.set_mode(OFFBOARD)
    run(v, 2.0, lambda t: here)
    t_last = v.t - DT
    modes = []
    for _ in range(int(6.0 / DT)):
        v.step(DT)
        modes.append((v.t, v.mode))
    lost = next(t for t, m in modes if m != OFFBOARD)
    assert t_last + 1.0 < lost <= t_last + 1.0 + 2 * DT + 1e-9
    assert dict(modes)[lost] == px4.LOITER, "hold first"
    after = [t for t, m in modes if m == final and t > lost + 0.5]
    if final != px4.LOITER:
        assert_allclose(after[0], lost + 3.0, atol=2 * DT)
    assert modes[-1][1] == final


def test_offboard_takes_off_and_lands_by_setpoint():
    v = Vehicle(FRAME, Params())
    up = ((0.0, 0.0, 10.0), (NAN,) * 3, (NAN,) * 3)
    v.offboard_setpoint(*up)
    assert v.set_mode(OFFBOARD)[0] == ACCEPTED
    v.arm()
    run(v, 20.0, lambda t: up)
    assert_allclose(v.true_pos, (0.0, 0.0, 10.0), atol=0.01)
    down = ((0.0, 0.0, -1.0), (NAN,) * 3, (NAN,) * 3)
    run(v, 20.0, lambda t: down)
    assert v.on_ground and not v.armed, "landed, then disarmed after COM_DISARM_LAND"


# ----------------------------------------------------------------------------- over UDP
class Streamer:
    """Streams SET_POSITION_TARGET_LOCAL_NED at 20 Hz from a thread while ``target`` is set."""

    POS_ONLY = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
                | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
                | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)

    def __init__(self, gcs: Gcs):
        self.gcs, self.target, self.mask = gcs, None, self.POS_ONLY
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self):
        while not self._stop.wait(0.05):
            if self.target is not None:
                n, e, d = self.target
                self.gcs.mav.set_position_target_local_ned_send(
                    0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, self.mask, n, e, d, 0, 0, 0, 0, 0, 0, 0, 0)

    def close(self):
        self._stop.set()
        self._t.join(2)


def _poll(gcs: Gcs, what: str, cond, timeout: float, types="LOCAL_POSITION_NED"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = gcs.recv(types, 0.5)
        if m is not None and cond(m):
            return m
    raise AssertionError(f"timed out waiting for {what}")


def test_offboard_over_pymavlink(sitl):
    mock = sitl("--speedup", "4")
    set_offboard = (mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4.MAIN_OFFBOARD, 0)
    with Gcs(mock.port) as gcs:
        gcs.connect()
        ack = gcs.command(*set_offboard)
        assert ack.result == REJECTED, "no setpoint stream yet"
        s = Streamer(gcs)
        try:
            s.target = (0.0, 0.0, -10.0)
            time.sleep(0.3)  # a few set-points first, as PX4 requires
            assert gcs.command(*set_offboard).result == ACCEPTED
            assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ACCEPTED
            _poll(gcs, "climb to 10 m", lambda m: abs(m.z + 10.0) < 0.1, 30.0)
            s.target = (8.0, -3.0, -10.0)
            m = _poll(gcs, "the new position", lambda m: math.hypot(m.x - 8.0, m.y + 3.0) < 0.1, 30.0)
            assert abs(m.z + 10.0) < 0.1
            # a FORCE_SET set-point is refused (PX4 rejects force set-points): nothing moves
            s.mask = Streamer.POS_ONLY | mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET
            s.target = (0.0, 0.0, -10.0)
            hb = _poll(gcs, "stream loss -> hold", lambda m: px4.decode(m.custom_mode) == px4.LOITER, 10.0,
                       types="HEARTBEAT")
            assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            m = gcs.recv("LOCAL_POSITION_NED", 2.0)
            assert math.hypot(m.x - 8.0, m.y + 3.0) < 3.0, "holds near where the stream was lost"
        finally:
            s.close()


def test_mavsdk_offboard_plugin_flies_the_mock(sitl):
    pytest.importorskip("mavsdk.asyncio")
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError, PositionNedYaw
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    port = free_udp_port()
    sitl("--speedup", "4", connect=f"udpout:127.0.0.1:{port}")

    async def fly():
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            drone = await sdk.first_autopilot(timeout_s=15.0)
            assert drone is not None
            offboard, action, telemetry = OffboardAsync(drone), ActionAsync(drone), TelemetryAsync(drone)
            with pytest.raises(OffboardError):
                await offboard.start()  # no set-point given: MAVSDK refuses to start
            await action.arm()
            await offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -8.0, 0.0))
            await offboard.start()
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline:
                pv = await telemetry.position_velocity_ned()
                if abs(pv.position.down_m + 8.0) < 0.2:
                    break
                await asyncio.sleep(0.1)
            await offboard.set_position_ned(PositionNedYaw(6.0, 4.0, -8.0, 0.0))
            while time.monotonic() < deadline:
                pv = await telemetry.position_velocity_ned()
                if math.hypot(pv.position.north_m - 6.0, pv.position.east_m - 4.0) < 0.2:
                    break
                await asyncio.sleep(0.1)
            flight_mode = await telemetry.flight_mode()
            await offboard.stop()
            return pv, flight_mode

    pv, mode = asyncio.run(asyncio.wait_for(fly(), timeout=90.0))
    assert mode.name == "OFFBOARD"
    assert_allclose((pv.position.north_m, pv.position.east_m, pv.position.down_m), (6.0, 4.0, -8.0), atol=0.2)
