"""Onboard parameters a mission needs: the ``mission.params`` file and PARAM_SET / PARAM_VALUE.

``mission.params`` (written by :mod:`compiler` next to ``mission.plan``) is QGroundControl's
parameter file: ``#`` comments, then ``system<TAB>component<TAB>NAME<TAB>value<TAB>type`` lines
(type a MAV_PARAM_TYPE; 9 = REAL32, 6 = INT32). ``isac-mission upload`` sets every parameter
before the mission upload and verifies it: PARAM_SET, then the PARAM_VALUE the autopilot answers
(PX4 and sitl-mock answer every PARAM_SET with the stored value) must carry the value at float32
precision, confirmed once more by PARAM_REQUEST_READ. A refused or unconfirmed value is a
:class:`~isac_mission.errors.LinkError` naming the parameter (exit 3) and the mission is not sent.
INT32 parameters travel bytewise in the float field, as PX4 does.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink import mavutil

from ..errors import LinkError
from .mission import MissionFileError

MAV = mavutil.mavlink
_TYPES = {MAV.MAV_PARAM_TYPE_REAL32, MAV.MAV_PARAM_TYPE_INT32}


def params_path_for(plan_path: str | Path) -> Path:
    """``mission.plan`` / ``mission.waypoints`` -> ``mission.params`` beside it."""
    return Path(plan_path).with_suffix(".params")


def read_params(path: str | Path) -> dict[str, tuple[float, int]]:
    """``{NAME: (value, MAV_PARAM_TYPE)}`` from a QGroundControl parameter file (validated)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionFileError(f"{p}: cannot read ({exc})") from None
    out: dict[str, tuple[float, int]] = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        f = line.split("\t") if "\t" in line else line.split()
        where = f"{p}: line {lineno}"
        if len(f) != 5:
            raise MissionFileError(f"{where}: expected 5 tab-separated fields "
                                   f"(system, component, name, value, type), got {len(f)}")
        name = f[2].strip()
        if not (0 < len(name) <= 16 and name.isascii() and name.replace("_", "").isalnum()):
            raise MissionFileError(f"{where}: {name[:40]!r} is not a parameter name (<= 16 characters)")
        try:
            value, kind = float(f[3]), int(f[4])
        except ValueError:
            raise MissionFileError(f"{where}: {name}: value {f[3][:40]!r} / type {f[4][:40]!r} "
                                   f"are not numbers") from None
        if not math.isfinite(value):
            raise MissionFileError(f"{where}: {name}: {f[3]!r} is not finite")
        if kind not in _TYPES:
            raise MissionFileError(f"{where}: {name}: type {kind} (only 9 = REAL32, 6 = INT32)")
        if kind == MAV.MAV_PARAM_TYPE_INT32 and not value.is_integer():
            raise MissionFileError(f"{where}: {name}: {value:g} is not an integer (INT32)")
        out[name] = (value, kind)
    return out


def _wire(value: float, kind: int) -> float:
    if kind == MAV.MAV_PARAM_TYPE_INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def _unwire(value: float, kind: int) -> float:
    if kind == MAV.MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", float(value)))[0])
    return float(value)


def _same(a: float, b: float) -> bool:
    return float(np.float32(a)) == float(np.float32(b))


def _name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


def set_and_verify(client: Any, params: dict[str, tuple[float, int]], *,
                   timeout_s: float | None = None, retries: int | None = None) -> None:
    """Set every parameter and verify the vehicle stores it (module docstring).

    ``client`` is a :class:`~isac_mission.flight.link.MavlinkClient` (``send``, ``recv``,
    ``target_system``/``target_component``, ``item_timeout_s``, ``retries``)."""
    timeout = client.item_timeout_s if timeout_s is None else float(timeout_s)
    tries = (client.retries if retries is None else int(retries)) + 1
    for name, (value, kind) in params.items():
        pid = name.encode("ascii")

        def answer(m, name=name):
            return _name(m.param_id) == name

        got = None
        for _ in range(tries):
            client.send(MAV.MAVLink_param_set_message(client.target_system, client.target_component,
                                                      pid, _wire(value, kind), kind))
            msg = client.recv(["PARAM_VALUE"], timeout, answer)
            if msg is not None:
                got = _unwire(msg.param_value, kind)
                break
        if got is None:
            raise LinkError(f"parameter {name}: no PARAM_VALUE after {tries} PARAM_SET of {value:g} "
                            f"({timeout:g} s each); the vehicle did not confirm it")
        if not _same(got, value):
            raise LinkError(f"parameter {name}: the vehicle refused {value:g} (it keeps {got:g}); "
                            f"the mission assumes {name} = {value:g} and was not uploaded")
        back = None
        for _ in range(tries):
            client.send(MAV.MAVLink_param_request_read_message(
                client.target_system, client.target_component, pid, -1))
            msg = client.recv(["PARAM_VALUE"], timeout, answer)
            if msg is not None:
                back = _unwire(msg.param_value, kind)
                break
        if back is None or not _same(back, value):
            raise LinkError(f"parameter {name}: read back "
                            f"{'nothing' if back is None else f'{back:g}'} after setting {value:g}")
