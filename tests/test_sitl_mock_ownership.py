"""One writer per vehicle: the mock's mission transfer ownership over real UDP on 127.0.0.1, with
raw pymavlink ground stations using different (or equal) source system/component ids; NaN
coordinates in legacy items; the loopback check of every listening connection-string form."""

from __future__ import annotations

import subprocess
import sys

import pytest

from conftest_sitl import Gcs, free_udp_port, same_item, sample_mission, sitl  # noqa: F401
from sitl_mock._mavlink import mavlink
from sitl_mock.link import check_loopback

NAN = float("nan")
OLD = sample_mission()
FIRST = sample_mission(legs=((50.0, 50.0, 5.0, 0.0), (60.0, 60.0, 6.0, 0.0), (70.0, 70.0, 7.0, 0.0)))
SECOND = sample_mission(legs=((-80.0, 20.0, 8.0, 0.0), (-90.0, 40.0, 9.0, 0.0)))


def for_me(gcs: Gcs):
    """Messages addressed to this ground station's system *and* component."""
    ids = (gcs.mav.srcSystem, gcs.mav.srcComponent)
    return lambda m: (m.target_system, m.target_component) == ids


def expect(gcs: Gcs, types, timeout: float = 5.0, cond=None):
    m = gcs.recv(types, timeout=timeout, cond=cond or for_me(gcs))
    assert m is not None, f"no {types} for {gcs.mav.srcSystem}/{gcs.mav.srcComponent} within {timeout} s"
    return m


def item_int(it, seq: int):
    return mavlink.MAVLink_mission_item_int_message(1, 1, seq, it.frame, it.command, 0, 1, *it.params,
                                                    it.x, it.y, it.z, mavlink.MAV_MISSION_TYPE_MISSION)


def answer_until(gcs: Gcs, items, last_seq: int) -> None:
    """Answer this station's MISSION_REQUEST_INTs until item ``last_seq`` has been sent."""
    while True:
        m = expect(gcs, ["MISSION_REQUEST_INT", "MISSION_ACK"])
        assert m.get_type() == "MISSION_REQUEST_INT", f"upload ended early: {m}"
        gcs.mav.send(item_int(items[m.seq], m.seq))
        if m.seq == last_seq:
            return


def stored(gcs: Gcs, retries: int = 20) -> list:
    """Download the mission, taking only replies addressed to this station (others see them too)."""
    mine = for_me(gcs)
    count = None
    for _ in range(retries):
        gcs.mav.mission_request_list_send(1, 1, 0)
        m = gcs.recv("MISSION_COUNT", timeout=0.3, cond=mine)
        if m is not None:
            count = m.count
            break
    assert count is not None, "no MISSION_COUNT"
    items = []
    for seq in range(count):
        for _ in range(retries):
            gcs.mav.mission_request_int_send(1, 1, seq, 0)
            m = gcs.recv("MISSION_ITEM_INT", timeout=0.3, cond=lambda m: mine(m) and m.seq == seq)
            if m is not None:
                items.append(m)
                break
        assert len(items) == seq + 1, f"item {seq} not received"
    gcs.mav.mission_ack_send(1, 1, 0, 0)
    return items


def assert_stored(gcs: Gcs, items) -> None:
    got = stored(gcs)
    assert len(got) == len(items) and all(same_item(m, it) for m, it in zip(got, items))


