"""NatNet: our codec and emulator against the two third-party clients (`natnet`, `motioncapture`),
our client in unicast and multicast, the pose gate, and the mocap bridge process reading the
emulator's stream over real UDP, publishing on real Zenoh."""

from __future__ import annotations

import json
import math
import struct
import subprocess
import sys
import threading
import time

import natnet as natnet_pkg
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from blimp_core.hw.natnet_client import NatNetClient
from apps.sim.natnet_server import NatNetServer
from blimp_core.hw import natnet
from blimp_core.gnc.flight import yaw_from_quaternion
from blimp_core.base.messages import Pose
from blimp_core.gnc.mocap import PoseGate
from blimp_core.models.sixdof import quaternion_from_euler
from conftest import ROOT, free_port, wait_for

pytestmark = pytest.mark.timeout(120)


def f32(v):
    return struct.unpack("<f", struct.pack("<f", v))[0]


def world_pose(k: int):
    """A distinct pose per frame: a slow helix, yawing."""
    t = 0.01 * k
    return (0.5 * math.cos(t), 0.5 * math.sin(t), 1.0 + 0.1 * t), quaternion_from_euler(0.0, 0.0, 0.3 * t)


class Streamer:
    """The emulator in a thread, streaming world_pose(k) at 100 Hz (camera time 0.01 k + 12.345)."""

    def __init__(self, host: str = "127.0.0.1", **kw):
        kw.setdefault("data_port", free_port())  # where libmotioncapture listens in unicast
        self.server = NatNetServer([natnet.RigidBodyDef("blimp", 7)], host, 0, **kw)
        self.models_changed = False
        self.sent: dict[int, tuple] = {}
        self.stop = threading.Event()
        self.displace: set[int] = set()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def stamp(self, k: int) -> float:
        return 12.345 + 0.01 * k

    def run(self):
        k = 0
        while not self.stop.wait(0.01):
            position, q = world_pose(k)
            if k in self.displace:
                position = (position[0] + 0.5, position[1], position[2])
            self.sent[k] = natnet.from_world(position, q, self.server.up_axis)  # before a client can see it
            self.server.send_frame(k, self.stamp(k), {7: (position, q)}, self.models_changed)
            k += 1

    def close(self):
        self.stop.set()
        self.thread.join(2)
        self.server.close()


@pytest.fixture
def streamer():
    s = Streamer()
    yield s
    s.close()


# ---------------------------------------------------------------- codec


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(-10, 10), st.floats(-10, 10), st.floats(0, 5), st.floats(-3, 3),
       st.floats(0, 1e6), st.booleans())
def test_frame_round_trip(number, x, y, z, yaw, stamp, valid):
    q = quaternion_from_euler(0.0, 0.0, yaw)
    frame = natnet.Frame(number, (natnet.RigidBody(3, (x, y, z), q, 0.001, valid),), stamp, 5, 6, 7)
    message_id, payload = natnet.split_message(natnet.encode_frame(frame))
    back = natnet.decode_frame(payload)
    assert message_id == natnet.FRAMEOFDATA and back.number == number and back.timestamp == stamp
    body = back.rigid_bodies[0]
    assert body.tracking_valid == valid and body.position == tuple(f32(v) for v in (x, y, z))
    assert (back.mid_exposure, back.received, back.transmit) == (5, 6, 7)


def test_decode_errors_name_the_field():
    raw = natnet.encode_frame(natnet.Frame(1, (natnet.RigidBody(1, (0, 0, 1), (0, 0, 0, 1)),), 1.0))
    _, payload = natnet.split_message(raw)
    with pytest.raises(natnet.NatNetError, match=r"frame\.suffix: 38 bytes after the devices, a NatNet 3.1 suffix has 46"):
        natnet.decode_frame(payload[:-8])
    with pytest.raises(natnet.NatNetError, match="length field"):
        natnet.split_message(raw[:-1])
    bad = bytearray(payload)
    struct.pack_into("<4f", bad, 16 + 12, 0.0, 0.0, 0.0, 0.5)  # the quaternion of body 0
    with pytest.raises(natnet.NatNetError, match=r"rigid_body\[0\]\.quaternion: norm"):
        natnet.decode_frame(bytes(bad))
    with pytest.raises(natnet.NatNetError, match="rigid_bodies: count -1"):
        natnet.decode_frame(payload[:12] + struct.pack("<i", -1) + payload[16:])
    info = natnet.ServerInfo("x", (5, 0, 0, 0), (5, 0, 0, 0), 1, 1511, False, "239.255.42.99")
    with pytest.raises(natnet.NatNetError, match="natnet_version: 5.0.0.0; this client reads NatNet 3.0 to 4.2"):
        natnet.decode_serverinfo(natnet.split_message(natnet.encode_serverinfo(info))[1])


