"""The serial radio path without a radio: the board emulator on a pseudo-terminal against
digi-xbee's XBeeDevice (API 1 and 2), our serial link against the emulator, the byte-stream
splitter, and the firmware's rule for stale frames."""

from __future__ import annotations

import threading
import time

import pytest
from digi.xbee.devices import RemoteXBeeDevice, XBeeDevice
from digi.xbee.models.address import XBee64BitAddress
from digi.xbee.models.mode import OperatingMode
from digi.xbee.models.status import TransmitStatus
from digi.xbee.packets.base import XBeePacket
from digi.xbee.packets.common import TransmitPacket
from digi.xbee.models.address import XBee16BitAddress
from hypothesis import given, settings
from hypothesis import strategies as st

from apps.sim.board_emulator import BoardEmulator
from blimp_core.hw.serial_link import SerialLink
from blimp_core.hw import radio
from blimp_core.hw.telemetry import Telemetry
from blimp_core.hw.board import Board as CoreBoard
from blimp_core.hw.xbee_link import BOARD64, HOST64, XBeeLink, receive_frame
from blimp_core.hw.radio import MotorPayload, motor_frame
from conftest import LabBridge, ask, wait_for

pytestmark = pytest.mark.timeout(120)


class Board:
    """The emulator polled from a thread, as the simulator polls it every step."""

    def __init__(self, path, escaped: bool, telemetry: bool = True, battery_mv: int | None = None):
        self.firmware = CoreBoard(link="api2" if escaped else "api1", host64=HOST64, telemetry=telemetry)
        if battery_mv is not None:  # the board's ADC and divider measured this
            self.firmware.battery_reading(battery_mv)
        self.emulator = BoardEmulator(self.firmware, XBeeLink(host_escaped=escaped, board_escaped=escaped), path)
        self.t = 0.0
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self):
        while not self.stop.wait(0.001):
            with self.lock:
                self.emulator.poll(self.t)

    def close(self):
        self.stop.set()
        self.thread.join(2)
        self.emulator.close()


@pytest.mark.parametrize("escaped", [False, True])
def test_digi_xbee_device_opens_on_the_emulator_and_exchanges_data(tmp_path, escaped):
    board = Board(tmp_path / "xbee", escaped)
    device = XBeeDevice(str(tmp_path / "xbee"), 115200)
    try:
        device.open()  # its AT queries (AP, HV, VR, SH, SL, NI, ...) answered like a DigiMesh module
        assert device.operating_mode == (OperatingMode.ESCAPED_API_MODE if escaped else OperatingMode.API_MODE)
        assert device.get_64bit_addr() == XBee64BitAddress.from_hex_string(f"{HOST64:016X}")
        remote = RemoteXBeeDevice(device, XBee64BitAddress.from_hex_string(f"{BOARD64:016X}"))
        payload = MotorPayload(41, True, False, (100, -200, 300, -32768))
        report = device.send_data(remote, payload.encode())  # waits for our transmit status
        assert report.transmit_status == TransmitStatus.SUCCESS
        assert board.firmware.accepted == 1 and board.firmware.payload == payload
        message = device.read_data(5)  # the board's telemetry (firmware/PROTOCOL.md)
        assert message is not None and str(message.remote_device.get_64bit_addr()) == f"{BOARD64:016X}"
        telemetry = Telemetry.decode(bytes(message.data))
        assert (telemetry.last_seq, telemetry.accepted, telemetry.rejected) == (41, 1, 0)
        assert telemetry.link_up and telemetry.armed and not telemetry.estop
        device.send_data(remote, b"not a motor payload")  # delivered by the radio, refused by the board
        assert board.firmware.rejected["payload"] == 1 and board.firmware.accepted == 1
    finally:
        if device.is_open():
            device.close()
        board.close()


