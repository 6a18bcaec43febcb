"""Ground-station services: the parameter protocol, the mission protocol and MAVLink FTP.

Parameters (GCS_Param.cpp / PX4 MavlinkParametersManager): PARAM_REQUEST_LIST, _READ
by name or index, PARAM_SET. An accepted value is broadcast on every link; a refused one
(unknown type for PX4, out of range, not finite: see params.py) is answered with the old
value on the asking link, so the ground station sees the set did not take.

Missions (mission protocol, ArduPilot GCS_MAVLINK::handle_mission_* / MissionItemProtocol):
download (MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT -> MISSION_ITEM_INT),
upload (MISSION_COUNT -> requests -> MISSION_ACK) and MISSION_CLEAR_ALL for the mission,
fence and rally lists. ArduPilot's mission always holds home as item 0. Items are stored,
not flown (AUTO is not emulated).

FTP (AP_Filesystem / MAVLink FTP): there is no file system; OpenFileRO and directory
listings are answered at once with a NAK (FileNotFound), so a ground station falls back
to the parameter list immediately instead of waiting for its timeout.
"""

from __future__ import annotations

import math
import struct
from typing import TYPE_CHECKING, Any, NamedTuple

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mock_vehicle.params import ParamError

if TYPE_CHECKING:
    from mock_vehicle.autopilot import Autopilot

MAX_ITEMS = 500
FTP_ACK, FTP_NAK = 128, 129
FTP_ERR_FAIL, FTP_ERR_UNKNOWN_COMMAND, FTP_ERR_FILE_NOT_FOUND = 1, 7, 10
FTP_READ_OPS = {3, 4, 5, 14, 15, 16}  # list, open read-only, read, CRC, burst read, list with time
FTP_WRITE_OPS = {6, 7, 8, 9, 10, 11, 12, 13}
FTP_SESSION_OPS = {1, 2}  # terminate session, reset sessions
Src = tuple[int, int]


class _Item(NamedTuple):
    """A stored mission item (x, y in 1e-7 degrees or local units, as MISSION_ITEM_INT)."""

    frame: int
    command: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float