@settings(max_examples=50, deadline=None)
@given(st.floats(-5, 5), st.floats(-5, 5), st.floats(0, 4), st.floats(-3.1, 3.1))
def test_axis_mapping_keeps_the_pose(x, y, z, yaw):
    q = quaternion_from_euler(0.0, 0.0, yaw)
    for up in ("y", "z"):
        mp, mq = natnet.from_world((x, y, z), q, up)
        wp, wq = natnet.to_world(mp, mq, up)
        assert np.allclose(wp, (x, y, z)) and np.allclose(wq, q)
    mp, mq = natnet.from_world((x, y, z), q, "y")
    assert mp[1] == z  # Motive's Y is up
    assert math.isclose(yaw_from_quaternion(*natnet.to_world(mp, mq, "y")[1]), yaw, abs_tol=1e-9)


# ---------------------------------------------------------------- third-party clients and ours


def test_natnet_package_motioncapture_and_our_client_read_the_same_stream(streamer):
    port = streamer.server.command_port
    theirs: list = []
    pkg = natnet_pkg.NatNetClient(server_ip_address="127.0.0.1", local_ip_address="127.0.0.1", use_multicast=False,
                                  command_port=port)
    pkg.on_data_frame_received_event.handlers.append(theirs.append)
    pkg.connect(timeout=5.0)
    pkg.run_async()
    ours: list = []
    client = NatNetClient("127.0.0.1", port, on_frame=ours.append).start()
    # libmotioncapture blocks holding the GIL while it waits: a child process, bounded by a timeout
    script = ("import json, motioncapture\n"
              f"mc = motioncapture.connect('optitrack', {{'hostname': '127.0.0.1', 'port_command': '{port}'}})\n"
              "for _ in range(20):\n"
              "    mc.waitForNextFrame()\n"
              "    for name, b in mc.rigidBodies.items():\n"
              "        r = b.rotation\n"
              "        print(json.dumps([name, [float(v) for v in b.position], [r.x, r.y, r.z, r.w]]), flush=True)\n")
    mc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=30)
    try:
        wait_for(lambda: len(theirs) > 20 and len(ours) > 20, 10, "frames at both Python clients")
    finally:
        pkg.shutdown()
        client.stop()
    assert mc.returncode == 0, mc.stderr
    sent = {k: (tuple(map(f32, p)), tuple(map(f32, q))) for k, (p, q) in dict(streamer.sent).items()}
    for frame in theirs[-10:]:  # natnet: same frame number, body, pose, camera time
        k = frame.prefix.frame_number
        body = frame.rigid_bodies[0]
        assert body.id_num == 7 and body.tracking_valid and (tuple(body.pos), tuple(body.rot)) == sent[k]
        assert frame.suffix.timestamp == streamer.stamp(k)
    for frame in ours[-10:]:
        body = frame.rigid_bodies[0]
        assert (body.position, body.quaternion) == sent[frame.number] and frame.timestamp == streamer.stamp(frame.number)
    lines = [json.loads(line) for line in mc.stdout.splitlines() if line.startswith("[")]
    assert len(lines) == 20 and all(name == "blimp" for name, _, _ in lines)  # the name from MODELDEF
    poses = set(sent.values())
    for _, position, rotation in lines:  # libmotioncapture: no frame numbers, so: one of the frames sent
        assert (tuple(map(f32, position)), tuple(map(f32, rotation))) in poses


def test_multicast_reaches_the_natnet_package_and_our_client():
    data_port = free_port()
    s = Streamer(multicast=True, data_port=data_port, multicast_group="239.255.42.117")
    try:
        ours: list = []
        client = NatNetClient("127.0.0.1", s.server.command_port, multicast=True, interface="127.0.0.1",
                              on_frame=ours.append).start()
        theirs: list = []
        pkg = natnet_pkg.NatNetClient(server_ip_address="127.0.0.1", local_ip_address="127.0.0.1",
                                      multicast_address="239.255.42.117", use_multicast=True,
                                      command_port=s.server.command_port, data_port=data_port)
        pkg.on_data_frame_received_event.handlers.append(theirs.append)
        pkg.connect(timeout=5.0)
        pkg.run_async()
        try:
            wait_for(lambda: len(theirs) > 10 and len(ours) > 10, 10, "multicast frames at both clients")
        finally:
            pkg.shutdown()
            client.stop()
        assert client.info.multicast and client.info.data_port == data_port
        assert {f.number for f in ours[-5:]} <= set(s.sent)
        assert theirs[-1].suffix.timestamp == s.stamp(theirs[-1].prefix.frame_number)
    finally:
        s.close()


