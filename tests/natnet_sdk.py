"""NatNet messages built from the layout of OptiTrack's NatNet SDK (its NatNetClient.py sample, the
reading order of __unpack_mocap_data and __unpack_data_descriptions), written apart from
blimp_core/hw/natnet.py so that the tests do not check our decoder against itself.

One function per SDK unpack routine, read in reverse: what the routine reads, in its order, under the
same version conditions (`major`, `minor` as the sample has them). The content is rich on purpose:
several rigid bodies (one untracked), marker sets, legacy markers, a skeleton, an asset (4.1+),
labeled markers, a force plate and a device.
"""

from __future__ import annotations

import struct


def i32(v: int) -> bytes:
    return struct.pack("<i", v)


def f32s(*v: float) -> bytes:
    return struct.pack(f"<{len(v)}f", *v)


def text(s: str) -> bytes:
    return s.encode() + b"\0"


def data_size(payload: bytes, major: int, minor: int) -> bytes:
    """__unpack_data_size: a byte count only from 4.1."""
    return i32(len(payload)) if (major == 4 and minor > 0) or major > 4 else b""


def counted(items: list[bytes], major: int, minor: int) -> bytes:
    body = b"".join(items)
    return i32(len(items)) + data_size(body, major, minor) + body


def rigid_body(body_id: int, pos, rot, error: float, valid: bool) -> bytes:
    """__unpack_rigid_body for 3.0+: id, position, orientation, mean marker error, params (bit 0 valid)."""
    return i32(body_id) + f32s(*pos) + f32s(*rot) + f32s(error) + struct.pack("<h", 1 if valid else 0)


BODIES = [  # (id, position, quaternion xyzw, tracking valid)
    (3, (0.25, 1.5, -0.75), (0.0, 0.38268343, 0.0, 0.92387953), True),
    (7, (-1.0, 2.0, 0.5), (0.0, 0.0, 0.0, 1.0), True),
    (9, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), False),  # not tracked: Motive sends zeros
]


def frame(major: int, minor: int, number: int = 1234, timestamp: float = 98.765, models_changed: bool = False,
          precision: bool | None = None, rich: bool = True) -> bytes:
    """A whole FRAMEOFDATA message (header included). precision: the 4.x precision timestamp in the suffix
    (default: from 4.0, as the SDK 4.1 sample reads it; the 4.2 sample skips it on 4.0)."""
    out = i32(number)
    # marker sets: name, count, positions
    sets = [text("blimp") + i32(2) + f32s(0.1, 0.2, 0.3, 0.4, 0.5, 0.6), text("all") + i32(1) + f32s(1, 2, 3)]
    out += counted(sets if rich else [], major, minor)
    # legacy "other" markers
    out += counted([f32s(5.0, 6.0, 7.0), f32s(8.0, 9.0, 10.0)] if rich else [], major, minor)
    out += counted([rigid_body(b[0], b[1], b[2], 0.0004, b[3]) for b in BODIES], major, minor)
    # skeletons: id, bone count, bones as rigid bodies
    bones = [rigid_body(100 + j, (j, j, j), (0.0, 0.0, 0.0, 1.0), 0.001, True) for j in range(3)]
    out += counted([i32(2) + i32(len(bones)) + b"".join(bones)] if rich else [], major, minor)
    if (major == 4 and minor > 0) or major > 4:  # assets: id, rigid bodies, markers (id, pos, size, params, residual)
        asset_marker = i32(1) + f32s(0.1, 0.1, 0.1) + f32s(0.014) + struct.pack("<h", 0) + f32s(0.0002)
        asset = (i32(40) + i32(1) + rigid_body(41, (1, 1, 1), (0.0, 0.0, 0.0, 1.0), 0.0, True)
                 + i32(2) + asset_marker + asset_marker)
        out += counted([asset] if rich else [], major, minor)
    # labeled markers: id, position, size, params (2.6+), residual (3.0+)
    labeled = [i32((3 << 16) | j) + f32s(0.1 * j, 0.2, 0.3) + f32s(0.012) + struct.pack("<h", 4) + f32s(0.0001)
               for j in range(4)]
    out += counted(labeled if rich else [], major, minor)
    # force plates and devices: id, channel count, per channel: frame count, frames
    channels = i32(2) + i32(3) + f32s(1.0, 2.0, 3.0) + i32(1) + f32s(4.0)
    out += counted([i32(1) + channels] if rich else [], major, minor)
    out += counted([i32(5) + channels, i32(6) + i32(0)] if rich else [], major, minor)
    # suffix: timecode, sub, timestamp (double from 2.7), three u64 stamps (3.0+), precision (4.x), params
    out += struct.pack("<II", 0x01020304, 5) + struct.pack("<d", timestamp)
    out += struct.pack("<QQQ", 1_000_000, 1_000_500, 1_001_000)
    if precision if precision is not None else major >= 4:
        out += struct.pack("<II", 12345, 678)
    out += struct.pack("<h", 0x02 if models_changed else 0) + i32(0)  # params, end-of-data tag
    return struct.pack("<HH", 7, len(out)) + out