@pytest.mark.parametrize("second_id", [(246, 190), (255, 191)], ids=["other-system", "same-system-other-component"])
def test_second_writer_is_denied_and_first_upload_completes(sitl, second_id):
    mock = sitl()
    with Gcs(mock.port, 255, 190) as a, Gcs(mock.port, *second_id) as b:
        a.connect()
        b.connect()
        assert a.upload(OLD) == mavlink.MAV_MISSION_ACCEPTED
        a.mav.mission_count_send(1, 1, len(FIRST), 0)
        answer_until(a, FIRST, 0)
        # B starts its own upload in the middle of A's: refused, addressed to B only
        b.mav.mission_count_send(1, 1, len(SECOND), 0)
        ack = expect(b, "MISSION_ACK")
        assert ack.type == mavlink.MAV_MISSION_DENIED
        # B's items (it answers a request that was not its own) are ignored ...
        b.mav.send(item_int(SECOND[1], 1))
        b.mav.send(item_int(SECOND[0], 0))
        # ... and A completes, with nothing of B's
        answer_until(a, FIRST, len(FIRST) - 1)
        ack = expect(a, "MISSION_ACK")
        assert ack.type == mavlink.MAV_MISSION_ACCEPTED
        assert_stored(b, FIRST)
        # the vehicle is free again: B's upload now goes through
        assert b.upload(SECOND) == mavlink.MAV_MISSION_ACCEPTED
        assert_stored(a, SECOND)


def test_same_id_count_mid_upload_ends_it_and_keeps_old_mission(sitl):
    mock = sitl()
    # two ground stations with the same default id 255/190, on two sockets
    with Gcs(mock.port) as a, Gcs(mock.port) as c:
        a.connect()
        c.connect()
        assert a.upload(OLD) == mavlink.MAV_MISSION_ACCEPTED
        a.mav.mission_count_send(1, 1, len(FIRST), 0)
        answer_until(a, FIRST, 1)
        c.drain()  # C sees all of A's traffic (same id): drop the ACK of A's first upload
        c.mav.mission_count_send(1, 1, len(SECOND), 0)
        ack = expect(c, "MISSION_ACK")
        assert ack.type == mavlink.MAV_MISSION_ERROR
        # neither mission can complete now: A going on regardless is ignored
        for seq in range(2, len(FIRST)):
            a.mav.send(item_int(FIRST[seq], seq))
        c.mav.send(item_int(SECOND[0], 0))
        assert_stored(a, OLD)
        # a clean upload afterwards is accepted whole
        assert c.upload(SECOND) == mavlink.MAV_MISSION_ACCEPTED
        assert_stored(a, SECOND)


