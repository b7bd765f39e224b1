"""Every XBee family and mode the host speaks: the legacy 802.15.4 frames (0x00 out, 0x89 status, 0x80
in) against digi-xbee's packet classes, module identification against digi-xbee's, the radio bridge
through an emulated module of each family (and transparent mode) to the board's firmware core, doctor
naming what it found and each wrong setting with its fix, the serial rate, and serial port errors."""

from __future__ import annotations

import errno
import subprocess
import sys
import threading
import time

import pytest
from digi.xbee.models.address import XBee64BitAddress
from digi.xbee.models.mode import OperatingMode
from digi.xbee.models.protocol import XBeeProtocol
from digi.xbee.models.status import TransmitStatus
from digi.xbee.packets.base import XBeePacket
from digi.xbee.packets.raw import RX64Packet, TX64Packet, TXStatusPacket

from apps.sim.board_emulator import BoardEmulator
from blimp_core.hw.serial_link import open_failure
from blimp_core.hw import radio
from blimp_core.hw.board import Board
from blimp_core.base.messages import AltitudeCommand, PlanarCommand
from blimp_core.hw.radio import MotorPayload, XBeeMode
from blimp_core.hw.xbee_link import BOARD64, HOST64, XBeeLink
from conftest import ROOT, LabBridge, blimp, health, wait_for

pytestmark = pytest.mark.timeout(120)


@pytest.mark.parametrize("escaped", [False, True], ids=["API1", "API2"])
def test_802154_frames_against_digi_xbee(escaped):
    mode = XBeeMode("802.15.4", 2 if escaped else 1)
    payload = MotorPayload(77, True, False, (1, -2, 3, -4))
    raw = mode.frame(payload, BOARD64, 9)
    data = XBeePacket.unescape_data(bytearray(raw)) if escaped else bytearray(raw)
    packet = TX64Packet.create_packet(data, OperatingMode.API_MODE)
    assert packet.frame_id == 9 and str(packet.x64bit_dest_addr) == f"{BOARD64:016X}"
    assert bytes(packet.rf_data) == payload.encode()
    for status, ok in ((TransmitStatus.SUCCESS, True), (TransmitStatus.NO_ACK, False)):
        frame = bytes(TXStatusPacket(9, status).output(escaped=escaped))
        assert mode.delivery(radio.parse_api_frame(frame, escaped)) == (9, ok)
    telemetry = bytes(RX64Packet(XBee64BitAddress.from_hex_string(f"{BOARD64:016X}"), 40, 0, bytearray(b"T...")).output(
        escaped=escaped))
    assert radio.receive_payload(radio.parse_api_frame(telemetry, escaped)) == (BOARD64, b"T...")


@pytest.mark.parametrize("hv,vr", [(0x1741, "10EF"), (0x1744, "10ED"), (0x1841, "10A5"), (0x1741, "8075"),
                                   (0x1941, "2270"), (0x1A44, "21A7"), (0x2241, "2003"), (0x2E41, "9002"),
                                   (0x4241, "2003"), (0x4241, "3012"), (0x4141, "1009")])
def test_module_identification_agrees_with_digi_xbee(hv, vr):
    family, _ = radio.identify_module(hv.to_bytes(2, "big"), bytes.fromhex(vr))
    protocol = XBeeProtocol.determine_protocol(hv >> 8, bytearray.fromhex(vr))
    legacy = protocol == XBeeProtocol.RAW_802_15_4 and hv >> 8 in (0x17, 0x18)  # Series 1: 0x00 frames only
    assert family == ("802.15.4" if legacy else "digimesh"), protocol
    assert protocol != XBeeProtocol.UNKNOWN


def test_the_serial_rate_is_checked_naming_bd():
    digimesh2 = XBeeMode("digimesh", 2)
    assert radio.baud_check(digimesh2, BOARD64, 100, 115200)[0] == "ok"
    verdict, line = radio.baud_check(digimesh2, BOARD64, 100, 9600)
    assert verdict == "fail" and "BD = 3" in line and "at most 25 a second" in line  # the factory rate
    assert radio.baud_check(XBeeMode("digimesh", 1), BOARD64, 100, 38400)[0] == "warn"