def test_server_discovery_by_broadcast_on_the_command_port():
    streamer = Streamer(host="0.0.0.0")  # as Motive: listening on every interface, broadcasts included
    infos: list = []
    client = NatNetClient("", streamer.server.command_port, discovery_address="127.255.255.255",
                          on_info=lambda info, addr: infos.append(addr)).start()
    try:
        wait_for(lambda: infos and client.frames > 5, 10, "a discovered server streaming")
    finally:
        client.stop()
        streamer.close()
    assert infos[0] == ("127.0.0.1", streamer.server.command_port)


# ---------------------------------------------------------------- the gate


def test_gate_rejects_false_detections_and_reports_dropouts():
    rng = np.random.default_rng(3)
    gate = PoseGate(max_speed=5.0, max_acceleration=5.0, gate_distance=0.1, dropout_timeout=0.5)
    outliers = set(int(k) for k in rng.choice(np.arange(5, 1000), 50, replace=False))  # 5 %
    wrong = 0
    for k in range(1000):
        t = 0.01 * k
        p = (0.1 * t, 0.0, 1.5 + 0.001 * rng.normal())
        if k in outliers:
            d = rng.normal(size=3)
            p = tuple(a + 0.5 * b / np.linalg.norm(d) for a, b in zip(p, d))
        accepted = gate.step(t, p).accepted
        wrong += accepted == (k in outliers)
    assert wrong == 0 and gate.dropouts == 0
    for k in range(1000, 1100):  # 1 s untracked: lost once, after 0.5 s
        gate.step(0.01 * k, None)
        if k == 1049:
            assert not gate.lost
    assert gate.lost and gate.dropouts == 1
    assert not gate.step(11.0, (1.1, 0.0, 1.5)).accepted  # re-acquisition needs two agreeing frames
    assert gate.step(11.01, (1.101, 0.0, 1.5)).accepted and not gate.lost


def test_a_reflection_in_the_first_frame_is_dropped_at_once():
    gate = PoseGate()
    assert gate.step(0.0, (0.5, 0.0, 2.0)).accepted  # the first pose: nothing to check it against
    truth = [(0.0, 0.0, 1.5 + 0.001 * k) for k in range(1, 10)]
    results = [gate.step(0.01 * k, p) for k, p in enumerate(truth, start=1)]
    assert [r.accepted for r in results] == [False, True] + [True] * 7  # one frame to see it was the reflection
    assert gate.dropouts == 0 and not gate.lost


# ---------------------------------------------------------------- the bridge process


def test_mocap_bridge_publishes_the_emulated_camera_time_and_gates_outliers(iso, streamer):
    streamer.displace = set(range(0, 100000, 23))
    router = iso.router("deploy/sim.toml")
    poses: list[Pose] = []
    session = iso.session("deploy/sim.toml")
    sub = session.declare_subscriber("blimp/v1/pose", lambda s: poses.append(Pose.decode(s.payload.to_bytes())))
    sets = iso.sets('time.mode="wall"', 'mocap_bridge.source="natnet"', 'mocap_bridge.stamps="camera"',
                    f"mocap_bridge.command_port={streamer.server.command_port}", 'mocap_bridge.rigid_body={v1="blimp"}',
                    "recording.enabled=false")
    bridge = subprocess.Popen([sys.executable, "-m", "apps.mocap_bridge", "--config", "deploy/sim.toml",
                               "--process", "mocap", *sets], cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: len(poses) > 300, 30, "300 poses from the bridge")
    finally:
        bridge.terminate()
        _, err = bridge.communicate(timeout=10)
        sub.undeclare()
        session.close()
        router.close()
    assert bridge.returncode == 0, err
    assert "NatNet server 127.0.0.1" in err
    for pose in poses[5:]:
        k = pose.seq
        assert pose.stamp == streamer.stamp(k)  # the camera time, not the arrival time
        assert pose.valid == (k not in streamer.displace), k
        if pose.valid:
            position, q = world_pose(k)
            assert math.dist((pose.x, pose.y, pose.z), position) < 1e-6  # Y-up mapped back to the world
            assert math.isclose(yaw_from_quaternion(pose.qx, pose.qy, pose.qz, pose.qw),
                                yaw_from_quaternion(*q), abs_tol=1e-6)
    assert sum(not p.valid for p in poses[5:]) >= 5


