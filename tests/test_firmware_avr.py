"""The real Fio image (firmware/avr, built by avr-gcc) run in simavr with its UART on a pseudo-terminal
(firmware/simavr/harness.c), driven by the radio bridge over the serial path through an emulated XBee
pair: the PWM and direction registers it sets (Table B.1), zero within its link timeout once the
frames stop, zero at an estop; the EZ1's pulse timed by its Timer 1 capture and reported at 10 Hz."""

from __future__ import annotations

import os
import subprocess
import tempfile
import threading
import time
import tty
from pathlib import Path

import pytest

from apps.sim.board_emulator import BoardEmulator
from blimp_core.base.messages import AltitudeCommand, MissionCommand, PlanarCommand
from blimp_core.hw.xbee_link import XBeeLink
from conftest import LabBridge, ask, firmware_build, wait_for

pytestmark = [pytest.mark.timeout(180), pytest.mark.system]

U_MAX = 255  # the Fio image's command range (the prototype's)
LINK_TIMEOUT = 0.3  # s, BLIMP_LINK_TIMEOUT_MS
REPORT_SLICE = 0.0005  # s of AVR time between the harness's looks at the registers
# a byte's "in" time is when the harness put it into simavr's UART input FIFO (64 bytes: simavr's
# avr_uart.h); the firmware takes it when the UART model delivers it, up to a full FIFO's bytes later
# (seen on a loaded machine: 16.5 ms), 10 bits a byte at the link's 38400 baud
UART_FIFO_DELAY = 64 * 10 / 38400
KEYS = Path(tempfile.mkdtemp(prefix="blimp-test-keys-"))  # 0700: the test's radio keys, as provision writes them