@pytest.mark.parametrize("escaped", [False, True])
def test_our_serial_link_to_the_emulator_statuses_loss_and_recovery(tmp_path, escaped):
    board = Board(tmp_path / "xbee", escaped, telemetry=False)
    statuses, states = [], []
    link = SerialLink(str(tmp_path / "xbee"), escaped=escaped, on_frame=statuses.append,
                      on_state=lambda up, why: states.append(up), retry_period=0.05).start()
    try:
        wait_for(lambda: link.up, 5, "the link open")
        for seq in range(1, 301):  # seq and frame ids cover every byte that API 2 escapes
            assert link.send(motor_frame(MotorPayload(seq, True, False, (seq, 0x7E, 0x7D, 0x1113)), BOARD64,
                                         seq % 255 + 1, escaped))
        wait_for(lambda: board.firmware.accepted == 300 and len(statuses) == 300, 10, "300 frames and statuses")
        assert board.firmware.rejected_total == 0
        assert [radio.parse_transmit_status(s) for s in statuses] == [(seq % 255 + 1, 0) for seq in range(1, 301)]
        with board.lock:
            board.emulator.unplug()  # the USB radio pulled out
        wait_for(lambda: not link.up, 5, "the loss seen")
        assert not link.send(motor_frame(MotorPayload(301, True, False, (0, 0, 0, 0)), BOARD64, 1, escaped))
        board.t = 1.0
        assert board.firmware.motors(board.t) == (0, 0, 0, 0)  # the board's link timeout
        with board.lock:
            board.emulator.plug()
        wait_for(lambda: link.up, 5, "the link back")
        assert link.send(motor_frame(MotorPayload(302, True, False, (5, 6, 7, 8)), BOARD64, 9, escaped))
        wait_for(lambda: board.firmware.last_seq == 302, 5, "a frame after the recovery")
        assert states == [True, False, True] and link.losses == 1
    finally:
        link.stop()
        board.close()


@pytest.mark.parametrize("escaped", [False, True])
def test_digi_xbee_built_frames_drive_the_firmware_through_the_splitter(escaped):
    fw = CoreBoard(link="api2" if escaped else "api1")
    link = XBeeLink(host_escaped=escaped, board_escaped=escaped)
    reader = radio.FrameReader(escaped)
    stream = b"\x00garbage\x7e\x00\x05noise"  # a false start: its checksum fails, the scan goes on
    for seq in (1, 2, 3):
        packet = TransmitPacket(seq, XBee64BitAddress.from_hex_string(f"{BOARD64:016X}"),
                                XBee16BitAddress.UNKNOWN_ADDRESS, 0, 0,
                                rf_data=bytearray(MotorPayload(seq, True, False, (seq, 0, 0, 0)).encode()))
        stream += bytes(packet.output(escaped=escaped))
    frames = reader.feed(stream)
    assert [fw.receive(0.0, link.to_board(f)) for f in frames] == [True, True, True]
    assert fw.payload.motors == (3, 0, 0, 0)
    assert reader.discarded > 0
    back = XBeePacket.unescape_data(bytearray(frames[0])) if escaped else bytearray(frames[0])
    assert TransmitPacket.create_packet(back, OperatingMode.API_MODE).frame_id == 1


@settings(max_examples=100, deadline=None)
@given(st.lists(st.integers(0, 2**32 - 1), min_size=1, max_size=8), st.binary(max_size=30), st.data(),
       st.booleans())
def test_splitter_finds_every_frame_however_the_bytes_are_cut(seqs, junk, data, escaped):
    frames = [motor_frame(MotorPayload(s, True, False, (1, 2, 3, 4)), BOARD64, s % 256, escaped) for s in seqs]
    stream = junk.replace(b"\x7e", b"") + b"".join(frames)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=6)))
    reader, got = radio.FrameReader(escaped), []
    for a, b in zip([0] + cuts, cuts + [len(stream)]):
        got += reader.feed(stream[a:b])
    assert got == frames


def test_a_stale_disarm_is_taken_a_stale_command_is_not():
    fw = CoreBoard()

    def frame(payload):
        return receive_frame("digimesh", payload.encode(), HOST64, 0xFFFE, False)

    fw.receive(0.0, frame(MotorPayload(10, True, False, (500, 0, 0, 0))))
    assert fw.motors(0.0)[0] == 500
    assert not fw.receive(0.01, frame(MotorPayload(10, True, False, (900, 0, 0, 0))))
    assert fw.receive(0.02, frame(MotorPayload(10, False, False, (0, 0, 0, 0))))  # the host's failsafe
    assert fw.motors(0.02) == (0, 0, 0, 0) and fw.last_seq == 10
    assert fw.receive(0.03, frame(MotorPayload(11, True, False, (100, 0, 0, 0)))) and fw.motors(0.03)[0] == 100


