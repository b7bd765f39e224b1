"""NatNet 3.0 to 4.2: frames and descriptions built from the SDK's layout by tests/natnet_sdk.py (not by
our encoder) decode to the right poses, stamps and names in every version; each malformed variant is
refused naming the section or field; the `natnet` package reads the same bytes; our emulator's bytes
are the SDK's."""

from __future__ import annotations

import struct

import natnet as natnet_pkg
import pytest
from natnet.packet_buffer import PacketBuffer

import natnet_sdk as sdk
from blimp_core.hw import natnet

VERSIONS = [(3, 0), (3, 1), (4, 0), (4, 1), (4, 2)]
IDS = [f"{a}.{b}" for a, b in VERSIONS]


def f32(v: float) -> float:
    return struct.unpack("<f", struct.pack("<f", v))[0]


def payload(message: bytes) -> bytes:
    return natnet.split_message(message)[1]


@pytest.mark.parametrize("version", VERSIONS, ids=IDS)
def test_every_version_decodes_the_sdk_layout_to_the_right_poses_and_stamp(version):
    frame = natnet.decode_frame(payload(sdk.frame(*version, models_changed=True)), version)
    assert frame.number == 1234 and frame.timestamp == 98.765 and frame.models_changed
    assert (frame.mid_exposure, frame.received, frame.transmit) == (1_000_000, 1_000_500, 1_001_000)
    assert frame.precision == ((12345, 678) if version >= (4, 0) else (0, 0))
    assert [(b.id, b.tracking_valid) for b in frame.rigid_bodies] == [(3, True), (7, True), (9, False)]
    for body, (_, pos, rot, _) in zip(frame.rigid_bodies, sdk.BODIES):
        assert body.position == tuple(map(f32, pos)) and body.quaternion == tuple(map(f32, rot))
    assert frame.unlabeled == ((5.0, 6.0, 7.0), (8.0, 9.0, 10.0))


def test_a_40_suffix_without_the_precision_timestamp_decodes_too():
    """The SDK's 4.2 sample reads no precision timestamp on a 4.0 stream, its 4.1 sample does: both are seen."""
    frame = natnet.decode_frame(payload(sdk.frame(4, 0, precision=False)), (4, 0))
    assert frame.timestamp == 98.765 and frame.precision == (0, 0) and len(frame.rigid_bodies) == 3


@pytest.mark.parametrize("version", VERSIONS, ids=IDS)
def test_the_natnet_package_reads_the_same_bodies(version):
    theirs = natnet_pkg.DataFrame.read_from_buffer(PacketBuffer(payload(sdk.frame(*version))),
                                                   natnet_pkg.Version(*version))
    ours = natnet.decode_frame(payload(sdk.frame(*version)), version)
    assert [(b.id_num, tuple(b.pos), tuple(b.rot), b.tracking_valid) for b in theirs.rigid_bodies] == \
        [(b.id, b.position, b.quaternion, b.tracking_valid) for b in ours.rigid_bodies]
    assert theirs.suffix.timestamp == ours.timestamp and theirs.prefix.frame_number == ours.number


@pytest.mark.parametrize("version", VERSIONS, ids=IDS)
def test_modeldef_finds_each_rigid_body_also_after_a_skeleton(version):
    bodies = natnet.decode_modeldef(payload(sdk.modeldef(*version)), version)
    assert [(b.name, b.id) for b in bodies] == [("v1", 1), ("v2", 2)]  # not the bones, not the asset's body
    assert len(bodies[1].markers) == 4
    if version >= (4, 0):
        assert bodies[0].marker_names == ("v1_m0", "v1_m1", "v1_m2")
    # (the `natnet` package reads a force plate's corners as 3 x 3 floats, the SDK as 4 x 3: left out for it)
    theirs = natnet_pkg.DataDescriptions.read_from_buffer(
        PacketBuffer(payload(sdk.modeldef(*version, force_plate=False))), natnet_pkg.Version(*version))
    assert [(d.name, d.id_num) for d in theirs.rigid_bodies] == [("v1", 1), ("v2", 2)]


