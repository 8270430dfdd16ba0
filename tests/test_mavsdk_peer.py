"""MAVSDK (the native C++ library, ``mavsdk`` 4.x asyncio binding) against sitl-mock.

MAVSDK listens (``udpin://127.0.0.1:PORT``) and the mock sends to it (``udpout:127.0.0.1:PORT``).
MAVSDK imports the QGroundControl ``mission.plan`` that ``isac-mission plan missions/quick.toml``
wrote (session fixture ``quick_plan_dir``), uploads it, downloads the same items, sees a healthy
vehicle, arms, starts the mission (DO_SET_MODE AUTO.MISSION) and sees it finish at the landing
point with the vehicle on the ground and disarmed.
"""

from __future__ import annotations

import asyncio
import math
import time

import pytest

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")

from conftest_sitl import free_udp_port, read_plan_items, same_item, sitl  # noqa: E402,F401

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402


async def _first(agen, cond, timeout: float):
    """First value of an async generator satisfying ``cond`` (TimeoutError after ``timeout``)."""

    async def run():
        async for v in agen:
            if cond(v):
                return v

    try:
        return await asyncio.wait_for(run(), timeout)
    finally:
        await agen.aclose()


async def _until(fn, timeout: float, what: str, period: float = 0.2):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if await fn():
            return
        await asyncio.sleep(period)
    raise AssertionError(f"timed out waiting for {what}")


async def _fly(port: int, plan_path: str, items) -> dict:
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        drone = await sdk.first_autopilot(timeout_s=15.0)
        assert drone is not None, "MAVSDK found no autopilot"
        assert (await drone.autopilot_type()).name.upper() == "PX4"
        mission = MissionRawAsync(drone)
        action = ActionAsync(drone)
        telemetry = TelemetryAsync(drone)

        imported = await mission.import_qgroundcontrol_mission(plan_path)
        plan_items = imported.mission_items
        assert len(plan_items) == len(items)
        assert all(same_item(a, b) for a, b in zip(plan_items, items))

        await mission.upload_mission(plan_items)
        downloaded = await mission.download_mission()
        assert len(downloaded) == len(plan_items)
        assert all(same_item(a, b) for a, b in zip(downloaded, plan_items))

        # a ready vehicle: sensors, GPS/global position, home, pre-arm checks
        await _first(telemetry.subscribe_health_all_ok(), bool, 10.0)
        health = await telemetry.health()

        await action.arm()
        await _first(telemetry.subscribe_armed(), bool, 5.0)
        await mission.start_mission()
        await _first(telemetry.subscribe_in_air(), bool, 10.0)
        await _until(mission.is_mission_finished, 45.0, "mission finished")
        progress = await mission.mission_progress()

        async def landed_and_disarmed():
            return not await telemetry.in_air() and not await telemetry.armed()

        await _until(landed_and_disarmed, 15.0, "landed and disarmed")
        pos = await telemetry.position()
        return {"health": vars(health), "progress": (progress.current, progress.total), "position": pos}


def test_mavsdk_flies_the_plan_isac_mission_wrote(sitl, quick_plan_dir):
    port = free_udp_port()
    plan = quick_plan_dir / "mission.plan"
    items, home = read_plan_items(plan)
    assert [it.command for it in items].count(16) >= 4          # a real trajectory, not a stub
    sitl("--speedup", "20", f"--home={home[0]:.7f},{home[1]:.7f},{home[2]:.2f}",
         "--max-speed-mps", "30", connect=f"udpout:127.0.0.1:{port}")
    out = asyncio.run(asyncio.wait_for(_fly(port, str(plan), items), timeout=90.0))
    assert all(out["health"].values()), out["health"]
    assert out["progress"] == (len(items), len(items))
    land = items[-1]
    assert land.command == 21                                   # MAV_CMD_NAV_LAND
    pos = out["position"]
    # finished near the landing point (the plan's end), on the ground
    north = (pos.latitude_deg - land.lat) * 111_000.0
    east = (pos.longitude_deg - land.lon) * 111_000.0 * math.cos(math.radians(home[0]))
    assert math.hypot(north, east) < 5.0
    assert abs(pos.relative_altitude_m) < 0.5