def rigid_body_description(name: str, body_id: int, major: int, minor: int, markers: int = 3) -> bytes:
    """__unpack_rigid_body_description: name, id, parent, offset, orientation (4.2+), marker count, offsets,
    active labels, names (4.0+)."""
    out = text(name) + i32(body_id) + i32(-1) + f32s(0.0, 0.0, 0.0)
    if major == 4 and minor >= 2 or major > 4:
        out += f32s(0.0, 0.0, 0.0, 1.0)
    out += i32(markers) + b"".join(f32s(0.01 * j, 0.02, 0.03) for j in range(markers))
    out += b"".join(i32(j + 1) for j in range(markers))
    if major >= 4:
        out += b"".join(text(f"{name}_m{j}") for j in range(markers))
    return out


def modeldef(major: int, minor: int, force_plate: bool = True) -> bytes:
    """A MODELDEF: a marker set, a rigid body, a skeleton, a rigid body after it, a force plate, a device, a
    camera, an asset (4.1+), each with its type and (4.1+) its size."""
    datasets = [
        (0, text("blimp") + i32(2) + text("a") + text("b")),
        (1, rigid_body_description("v1", 1, major, minor)),
        (2, text("person") + i32(2) + i32(2) + rigid_body_description("hip", 101, major, minor, 1)
         + rigid_body_description("knee", 102, major, minor, 0)),
        (1, rigid_body_description("v2", 2, major, minor, 4)),  # after the skeleton: 3.x gives no size to skip by
        # a force plate: its corners are 4 x 3 floats (the `natnet` package reads 3 x 3)
        (3, i32(1) + text("FP-1") + f32s(0.6, 0.4) + f32s(0, 0, 0) + f32s(*([0.0] * 144)) + f32s(*([0.0] * 12))
         + i32(1) + i32(1) + i32(2) + text("Fz") + text("Mx")),
        (4, i32(5) + text("daq") + text("SN-9") + i32(1) + i32(1) + i32(1) + text("ch0")),
        (5, text("Camera 1") + f32s(1.0, 2.0, 3.0) + f32s(0.0, 0.0, 0.0, 1.0)),
    ]
    if not force_plate:
        datasets = [d for d in datasets if d[0] != 3]
    if (major == 4 and minor > 0) or major > 4:
        marker = text("tip") + i32(1) + f32s(0.1, 0.2, 0.3) + f32s(0.014) + struct.pack("<h", 0)
        datasets.append((6, text("probe") + i32(0) + i32(40) + i32(1) + rigid_body_description("probe_rb", 41, major,
                                                                                                minor, 1)
                         + i32(1) + marker))
    out = i32(len(datasets))
    for kind, body in datasets:
        out += i32(kind) + data_size(body, major, minor) + body
    return struct.pack("<HH", 5, len(out)) + out