class Motive:
    """An emulated Motive streaming its rigid bodies at 100 Hz from a thread (each at rest, body i at y = 2 (i - 1)),
    for `blimp doctor` to find: `with Motive(["blimp"]) as server: ... server.command_port`."""

    def __init__(self, names: list[str]):
        from apps.sim.natnet_server import NatNetServer
        from blimp_core.hw import natnet
        from conftest import free_port

        self.server = NatNetServer([natnet.RigidBodyDef(n, i + 1) for i, n in enumerate(names)], "127.0.0.1", 0,
                                   data_port=free_port())
        self.ids = range(1, len(names) + 1)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.stream, daemon=True)

    def stream(self) -> None:
        from blimp_core.models.sixdof import quaternion_from_euler

        k = 0
        while not self.stop.wait(0.01):
            self.server.send_frame(k, 0.01 * k, {i: ((0.0, 2.0 * (i - 1), 1.5), quaternion_from_euler(0.0, 0.0, 0.0))
                                                 for i in self.ids})
            k += 1

    def __enter__(self):
        self.thread.start()
        return self.server

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join(2)
        self.server.close()


def test_doctor_passes_against_the_emulators_and_says_what_to_fix_without_them(tmp_path):
    from conftest import blimp, free_port

    board = Board(tmp_path / "xbee", escaped=True, battery_mv=7040)
    try:
        with Motive(["blimp"]) as server:
            sets = ["--set", 'mocap_bridge.server="127.0.0.1"', "--set",
                    f"mocap_bridge.command_port={server.command_port}", "--set",
                    f'radio_bridge.serial_port="{tmp_path / "xbee"}"']
            good = blimp("doctor", "--config", "deploy/lab.toml", *sets, timeout=60)
            wrong = blimp("doctor", "--config", "deploy/lab.toml", *sets, "--set", "mocap_bridge.rigid_body={v1=4}",
                          "--set", "radio_bridge.api_mode=1", timeout=60)
    finally:
        board.close()
    assert good.returncode == 0, good.stdout + good.stderr
    lines = good.stdout.splitlines()
    assert any(line.startswith("ok") and "natnet stream" in line and "frames/s" in line for line in lines)
    assert any(line.startswith("ok") and "blimp radio" in line and "acknowledged" in line for line in lines)
    assert board.firmware.accepted >= 1 and board.firmware.motors(0.0) == (0, 0, 0, 0)  # a disarmed frame
    assert "ok    battery: 7.04 V, 3.52 V per cell of 2: ok" in lines  # read from the report of that frame
    assert wrong.returncode == 1
    assert "FAIL  rigid body of v1: 4 is not in the stream (bodies: [1]" in wrong.stdout
    assert "fix: set [mocap_bridge] rigid_body" in wrong.stdout
    assert "FAIL  xbee module: XB24-A with DigiMesh 2.4 firmware 8075, AP = 2" in wrong.stdout
    assert "set [radio_bridge] api_mode = 2" in wrong.stdout
    missing = blimp("doctor", "--config", "deploy/lab.toml", "--set", f'radio_bridge.serial_port="{tmp_path / "no"}"',
                    "--set", 'mocap_bridge.server="127.0.0.1"', "--set", f"mocap_bridge.command_port={free_port()}",
                    timeout=60)
    assert missing.returncode == 1 and "does not exist" in missing.stdout and "no answer from" in missing.stdout


def test_doctor_checks_each_blimp_of_a_fleet_through_one_host_xbee(tmp_path):
    """deploy/lab-fleet.toml: two blimps behind one host XBee (the emulator's second board at its own
    address, BoardEmulator.add_board), both rigid bodies in one NatNet stream; doctor says the module's
    checks once and then each blimp's acknowledgement, and each board got its own disarmed frame; a blimp
    whose XBee is not there fails by name with its fix."""
    from conftest import blimp

    board = Board(tmp_path / "xbee", escaped=True)
    second = CoreBoard(link="api2", host64=HOST64)
    with board.lock:
        board.emulator.add_board(second, XBeeLink(host_escaped=True, board_escaped=True, board64=0x0013A20040B1A2D4))
    try:
        with Motive(["one", "two"]) as server:
            sets = ["--set", 'mocap_bridge.server="127.0.0.1"', "--set",
                    f"mocap_bridge.command_port={server.command_port}", "--set",
                    f'radio_bridge.serial_port="{tmp_path / "xbee"}"', "--set", 'radio_bridge.key_file=""',
                    "--set", 'radio_bridge.dest64={v1 = "0013A20040B1A2C3", v2 = "0013A20040B1A2D4"}']
            good = blimp("doctor", "--config", "deploy/lab-fleet.toml", *sets, timeout=60)
            lost = blimp("doctor", "--config", "deploy/lab-fleet.toml", *sets, "--set",
                         'radio_bridge.dest64={v1 = "0013A20040B1A2C3", v2 = "0013A200400000EE"}', timeout=60)
    finally:
        board.close()
    assert good.returncode == 0, good.stdout + good.stderr
    lines = good.stdout.splitlines()
    assert sum("xbee module" in line for line in lines) == 1  # the one module, said once
    for vehicle, address in (("v1", "0013A20040B1A2C3"), ("v2", "0013A20040B1A2D4")):
        assert any(line.startswith(f"ok    blimp radio {vehicle}: {address} acknowledged") for line in lines), good.stdout
    assert board.firmware.accepted >= 1 and second.accepted >= 1  # each its own disarmed frame
    assert any(line.startswith("WARN  battery: not measured") for line in lines)  # no divider on these boards
    assert board.firmware.motors(0.0) == (0, 0, 0, 0) and second.motors(0.0) == (0, 0, 0, 0)
    assert lost.returncode == 1 and "ok    blimp radio v1" in lost.stdout
    assert "FAIL  blimp radio v2: delivery status" in lost.stdout or "FAIL  blimp radio v2: no transmit status" in lost.stdout
    assert "check [radio_bridge] dest64 = SH+SL of the blimp's XBee" in lost.stdout