class GcsServices:
    """Parameter, mission and FTP handling of one vehicle."""

    def __init__(self, ap: Autopilot) -> None:
        self.ap = ap
        self.items: dict[int, list[Any]] = {0: [], 1: [], 2: []}  # mission type -> items (excluding AP home)
        self._upload: dict[int, tuple[Src, int, list[Any]]] = {}  # mission type -> (source, count, received)

    def handle(self, msg: Any, link_id: int, src: Src) -> bool:
        """Handle msg if it belongs to a service; False if not."""
        handler = _HANDLERS.get(msg.get_type())
        if handler is None:
            return False
        handler(self, msg, link_id, src)
        return True

    # -- parameters --
    def param_value(self, name: str) -> Any:
        p = self.ap.params
        return mavlink.MAVLink_param_value_message(name.encode(), p.wire_value(name), p.type_of(name), len(p.names), p.index_of(name))

    def _request_list(self, msg: Any, link_id: int, src: Src) -> None:
        for name in self.ap.params.names:
            self.ap.send(self.param_value(name), link_id)

    def _request_read(self, msg: Any, link_id: int, src: Src) -> None:
        names = self.ap.params.names
        if msg.param_index >= 0:
            name = names[msg.param_index] if msg.param_index < len(names) else None
        else:
            name = msg.param_id if msg.param_id in self.ap.params else None
        if name is None:
            self.ap.counters["unknown_param"] += 1
            return
        self.ap.send(self.param_value(name), link_id)

    def _set(self, msg: Any, link_id: int, src: Src) -> None:
        ap, name = self.ap, msg.param_id
        if name not in ap.params:
            ap.counters["unknown_param"] += 1
            return
        try:
            ap.set_param(name, ap.params.from_wire(name, msg.param_value, msg.param_type))
        except ParamError:
            ap.counters["refused_param"] += 1
            ap.send(self.param_value(name), link_id)  # the old value: the set did not take
            return
        ap.send(self.param_value(name))  # a new value is broadcast on every link

    # -- missions --
    def _home_item(self) -> _Item:
        ap = self.ap
        lat = lon = alt = 0.0
        if ap.home_ned is not None:
            lat, lon, alt = ap.to_geodetic(*ap.home_ned)
        return _Item(mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT, 1, 0.0, 0.0, 0.0, 0.0,
                     int(lat * 1e7), int(lon * 1e7), alt)

    def _list(self, mission_type: int) -> list[Any] | None:
        if mission_type not in self.items:
            return None
        items = list(self.items[mission_type])
        if mission_type == 0 and self.ap.flavour.name == "ardupilot":
            items.insert(0, self._home_item())
        return items

    def _ack(self, src: Src, link_id: int, result: int, mission_type: int) -> None:
        self.ap.send(mavlink.MAVLink_mission_ack_message(src[0], src[1], result, mission_type), link_id)

    def _request_mission_list(self, msg: Any, link_id: int, src: Src) -> None:
        items = self._list(msg.mission_type)
        if items is None:
            self._ack(src, link_id, mavlink.MAV_MISSION_UNSUPPORTED, msg.mission_type)
            return
        self.ap.send(mavlink.MAVLink_mission_count_message(src[0], src[1], len(items), msg.mission_type), link_id)

    def _request_item(self, msg: Any, link_id: int, src: Src) -> None:
        items = self._list(msg.mission_type)
        if items is None or not 0 <= msg.seq < len(items):
            self._ack(src, link_id, mavlink.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type)
            return
        item = items[msg.seq]
        out = mavlink.MAVLink_mission_item_int_message(
            src[0], src[1], msg.seq, item.frame, item.command, 0, item.autocontinue, item.param1, item.param2,
            item.param3, item.param4, item.x, item.y, item.z, msg.mission_type)
        self.ap.send(out, link_id)

    def _count(self, msg: Any, link_id: int, src: Src) -> None:
        mtype = msg.mission_type
        if mtype not in self.items:
            self._ack(src, link_id, mavlink.MAV_MISSION_UNSUPPORTED, mtype)
            return
        if msg.count > MAX_ITEMS:
            self._ack(src, link_id, mavlink.MAV_MISSION_NO_SPACE, mtype)
            return
        if msg.count == 0:
            self.items[mtype] = []
            self._upload.pop(mtype, None)
            self._ack(src, link_id, mavlink.MAV_MISSION_ACCEPTED, mtype)
            return
        self._upload[mtype] = (src, msg.count, [])
        self.ap.send(mavlink.MAVLink_mission_request_int_message(src[0], src[1], 0, mtype), link_id)

    def _item(self, msg: Any, link_id: int, src: Src) -> None:
        mtype = msg.mission_type
        upload = self._upload.get(mtype)
        if upload is None or upload[0] != src:
            self._ack(src, link_id, mavlink.MAV_MISSION_DENIED, mtype)
            return
        _, count, received = upload
        if msg.seq != len(received):  # out of order: ask again for the one expected
            self.ap.send(mavlink.MAVLink_mission_request_int_message(src[0], src[1], len(received), mtype), link_id)
            return
        if msg.get_type() == "MISSION_ITEM_INT":
            x, y = msg.x, msg.y
        elif math.isfinite(msg.x) and math.isfinite(msg.y) and abs(msg.x) < 214 and abs(msg.y) < 214:
            x, y = int(msg.x * 1e7), int(msg.y * 1e7)
        else:
            del self._upload[mtype]
            self._ack(src, link_id, mavlink.MAV_MISSION_INVALID, mtype)
            return
        received.append(_Item(msg.frame, msg.command, msg.autocontinue, msg.param1, msg.param2, msg.param3,
                              msg.param4, x, y, msg.z))
        if len(received) < count:
            self.ap.send(mavlink.MAVLink_mission_request_int_message(src[0], src[1], len(received), mtype), link_id)
            return
        del self._upload[mtype]
        keep = received[1:] if mtype == 0 and self.ap.flavour.name == "ardupilot" else received  # item 0 is home
        self.items[mtype] = keep
        self._ack(src, link_id, mavlink.MAV_MISSION_ACCEPTED, mtype)

    def _clear(self, msg: Any, link_id: int, src: Src) -> None:
        mtype = msg.mission_type
        if mtype == mavlink.MAV_MISSION_TYPE_ALL:
            for key in self.items:
                self.items[key] = []
        elif mtype in self.items:
            self.items[mtype] = []
        else:
            self._ack(src, link_id, mavlink.MAV_MISSION_UNSUPPORTED, mtype)
            return
        self._ack(src, link_id, mavlink.MAV_MISSION_ACCEPTED, mtype)

    def _mission_ack(self, msg: Any, link_id: int, src: Src) -> None:
        pass  # the ground station finished a download

    # -- FTP --
    def _ftp(self, msg: Any, link_id: int, src: Src) -> None:
        data = bytes(msg.payload)
        if len(data) < 12:
            self.ap.counters["ignored_message"] += 1
            return
        seq, session, opcode = struct.unpack_from("<HBB", data)
        if opcode in FTP_SESSION_OPS:
            reply, payload = FTP_ACK, b""
        elif opcode in FTP_READ_OPS:
            reply, payload = FTP_NAK, bytes([FTP_ERR_FILE_NOT_FOUND])
        elif opcode in FTP_WRITE_OPS:
            reply, payload = FTP_NAK, bytes([FTP_ERR_FAIL])
        else:
            reply, payload = FTP_NAK, bytes([FTP_ERR_UNKNOWN_COMMAND])
        header = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, reply, len(payload), opcode, 0, 0, 0)
        body = (header + payload).ljust(251, b"\0")
        self.ap.send(mavlink.MAVLink_file_transfer_protocol_message(0, src[0], src[1], list(body)), link_id)


_HANDLERS = {
    "PARAM_REQUEST_LIST": GcsServices._request_list,
    "PARAM_REQUEST_READ": GcsServices._request_read,
    "PARAM_SET": GcsServices._set,
    "MISSION_REQUEST_LIST": GcsServices._request_mission_list,
    "MISSION_REQUEST_INT": GcsServices._request_item,
    "MISSION_REQUEST": GcsServices._request_item,
    "MISSION_COUNT": GcsServices._count,
    "MISSION_ITEM_INT": GcsServices._item,
    "MISSION_ITEM": GcsServices._item,
    "MISSION_CLEAR_ALL": GcsServices._clear,
    "MISSION_ACK": GcsServices._mission_ack,
    "FILE_TRANSFER_PROTOCOL": GcsServices._ftp,
}
