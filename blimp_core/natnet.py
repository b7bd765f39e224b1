"""OptiTrack NatNet 3.1 over UDP: the messages a Motive server and its clients exchange, encoded and
decoded (pure; the sockets live in apps/natnet_server.py and apps/natnet_client.py).

Why our own codec instead of a client library: the bridge needs decode errors that name the field
(counted, never printed), no blocking `connect()` inside its loop, and server discovery; `natnet`
(pure Python) prints warnings, blocks in connect() with sleeps and sends a keep-alive on every poll;
`motioncapture` exposes no timestamps and blocks holding the GIL when the server is silent. The
format is small (NOTES-protocols.md), and the emulator needs the encoder anyway; the tests check these
bytes against both third-party clients, which is what makes them right.

Every message: u16 id, u16 payload length, little-endian. Version 3.1.0.0 is announced: the only one
where `natnet`, libmotioncapture and NaturalPoint's sample parse the same bytes.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

CONNECT, SERVERINFO, REQUEST, RESPONSE, REQUEST_MODELDEF, MODELDEF = 0, 1, 2, 3, 4, 5
REQUEST_FRAMEOFDATA, FRAMEOFDATA, MESSAGESTRING, DISCONNECT, KEEPALIVE = 6, 7, 8, 9, 10
NATNET_VERSION = (3, 1, 0, 0)
DEFAULT_COMMAND_PORT, DEFAULT_DATA_PORT = 1510, 1511
DEFAULT_MULTICAST_GROUP = "239.255.42.99"
TRACKING_VALID = 0x01  # bit 0 of a rigid body's params
HEADER = struct.Struct("<HH")
SERVERINFO_BODY = struct.Struct("<256s4B4BQH?4B")
RIGID_BODY = struct.Struct("<i3f4ffh")
FRAME_SUFFIX = struct.Struct("<IIdQQQhi")  # timecode, subframe, timestamp, 3 x u64 stamps, params, end


class NatNetError(ValueError):
    """A NatNet message that must not become a pose; the reason names the message and the field."""


@dataclass(frozen=True)
class ServerInfo:
    app_name: str
    app_version: tuple[int, int, int, int]
    natnet_version: tuple[int, int, int, int]
    clock_frequency: int  # ticks per second of the u64 stamps
    data_port: int
    multicast: bool
    multicast_group: str


@dataclass(frozen=True)
class RigidBodyDef:
    name: str
    id: int
    parent: int = -1
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # zero: libmotioncapture adds it to positions


@dataclass(frozen=True)
class RigidBody:
    id: int
    position: tuple[float, float, float]  # in Motive's axes (see to_world)
    quaternion: tuple[float, float, float, float]  # qx, qy, qz, qw
    mean_error: float = 0.0
    tracking_valid: bool = True


@dataclass(frozen=True)
class Frame:
    number: int
    rigid_bodies: tuple[RigidBody, ...]
    timestamp: float  # s, Motive's clock: the time of the camera frame
    mid_exposure: int = 0  # ticks of ServerInfo.clock_frequency
    received: int = 0
    transmit: int = 0
    timecode: int = 0
    subframe: int = 0
    unlabeled: tuple[tuple[float, float, float], ...] = field(default=())


# ---------------------------------------------------------------- message framing


def message(message_id: int, payload: bytes = b"") -> bytes:
    return HEADER.pack(message_id, len(payload)) + payload


def split_message(data: bytes) -> tuple[int, bytes]:
    """(message id, payload) of one datagram; NatNetError if the header and the size disagree."""
    if len(data) < HEADER.size:
        raise NatNetError(f"message: {len(data)} bytes, shorter than the 4-byte header")
    message_id, length = HEADER.unpack_from(data)
    if len(data) - HEADER.size != length:
        raise NatNetError(f"message {message_id}: length field {length} but {len(data) - HEADER.size} payload bytes")
    return message_id, data[HEADER.size:]


class _Reader:
    """Little-endian reads over one payload; running off the end names the field being read."""

    def __init__(self, data: bytes, what: str):
        self.data, self.pos, self.what = data, 0, what

    def unpack(self, fmt: struct.Struct | str, name: str) -> tuple:
        s = fmt if isinstance(fmt, struct.Struct) else struct.Struct("<" + fmt)
        if self.pos + s.size > len(self.data):
            raise NatNetError(f"{self.what}.{name}: truncated at byte {self.pos} of {len(self.data)}")
        values = s.unpack_from(self.data, self.pos)
        self.pos += s.size
        return values

    def count(self, name: str, limit: int = 10000) -> int:
        (n,) = self.unpack("i", name)
        if not 0 <= n <= limit:
            raise NatNetError(f"{self.what}.{name}: count {n} is out of range 0..{limit}")
        return n

    def cstr(self, name: str) -> str:
        end = self.data.find(b"\0", self.pos)
        if end < 0:
            raise NatNetError(f"{self.what}.{name}: string without its terminating NUL")
        text = self.data[self.pos:end].decode("utf-8", "replace")
        self.pos = end + 1
        return text


def _cstr(text: str) -> bytes:
    return text.encode() + b"\0"


def _finite(values, where: str) -> None:
    if not all(math.isfinite(v) for v in values):
        raise NatNetError(f"{where}: not a finite number ({values})")


# ---------------------------------------------------------------- server info, model definitions


def encode_serverinfo(info: ServerInfo) -> bytes:
    group = tuple(int(p) for p in info.multicast_group.split("."))
    return message(SERVERINFO, SERVERINFO_BODY.pack(info.app_name.encode()[:255], *info.app_version,
                                                    *info.natnet_version, info.clock_frequency, info.data_port,
                                                    info.multicast, *group))


def decode_serverinfo(payload: bytes) -> ServerInfo:
    if len(payload) != SERVERINFO_BODY.size:
        raise NatNetError(f"serverinfo: {len(payload)} bytes, expected {SERVERINFO_BODY.size}")
    name, *rest = SERVERINFO_BODY.unpack(payload)
    app_version, natnet_version = tuple(rest[0:4]), tuple(rest[4:8])
    frequency, data_port, multicast, *group = rest[8:]
    if natnet_version[0] != 3:
        raise NatNetError(f"serverinfo.natnet_version: {'.'.join(map(str, natnet_version))}; this client speaks "
                          f"NatNet 3.x (set Motive's streaming 'Bitstream' to 3.1)")
    return ServerInfo(name.split(b"\0")[0].decode("utf-8", "replace"), app_version, natnet_version, frequency,
                      data_port, multicast, ".".join(map(str, group)))


def encode_modeldef(bodies: list[RigidBodyDef]) -> bytes:
    out = bytearray(struct.pack("<i", len(bodies)))
    for b in bodies:
        out += struct.pack("<i", 1) + _cstr(b.name) + struct.pack("<ii3fi", b.id, b.parent, *b.offset, 0)
    return message(MODELDEF, bytes(out))


def decode_modeldef(payload: bytes) -> list[RigidBodyDef]:
    """The rigid bodies of a MODELDEF (other dataset types are skipped where 3.x allows it)."""
    r = _Reader(payload, "modeldef")
    bodies = []
    for i in range(r.count("datasets")):
        (kind,) = r.unpack("i", f"dataset[{i}].type")
        if kind == 0:  # marker set: name, n, n names
            r.cstr("markerset.name")
            for _ in range(r.count("markerset.markers")):
                r.cstr("markerset.marker_name")
        elif kind == 1:
            name = r.cstr(f"rigid_body[{i}].name")
            body_id, parent, ox, oy, oz = r.unpack("ii3f", f"rigid_body[{i}].id")
            n = r.count(f"rigid_body[{i}].markers")
            r.unpack(f"{3 * n}f{n}i", f"rigid_body[{i}].marker_data")
            bodies.append(RigidBodyDef(name, body_id, parent, (ox, oy, oz)))
        else:
            break  # skeletons and others: NatNet 3 gives no size to skip them by; rigid bodies come first
    return bodies


# ---------------------------------------------------------------- frames of data


def encode_frame(frame: Frame) -> bytes:
    out = bytearray(struct.pack("<ii", frame.number, 0))  # no marker sets
    out += struct.pack("<i", len(frame.unlabeled))
    for p in frame.unlabeled:
        out += struct.pack("<3f", *p)
    out += struct.pack("<i", len(frame.rigid_bodies))
    for b in frame.rigid_bodies:
        out += RIGID_BODY.pack(b.id, *b.position, *b.quaternion, b.mean_error,
                               TRACKING_VALID if b.tracking_valid else 0)
    out += struct.pack("<iiii", 0, 0, 0, 0)  # skeletons, labeled markers, force plates, devices
    out += FRAME_SUFFIX.pack(frame.timecode, frame.subframe, frame.timestamp, frame.mid_exposure, frame.received,
                             frame.transmit, 0, 0)
    return message(FRAMEOFDATA, bytes(out))


def decode_frame(payload: bytes) -> Frame:
    r = _Reader(payload, "frame")
    (number,) = r.unpack("i", "number")
    for i in range(r.count("marker_sets")):
        r.cstr(f"marker_set[{i}].name")
        n = r.count(f"marker_set[{i}].markers")
        r.unpack(f"{3 * n}f", f"marker_set[{i}].positions")
    n = r.count("unlabeled_markers")
    flat = r.unpack(f"{3 * n}f", "unlabeled_markers.positions")
    unlabeled = tuple(tuple(flat[3 * j:3 * j + 3]) for j in range(n))
    bodies = []
    for i in range(r.count("rigid_bodies")):
        body_id, x, y, z, qx, qy, qz, qw, error, params = r.unpack(RIGID_BODY, f"rigid_body[{i}]")
        valid = bool(params & TRACKING_VALID)
        if valid:  # an untracked body may carry anything; a tracked one must be a pose
            _finite((x, y, z, qx, qy, qz, qw), f"frame.rigid_body[{i}].pose")
            norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
            if abs(norm - 1.0) > 1e-3:
                raise NatNetError(f"frame.rigid_body[{i}].quaternion: norm {norm:.6f} is not 1")
        bodies.append(RigidBody(body_id, (x, y, z), (qx, qy, qz, qw), error, valid))
    for i in range(r.count("skeletons")):
        r.unpack("i", f"skeleton[{i}].id")
        n = r.count(f"skeleton[{i}].rigid_bodies")
        r.unpack("".join(["i3f4ffh"] * n), f"skeleton[{i}].bodies")
    n = r.count("labeled_markers")
    r.unpack("".join(["i3ffhf"] * n), "labeled_markers")
    for what in ("force_plates", "devices"):
        for i in range(r.count(what, limit=64)):
            r.unpack("i", f"{what}[{i}].id")
            for c in range(r.count(f"{what}[{i}].channels", limit=256)):
                r.unpack(f"{r.count(f'{what}[{i}].channel[{c}].frames', limit=1024)}f", f"{what}[{i}].data")
    timecode, subframe, timestamp, mid, received, transmit, _, _ = r.unpack(FRAME_SUFFIX, "suffix")
    _finite((timestamp,), "frame.timestamp")
    return Frame(number, tuple(bodies), timestamp, mid, received, transmit, timecode, subframe, unlabeled)


# ---------------------------------------------------------------- axes


def to_world(position, quaternion, up_axis: str):
    """Motive's axes to the world frame (x forward, y left, z up). Y-up (Motive's default): the
    ground is Motive's x-z plane, so world = (x, -z, y); Z-up: the same axes. Rotations map the
    same way (a proper rotation, so the quaternion's vector part maps like a position)."""
    if up_axis == "z":
        return tuple(position), tuple(quaternion)
    if up_axis != "y":
        raise ValueError(f"up_axis {up_axis!r}: expected 'y' or 'z'")
    (x, y, z), (qx, qy, qz, qw) = position, quaternion
    return (x, -z, y), (qx, -qz, qy, qw)


def from_world(position, quaternion, up_axis: str):
    """The inverse of to_world (what an emulated Motive streams)."""
    if up_axis == "z":
        return tuple(position), tuple(quaternion)
    if up_axis != "y":
        raise ValueError(f"up_axis {up_axis!r}: expected 'y' or 'z'")
    (x, y, z), (qx, qy, qz, qw) = position, quaternion
    return (x, z, -y), (qx, qz, -qy, qw)