# ---------------------------------------------------------------- versions, Motive restarting


@pytest.mark.parametrize("version", [(3, 1), (4, 1), (4, 2)], ids=["3.1", "4.1", "4.2"])
def test_our_client_reads_each_version_the_emulator_streams(version):
    s = Streamer(version=version)
    client = NatNetClient("127.0.0.1", s.server.command_port).start()
    ours: list = []
    client.on_frame = ours.append
    try:
        wait_for(lambda: len(ours) > 10 and client.bodies, 10, f"NatNet {version} frames and MODELDEF")
    finally:
        client.stop()
        s.close()
    assert client.version == version and client.rejected == 0
    assert client.body_id("blimp") == 7 and all(f.rigid_bodies[0].id == 7 for f in ours)


def test_a_client_asks_motive_for_its_bitstream_version():
    s = Streamer(version=(4, 2))
    client = NatNetClient("127.0.0.1", s.server.command_port, bitstream="4.1").start()
    ours: list = []
    client.on_frame = ours.append
    try:
        wait_for(lambda: client.version == (4, 1) and len(ours) > 10, 10, "the stream switched to 4.1")
        assert s.server.version == (4, 1)
        n = len(ours)
        wait_for(lambda: len(ours) > n + 10, 10, "4.1 frames read")
    finally:
        client.stop()
        s.close()
    assert client.body_id("blimp") == 7


def test_tracked_models_changed_asks_for_modeldef_again():
    s = Streamer(version=(4, 1))
    client = NatNetClient("127.0.0.1", s.server.command_port).start()
    try:
        wait_for(lambda: client.body_id("blimp") == 7, 10, "the first MODELDEF")
        s.server.bodies = [natnet.RigidBodyDef("blimp-renamed", 7)]  # edited in Motive...
        s.models_changed = True  # ...which its frames say
        wait_for(lambda: client.body_id("blimp-renamed") == 7, 10, "the new name from a new MODELDEF")
    finally:
        client.stop()
        s.close()


def test_multicast_joins_the_interface_that_reaches_the_server():
    """interface = 0.0.0.0 on a host whose default route is not Motive's network (here: Motive on loopback):
    the group is joined where the server is reached, not on the default interface."""
    s = Streamer(multicast=True, multicast_group="239.255.42.118", data_port=free_port())
    ours: list = []
    client = NatNetClient("127.0.0.1", s.server.command_port, multicast=True, interface="0.0.0.0",
                          on_frame=ours.append).start()
    try:
        wait_for(lambda: len(ours) > 10, 10, "multicast frames")
    finally:
        client.stop()
        s.close()
    assert client.joined == "127.0.0.1"


def test_local_stamps_start_afresh_when_motives_clock_goes_back():
    from blimp_core.gnc.mocap import LocalStamps

    local = LocalStamps()
    stamps = [local.step(1000.0 + 0.01 * k + 0.002, 303.0 + 0.01 * k, 30300 + k) for k in range(100)]
    assert all(abs(s - (1000.0 + 0.01 * k)) < 0.0021 for k, s in enumerate(stamps))
    after = [local.step(1001.0 + 0.01 * k + 0.002, 0.01 * k, k) for k in range(100)]  # restarted: clock and frames
    assert local.resets == 1 and all(0.0 <= s <= 1001.0 + 0.01 * k + 0.002 for k, s in enumerate(after))
    assert abs(after[-1] - (1001.0 + 0.99)) < 0.0021  # on the host's clock again at once