def test_radio_bridge_over_serial_disarms_on_stale_commands_latches_and_counts_statuses(tmp_path, iso):
    from blimp_core.base.messages import AltitudeCommand, MissionCommand, PlanarCommand

    board = Board(tmp_path / "xbee", escaped=True, telemetry=False)
    frames: list[MotorPayload] = []
    receive = board.firmware.receive

    def spy(t, raw):  # what reached the board, in order
        ok = receive(t, raw)
        if ok:
            frames.append(board.firmware.payload)
        return ok

    board.firmware.receive = spy
    bridge = LabBridge(iso, tmp_path / "xbee")
    session, statuses = bridge.session, bridge.statuses
    try:
        alt = session.declare_publisher("blimp/v1/cmd/altitude")
        planar = session.declare_publisher("blimp/v1/cmd/planar")
        wait_for(lambda: statuses and statuses[-1].link_up, 15, "the bridge's link up")
        def commands(first: int, last: int) -> None:  # at 100 Hz, fresh poses on the bridge's clock
            for k in range(first, last + 1):
                stamp = time.monotonic()  # (the lab's local stamps)
                alt.put(AltitudeCommand(seq=k, stamp=stamp, state_seq=k, u_z=300.0, z_hat=1.5, z_dot_hat=0.0,
                                        d_z_hat=0.0, d_z_pred=0.0, sigma_hat=1, state_age=0.0).encode())
                planar.put(PlanarCommand(seq=k, stamp=stamp, state_seq=k, mode="position", u=100.0, v_spin=20.0,
                                         d_s_hat=0.0, d_r_hat=0.0, d_psi_hat=0.0, state_age=0.0).encode())
                threading.Event().wait(0.01)

        commands(1, 50)  # 0.5 s, then silence
        wait_for(lambda: any(f.seq == 50 and f.armed for f in frames), 5, "the last command at the board")
        wait_for(lambda: frames[-1].seq == 50 and not frames[-1].armed, 2, "a disarmed frame after the commands stop")
        wait_for(lambda: statuses[-1].acked >= 50, 5, "the transmit statuses counted")
        # the lab latches ([failsafe] latch = true): commands again, still zero until the operator re-arms
        commands(51, 80)
        wait_for(lambda: any(f.seq == 80 for f in frames), 5, "the answer to command 80")
        assert not any(f.armed for f in frames if f.seq > 50)
        assert [a.accepted for a in ask(session, MissionCommand(seq=1, stamp=0.0, command="arm"))] == [True]
        commands(81, 110)
        wait_for(lambda: any(f.seq > 81 and f.armed for f in frames), 5, "armed commands after the re-arm")
        assert [a.accepted for a in ask(session, MissionCommand(seq=2, stamp=0.0, command="estop"))] == [True]
        commands(111, 140)
        wait_for(lambda: frames[-1].seq == 140 and not frames[-1].armed, 5, "zero at the estop")
        estopped = next(i for i, f in enumerate(frames) if f.seq > 111)
        assert not any(f.armed for f in frames[estopped:])  # latched: every frame after it disarmed
    finally:
        err = bridge.close()
        board.close()
    armed = [f for f in frames if f.armed]
    assert [f.motors for f in armed][-1] == (40, 300, 60, 300)  # M1 = (u - v)/2, M2 = M4 = u_z, M3 = (u + v)/2
    assert board.firmware.motors(board.t) == (0, 0, 0, 0)
    assert "failsafe armed -> hold" in err and "command_stale" in err and "-> zero" in err
    assert "zero -> latched" in err and "latched -> armed" in err and "-> latched at" in err
    assert statuses[-1].failed == 0