def key_file(key: bytes) -> Path:
    """A key file of `key` (hex, mode 600) for `make KEY=...`, named by the key (its own build folder)."""
    path = KEYS / f"test-{key[:4].hex()}.key"
    if not path.exists():
        fd = os.open(path, os.O_WRONLY | os.O_CREAT, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(key.hex() + "\n")
    return path


class SimulatedFio:
    """The harness's process: the pins it reports and the bytes it took, on the AVR's own clock."""

    def __init__(self, link_path, key: bytes | None = None, pulse_us: int = 0, cell_mv: int = 0):
        harness = firmware_build("simavr") / "simavr" / "blimp-avr-sim"
        image = (firmware_build("avr", key=key_file(key)) if key else firmware_build("avr")) / "avr" / "blimp-fio.elf"
        self.proc = subprocess.Popen([str(harness), str(image), str(link_path), str(pulse_us), str(cell_mv)],
                                     stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True)
        self.pins: list[tuple[float, list[int]]] = []  # (AVR s, registers)
        self.inputs: list[float] = []  # AVR s of each burst of bytes taken
        self.ready = threading.Event()
        self.lock = threading.Lock()
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()
        assert self.ready.wait(20), "the simavr harness did not start"

    def _read(self):
        for line in self.proc.stdout:
            words = line.split()
            if words[:1] == ["ready"]:
                self.ready.set()
            elif words[:1] == ["pins"]:
                with self.lock:
                    self.pins.append((int(words[1]) / 1e6, [int(w) for w in words[2:]]))
            elif words[:1] == ["in"]:
                with self.lock:
                    self.inputs.append(int(words[1]) / 1e6)

    def close(self):
        self.proc.stdin.close()
        self.proc.wait(10)

    def motors(self, registers: list[int]) -> list[float]:
        """Each motor's signed duty (-1..1) from OCR0A OCR0B OCR2A OCR2B TCCR0A TCCR2A PORTB PORTC PORTD,
        with the pins of firmware/avr/main.c."""
        ocr = registers[0:4]
        tccr0a, tccr2a, portb, portc, portd = registers[4:9]
        connected = [tccr0a & 0x80, tccr0a & 0x20, tccr2a & 0x80, tccr2a & 0x20]  # COM0A1 COM0B1 COM2A1 COM2B1
        in1 = [portc >> i & 1 for i in range(4)]
        in2 = [portd >> 2 & 1, portd >> 4 & 1, portd >> 7 & 1, portb >> 4 & 1]
        out = []
        for i in range(4):
            assert not (in1[i] and in2[i]), f"M{i + 1}: IN1 and IN2 both high"
            duty = ocr[i] / 255 if connected[i] else 0.0
            out.append((in1[i] - in2[i]) * duty)
        return out


class SerialBoard:
    """The Fio behind the blimp's XBee, for the emulated XBee pair: the bytes its UART gets go to the pty."""

    def __init__(self, link_path):
        self.fd = os.open(link_path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self.fd)
        self.radio_off = False  # the radio between the XBees fails: nothing reaches the board

    def receive(self, t, data: bytes) -> bool:
        if not self.radio_off:
            os.write(self.fd, data)
        return False  # the board's verdict comes back in its telemetry

    def take_output(self, t) -> bytes:
        try:
            return os.read(self.fd, 4096)
        except BlockingIOError:
            return b""

    def close(self):
        os.close(self.fd)


def test_the_fio_image_in_simavr_sets_table_b1_zeroes_on_link_loss_and_estop(tmp_path, iso):
    fio = SimulatedFio(tmp_path / "fio-uart")
    board = SerialBoard(tmp_path / "fio-uart")
    xbee = BoardEmulator(board, XBeeLink(host_escaped=True, board_escaped=False), tmp_path / "xbee")
    stop = threading.Event()
    telemetry = []
    lock = threading.Lock()

    def pump():  # the host's XBee and the radio, polled as the simulator does
        while not stop.wait(0.001):
            with lock:
                before = len(xbee.replies)
                xbee.poll(0.0)
                telemetry.extend(r for _, r in xbee.replies[before:])

    pumping = threading.Thread(target=pump, daemon=True)
    pumping.start()
    bridge = LabBridge(iso, tmp_path / "xbee", 'vehicle.model="prototype"')
    session, statuses = bridge.session, bridge.statuses
    alt = session.declare_publisher("blimp/v1/cmd/altitude")
    planar = session.declare_publisher("blimp/v1/cmd/planar")
    sent = [0]

    def commands(duration: float) -> None:  # at 100 Hz: u_z = -150, u = 120, v = 40
        end = time.monotonic() + duration
        while time.monotonic() < end:
            sent[0] += 1
            k, stamp = sent[0], time.monotonic()
            alt.put(AltitudeCommand(seq=k, stamp=stamp, state_seq=k, u_z=-150.0, z_hat=1.5, z_dot_hat=0.0,
                                    d_z_hat=0.0, d_z_pred=0.0, sigma_hat=1, state_age=0.0).encode())
            planar.put(PlanarCommand(seq=k, stamp=stamp, state_seq=k, mode="position", u=120.0, v_spin=40.0,
                                     d_s_hat=0.0, d_r_hat=0.0, d_psi_hat=0.0, state_age=0.0).encode())
            threading.Event().wait(0.01)

    def driving() -> bool:
        with fio.lock:
            return bool(fio.pins) and any(fio.motors(fio.pins[-1][1]))

    try:
        wait_for(lambda: statuses and statuses[-1].link_up, 15, "the bridge's link up")
        commands(1.0)
        wait_for(driving, 5, "the Fio driving its motors")
        with fio.lock:
            duties = fio.motors(fio.pins[-1][1])
        # M1 = (u - v)/2 = 40, M2 = M4 = u_z = -150, M3 = (u + v)/2 = 80, of 255: Table B.1's duty and direction
        for got, want in zip(duties, (40, -150, 80, -150)):
            assert abs(got - want / U_MAX) <= 0.01, (duties, "want", [m / U_MAX for m in (40, -150, 80, -150)])
        with lock:
            assert telemetry, "no telemetry from the Fio"  # its reports reached the host as 0x90 frames

        # the radio fails while the host goes on sending: the Fio zeroes within its link timeout
        board.radio_off = True
        threading.Thread(target=commands, args=(1.0,), daemon=True).start()
        wait_for(lambda: not driving(), 5, "the Fio zeroing without frames")
        with fio.lock:
            # the moment it zeroed: the look after its last one driving (a later change of another pin
            # while zero, such as the link LED's, is not it)
            last_driving = max(i for i, (_, regs) in enumerate(fio.pins) if any(fio.motors(regs)))
            zero_at = fio.pins[last_driving + 1][0]
            last_in = max(t for t in fio.inputs if t <= zero_at)
        print(f"the Fio zeroed {zero_at - last_in:.4f} s (AVR time) after its last byte")
        assert LINK_TIMEOUT - 0.01 <= zero_at - last_in <= LINK_TIMEOUT + 0.01 + UART_FIFO_DELAY + 2 * REPORT_SLICE, \
            (zero_at, last_in)
        time.sleep(1.1)

        # the radio back and the bridge re-armed (the lab latches after its command_stale): driving again;
        # then the operator's estop: zero while frames keep coming
        board.radio_off = False
        (early,) = ask(session, MissionCommand(seq=1, stamp=0.0, command="arm"))  # no commands yet: refused, why
        assert not early.accepted and "command_stale" in early.text, early
        commands(0.3)  # commands again: command_stale clears, the failsafe stays latched until the arm
        (armed,) = ask(session, MissionCommand(seq=1, stamp=0.0, command="arm"))
        assert armed.node == "radio" and armed.accepted, armed
        commands(0.3)
        wait_for(driving, 5, "the Fio driving again")
        (estop,) = ask(session, MissionCommand(seq=10, stamp=0.0, command="estop"))
        assert estop.accepted and "motors zero" in estop.text, estop
        estop_wall = time.monotonic()
        commands(0.5)
        wait_for(lambda: not driving(), 5, "the Fio zeroing at the estop")
        assert time.monotonic() - estop_wall < 1.0
        with fio.lock:
            zeroed = next(i for i in range(len(fio.pins) - 1, -1, -1) if any(fio.motors(fio.pins[i][1]))) + 1
            after = [fio.motors(regs) for _, regs in fio.pins[zeroed:]]
        assert after and not any(any(m) for m in after)  # and it stays zero
    finally:
        stop.set()
        pumping.join(2)
        bridge.close()
        xbee.close()
        board.close()
        fio.close()


def test_the_keyed_fio_image_takes_only_the_keyed_bridges_session(tmp_path, iso):
    """The Fio image built with a radio key (BLIMP_KEY, as blimp radio provision prints it): a bridge without
    the key drives nothing (its open frames are refused); the bridge with it opens a session through the
    XBees (PROBE, CHALLENGE, HELLO, SESSION, every MAC computed by the AVR) and drives Table B.1's duties."""
    import os

    key = os.urandom(16)
    (tmp_path / "blimp.key").write_text(key.hex())
    fio = SimulatedFio(tmp_path / "fio-uart", key)
    board = SerialBoard(tmp_path / "fio-uart")
    xbee = BoardEmulator(board, XBeeLink(host_escaped=True, board_escaped=False), tmp_path / "xbee")
    stop = threading.Event()
    lock = threading.Lock()

    def pump():
        while not stop.wait(0.001):
            with lock:
                xbee.poll(0.0)

    threading.Thread(target=pump, daemon=True).start()

    def driving() -> bool:
        with fio.lock:
            return bool(fio.pins) and any(fio.motors(fio.pins[-1][1]))

    def fly(bridge: LabBridge, seconds: float) -> None:
        alt = bridge.session.declare_publisher("blimp/v1/cmd/altitude")
        planar = bridge.session.declare_publisher("blimp/v1/cmd/planar")
        wait_for(lambda: bridge.statuses and bridge.statuses[-1].link_up, 20, "the bridge's link up")
        end, k = time.monotonic() + seconds, 0
        while time.monotonic() < end:
            k += 1
            stamp = time.monotonic()
            alt.put(AltitudeCommand(seq=k, stamp=stamp, state_seq=k, u_z=-150.0, z_hat=1.5, z_dot_hat=0.0,
                                    d_z_hat=0.0, d_z_pred=0.0, sigma_hat=1, state_age=0.0).encode())
            planar.put(PlanarCommand(seq=k, stamp=stamp, state_seq=k, mode="position", u=120.0, v_spin=40.0,
                                     d_s_hat=0.0, d_r_hat=0.0, d_psi_hat=0.0, state_age=0.0).encode())
            threading.Event().wait(0.01)

    try:
        open_bridge = LabBridge(iso, tmp_path / "xbee", 'vehicle.model="prototype"')
        try:
            fly(open_bridge, 1.0)
            assert not driving()  # a keyed board takes no open frame
        finally:
            open_bridge.close()
        keyed = LabBridge(iso, tmp_path / "xbee", 'vehicle.model="prototype"',
                          f'radio_bridge.key_file="{tmp_path / "blimp.key"}"')
        try:
            fly(keyed, 1.5)
            wait_for(driving, 5, "the keyed Fio driving")
            with fio.lock:
                duties = fio.motors(fio.pins[-1][1])
        finally:
            err = keyed.close()
    finally:
        stop.set()
        xbee.close()
        board.close()
        fio.close()
    for got, want in zip(duties, (40, -150, 80, -150)):
        assert abs(got - want / U_MAX) <= 0.01, duties
    assert "radio session 1 with the board open" in err


@pytest.mark.parametrize("pulse_us, cell_mv", [(23457, 3700), (0, 4150)])
def test_the_fio_image_times_the_ez1s_pulse_reads_its_battery_and_reports_each_reading_at_10_hz(tmp_path, pulse_us,
                                                                                                cell_mv):
    """The harness plays the EZ1: each rise of PB1 (its RX) answered by a pulse on ICP1 100 us later. A
    23.457 ms pulse (159.6 inches) spans 23 of Timer 1's millisecond periods: timed to the microsecond
    across them; without a sensor (no pulse) every reading is reported lost (width 0). And the cell: its
    voltage through the 33k / 10k divider on ADC7, read against the 1.1 V reference, in every report's
    battery section to within the ADC's step (4.6 mV) and the divider's rounding."""
    from blimp_core.hw import radio
    from blimp_core.hw.telemetry import RangeField, Telemetry

    fio = SimulatedFio(tmp_path / "fio-uart", pulse_us=pulse_us, cell_mv=cell_mv)
    board = SerialBoard(tmp_path / "fio-uart")
    reader = radio.FrameReader(False)
    readings: dict[int, RangeField] = {}
    batteries = set()
    try:
        deadline = time.monotonic() + 30
        while len(readings) < 12 and time.monotonic() < deadline:
            for raw in reader.feed(board.take_output(0.0)):
                frame = radio.parse_api_frame(raw, False)
                assert frame[0] == 0x10  # a transmit request to the host's XBee, the report in it
                report = Telemetry.decode(frame[14:])
                assert report.has_range and report.command_age_ms is None  # no command yet
                readings[report.reading.seq] = report.reading
                batteries.add(report.battery_mv)
            threading.Event().wait(0.01)
    finally:
        board.close()
        fio.close()
    seqs = sorted(readings)
    assert len(seqs) >= 12 and seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # none skipped
    times = [readings[k].board_ms for k in seqs]
    assert all(b - a == 100 for a, b in zip(times, times[1:]))  # one every 100 ms of the AVR's clock
    assert {readings[k].width_us for k in seqs} == ({pulse_us} if pulse_us else {0})
    measured = batteries - {None}  # the first report may come before the first conversion
    assert measured and all(abs(mv - cell_mv) <= 12 for mv in measured), (batteries, cell_mv)


def test_the_keyed_fio_image_confirms_each_session_through_a_probe_flood(tmp_path):
    """The AVR image with a key, its UART flooded with PROBEs right after each of the host's HELLOs (30
    of them, back to back at the baud rate, while the board computes the HELLO's MAC and sends its
    answer): the SESSION confirmation comes, every time (10 handshakes), so the host's session opens; the
    flood gets CHALLENGEs (one a frame the board sends: tens at most), never in the SESSION's place. (The
    core's own bound, on the host: the confirmation is the first handshake frame after the HELLO,
    tests/test_board_auth.py.)"""
    from blimp_core.hw import radio, radio_auth
    from blimp_core.hw.radio_auth import HostSession
    from blimp_core.hw.xbee_link import parse_transmit, receive_frame

    key = bytes.fromhex("3f1a9c0d5e7b2846a1c3e5f7092b4d6e")
    fio = SimulatedFio(tmp_path / "fio-uart", key)
    board = SerialBoard(tmp_path / "fio-uart")
    reader = radio.FrameReader(False)
    sent: list[bytes] = []  # the RF data of each handshake frame the board sent, in order (its range reports aside)

    def uart(rf: bytes) -> bytes:  # what the blimp's XBee hands the Fio (DigiMesh, API 1)
        return receive_frame("digimesh", rf, 0x0013A20040A1B2C3, 0xFFFE, False)

    def heard() -> int:
        for raw in reader.feed(board.take_output(0.0)):
            rf = parse_transmit(radio.parse_api_frame(raw))[2]
            if rf[:1] in (b"C", b"S"):  # CHALLENGE, SESSION
                sent.append(rf)
        return len(sent)

    try:
        for attempt in range(10):
            host = HostSession(key)
            before = len(sent)
            probe = uart(host.start())
            for _ in range(40):  # again each 0.5 s, as the bridge does (the first may come as the AVR boots)
                board.receive(0.0, probe)
                try:
                    wait_for(lambda: heard() > before, 0.5, "the board's challenge")
                    break
                except AssertionError:
                    continue
            assert len(sent) > before, f"no challenge from the board in 20 s (handshake {attempt})"
            hello = host.answer(sent[before])
            after_hello = len(sent)
            board.receive(0.0, uart(hello) + uart(radio_auth.probe()) * 30)
            wait_for(lambda: any(rf[:1] == b"S" for rf in sent[after_hello:]) or heard() < 0, 20,
                     f"the board's SESSION for HELLO {attempt}")
            first = next(i for i in range(after_hello, len(sent)) if sent[i][:1] == b"S")
            assert host.answer(sent[first]) is None and host.session is not None, attempt
            wait_for(lambda: heard() > first + 1, 20, "the flood's challenge after the confirmation")
    finally:
        board.close()
        fio.close()
