"""Radio bridge: cmd/altitude + cmd/planar (paired by state_seq) -> the failsafe -> mixing (M2 = M4 =
u_z, M3 = (u + v)/2, M1 = (u - v)/2), saturation, the XBee frame, sent; blimp/<v>/motors says what
was sent, blimp/<v>/radio/status how the link is, blimp/<v>/failsafe the failsafe's mode.

Transports: "sim" puts the frame bytes on blimp/<v>/radio/frame for the simulator's firmware;
"serial" writes them to the host's XBee (blimp_core/hw/serial_link.py; API 1 or 2, to dest64), with a frame
id per frame so every transmit status (0x8B) is counted as acked or failed; the port is reopened when
it comes back after a loss, and each loss is logged, counted (events.radio_link_losses) and published.

The prototype ([vehicle] sensing = "ultrasonic"): each range reading in the board's telemetry goes out on
blimp/<v>/range (blimp_core/hw/rangefinder.py: the pulse as an altitude, board time on our clock with the
radio's delay; with a key only reports with the session's MAC); cmd/altitude is paired with the set
point (no planar controller) and the planar motors are zero.

Failsafe: the state machine of blimp_core/gnc/failsafe.py, here because this is the last process before
the motors and it sees every trigger: the commands' state age (mocap stale), the states (estimator
stale), the command pairs (command stale), the serial link, the required nodes' liveliness and the
operator's estop/arm on mission/command. Every command pair is answered by one frame (so a lockstep
simulation goes on): the command when armed, the held one in hold, a disarmed one otherwise; while no
pair comes, the machine is stepped every FAILSAFE_TICK and disarmed frames go out every
failsafe_period once the hold is over. Every transition is logged, published on blimp/<v>/failsafe
and recorded. A disarmed frame is accepted by the firmware even when its seq is not newer (it can
only stop the motors).
"""

from __future__ import annotations



from blimp_core.base.keys import ConfigError
from blimp_core.base.config import radio_key, stamps_on_clock
from blimp_core.base.sections import vehicle_value
from blimp_core.base import topics
from blimp_core.bus.node import Node
from blimp_core.bus.ports import Refused, remember
from blimp_core.bus.process import app_main
from blimp_core.gnc.battery import BatteryConfig, BatteryMonitor
from blimp_core.gnc.failsafe import Failsafe, FailsafeConfig
from blimp_core.gnc.motor_gate import MotorGate
from blimp_core.base.messages import AltitudeCommand, Battery, FailsafeStatus, MissionCommand, Motors, PlanarCommand, RadioStatus, \
    Range, Setpoint, State, Teleop
from blimp_core.models.params import vehicle_params
from blimp_core.hw.rangefinder import BoardClock, reading_of
from blimp_core.hw.radio import FrameError, MotorPayload, XBeeMode, baud_check
from blimp_core.hw.telemetry import Telemetry
from blimp_core.hw.radio_auth import CHALLENGE_MAGIC, SESSION_MAGIC, HostSession
from apps.radio.links import SerialTransport, SimTransport
from blimp_core.base.timing import elapsed

STATUS_TIMEOUT = 0.5  # wall s: a frame without its transmit status by then counts as failed
# s between steps of the failsafe machine while no command pair comes (each pair steps it too): a hold
# ends within a tick of hold_time, as in blimp scenario's flights (stepped every control period); the
# disarmed frames still go out every failsafe_period. Its late ticks are not counted as deadline misses
# (on the wall each transition's stamp says when it came)
FAILSAFE_TICK = 0.01
HANDSHAKE_PERIOD = 0.2  # wall s between session requests while the board has none with us
BATTERY_PERIOD = 0.1  # s between battery samples out (the board measures it at 10 Hz; it changes in minutes)


def required_nodes(node: Node) -> list[str]:
    """[failsafe] required, or every process of this vehicle but the router, the simulator and us."""
    listed = node.deployment["failsafe"]["required"]
    if listed:
        return listed
    return [name for name, p in node.deployment.processes.items() if p["vehicle"] == node.vehicle
            and p["app"] not in ("router", "plant_sim", "radio_bridge")]


class RadioBridge:
    """The radio bridge's glue (state in an object): the failsafe on the chain's command pairs,
    one frame to the board for each through the transport (SimTransport, SerialTransport), the board's
    reports (its refusals, the prototype's range readings), the authenticated session, the link's status."""

    def __init__(self, node: Node, cfg: dict):
        self.node, self.cfg = node, cfg
        self.gate = MotorGate(vehicle_params(node.deployment["vehicle"]).altitude.u_max)
        self.dest64 = int(vehicle_value(node.deployment.sections, "radio_bridge", "dest64", node.vehicle), 16)
        self.detect = cfg["transport"] == "serial" and cfg["family"] == "auto" and cfg["api_mode"] != 0
        self.mode = XBeeMode("digimesh" if cfg["family"] == "auto" else cfg["family"], cfg["api_mode"])
        if cfg["transport"] == "serial":
            verdict, line = baud_check(self.mode, self.dest64, node.deployment["controllers"]["rate"], cfg["baud"])
            if verdict == "fail":
                raise ConfigError(f"the serial line cannot carry the commands: {line}; set the XBee's BD and "
                                  "[radio_bridge] baud higher (and [controllers] rate)")
            (node.log.warning if verdict == "warn" else node.log.info)("serial line: %s", line)
        self.motors_out = node.publisher(topics.MOTORS)
        self.status = node.publisher(topics.RADIO_STATUS, reliable=False)
        self.counts = {"sent": 0, "acked": 0, "failed": 0}
        self.outstanding: dict[int, float] = {}  # frame id -> wall time sent
        self.last_seq = 0  # the pose seq of the last frame out
        self.out_at = -1.0  # when the last frame went out (node clock)
        self.answered: dict[int, bytes] = {}  # pose seq -> the frame that answered it (the last few)
        self.last_raw = b""
        key = radio_key(node.deployment, node.vehicle)
        self.session = HostSession(key) if key else None  # the authenticated link: PROTOCOL.md 3.2
        if self.session is None and cfg["transport"] == "serial":
            node.log.warning("no radio key: the frames are open, anyone with an XBee on the channel and PAN ID can "
                             "command this blimp; set [radio_bridge] key_file (blimp radio provision)")
        self.battery = BatteryMonitor(BatteryConfig.from_section(node.deployment["battery"],
                                                                 node.deployment["vehicle"]["model"]))
        self.battery_out = node.publisher(topics.BATTERY, served=True)  # blimp status reads it
        self.battery_at = -1e9  # stamp of the last battery sample out
        self.battery_level = "ok"
        self.failsafe = Failsafe(FailsafeConfig.from_section(node.deployment["failsafe"]))
        self.failsafe_out = node.publisher(topics.FAILSAFE)
        self.required = set(required_nodes(node))
        self.ultrasonic = node.deployment["vehicle"]["sensing"] == "ultrasonic"
        self.on_clock = stamps_on_clock(node.deployment) or self.ultrasonic  # range stamps are mapped onto our clock
        self.seen: set[str] = set()
        # the prototype: the board's range readings, from its telemetry, as altitude (blimp_core/hw/rangefinder.py)
        self.ranges = node.publisher(topics.RANGE) if self.ultrasonic else None
        # the simulator's board runs on its clock
        self.board_clock = BoardClock(fixed=node.deployment["time"]["mode"] == "sim")
        self.board_reading_seq: int | None = None
        self.board_rejected: int | None = None
        self.board_report = b""
        self.asked_at = -10.0  # wall time of the last PROBE
        self.transport = SimTransport(self) if cfg["transport"] == "sim" else SerialTransport(self)

        if self.ultrasonic:
            node.subscribe_pair(topics.CMD_ALTITUDE, lambda c: c.state_seq, topics.SETPOINT,
                                lambda s: s.state_seq, self.send_altitude_only)
        else:
            node.subscribe_pair(topics.CMD_ALTITUDE, lambda c: c.state_seq, topics.CMD_PLANAR,
                                lambda c: c.state_seq, self.send)
        node.subscribe(topics.STATE, self.on_state)
        node.subscribe(topics.TELEOP, self.on_gamepad)
        node.answer(topics.MISSION_COMMAND, self.on_operator)
        node.watch_alive(node.key(topics.ALIVE, "*"), self.on_alive)
        node.every(min(FAILSAFE_TICK, cfg["failsafe_period"]), self.check, counted=False)  # its stamps say how late
        node.every(1.0, self.publish_status, wall=True)
        if self.session is not None:
            node.every(HANDSHAKE_PERIOD, self.handshake, wall=True, counted=False)
            self.handshake()
        node.every(1.0, self.publish_failsafe, wall=True)

    # ------------------------------------------------------------ the board's side

    def on_telemetry(self, rf: bytes) -> None:
        """A report of the board: its refusals counted (attacks), its range reading published."""
        node, session = self.node, self.session
        try:
            telemetry = Telemetry.decode(rf, session)
        except FrameError as err:
            node.reject("radio/telemetry", str(err))
            return
        if session is not None and not telemetry.authenticated:
            # with a key only the board's MAC is trusted: anyone can send an open report (false altitudes,
            # battery voltages, board times, refusals), and the board sends them before a session: none of
            # it is used
            node.events["telemetry_unauthenticated"] += 1
            node.reject("radio/telemetry", "a report without the session's MAC: not used")
            return
        node.events["telemetry"] += 1
        refused = telemetry.rejected - (self.board_rejected if self.board_rejected is not None else telemetry.rejected)
        if refused > 0:  # frames the board refused since its last report (a reboot starts again at 0)
            node.events["board_refused"] += refused
            node.log.warning("the board refused %d frame(s) (%d in all): forged, replayed, of another key, "
                             "or damaged", refused, telemetry.rejected)
        self.board_rejected = telemetry.rejected
        now = node.clock.now()
        self.board_clock.report(now, telemetry.board_ms, telemetry.last_seq, telemetry.command_age_ms)
        if telemetry.battery_mv is not None:
            self.on_battery(max(0.0, self.board_clock.host_time(telemetry.board_ms)), telemetry.battery_mv / 1000.0)
        reading = telemetry.reading
        if not self.ultrasonic or reading is None:
            return
        repeated, self.board_report = rf == self.board_report, rf
        if reading.seq == self.board_reading_seq:  # a reading already published; the very same report again:
            if repeated and self.board_clock.fixed:  # the lockstep simulator re-sent its unanswered step
                self.ranges.repeat(reading.seq)  # answered again as before
            return
        last = self.board_reading_seq
        if last is not None and reading.seq > last + 1:
            node.events["range_missed"] += reading.seq - last - 1  # reports lost on the radio
        self.board_reading_seq = reading.seq
        measured = reading_of(reading.width_us, self.cfg["ultrasonic_offset"])
        node.events["range_readings"] += 1
        if measured.problem:
            node.events[f"range_{measured.problem}"] += 1
        stamp = max(0.0, self.board_clock.host_time(reading.board_ms))
        self.ranges.put(Range(seq=self.ranges.next_seq(), stamp=stamp, board_seq=reading.seq, width_us=measured.width_us,
                              inches=measured.inches, z=measured.z, valid=measured.valid, problem=measured.problem,
                              delay=self.board_clock.delay, age=max(0.0, now - stamp)), answers=reading.seq)

    def on_gamepad(self, sample: Teleop) -> None:
        """The gamepad's estop: the failsafe's, as the operator's (latched until blimp mission arm)."""
        if sample.estop:
            self.node.log.warning("gamepad: estop")
            self.failsafe.estop()
            self.advance()

    def on_battery(self, stamp: float, volts: float) -> None:
        """The board's battery, measured at `stamp`: monitored, published at most every BATTERY_PERIOD and at
        each change of level, recorded; a level reached is said."""
        reading = self.battery.step(stamp, volts)
        changed = reading.level != self.battery_level
        if changed:
            self.battery_level = reading.level
            if reading.level != "ok":
                self.node.log.warning("battery %s: %.2f V per cell (filtered) for %g s", reading.level,
                                      reading.per_cell, self.battery.config.hold)
                self.node.events[f"battery_{reading.level}"] += 1
        if not changed and stamp - self.battery_at < BATTERY_PERIOD:
            return
        self.battery_at = stamp
        out = self.battery_out
        out.put(Battery(seq=out.next_seq(), stamp=stamp, voltage=reading.voltage, filtered=reading.filtered,
                        per_cell=reading.per_cell, cells=self.battery.config.cells, level=reading.level,
                        since=-1.0 if reading.since is None else reading.since))
        if self.node.recorder:
            self.node.recorder.scalars(stamp, **{"battery/voltage": reading.voltage, "battery/filtered": reading.filtered,
                                                 "battery/per_cell": reading.per_cell})

    def on_board_rf(self, rf: bytes) -> bool:
        """The board's CHALLENGE or SESSION (True), answered; anything else is not the session's."""
        node, session = self.node, self.session
        if session is None or rf[:1] not in (bytes((CHALLENGE_MAGIC,)), bytes((SESSION_MAGIC,))):
            return False
        try:
            reply = session.answer(rf)
        except FrameError as err:  # not the board's answer to us: someone else's, forged, or damaged
            node.reject("radio/session", str(err))
            node.events["handshake_refused"] += 1
            if node.events["handshake_refused"] in (1, 10, 100, 1000):
                node.log.warning("radio handshake refused (%d so far): %s", node.events["handshake_refused"], err)
            return True
        if reply is not None:
            self.transport.transmit(self.mode.wrap(reply, self.dest64, 0))
        else:
            node.events["radio_sessions"] += 1
            node.log.info("radio session %d with the board open (session %08x)", session.sessions,
                          session.session & 0xFFFFFFFF)
            self.publish_status()  # link up: the board takes our commands now
        return True

    def on_board_report(self, rf: bytes) -> None:
        if not self.on_board_rf(rf):
            self.on_telemetry(rf)

    def handshake(self) -> None:
        """Ask the board for a session while there is none (a handshake in flight is given
        HANDSHAKE_PERIOD before it is started again: a second one would replace the first)."""
        session = self.session
        if session is None or session.ready or not self.transport.carrier_up() or \
                elapsed() - self.asked_at < HANDSHAKE_PERIOD:
            return
        self.asked_at = elapsed()
        self.transport.transmit(self.mode.wrap(session.start(), self.dest64, 0))

    def link_up(self) -> bool:
        """Can our commands reach the board and be taken? (With a key: a session is open.)"""
        return self.transport.carrier_up() and (self.session is None or self.session.ready)

    # ------------------------------------------------------------ frames out

    def next_frame_id(self) -> int:
        if self.cfg["transport"] == "sim" or self.mode.transparent:
            return 0  # the simulator's board sends no status, nor does a module in transparent mode
        return self.transport.xbee.next_frame_id()  # the host XBee's: its statuses say whose frame they answer

    def send_frame(self, payload: MotorPayload) -> None:
        session = self.session
        if session is not None and not session.ready:  # nothing the board would take: no session yet
            self.node.events["frames_without_session"] += 1
            return
        frame_id = self.next_frame_id()
        rf = (session.command(payload.seq, payload.armed, payload.estop, payload.motors) if session is not None
              else payload.encode())
        raw = self.mode.wrap(rf, self.dest64, frame_id)
        self.last_raw = raw
        if self.transport.transmit(raw):
            if payload.seq not in self.board_clock.sent_at:  # the first frame of a seq: what its round trip times
                self.board_clock.sent(payload.seq, self.node.clock.now())
            self.counts["sent"] += 1
            if frame_id:
                self.outstanding[frame_id] = elapsed()

    def advance(self) -> str:
        """Step the failsafe now; publish, log and record its transitions."""
        node, failsafe = self.node, self.failsafe
        state = failsafe.step(node.clock.now())
        for tr in failsafe.transitions:
            (node.log.info if tr.after == "armed" else node.log.warning)(
                "failsafe %s -> %s at %.2f s [%s]: %s", tr.before, tr.after, tr.t, ",".join(tr.triggers), tr.why)
            node.events[f"failsafe_{tr.after}"] += 1
            self.failsafe_out.put(FailsafeStatus(seq=self.failsafe_out.next_seq(), stamp=max(0.0, tr.t), mode=tr.after,
                                                 previous=tr.before, triggers=",".join(tr.triggers), why=tr.why))
            if node.recorder:
                node.recorder.text(max(0.0, tr.t), "failsafe", f"{tr.before} -> {tr.after} [{','.join(tr.triggers)}]: "
                                   f"{tr.why}", level="INFO" if tr.after == "armed" else "WARN")
        failsafe.transitions.clear()
        return state

    def out(self, seq: int, stamp: float, motors: tuple, armed: bool, state: str) -> None:
        """One frame to the board and its Motors sample."""
        node = self.node
        self.send_frame(MotorPayload(seq, armed, False, motors))
        self.out_at = node.clock.now()
        why = "" if state == "armed" else f"{state}: {','.join(self.failsafe.triggers(node.clock.now()))}"[:64]
        self.motors_out.put(Motors(seq=self.motors_out.next_seq(), stamp=max(0.0, stamp), state_seq=seq,
                                   commands=motors, armed=armed, failsafe=why))
        if node.recorder:
            node.recorder.scalars(stamp, **{f"motors/M{i + 1}": m for i, m in enumerate(motors)})

    def send(self, alt: AltitudeCommand, planar: PlanarCommand) -> None:
        node = self.node
        if alt.state_seq in self.answered:  # re-sent down the chain: the same
            node.events["frames_repeated"] += 1  # frame again, the failsafe not stepped on it twice
            self.transport.transmit(self.answered[alt.state_seq])
            return
        motors, armed = self.gate.mixed(alt, planar)
        now = node.clock.now()
        # the age of the measurement flown on: its age in the state, plus how late the pose came (a
        # latency spike) where the stamps are on our clock
        late = max(0.0, now - alt.stamp) if self.on_clock else 0.0
        self.failsafe.on_command(now, max(alt.state_age, planar.state_age) + late)
        state = self.advance()
        self.last_seq = alt.state_seq
        motors, armed = self.gate.gate(state, motors, armed)
        self.out(alt.state_seq, alt.stamp, motors, armed, state)
        remember(self.answered, alt.state_seq, self.last_raw)  # the frame that answered this pose
        node.trace("handoff", alt.state_seq)  # the frame answering pose state_seq is with the transport

    def send_altitude_only(self, alt: AltitudeCommand, sp: Setpoint) -> None:
        """No planar sensing (the prototype): no planar controller, the planar motors zero, armed by the set
        point's mode."""
        self.send(alt, PlanarCommand(seq=alt.seq, stamp=alt.stamp, state_seq=alt.state_seq, mode=sp.mode, u=0.0,
                                     v_spin=0.0, d_s_hat=0.0, d_r_hat=0.0, d_psi_hat=0.0, state_age=alt.state_age))

    def check(self) -> None:
        """Step the machine (every FAILSAFE_TICK); disarmed frames every failsafe_period while it says
        zero and no pair is answered (a pair in zero is answered by one). During a hold nothing is
        sent: the board keeps the last frame's motors (for at most its link_timeout), and a repeat
        would be refused as a replay."""
        state = self.advance()
        now = self.node.clock.now()
        if state in ("zero", "latched") and now - self.out_at >= self.cfg["failsafe_period"] - 1e-9:
            self.out(self.last_seq, now, (0, 0, 0, 0), False, state)

    # ------------------------------------------------------------ the failsafe's other inputs

    def on_state(self, state: State) -> None:
        self.failsafe.on_state(self.node.clock.now())

    def on_alive(self, name: str, alive: bool) -> None:
        if name not in self.required:
            return
        if alive:
            self.seen.add(name)
        elif name in self.seen:  # a node that died; one not yet started is no trigger (nothing comes from it)
            self.node.log.warning("required node %s lost", name)
        self.failsafe.on_node(name, alive or name not in self.seen)
        self.advance()

    def on_operator(self, cmd: MissionCommand) -> str | None:
        """estop and arm are the failsafe's (the sequencer answers the rest). An arm that cannot take
        effect now (a trigger active) is refused with the triggers: the operator arms again once clear."""
        failsafe = self.failsafe
        if cmd.command == "estop":
            failsafe.estop()
        elif cmd.command == "arm":
            failsafe.arm()
        else:
            return None
        self.node.log.warning("operator: %s", cmd.command)
        state = self.advance()
        if cmd.command == "estop":
            return "estop: motors zero until blimp mission arm"
        if state != "armed":
            raise Refused(f"arm: the failsafe stays {state} while {', '.join(failsafe.triggers(self.node.clock.now()))} "
                          "last; arm again once they clear (blimp status)")
        return "armed: motors follow the commands"

    def publish_failsafe(self) -> None:  # the mode every second (a controller that started late learns it)
        failsafe, now = self.failsafe, self.node.clock.now()
        self.failsafe_out.put(FailsafeStatus(seq=self.failsafe_out.next_seq(), stamp=max(0.0, now),
                                             mode=failsafe.mode, previous=failsafe.mode,
                                             triggers=",".join(failsafe.triggers(now)), why="periodic"))

    def publish_status(self) -> None:
        now = elapsed()
        for frame_id, sent_at in list(self.outstanding.items()):
            if now - sent_at > STATUS_TIMEOUT:
                del self.outstanding[frame_id]
                self.counts["failed"] += 1
        counts = self.counts
        self.status.put(RadioStatus(seq=self.status.next_seq(), stamp=max(0.0, self.node.clock.now()),
                                    link_up=self.link_up(), sent=counts["sent"], acked=counts["acked"],
                                    failed=counts["failed"], rejected=sum(self.node.rejected.values())))


FOLLOWS_CLOCK = True  # its failsafe steps and link timeouts on the clock


def build(node: Node, cfg: dict) -> RadioBridge:
    return RadioBridge(node, cfg)


if __name__ == "__main__":
    app_main("radio_bridge", build, follows_clock=FOLLOWS_CLOCK)
