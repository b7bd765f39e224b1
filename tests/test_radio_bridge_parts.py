"""The radio bridge's parts that hold no bus: the motor gate (mixed, saturated, passed, held or zeroed by
the failsafe's mode) and the host XBee (frames routed to the blimp they are for, the module identified by
its AT answers), with AT responses written from Digi's frame layout (0x88: frame type, frame id, the two
command letters, status, data)."""

from __future__ import annotations

from blimp_core.base.messages import AltitudeCommand, PlanarCommand
from blimp_core.gnc.motor_gate import STOPPED, MotorGate
from blimp_core.hw.host_xbee import HostXBee, ModuleQuery


def commands(u_z: float, u: float, v: float, mode: str = "position"):
    alt = AltitudeCommand(seq=0, stamp=0.0, state_seq=7, u_z=u_z, z_hat=1.0, z_dot_hat=0.0, d_z_hat=0.0, d_z_pred=0.0,
                          sigma_hat=1, state_age=0.0)
    planar = PlanarCommand(seq=0, stamp=0.0, state_seq=7, mode=mode, u=u, v_spin=v, d_s_hat=0.0, d_r_hat=0.0,
                           d_psi_hat=0.0, state_age=0.0)
    return alt, planar


def test_the_gate_mixes_saturates_and_holds_the_last_armed_motors():
    gate = MotorGate(1000)
    motors, armed = gate.mixed(*commands(1200.4, 500.0, 100.0))
    assert motors == (200, 1000, 300, 1000) and armed  # M1 = u_r, M2 = M4 = u_z (saturated), M3 = u_l
    assert gate.gate("armed", motors, armed) == ((200, 1000, 300, 1000), True)
    later, _ = gate.mixed(*commands(10.0, 0.0, 0.0))
    assert gate.gate("hold", later, True) == ((200, 1000, 300, 1000), True)  # the last passed, not these
    assert gate.gate("zero", later, True) == (STOPPED, False) and gate.gate("latched", later, True) == (STOPPED, False)
    assert gate.mixed(*commands(10.0, 0.0, 0.0, mode="off"))[1] is False  # a set point off: disarmed


def at_response(command: bytes, status: int, data: bytes, frame_id: int = 0xF0) -> bytes:
    return bytes((0x88, frame_id)) + command + bytes((status,)) + data


def test_the_module_is_named_from_its_answers_and_a_wrong_ap_is_said():
    query = ModuleQuery()
    assert [q[3] for q in ModuleQuery.queries(False)] == [0x08] * 3  # three AT command frames (0x08)
    assert query.take(at_response(b"HV", 0, b"\x17\x43")) and not query.complete()
    assert not query.take(bytes((0x90,)) + bytes(11))  # a receive frame is not an answer
    query.take(at_response(b"VR", 0, b"\x10\xef"))
    query.take(at_response(b"AP", 0, b"\x02"))
    assert query.complete()
    assert query.verdict(2) == ("802.15.4", "XB24-A (Series 1) with 802.15.4 firmware 10EF")
    assert query.verdict(1) == "the XBee is in AP = 2 but [radio_bridge] api_mode = 1: set one to the other"
    query.take(at_response(b"HV", 0, b"\x99\x00"))
    assert query.verdict(2).startswith("unknown XBee (HV 9900, VR 10ef)")
    query.take(at_response(b"AP", 1, b""))  # the module said error: no AP known
    assert query.verdict(2).startswith("the XBee is in AP = None")


class Blimp:
    def __init__(self, dest64: int):
        self.dest64, self.outstanding = dest64, {}
        self.frames, self.links, self.refused = [], [], []

    def on_frame(self, data: bytes) -> None:
        self.frames.append(data)

    def on_link(self, up: bool, why: str) -> None:
        self.links.append((up, why))

    def on_error(self, why: str) -> None:
        pass

    def refuse(self, why: str) -> None:
        self.refused.append(why)


class Link:
    def __init__(self, on_frame, on_state, on_error):
        self.on_frame, self.on_state, self.started = on_frame, on_state, 0

    def start(self):
        self.started += 1

    def stop(self):
        self.started -= 1


def receive_64(source: int, data: bytes) -> bytes:
    """A 0x90 receive frame (Digi: type, 64-bit source, 16-bit source, options, data)."""
    return bytes((0x90,)) + source.to_bytes(8, "big") + b"\xff\xfe" + b"\x01" + data


def test_a_shared_host_xbee_routes_each_frame_to_its_blimp():
    handed = []
    xbee = HostXBee("/dev/ttyUSB0", Link, lambda member, handler, value: handed.append((member, handler, value)))
    one, two = Blimp(0x0013A20040A1B2C3), Blimp(0x0013A20040A1B2C4)
    assert xbee.join(one) and not xbee.join(two) and xbee.link.started == 1
    assert [xbee.next_frame_id() for _ in range(256)][-2:] == [255, 1]
    two.outstanding[9] = 0.0
    xbee.route(bytes((0x8B, 9, 0xFF, 0xFE, 0, 0, 0)))  # a transmit status of two's frame 9
    xbee.route(receive_64(one.dest64, b"report"))
    xbee.route(receive_64(0x0013A200DEADBEEF, b"forged"))
    xbee.route(at_response(b"HV", 0, b"\x17\x43"))
    assert [f[0] for f in one.frames] == [0x90, 0x88] and [f[0] for f in two.frames] == [0x8B, 0x88]
    assert one.refused == ["a report from XBee 0013A200DEADBEEF, no blimp of this process has that address"]
    xbee.link.on_state(True, "up")  # the reader's thread: handed to the first member's loop
    member, handler, value = handed[-1]
    assert member is one and value == (True, "up")
    handler(value)
    assert one.links == two.links == [(True, "up")]
    assert not xbee.leave(one) and xbee.leave(two) and xbee.link.started == 0