@pytest.mark.parametrize("version", VERSIONS, ids=IDS)
def test_our_emulators_bytes_are_the_sdks(version):
    bodies = tuple(natnet.RigidBody(b[0], b[1], b[2], 0.0004, b[3]) for b in sdk.BODIES)
    ours = natnet.encode_frame(natnet.Frame(1234, bodies, 98.765, 1_000_000, 1_000_500, 1_001_000, 0x01020304, 5,
                                            precision=(12345, 678)), version)
    assert ours == sdk.frame(*version, rich=False)
    defs = [natnet.RigidBodyDef("v1", 1, markers=tuple((0.01 * j, 0.02, 0.03) for j in range(3)),
                                marker_names=("v1_m0", "v1_m1", "v1_m2"))]
    decoded = natnet.decode_modeldef(payload(natnet.encode_modeldef(defs, version)), version)
    assert [(b.name, b.id, len(b.markers)) for b in decoded] == [("v1", 1, 3)]


def test_a_stream_read_in_the_wrong_version_is_refused_never_silently_wrong():
    for written in VERSIONS:
        for read in VERSIONS:
            raw = payload(sdk.frame(*written))
            # one layout: 3.0 and 3.1; 4.1 and 4.2 (4.2 changed the descriptions only); and a 3.x frame is a
            # 4.0 frame without the precision timestamp (as the SDK's 4.2 sample reads 4.0)
            same_layout = ({written, read} <= {(3, 0), (3, 1)} or {written, read} <= {(4, 1), (4, 2)}
                           or written == read or (written < (4, 0) and read == (4, 0)))
            if same_layout:
                decoded = natnet.decode_frame(raw, read)
                assert decoded.number == 1234 and [b.id for b in decoded.rigid_bodies] == [3, 7, 9]
                continue
            with pytest.raises(natnet.NatNetError):
                natnet.decode_frame(raw, read)
    # the case that used to pass silently: a 4.1 frame with only rigid bodies, read as 3.1
    with pytest.raises(natnet.NatNetError):
        natnet.decode_frame(payload(sdk.frame(4, 1, rich=False)), (3, 1))


def test_malformed_variants_name_the_section_or_field():
    raw = bytearray(payload(sdk.frame(4, 1)))
    # the rigid body section's size, one too many: offset 4 (number) + marker sets + legacy markers
    at = 4
    for _ in range(2):
        _, size = struct.unpack_from("<ii", raw, at)
        at += 8 + size
    count, size = struct.unpack_from("<ii", raw, at)
    assert count == 3
    bad = bytearray(raw)
    struct.pack_into("<i", bad, at + 4, size + 1)
    with pytest.raises(natnet.NatNetError, match=r"frame\.rigid_bodies: its size field says"):
        natnet.decode_frame(bytes(bad), (4, 1))
    bad = bytearray(raw)
    struct.pack_into("<i", bad, 4 + 4, 10_000)  # the marker sets' size: past the end
    with pytest.raises(natnet.NatNetError, match=r"frame\.marker_sets\.size: 10000 bytes"):
        natnet.decode_frame(bytes(bad), (4, 1))
    with pytest.raises(natnet.NatNetError, match=r"frame\.suffix"):
        natnet.decode_frame(bytes(raw[:-3]), (4, 1))
    three = bytearray(payload(sdk.frame(3, 1)))
    struct.pack_into("<i", three, 4, -5)
    with pytest.raises(natnet.NatNetError, match=r"frame\.marker_sets: count -5"):
        natnet.decode_frame(bytes(three), (3, 1))
    desc = bytearray(payload(sdk.modeldef(4, 1)))
    at = 4 + 8 + len(sdk.text("blimp") + sdk.i32(2) + sdk.text("a") + sdk.text("b")) + 4  # dataset[1]'s size
    (size,) = struct.unpack_from("<i", desc, at)
    struct.pack_into("<i", desc, at, size + 2)  # the rigid body's size, two too many
    with pytest.raises(natnet.NatNetError, match=rf"modeldef\.dataset\[1\]: its size field says {size + 2} bytes"):
        natnet.decode_modeldef(bytes(desc), (4, 1))
    with pytest.raises(natnet.NatNetError, match=r"modeldef"):
        natnet.decode_modeldef(payload(sdk.modeldef(3, 1))[:-7], (3, 1))
    with pytest.raises(natnet.NatNetError, match="this client reads NatNet 3.0 to 4.2"):
        natnet.decode_frame(bytes(raw), (2, 9))