def test_serial_port_failures_say_why_and_what_to_do(tmp_path):
    assert "does not exist" in open_failure(str(tmp_path / "none"), OSError(errno.ENOENT, "No such file"))
    port = tmp_path / "port"
    port.write_text("")
    assert "dialout" in open_failure(str(port), OSError(errno.EACCES, "Permission denied"))
    with open(port) as held:
        why = open_failure(str(port), OSError(errno.EBUSY, "Device or resource busy"))
        assert "busy" in why and f"{__import__('os').getpid()}" not in why  # not ourselves...
        child = subprocess.Popen([sys.executable, "-c", f"import time; f = open({str(port)!r}); time.sleep(30)"])
        try:
            wait_for(lambda: str(child.pid) in open_failure(str(port), OSError(errno.EBUSY, "busy")), 10,
                     "the holder named")  # ...but the process that has it open
        finally:
            child.kill()
            child.wait()
        assert not held.closed


class Module:
    """An emulated host XBee of a family and mode on a pty, the radio, and the board's C core behind it."""

    def __init__(self, path, family: str, api_mode: int):
        transparent = api_mode == 0
        form = "transparent" if transparent else family  # the blimp's XBee: the same family as the host's
        self.board = Board(link="transparent" if transparent else "api1", family=family,
                           host64=0 if transparent else HOST64, telemetry=True)
        self.link = XBeeLink(host_escaped=api_mode == 2, host_family=family, host_transparent=transparent,
                             board_form=form)
        self.emulator = BoardEmulator(self.board, self.link, path)
        self.taken: list[MotorPayload] = []
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self):
        while not self.stop.wait(0.001):
            with self.lock:
                before = self.board.accepted
                self.emulator.poll(0.0)
                if self.board.accepted > before:
                    self.taken.append(self.board.payload)

    def close(self):
        self.stop.set()
        self.thread.join(2)
        self.emulator.close()


MODULES = [("802.15.4", 1), ("802.15.4", 2), ("digimesh", 2), ("digimesh", 0)]
IDS = ["802.15.4-API1", "802.15.4-API2", "digimesh-API2", "transparent"]


@pytest.mark.system
@pytest.mark.parametrize("family,api_mode", MODULES, ids=IDS)
def test_the_radio_bridge_finds_the_family_and_commands_reach_the_board(tmp_path, iso, family, api_mode):
    module = Module(tmp_path / "xbee", family, api_mode)
    bridge = LabBridge(iso, tmp_path / "xbee", f"radio_bridge.api_mode={api_mode}")
    session, statuses = bridge.session, bridge.statuses
    try:
        alt = session.declare_publisher("blimp/v1/cmd/altitude")
        planar = session.declare_publisher("blimp/v1/cmd/planar")
        wait_for(lambda: statuses and statuses[-1].link_up, 15, "the bridge's link up (the module identified)")
        for k in range(1, 31):
            stamp = time.monotonic()
            alt.put(AltitudeCommand(seq=k, stamp=stamp, state_seq=k, u_z=300.0, z_hat=1.5, z_dot_hat=0.0,
                                    d_z_hat=0.0, d_z_pred=0.0, sigma_hat=1, state_age=0.0).encode())
            planar.put(PlanarCommand(seq=k, stamp=stamp, state_seq=k, mode="position", u=100.0, v_spin=20.0,
                                     d_s_hat=0.0, d_r_hat=0.0, d_psi_hat=0.0, state_age=0.0).encode())
            threading.Event().wait(0.01)
        wait_for(lambda: any(p.seq == 30 for p in module.taken), 5, "the 30th command at the board")
        if api_mode:
            wait_for(lambda: statuses[-1].acked >= 30, 5, "the family's transmit statuses counted")
    finally:
        err = bridge.close()
        module.close()
    assert [p.motors for p in module.taken if p.armed][-1] == (40, 300, 60, 300)
    assert module.emulator.dropped == 0  # the bridge never sent a 0x10 to an 802.15.4 module
    if api_mode:
        assert statuses[-1].failed == 0
        assert ("Series 1) with 802.15.4 firmware 10EF" if family == "802.15.4" else "DigiMesh 2.4 firmware") in err
    else:
        assert module.emulator.at_commands == 0  # nothing asked in transparent mode


