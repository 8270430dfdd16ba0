"""MAVLink mission protocol, vehicle side (upload, download, clear), as a pure state machine.

:meth:`MissionStore.handle` takes one decoded pymavlink message (already checked to be
addressed to this vehicle) and the wall-clock time, and returns the messages to send back;
:meth:`MissionStore.tick` drives re-requests and the upload timeout.  Nothing here touches a
socket, so it can be unit-tested with constructed messages.

Upload (MISSION_COUNT -> MISSION_REQUEST_INT / MISSION_ITEM_INT ... -> MISSION_ACK):

* items are requested one at a time with MISSION_REQUEST_INT; only the expected seq is taken,
  anything else is ignored; a legacy MISSION_ITEM (float) answer is accepted as well, but one
  with a NaN/inf x or y (outside MAV_FRAME_MISSION) ends the upload with
  MAV_MISSION_INVALID_PARAM5_X / _PARAM6_Y instead of being stored as 0;
* with no progress for ``retry_s`` the request is sent again; with no progress for
  ``timeout_s`` the upload is abandoned with MISSION_ACK(MAV_MISSION_OPERATION_CANCELLED);
* the new list replaces the stored one only when the last item has arrived and every item was
  valid: an aborted, refused or timed-out upload leaves the previous mission untouched;
* the last item repeated after the final ACK (the ACK was lost) is ACKed again;
* frames 0, 2 (non-navigation items), 3, 5, 6 (and 10/11, flown as relative) are accepted, lat/lon
  in degE7; anything else gets MAV_MISSION_UNSUPPORTED_FRAME.

Ownership (one writer per vehicle, after PX4's ``mavlink_mission.cpp``): an upload belongs to the
system/component that sent its MISSION_COUNT until it ends (accepted, refused, cancelled by that
partner's MISSION_ACK, or timed out).  While it lasts:

* a MISSION_COUNT from another system/component gets MISSION_ACK(MAV_MISSION_DENIED) (PX4 answers
  MAV_MISSION_ERROR; DENIED is the result MAVLink defines for "not accepting mission commands
  from this partner"), and the upload goes on;
* MISSION_ITEM(_INT) and MISSION_ACK from anyone but the owner are ignored (as PX4);
* a repeated MISSION_COUNT from the owner before its first item, with the same count and type,
  re-sends the first request (our request was probably lost, as PX4);  any other MISSION_COUNT
  from the owner (a different count or type, or after the first item) gets MAV_MISSION_ERROR
  (as PX4) *and ends the upload*: two writers sharing one id (e.g. two ground stations both
  255/190) cannot be told apart, so no item after that point may complete either mission.  PX4
  keeps waiting for the old items until its timeout instead; either way nothing is accepted;
* an item for an already received seq that differs from the stored one (a second writer with
  the same id answering the same request) also ends the upload with MAV_MISSION_ERROR;
* MISSION_CLEAR_ALL from anyone gets MAV_MISSION_DENIED and clears nothing (PX4 ignores it with
  "IGN CLEAR CMD: Busy" and sends no ACK; a refusal tells the sender at once);
* MISSION_REQUEST_LIST / MISSION_REQUEST(_INT) are ignored (PX4: "already active").

Download: MISSION_REQUEST_LIST -> MISSION_COUNT; any MISSION_REQUEST_INT / MISSION_REQUEST
with seq < count is answered at any time outside an upload (MAVProxy pipelines several
requests and sends no final ACK), out-of-range seq is logged and ignored.  Exactly the current
item has current = 1.  Downloads hold no ownership (PX4's do): a download that straddles the end
of someone's upload reads items of both lists, which a verifying client detects.

Mission types: mission, fence and rally lists are stored separately; other types are
refused with MAV_MISSION_UNSUPPORTED.  MISSION_CLEAR_ALL clears one type (or all for
MAV_MISSION_TYPE_ALL) and is ACKed.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Callable

from ._mavlink import mavlink
from .items import GLOBAL_FRAMES, MissionItem
from .vehicle import MAX_ALT_M, NAV_COMMANDS, NAV_LAST

log = logging.getLogger("sitl_mock.mission")

MISSION = mavlink.MAV_MISSION_TYPE_MISSION
FENCE = mavlink.MAV_MISSION_TYPE_FENCE
RALLY = mavlink.MAV_MISSION_TYPE_RALLY
ALL = mavlink.MAV_MISSION_TYPE_ALL
TYPES = (MISSION, FENCE, RALLY)
TYPE_NAMES = {MISSION: "mission", FENCE: "fence", RALLY: "rally"}

#: Frames accepted for items with a position.
POSITION_FRAMES = frozenset(GLOBAL_FRAMES)
#: Frames accepted for DO_/CONDITION_ items (QGroundControl writes 2 = MAV_FRAME_MISSION).
NONPOSITION_FRAMES = POSITION_FRAMES | {mavlink.MAV_FRAME_MISSION}

FENCE_COMMANDS = frozenset(
    {
        mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT,
        mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
        mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
        mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
    }
)
RALLY_COMMANDS = frozenset({mavlink.MAV_CMD_NAV_RALLY_POINT})

Peer = tuple  # (system id, component id)


@dataclass
class _Upload:
    peer: Peer
    mission_type: int
    count: int
    started: float
    items: list = field(default_factory=list)
    last_request: float = 0.0
    last_progress: float = 0.0

    @property
    def next_seq(self) -> int:
        return len(self.items)


@dataclass
class _Done:
    peer: Peer
    mission_type: int
    last: MissionItem
    at: float


def validate(item: MissionItem, mission_type: int) -> int:
    """MAV_MISSION_RESULT for one uploaded item (MAV_MISSION_ACCEPTED if fine)."""
    if item.mission_type != mission_type:
        return mavlink.MAV_MISSION_INVALID
    cmd = item.command
    if mission_type == MISSION:
        if cmd in NAV_COMMANDS:
            if item.frame not in POSITION_FRAMES:
                return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
        elif cmd <= NAV_LAST or cmd >= 30000:
            return mavlink.MAV_MISSION_UNSUPPORTED
        elif item.frame not in NONPOSITION_FRAMES:
            return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    else:
        allowed = FENCE_COMMANDS if mission_type == FENCE else RALLY_COMMANDS
        if cmd not in allowed:
            return mavlink.MAV_MISSION_UNSUPPORTED
        if item.frame not in POSITION_FRAMES:
            return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    if item.frame in GLOBAL_FRAMES and (cmd in NAV_COMMANDS or mission_type != MISSION):
        if not -900_000_000 <= item.x <= 900_000_000:
            return mavlink.MAV_MISSION_INVALID_PARAM5_X
        if not -1_800_000_000 <= item.y <= 1_800_000_000:
            return mavlink.MAV_MISSION_INVALID_PARAM6_Y
        if mission_type == MISSION and cmd not in (mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH) and not math.isfinite(item.z):
            return mavlink.MAV_MISSION_INVALID_PARAM7
        if math.isfinite(item.z) and abs(item.z) > MAX_ALT_M:
            return mavlink.MAV_MISSION_INVALID_PARAM7
    return mavlink.MAV_MISSION_ACCEPTED


def _same_item(a: MissionItem, b: MissionItem) -> bool:
    """Equal field by field, NaN equal to NaN (yaw is often NaN), ``current`` ignored."""
    fa, fb = vars(a), vars(b)
    for k, va in fa.items():
        if k == "current":
            continue
        vb = fb[k]
        if isinstance(va, float) and isinstance(vb, float) and math.isnan(va) and math.isnan(vb):
            continue
        if va != vb:
            return False
    return True


def legacy_xy_result(msg) -> int:
    """MAV_MISSION_RESULT for the float x/y of a legacy MISSION_ITEM (ACCEPTED if finite).

    MISSION_ITEM_INT cannot carry NaN; a float NaN latitude/longitude (or local x/y) would
    otherwise be stored as 0.  PX4's mavlink_mission.cpp copies the float as given and leaves
    it to the mission feasibility check; the mock refuses it where it enters.  In
    MAV_FRAME_MISSION x/y are plain params 5/6 and are left alone."""
    if msg.get_type() != "MISSION_ITEM" or int(msg.frame) == mavlink.MAV_FRAME_MISSION:
        return mavlink.MAV_MISSION_ACCEPTED
    if not math.isfinite(float(msg.x)):
        return mavlink.MAV_MISSION_INVALID_PARAM5_X
    if not math.isfinite(float(msg.y)):
        return mavlink.MAV_MISSION_INVALID_PARAM6_Y
    return mavlink.MAV_MISSION_ACCEPTED


class MissionStore:
    """Mission lists by type and the vehicle side of the mission transfer protocol.

    ``on_change(mission_type, items)`` is called whenever a list is replaced (upload complete
    or clear; :attr:`upload_current` is then the uploaded item flagged current); ``get_current()`` gives the current mission seq for download answers.
    Times are wall-clock seconds (``now`` arguments).
    """

    def __init__(
        self,
        on_change: Callable[[int, list], None] | None = None,
        get_current: Callable[[], int] | None = None,
        retry_s: float = 0.5,
        timeout_s: float = 5.0,
        max_items: int = 1000,
    ):
        self.lists: dict[int, list[MissionItem]] = {t: [] for t in TYPES}
        self.on_change = on_change or (lambda t, items: None)
        self.get_current = get_current or (lambda: 0)
        self.retry_s = retry_s
        self.timeout_s = timeout_s
        self.max_items = max_items
        self.upload: _Upload | None = None
        self._done: _Done | None = None
        #: seq of the item flagged current = 1 in the last completed upload (-1: none, or a clear)
        self.upload_current = -1

    # ---------------------------------------------------------------- helpers
    @staticmethod
    def _ack(peer: Peer, result: int, mission_type: int):
        return mavlink.MAVLink_mission_ack_message(peer[0], peer[1], result, mission_type)

    def _request(self, up: _Upload, now: float):
        up.last_request = now
        return mavlink.MAVLink_mission_request_int_message(up.peer[0], up.peer[1], up.next_seq, up.mission_type)

    @staticmethod
    def _mtype(msg) -> int:
        return int(getattr(msg, "mission_type", 0) or 0)

    # ---------------------------------------------------------------- entry points
    def handle(self, msg, now: float) -> list:
        """Process one mission protocol message; returns the replies to send."""
        kind = msg.get_type()
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        fn = {
            "MISSION_COUNT": self._on_count,
            "MISSION_ITEM_INT": self._on_item,
            "MISSION_ITEM": self._on_item,
            "MISSION_REQUEST_LIST": self._on_request_list,
            "MISSION_REQUEST_INT": self._on_request,
            "MISSION_REQUEST": self._on_request,
            "MISSION_ACK": self._on_ack,
            "MISSION_CLEAR_ALL": self._on_clear,
        }.get(kind)
        if fn is None:
            return []
        return self._expire(now) + fn(msg, peer, now)

    def _expire(self, now: float) -> list:
        """Abandon an upload without progress for ``timeout_s`` (its owner gets CANCELLED)."""
        up = self.upload
        if up is None or now - up.last_progress < self.timeout_s:
            return []
        log.warning(
            "%s upload from %s abandoned after %.1f s without progress (%d/%d items); previous list kept",
            TYPE_NAMES[up.mission_type], up.peer, now - up.last_progress, up.next_seq, up.count,
        )
        self.upload = None
        return [self._ack(up.peer, mavlink.MAV_MISSION_OPERATION_CANCELLED, up.mission_type)]

    def _end(self, up: _Upload, result: int, *mission_types: int) -> list:
        """End ``up`` with an error MISSION_ACK to its owner for each of ``mission_types``."""
        self.upload = None
        return [self._ack(up.peer, result, t) for t in dict.fromkeys(mission_types)]

    def tick(self, now: float) -> list:
        """Re-request the expected item or abandon a stalled upload."""
        up = self.upload
        if up is None:
            return []
        if now - up.last_progress >= self.timeout_s:
            return self._expire(now)
        if now - up.last_request >= self.retry_s:
            log.debug("re-requesting item %d from %s", up.next_seq, up.peer)
            return [self._request(up, now)]
        return []

    # ---------------------------------------------------------------- upload
    def _on_count(self, msg, peer: Peer, now: float) -> list:
        mtype = self._mtype(msg)
        count = int(msg.count)
        if mtype not in TYPES:
            log.info("MISSION_COUNT for unsupported mission_type %d from %s refused", mtype, peer)
            return [self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mtype)]
        up = self.upload  # a stalled one was expired by handle()
        if up is not None and up.peer != peer:
            log.warning("MISSION_COUNT from %s refused (MAV_MISSION_DENIED): %s upload from %s in progress",
                        peer, TYPE_NAMES[up.mission_type], up.peer)
            return [self._ack(peer, mavlink.MAV_MISSION_DENIED, mtype)]
        if up is not None:
            if up.mission_type == mtype and up.count == count and up.next_seq == 0:
                return [self._request(up, now)]  # repeated COUNT: our first request was probably lost
            # The owner's id starts another upload over its own: either a second writer with the
            # same id or a restarted client.  No later item can be attributed, so end it.
            log.warning("MISSION_COUNT %d (%s) from %s during its %s upload at item %d/%d: upload ended "
                        "(MAV_MISSION_ERROR), previous list kept", count, TYPE_NAMES[mtype], peer,
                        TYPE_NAMES[up.mission_type], up.next_seq, up.count)
            return self._end(up, mavlink.MAV_MISSION_ERROR, up.mission_type, mtype)
        if count > self.max_items:
            log.info("upload of %d %s items refused: at most %d", count, TYPE_NAMES[mtype], self.max_items)
            return [self._ack(peer, mavlink.MAV_MISSION_NO_SPACE, mtype)]
        if count == 0:
            self._replace(mtype, [])
            log.info("empty %s uploaded by %s: %s cleared", TYPE_NAMES[mtype], peer, TYPE_NAMES[mtype])
            return [self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, mtype)]
        self._done = None
        self.upload = _Upload(peer, mtype, count, started=now, last_progress=now)
        log.info("%s upload of %d items from %s started", TYPE_NAMES[mtype], count, peer)
        return [self._request(self.upload, now)]

    def _on_item(self, msg, peer: Peer, now: float) -> list:
        seq = int(msg.seq)
        mtype = self._mtype(msg)
        up = self.upload
        if up is None or up.peer != peer or up.mission_type != mtype:
            d = self._done
            if d is not None and d.peer == peer and d.mission_type == mtype and seq == d.last.seq and now - d.at < 30.0:
                if legacy_xy_result(msg) == mavlink.MAV_MISSION_ACCEPTED and _same_item(MissionItem.from_msg(msg), d.last):
                    return [self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, mtype)]  # our final ACK was lost
                log.warning("last %s item %d from %s repeated with different content after the upload was "
                            "accepted (two writers with one id?): not acknowledged", TYPE_NAMES[mtype], seq, peer)
                return [self._ack(peer, mavlink.MAV_MISSION_ERROR, mtype)]
            log.debug("unexpected %s seq %d from %s ignored (no upload)", msg.get_type(), seq, peer)
            return []
        if seq < up.next_seq and legacy_xy_result(msg) == mavlink.MAV_MISSION_ACCEPTED:
            if not _same_item(MissionItem.from_msg(msg), up.items[seq]):
                log.warning("%s upload from %s ended (MAV_MISSION_ERROR): item %d received twice with different "
                            "content (two writers with one id?); previous list kept", TYPE_NAMES[mtype], peer, seq)
                return self._end(up, mavlink.MAV_MISSION_ERROR, mtype)
        if seq != up.next_seq:
            log.debug("%s seq %d from %s ignored: expecting %d", msg.get_type(), seq, peer, up.next_seq)
            return []
        result = legacy_xy_result(msg)
        item = MissionItem.from_msg(msg)
        if result == mavlink.MAV_MISSION_ACCEPTED:
            result = validate(item, mtype)
        if result != mavlink.MAV_MISSION_ACCEPTED:
            name = mavlink.enums["MAV_MISSION_RESULT"][result].name
            log.warning("%s upload from %s rejected at item %d (command %d frame %d): %s; previous list kept",
                        TYPE_NAMES[mtype], peer, seq, item.command, item.frame, name)
            self.upload = None
            return [self._ack(peer, result, mtype)]
        up.items.append(item)
        up.last_progress = now
        if up.next_seq < up.count:
            return [self._request(up, now)]
        # PX4 (mavlink_mission.cpp): _transfer_current_seq = -1 on MISSION_COUNT, the seq of an
        # item with current = 1 otherwise; the navigator picks its current item from it.
        self.upload_current = next((i for i, it in enumerate(up.items) if it.current), -1)
        items = [it.with_seq(i, current=0) for i, it in enumerate(up.items)]
        self.upload = None
        self._done = _Done(peer, mtype, items[-1], now)
        self._replace(mtype, items)
        log.info("%s upload of %d items from %s accepted (%.2f s)", TYPE_NAMES[mtype], len(items), peer, now - up.started)
        return [self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, mtype)]

    def _on_ack(self, msg, peer: Peer, now: float) -> list:
        up = self.upload
        mtype = self._mtype(msg)
        if up is not None and up.peer == peer and up.mission_type == mtype and msg.type != mavlink.MAV_MISSION_ACCEPTED:
            log.info("%s upload cancelled by %s (MISSION_ACK %d); previous list kept", TYPE_NAMES[mtype], peer, msg.type)
            self.upload = None
        else:
            log.debug("MISSION_ACK %d (type %d) from %s", msg.type, mtype, peer)
        return []

    def _replace(self, mtype: int, items: list) -> None:
        if not items:
            self.upload_current = -1
        self.lists[mtype] = items
        self.on_change(mtype, items)

    # ---------------------------------------------------------------- download
    def _on_request_list(self, msg, peer: Peer, now: float) -> list:
        mtype = self._mtype(msg)
        if mtype not in TYPES:
            log.info("MISSION_REQUEST_LIST for unsupported mission_type %d refused", mtype)
            return [self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mtype)]
        if self.upload is not None:
            log.info("MISSION_REQUEST_LIST from %s ignored: upload from %s in progress", peer, self.upload.peer)
            return []
        n = len(self.lists[mtype])
        log.debug("download of %s (%d items) by %s", TYPE_NAMES[mtype], n, peer)
        return [mavlink.MAVLink_mission_count_message(peer[0], peer[1], n, mtype)]

    def _on_request(self, msg, peer: Peer, now: float) -> list:
        mtype = self._mtype(msg)
        seq = int(msg.seq)
        if self.upload is not None:
            log.debug("%s from %s ignored: upload in progress", msg.get_type(), peer)
            return []
        items = self.lists.get(mtype)
        if items is None or not 0 <= seq < len(items):
            log.info("%s for %s seq %d out of range (%d items) ignored", msg.get_type(),
                     TYPE_NAMES.get(mtype, mtype), seq, 0 if items is None else len(items))
            return []
        cur = self.get_current() if mtype == MISSION else 0
        item = items[seq]
        flag = 1 if seq == cur else 0
        if msg.get_type() == "MISSION_REQUEST_INT":
            return [item.to_msg_int(peer[0], peer[1], flag)]
        return [item.to_msg_float(peer[0], peer[1], flag)]

    # ---------------------------------------------------------------- clear
    def _on_clear(self, msg, peer: Peer, now: float) -> list:
        mtype = self._mtype(msg)
        if mtype == ALL:
            types = TYPES
        elif mtype in TYPES:
            types = (mtype,)
        else:
            return [self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mtype)]
        up = self.upload
        if up is not None:
            log.warning("MISSION_CLEAR_ALL (%s) from %s refused (MAV_MISSION_DENIED): %s upload from %s in progress",
                        "all" if mtype == ALL else TYPE_NAMES[mtype], peer, TYPE_NAMES[up.mission_type], up.peer)
            return [self._ack(peer, mavlink.MAV_MISSION_DENIED, mtype)]
        for t in types:
            self._replace(t, [])
        log.info("%s cleared by %s", "all lists" if mtype == ALL else TYPE_NAMES[mtype], peer)
        return [self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, mtype)]