@pytest.mark.system
def test_the_bridge_flies_valid_poses_within_a_second_of_a_motive_restart(iso):
    """A bridge on the wall clock with local stamps, Motive (NatNet 4.1) streaming from camera time 303 s;
    then Motive restarts: a new server on the same port, its clock and frame numbers from 0, asked for a
    new session. Every pose stamp stays on the host's clock (never negative, never ahead), and valid poses
    come again within a second of the first new frame."""
    port = free_port()
    router = iso.router("deploy/lab.toml")
    poses: list = []
    session = iso.session("deploy/lab.toml")
    sub = session.declare_subscriber("blimp/v1/pose", lambda s: poses.append((time.monotonic(),
                                                                              Pose.decode(s.payload.to_bytes()))))
    sets = iso.sets('mocap_bridge.server="127.0.0.1"', f"mocap_bridge.command_port={port}",
                    'mocap_bridge.rigid_body={v1="blimp"}', 'mocap_bridge.stamps="local"', "recording.enabled=false")
    bridge = subprocess.Popen([sys.executable, "-m", "apps.mocap_bridge", "--config", "deploy/lab.toml",
                               "--process", "mocap", *sets], cwd=ROOT, stderr=subprocess.PIPE, text=True)

    def stream(server, first_stamp: float, seconds: float) -> float:
        k, start = 0, time.monotonic()
        while time.monotonic() - start < seconds:  # Motive's camera clock runs with the wall's
            position, q = world_pose(k)
            server.send_frame(k, first_stamp + time.monotonic() - start, {7: (position, q)})
            k += 1
            threading.Event().wait(0.01)
        return start

    try:
        server = NatNetServer([natnet.RigidBodyDef("blimp", 7)], "127.0.0.1", port, version=(4, 1))
        wait_for(lambda: server.serve() or server.modeldef_clients, 20, "the bridge connected")
        stream(server, 303.0, 2.0)
        server.close()
        server = NatNetServer([natnet.RigidBodyDef("blimp", 7)], "127.0.0.1", port, version=(4, 1))
        restart = stream(server, 0.0, 4.0)
        server.close()
    finally:
        bridge.terminate()
        _, err = bridge.communicate(timeout=10)
        sub.undeclare()
        session.close()
        router.close()
    assert poses and all(p.stamp >= 0.0 for _, p in poses)
    assert all(p.stamp <= arrived + 0.005 for arrived, p in poses)  # (the bridge's clock is the same monotonic one)
    first_new = min(arrived for arrived, _ in poses if arrived > restart)  # (the new server knows the bridge
    valid_after = [arrived for arrived, p in poses if arrived > restart and p.valid]  # at its next keep-alive)
    assert valid_after and valid_after[0] - first_new < 1.0, (valid_after[:3], first_new)
    later = [p for arrived, p in poses if arrived > first_new + 1.0]  # and it keeps flying on them
    assert len(later) > 50 and sum(p.valid for p in later) >= 0.9 * len(later), err[-3000:]
    assert "Motive's clock went back from" in err and "stamps estimated afresh" in err


@pytest.mark.system
def test_doctor_passes_against_each_motive_version_and_names_a_version_it_could_not_get():
    from conftest import blimp

    results = {}
    for version in natnet.VERSIONS:
        s = Streamer(version=version)
        sets = ["--set", 'mocap_bridge.server="127.0.0.1"', "--set", f"mocap_bridge.command_port={s.server.command_port}",
                "--set", 'mocap_bridge.rigid_body={v1="blimp"}', "--set", 'radio_bridge.transport="sim"']
        try:
            results[version] = blimp("doctor", "--config", "deploy/lab.toml", *sets, timeout=60)
            if version == (3, 1):
                results["ask"] = blimp("doctor", "--config", "deploy/lab.toml", *sets, "--set",
                                       'mocap_bridge.natnet_version="4.1"', timeout=60)
            if version == (4, 2):
                results["switch"] = blimp("doctor", "--config", "deploy/lab.toml", *sets, "--set",
                                          'mocap_bridge.natnet_version="4.1"', timeout=60)
        finally:
            s.close()
    for version in natnet.VERSIONS:
        out = results[version]
        assert out.returncode == 0, out.stdout + out.stderr
        assert f"NatNet {version[0]}.{version[1]}.0.0, unicast" in out.stdout
        assert f"ok    natnet version: reading NatNet {version[0]}.{version[1]}" in out.stdout
    assert results["switch"].returncode == 0 and "reading NatNet 4.1 (asked for 4.1)" in results["switch"].stdout
    ask = results["ask"]  # a NatNet 3 Motive cannot switch: one FAIL, with what to do
    assert ask.returncode == 1 and sum(line.startswith("FAIL") for line in ask.stdout.splitlines()) == 1
    assert "FAIL  natnet version: reading NatNet 3.1 (asked for 4.1)" in ask.stdout
    assert 'natnet_version = ""' in ask.stdout