def fails(out: str) -> int:
    return sum(line.startswith("FAIL") for line in out.splitlines())


@pytest.mark.system
def test_doctor_names_each_family_and_each_wrong_setting_gets_one_fail_with_its_fix(tmp_path):
    sets = ["--set", 'mocap_bridge.source="sim"', "--set", f'radio_bridge.serial_port="{tmp_path / "xbee"}"']
    out = {}
    for family, api_mode in MODULES:
        module = Module(tmp_path / "xbee", family, api_mode)
        try:
            out[(family, api_mode)] = blimp("doctor", "--config", "deploy/lab.toml", *sets,
                                            "--set", f"radio_bridge.api_mode={api_mode}", timeout=60)
            if (family, api_mode) == ("802.15.4", 1):
                one = [*sets, "--set", "radio_bridge.api_mode=1"]
                out["forced"] = blimp("doctor", "--config", "deploy/lab.toml", *one, "--set",
                                      'radio_bridge.family="digimesh"', timeout=60)
                out["slow"] = blimp("doctor", "--config", "deploy/lab.toml", *one, "--set", "radio_bridge.baud=9600",
                                    timeout=60)
        finally:
            module.close()
    for (family, api_mode), result in ((k, v) for k, v in out.items() if isinstance(k, tuple)):
        assert result.returncode == 0, result.stdout + result.stderr
        if api_mode:
            assert "ok    xbee module: XB24-A" in result.stdout and f"{family} frames" in result.stdout
            assert "acknowledged a disarmed frame" in result.stdout
        else:
            assert "transparent mode (AP = 0)" in result.stdout and "answered a disarmed frame" in result.stdout
    forced = out["forced"]
    assert forced.returncode == 1 and fails(forced.stdout) == 1
    assert 'it speaks 802.15.4 frames, [radio_bridge] family = \'digimesh\'' in forced.stdout
    assert 'fix: set [radio_bridge] family = "802.15.4"' in forced.stdout
    slow = out["slow"]
    assert slow.returncode == 1 and fails(slow.stdout) == 1
    assert "FAIL  serial rate" in slow.stdout and "BD = 3" in slow.stdout and "BD = 7" in slow.stdout
    missing = blimp("doctor", "--config", "deploy/lab.toml", "--set", 'mocap_bridge.source="sim"', "--set",
                    f'radio_bridge.serial_port="{tmp_path / "no"}"', timeout=60)
    assert missing.returncode == 1 and "does not exist" in missing.stdout and "/dev/serial/by-id" in missing.stdout


@pytest.mark.system
def test_a_port_that_does_not_open_is_logged_once_with_why(tmp_path, iso):
    port = tmp_path / "ttyFAKE"
    router = iso.router("deploy/lab.toml")
    session = iso.session("deploy/lab.toml")
    bridge = subprocess.Popen([sys.executable, "-m", "apps.radio_bridge", "--config", "deploy/lab.toml", "--process",
                               "radio", *iso.sets(f'radio_bridge.serial_port="{port}"', "recording.enabled=false")],
                              cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: any(r.ok for r in session.get("blimp/v1/health/radio", timeout=1.0)), 20, "the bridge's health")
        wait_for(lambda: health(session, "radio").events.get("serial_open_failures", 0) >= 1, 10,
                 "the failure counted")
        threading.Event().wait(1.0)  # five more retries
    finally:
        bridge.terminate()
        _, err = bridge.communicate(timeout=10)
        session.close()
        router.close()
    assert err.count("does not exist") == 1, err  # once, not at every retry
    assert "/dev/serial/by-id" in err
