"""OptiTrack NatNet 3.0 to 4.2 over UDP: the messages a Motive server and its clients exchange, encoded
and decoded per the layout of OptiTrack's NatNet SDK (its NatNetClient.py sample and PacketClient), in
each version (pure; the sockets live in apps/sim/natnet_server.py and blimp_core/hw/natnet_client.py).

Why our own codec instead of a client library: the bridge needs decode errors that name the field
(counted, never printed), no blocking `connect()` inside its loop, and server discovery; `natnet`
(pure Python) prints warnings, blocks in connect() with sleeps and sends a keep-alive on every poll;
`motioncapture` exposes no timestamps and blocks holding the GIL when the server is silent. The
emulator needs the encoder anyway. tests/natnet_sdk.py builds frames from the SDK's layout by separate
code, and the third-party clients read our 3.1 stream: that is what makes these bytes right.

Every message: u16 id, u16 payload length, little-endian. What changes with the version (the version
of the stream: SERVERINFO's NatNet version, or the one asked for with "Bitstream,x.y"):
- 4.0: the frame suffix adds a precision timestamp (u32 seconds, u32 fraction) after the three u64
  stamps (the SDK's samples disagree on 4.0, so its presence is read from the suffix's length there);
  rigid body descriptions carry their markers' names.
- 4.1: every frame section (marker sets, legacy markers, rigid bodies, skeletons, assets, labeled
  markers, force plates, devices) starts with its count and its size in bytes, and every MODELDEF
  dataset with its size after its type; an assets section comes after the skeletons. A section or
  dataset whose size does not match what it holds is refused, naming it.
- 4.2: rigid body descriptions carry an orientation (4 floats) after the position offset.
A 3.x decoder fed 4.1 bytes fails at the first marker-set count or decodes silently wrong: the version
must be known before the first frame is read.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

CONNECT, SERVERINFO, REQUEST, RESPONSE, REQUEST_MODELDEF, MODELDEF = 0, 1, 2, 3, 4, 5
REQUEST_FRAMEOFDATA, FRAMEOFDATA, MESSAGESTRING, DISCONNECT, KEEPALIVE = 6, 7, 8, 9, 10
NATNET_VERSION = (3, 1, 0, 0)  # what the emulator announces by default (the third-party clients read it)
VERSIONS = ((3, 0), (3, 1), (4, 0), (4, 1), (4, 2))  # the layouts decoded here; a later 4.x reads as 4.2
DEFAULT_COMMAND_PORT, DEFAULT_DATA_PORT = 1510, 1511
DEFAULT_MULTICAST_GROUP = "239.255.42.99"
TRACKING_VALID = 0x01  # bit 0 of a rigid body's params
HEADER = struct.Struct("<HH")
SERVERINFO_BODY = struct.Struct("<256s4B4BQH?4B")
RIGID_BODY = struct.Struct("<i3f4ffh")
FRAME_SUFFIX = struct.Struct("<IIdQQQhi")  # timecode, subframe, timestamp, 3 x u64 stamps, params, end
PRECISION = struct.Struct("<II")  # 4.0 and later: precision timestamp seconds, fraction (in the suffix)
MODELS_CHANGED = 0x02  # bit 1 of the frame suffix's params: Motive's tracked models changed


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
    markers: tuple[tuple[float, float, float], ...] = ()  # marker offsets (3.0 and later)
    marker_names: tuple[str, ...] = ()  # 4.0 and later
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)  # 4.2 and later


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
    precision: tuple[int, int] = (0, 0)  # 4.x: precision timestamp (seconds, fraction)
    models_changed: bool = False  # the suffix says Motive's tracked models changed: ask for MODELDEF again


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

    def skip(self, n: int, name: str) -> None:
        if not 0 <= n <= len(self.data) - self.pos:
            raise NatNetError(f"{self.what}.{name}: {n} bytes to skip, {len(self.data) - self.pos} remain")
        self.pos += n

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
    if natnet_version[0] not in (3, 4):
        raise NatNetError(f"serverinfo.natnet_version: {'.'.join(map(str, natnet_version))}; this client reads "
                          "NatNet 3.0 to 4.2 (Motive 2.x and 3.x)")
    return ServerInfo(name.split(b"\0")[0].decode("utf-8", "replace"), app_version, natnet_version, frequency,
                      data_port, multicast, ".".join(map(str, group)))


def layout(version) -> tuple[int, int]:
    """(major, minor) of the layout a stream of `version` uses."""
    major, minor = int(version[0]), int(version[1])
    if (major, minor) < (3, 0) or major > 4:
        raise NatNetError(f"natnet version {major}.{minor}: this client reads NatNet 3.0 to 4.2")
    return (4, 2) if (major, minor) > (4, 2) else (major, minor)


def _sized(version) -> bool:
    return layout(version) >= (4, 1)


def request(command: str) -> bytes:
    """A NAT_REQUEST carrying a command string, e.g. "Bitstream,4.1" (unicast, on the command port)."""
    return message(REQUEST, command.encode() + b"\0")


def _rigid_body_def_bytes(b: RigidBodyDef, version) -> bytes:
    v = layout(version)
    out = bytearray(_cstr(b.name) + struct.pack("<ii3f", b.id, b.parent, *b.offset))
    if v >= (4, 2):
        out += struct.pack("<4f", *b.orientation)
    out += struct.pack("<i", len(b.markers))
    for m in b.markers:
        out += struct.pack("<3f", *m)
    out += struct.pack(f"<{len(b.markers)}i", *range(1, len(b.markers) + 1))  # active labels
    if v >= (4, 0):
        names = b.marker_names or tuple(f"Marker{i + 1}" for i in range(len(b.markers)))
        for n in names:
            out += _cstr(n)
    return bytes(out)


def encode_modeldef(bodies: list[RigidBodyDef], version=NATNET_VERSION) -> bytes:
    out = bytearray(struct.pack("<i", len(bodies)))
    for b in bodies:
        data = _rigid_body_def_bytes(b, version)
        out += struct.pack("<i", 1) + (struct.pack("<i", len(data)) if _sized(version) else b"") + data
    return message(MODELDEF, bytes(out))


def _rigid_body_def(r: _Reader, version, where: str) -> RigidBodyDef:
    v = layout(version)
    name = r.cstr(f"{where}.name")
    body_id, parent, ox, oy, oz = r.unpack("ii3f", f"{where}.id")
    orientation = r.unpack("4f", f"{where}.orientation") if v >= (4, 2) else (0.0, 0.0, 0.0, 1.0)
    n = r.count(f"{where}.markers")
    flat = r.unpack(f"{3 * n}f", f"{where}.marker_offsets")
    r.unpack(f"{n}i", f"{where}.marker_labels")
    names = tuple(r.cstr(f"{where}.marker_name[{j}]") for j in range(n)) if v >= (4, 0) else ()
    return RigidBodyDef(name, body_id, parent, (ox, oy, oz), tuple(tuple(flat[3 * j:3 * j + 3]) for j in range(n)),
                        names, tuple(orientation))


def _skip_description(r: _Reader, kind: int, version, where: str) -> None:
    """Read past a dataset that is not a rigid body (3.x gives no size to skip by)."""
    if kind == 0:  # marker set: name, n, n names
        r.cstr(f"{where}.name")
        for j in range(r.count(f"{where}.markers")):
            r.cstr(f"{where}.marker_name[{j}]")
    elif kind == 2:  # skeleton: name, id, its bones as rigid body descriptions
        r.cstr(f"{where}.name")
        r.unpack("i", f"{where}.id")
        for j in range(r.count(f"{where}.bones")):
            _rigid_body_def(r, version, f"{where}.bone[{j}]")
    elif kind == 3:  # force plate: id, serial, width, length, origin, 12x12 calibration, 4 corners, 2 types
        r.unpack("i", f"{where}.id")
        r.cstr(f"{where}.serial")
        r.unpack(f"{2 + 3 + 144 + 12}f2i", f"{where}.geometry")
        for j in range(r.count(f"{where}.channels")):
            r.cstr(f"{where}.channel_name[{j}]")
    elif kind == 4:  # device: id, name, serial, type, channel data type, channel names
        r.unpack("i", f"{where}.id")
        r.cstr(f"{where}.name")
        r.cstr(f"{where}.serial")
        r.unpack("2i", f"{where}.types")
        for j in range(r.count(f"{where}.channels")):
            r.cstr(f"{where}.channel_name[{j}]")
    elif kind == 5:  # camera: name, position, orientation
        r.cstr(f"{where}.name")
        r.unpack("7f", f"{where}.pose")
    elif kind == 6:  # asset (4.1): name, type, id, rigid bodies, markers (name, id, position, size, params)
        r.cstr(f"{where}.name")
        r.unpack("2i", f"{where}.type")
        for j in range(r.count(f"{where}.rigid_bodies")):
            _rigid_body_def(r, version, f"{where}.rigid_body[{j}]")
        for j in range(r.count(f"{where}.markers")):
            r.cstr(f"{where}.marker[{j}].name")
            r.unpack("i3ffh", f"{where}.marker[{j}]")
    else:
        raise NatNetError(f"{where}.type: {kind} is not a NatNet description type (0..6)")


def decode_modeldef(payload: bytes, version=NATNET_VERSION) -> list[RigidBodyDef]:
    """The rigid bodies of a MODELDEF (the bones of skeletons and assets are not among them); every other
    dataset is read past (3.x) or skipped by its size and checked (4.1+)."""
    r = _Reader(payload, "modeldef")
    bodies = []
    for i in range(r.count("datasets")):
        (kind,) = r.unpack("i", f"dataset[{i}].type")
        where = f"dataset[{i}]"
        size = None
        if _sized(version):
            (size,) = r.unpack("i", f"{where}.size")
            if not 0 <= size <= len(payload) - r.pos:
                raise NatNetError(f"modeldef.{where}.size: {size} bytes, {len(payload) - r.pos} remain")
        start = r.pos
        if kind == 1:
            bodies.append(_rigid_body_def(r, version, f"rigid_body[{i}]"))
        elif size is not None:
            r.skip(size, f"{where}.data")  # not ours to read: its size says where the next one starts
        else:
            _skip_description(r, kind, version, where)
        if size is not None and r.pos - start != size:
            raise NatNetError(f"modeldef.{where}: its size field says {size} bytes, its contents take {r.pos - start}")
    if r.pos != len(payload):
        raise NatNetError(f"modeldef: {len(payload) - r.pos} bytes after the last dataset")
    return bodies


# ---------------------------------------------------------------- frames of data



def _section_bytes(items: list[bytes], version) -> bytes:
    """A frame section: its count, its size in bytes (4.1+), its items."""
    body = b"".join(items)
    return struct.pack("<i", len(items)) + (struct.pack("<i", len(body)) if _sized(version) else b"") + body


def encode_frame(frame: Frame, version=NATNET_VERSION) -> bytes:
    v = layout(version)
    out = bytearray(struct.pack("<i", frame.number))
    out += _section_bytes([], version)  # marker sets
    out += _section_bytes([struct.pack("<3f", *p) for p in frame.unlabeled], version)  # legacy markers
    out += _section_bytes([RIGID_BODY.pack(b.id, *b.position, *b.quaternion, b.mean_error,
                                           TRACKING_VALID if b.tracking_valid else 0) for b in frame.rigid_bodies],
                          version)
    out += _section_bytes([], version)  # skeletons
    if v >= (4, 1):
        out += _section_bytes([], version)  # assets
    for _ in range(3):  # labeled markers, force plates, devices
        out += _section_bytes([], version)
    params = MODELS_CHANGED if frame.models_changed else 0
    if v >= (4, 0):
        out += struct.pack("<IIdQQQ", frame.timecode, frame.subframe, frame.timestamp, frame.mid_exposure,
                           frame.received, frame.transmit) + PRECISION.pack(*frame.precision) + struct.pack("<hi",
                                                                                                           params, 0)
    else:
        out += FRAME_SUFFIX.pack(frame.timecode, frame.subframe, frame.timestamp, frame.mid_exposure, frame.received,
                                 frame.transmit, params, 0)
    return message(FRAMEOFDATA, bytes(out))


def _rigid_body(r: _Reader, where: str) -> RigidBody:
    body_id, x, y, z, qx, qy, qz, qw, error, params = r.unpack(RIGID_BODY, where)
    valid = bool(params & TRACKING_VALID)
    if valid:  # an untracked body may carry anything; a tracked one must be a pose
        _finite((x, y, z, qx, qy, qz, qw), f"frame.{where}.pose")
        norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        if abs(norm - 1.0) > 1e-3:
            raise NatNetError(f"frame.{where}.quaternion: norm {norm:.6f} is not 1")
    return RigidBody(body_id, (x, y, z), (qx, qy, qz, qw), error, valid)


def _channels(r: _Reader, where: str) -> None:
    """A force plate or device: id, channels, each its frames of floats."""
    r.unpack("i", f"{where}.id")
    for c in range(r.count(f"{where}.channels", limit=256)):
        n = r.count(f"{where}.channel[{c}].frames", limit=1024)
        r.unpack(f"{n}f", f"{where}.channel[{c}].data")


def decode_frame(payload: bytes, version=NATNET_VERSION) -> Frame:
    """One FRAMEOFDATA in the layout of `version`. In 4.1+ each section is checked against its size;
    the sections the bridge does not use are skipped by it."""
    v = layout(version)
    sized = v >= (4, 1)
    r = _Reader(payload, "frame")
    (number,) = r.unpack("i", "number")
    out: dict = {"rigid_bodies": [], "unlabeled": []}

    def section(name: str, read_item, needed: bool = False, limit: int = 10000) -> None:
        n = r.count(name, limit)
        size = None
        if sized:
            (size,) = r.unpack("i", f"{name}.size")
            if not 0 <= size <= len(payload) - r.pos:
                raise NatNetError(f"frame.{name}.size: {size} bytes, {len(payload) - r.pos} remain")
            if not needed:
                r.skip(size, name)
                return
        start = r.pos
        for i in range(n):
            read_item(i)
        if size is not None and r.pos - start != size:
            raise NatNetError(f"frame.{name}: its size field says {size} bytes, its {n} items take {r.pos - start}")

    def marker_set(i):
        r.cstr(f"marker_set[{i}].name")
        n = r.count(f"marker_set[{i}].markers")
        r.unpack(f"{3 * n}f", f"marker_set[{i}].positions")

    def skeleton(i):
        r.unpack("i", f"skeleton[{i}].id")
        for j in range(r.count(f"skeleton[{i}].rigid_bodies")):
            r.unpack(RIGID_BODY, f"skeleton[{i}].rigid_body[{j}]")

    def asset(i):
        r.unpack("i", f"asset[{i}].id")
        for j in range(r.count(f"asset[{i}].rigid_bodies")):
            r.unpack(RIGID_BODY, f"asset[{i}].rigid_body[{j}]")
        for j in range(r.count(f"asset[{i}].markers")):
            r.unpack("i3ffhf", f"asset[{i}].marker[{j}]")

    section("marker_sets", marker_set)
    section("unlabeled_markers", lambda i: out["unlabeled"].append(r.unpack("3f", f"unlabeled_marker[{i}]")),
            needed=True)
    section("rigid_bodies", lambda i: out["rigid_bodies"].append(_rigid_body(r, f"rigid_body[{i}]")), needed=True)
    section("skeletons", skeleton)
    if v >= (4, 1):
        section("assets", asset)
    section("labeled_markers", lambda i: r.unpack("i3ffhf", f"labeled_marker[{i}]"))
    section("force_plates", lambda i: _channels(r, f"force_plate[{i}]"), limit=64)
    section("devices", lambda i: _channels(r, f"device[{i}]"), limit=64)
    left = len(payload) - r.pos
    precise = v >= (4, 1) or (v == (4, 0) and left == FRAME_SUFFIX.size + PRECISION.size)
    want = FRAME_SUFFIX.size + (PRECISION.size if precise else 0)
    if left != want:
        raise NatNetError(f"frame.suffix: {left} bytes after the devices, a NatNet {v[0]}.{v[1]} suffix has {want}")
    timecode, subframe, timestamp, mid, received, transmit = r.unpack("IIdQQQ", "suffix")
    precision = r.unpack(PRECISION, "suffix.precision_timestamp") if precise else (0, 0)
    params, _ = r.unpack("hi", "suffix.params")
    _finite((timestamp,), "frame.timestamp")
    return Frame(number, tuple(out["rigid_bodies"]), timestamp, mid, received, transmit, timecode, subframe,
                 tuple(tuple(p) for p in out["unlabeled"]), tuple(precision), bool(params & MODELS_CHANGED))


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