def test_clear_all_from_another_system_during_upload_is_refused(sitl):
    mock = sitl()
    with Gcs(mock.port, 255, 190) as a, Gcs(mock.port, 246, 190) as b:
        a.connect()
        b.connect()
        assert a.upload(OLD) == mavlink.MAV_MISSION_ACCEPTED
        a.mav.mission_count_send(1, 1, len(FIRST), 0)
        answer_until(a, FIRST, 0)
        b.mav.mission_clear_all_send(1, 1, mavlink.MAV_MISSION_TYPE_ALL)
        ack = expect(b, "MISSION_ACK")
        assert ack.type == mavlink.MAV_MISSION_DENIED
        answer_until(a, FIRST, len(FIRST) - 1)
        assert expect(a, "MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
        assert_stored(b, FIRST)
        # outside a transfer the same clear is accepted
        b.mav.mission_clear_all_send(1, 1, mavlink.MAV_MISSION_TYPE_MISSION)
        assert expect(b, "MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
        assert stored(a) == []


@pytest.mark.parametrize("bad_x, bad_y, expected", [
    (NAN, 113.99, mavlink.MAV_MISSION_INVALID_PARAM5_X),
    (22.59, NAN, mavlink.MAV_MISSION_INVALID_PARAM6_Y),
    (float("inf"), 113.99, mavlink.MAV_MISSION_INVALID_PARAM5_X),
], ids=["nan-lat", "nan-lon", "inf-lat"])
def test_legacy_item_with_nan_position_is_refused(sitl, bad_x, bad_y, expected):
    mock = sitl()
    with Gcs(mock.port) as a:
        a.connect()
        assert a.upload(OLD) == mavlink.MAV_MISSION_ACCEPTED
        a.mav.mission_count_send(1, 1, 2, 0)
        req = expect(a, "MISSION_REQUEST_INT")
        assert req.seq == 0
        a.mav.mission_item_send(1, 1, 0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_CMD_NAV_WAYPOINT,
                                0, 1, 0, 0, 0, NAN, bad_x, bad_y, 20.0, 0)
        ack = expect(a, "MISSION_ACK")
        assert ack.type == expected
        assert_stored(a, OLD)


# ---------------------------------------------------------------------------- loopback check
LISTENING_REMOTE = [
    "udpin:0.0.0.0:14550", "udp:0.0.0.0:14550", "tcpin:0.0.0.0:5760", "wsserver:0.0.0.0:8080",
    "udpin::14550", "tcpin::5760", "wsserver::8080", "udpin:[::]:14550", "tcpin:[::]:5760",
    "wsserver:[::]:8080", "0.0.0.0:14550", ":14550", "udpin:0:14550", "udpin:::ffff:0.0.0.0:14550",
]
CONNECTING_REMOTE = ["udpout:10.0.0.1:14540", "tcp:10.0.0.1:5760", "ws:10.0.0.1:80", "wss:10.0.0.1:443",
                     "udpbcast:127.255.255.255:14550", "mcast:"]
LOOPBACK = ["udpin:127.0.0.1:14550", "udp:localhost:14550", "tcpin:127.0.0.1:5760", "wsserver:127.0.0.1:8080",
            "udpout:127.0.0.1:14540", "tcp:localhost:5760", "ws:127.0.0.1:80", "127.0.0.1:14550", "udpin:[::1]:1",
            "/dev/ttyUSB0", "uds:/tmp/mav.sock", "flight.tlog"]


@pytest.mark.parametrize("device", LISTENING_REMOTE + CONNECTING_REMOTE)
def test_loopback_check_refuses_every_non_loopback_form(device):
    with pytest.raises(ValueError, match="allow-remote|cannot resolve"):
        check_loopback(device)


@pytest.mark.parametrize("device", LOOPBACK)
def test_loopback_check_passes_loopback_and_local_devices(device):
    check_loopback(device)


@pytest.mark.parametrize("device", ["wsserver:0.0.0.0:{port}", "tcpin:0.0.0.0:{port}", "udp:0.0.0.0:{port}",
                                    "0.0.0.0:{port}", "udpin:[::]:{port}"])
def test_cli_refuses_listening_on_all_interfaces(device):
    device = device.format(port=free_udp_port())
    r = subprocess.run([sys.executable, "-m", "sitl_mock", "--connect", device], capture_output=True, timeout=30,
                       text=True)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and device in lines[0] and "--allow-remote" in lines[0]


# ---------------------------------------------------------------------------- state machine details
from test_sitl_mock_store import GCS, OTHER, Harness, item_msg, same  # noqa: E402


def test_same_id_item_differing_from_the_one_received_ends_upload():
    h = Harness()
    h.upload(OLD)
    h.send(mavlink.MAVLink_mission_count_message(1, 1, len(FIRST), 0))
    (req,) = h.send(item_msg(FIRST[0], 0))
    assert req.seq == 1
    assert h.send(item_msg(FIRST[0], 0)) == []  # the same item again: a duplicate, ignored
    (ack,) = h.send(item_msg(SECOND[1], 0))  # another writer's item under the same id and seq
    assert ack.get_type() == "MISSION_ACK" and ack.type == mavlink.MAV_MISSION_ERROR
    assert h.store.upload is None and len(h.changes) == 1
    assert all(same(m, it) for m, it in zip(h.download(), OLD, strict=True))


def test_same_id_count_with_new_size_before_first_item_ends_upload():
    h = Harness()
    (req,) = h.send(mavlink.MAVLink_mission_count_message(1, 1, len(FIRST), 0))
    (again,) = h.send(mavlink.MAVLink_mission_count_message(1, 1, len(FIRST), 0))
    assert again.get_type() == "MISSION_REQUEST_INT" and again.seq == 0  # a re-sent COUNT
    acks = h.send(mavlink.MAVLink_mission_count_message(1, 1, len(SECOND), 0))
    assert [(m.get_type(), m.type) for m in acks] == [("MISSION_ACK", mavlink.MAV_MISSION_ERROR)]
    assert h.store.upload is None and h.changes == []


def test_count_for_another_type_from_owner_ends_upload_for_both_types():
    h = Harness()
    h.send(mavlink.MAVLink_mission_count_message(1, 1, len(FIRST), 0))
    acks = h.send(mavlink.MAVLink_mission_count_message(1, 1, 3, mavlink.MAV_MISSION_TYPE_FENCE))
    assert sorted((m.type, m.mission_type) for m in acks) == [(mavlink.MAV_MISSION_ERROR, 0),
                                                              (mavlink.MAV_MISSION_ERROR, 1)]
    assert h.store.upload is None


def test_download_and_clear_wait_for_the_upload_to_end():
    h = Harness()
    h.upload(OLD)
    h.send(mavlink.MAVLink_mission_count_message(1, 1, len(FIRST), 0))
    for src in (GCS, OTHER):
        assert h.send(mavlink.MAVLink_mission_request_list_message(1, 1, 0), src) == []
        assert h.send(mavlink.MAVLink_mission_request_int_message(1, 1, 0, 0), src) == []
        (ack,) = h.send(mavlink.MAVLink_mission_clear_all_message(1, 1, 0), src)
        assert ack.type == mavlink.MAV_MISSION_DENIED and (ack.target_system, ack.target_component) == src
    assert h.store.upload is not None and len(h.changes) == 1
    assert h.send(mavlink.MAVLink_mission_ack_message(1, 1, mavlink.MAV_MISSION_OPERATION_CANCELLED, 0)) == []
    assert all(same(m, it) for m, it in zip(h.download(), OLD, strict=True))
    (ack,) = h.send(mavlink.MAVLink_mission_clear_all_message(1, 1, 0), OTHER)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and h.download() == []


def test_stalled_upload_is_cancelled_before_another_writer_takes_over():
    h = Harness(timeout_s=2.0)
    h.send(mavlink.MAVLink_mission_count_message(1, 1, len(FIRST), 0))
    (ack,) = h.send(mavlink.MAVLink_mission_count_message(1, 1, len(SECOND), 0), OTHER)
    assert ack.type == mavlink.MAV_MISSION_DENIED
    out = h.send(mavlink.MAVLink_mission_count_message(1, 1, len(SECOND), 0), OTHER, dt=2.5)
    assert [(m.get_type(), m.target_system) for m in out] == [("MISSION_ACK", GCS[0]), ("MISSION_REQUEST_INT", OTHER[0])]
    assert out[0].type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert h.store.upload.peer == OTHER


def test_last_item_repeated_with_other_content_is_not_acknowledged():
    h = Harness()
    assert h.upload(FIRST).type == mavlink.MAV_MISSION_ACCEPTED
    n = len(FIRST)
    (ack,) = h.send(item_msg(FIRST[-1], n - 1))
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED  # our final ACK was lost: ACKed again
    (ack,) = h.send(item_msg(SECOND[-1], n - 1))
    assert ack.type == mavlink.MAV_MISSION_ERROR


def test_legacy_nan_in_mission_frame_params_is_not_a_position():
    h = Harness()
    h.send(mavlink.MAVLink_mission_count_message(1, 1, 1, 0))
    (ack,) = h.send(mavlink.MAVLink_mission_item_message(1, 1, 0, mavlink.MAV_FRAME_MISSION,
                                                         mavlink.MAV_CMD_DO_CHANGE_SPEED, 0, 1, 1, 5, -1, 0,
                                                         NAN, NAN, NAN, 0))
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED
