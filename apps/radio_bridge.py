"""Radio bridge: cmd/altitude + cmd/planar (paired by state_seq) -> the failsafe -> mixing (M2 = M4 =
u_z, M3 = (u + v)/2, M1 = (u - v)/2), saturation, the XBee frame, sent; blimp/<v>/motors says what
was sent, blimp/<v>/radio/status how the link is, blimp/<v>/failsafe the failsafe's mode.

Transports: "sim" puts the frame bytes on blimp/<v>/radio/frame for the simulator's firmware;
"serial" writes them to the host's XBee (apps/serial_link.py; API 1 or 2, to dest64), with a frame
id per frame so every transmit status (0x8B) is counted as acked or failed; the port is reopened when
it comes back after a loss, and each loss is logged, counted (events.radio_link_losses) and published.

The prototype ([vehicle] sensing = "ultrasonic"): each range reading in the board's telemetry goes out on
blimp/<v>/range (blimp_core/rangefinder.py: the pulse as an altitude, board time on our clock with the
radio's delay; with a key only reports with the session's MAC); cmd/altitude is paired with the set
point (no planar controller) and the planar motors are zero.

Failsafe: the state machine of blimp_core/failsafe.py, here because this is the last process before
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

from pathlib import Path

import rerun as rr

from apps.mocap_bridge import stamps_on_clock
from blimp_core import topics
from blimp_core.bus import Node, Refused, app_main
from blimp_core.config import radio_key
from blimp_core.failsafe import Failsafe, FailsafeConfig
from blimp_core.flight import mix_motors
from blimp_core.messages import AltitudeCommand, FailsafeStatus, MissionCommand, Motors, PlanarCommand, RadioStatus, \
    Range, Setpoint, State
from blimp_core.params import vehicle_params
from blimp_core.rangefinder import BoardClock, reading_of
from blimp_core.radio import AT_COMMAND, AT_RESPONSE, CHALLENGE_MAGIC, SESSION_MAGIC, TELEMETRY_VERSION, FrameError, \
    HostSession, MotorPayload, Telemetry, XBeeMode, api_frame, baud_check, identify_module, parse_api_frame, receive_payload
from blimp_core.recording import ENV_RUN_DIR
from blimp_core.timing import elapsed

STATUS_TIMEOUT = 0.5  # wall s: a frame without its transmit status by then counts as failed
# s between steps of the failsafe machine while no command pair comes (each pair steps it too): a hold
# ends within a tick of hold_time, as in blimp scenario's flights (stepped every control period); the
# disarmed frames still go out every failsafe_period. Its late ticks are not counted as deadline misses
# (on the wall each transition's stamp says when it came)
FAILSAFE_TICK = 0.01
HANDSHAKE_PERIOD = 0.2  # wall s between session requests while the board has none with us


def serial_port_path(node: Node, cfg: dict) -> str:
    """[radio_bridge] serial_port; a relative path is taken in the run directory (where the
    simulator's emulated board links its pseudo-terminal)."""
    import os

    port = Path(cfg["serial_port"])
    if port.is_absolute() or not os.environ.get(ENV_RUN_DIR):
        return str(port)
    return str(Path(os.environ[ENV_RUN_DIR]) / port)


def required_nodes(node: Node) -> list[str]:
    """[failsafe] required, or every process of this vehicle but the router, the simulator and us."""
    listed = node.deployment["failsafe"]["required"]
    if listed:
        return listed
    return [name for name, p in node.deployment.processes.items() if p["vehicle"] == node.vehicle
            and p["app"] not in ("router", "plant_sim", "radio_bridge")]


def build(node: Node, cfg: dict) -> None:
    u_max = vehicle_params(node.deployment["vehicle"]).altitude.u_max
    dest64 = int(cfg["dest64"], 16)
    detect = cfg["transport"] == "serial" and cfg["family"] == "auto" and cfg["api_mode"] != 0
    mode = XBeeMode("digimesh" if cfg["family"] == "auto" else cfg["family"], cfg["api_mode"])
    if cfg["transport"] == "serial":
        verdict, line = baud_check(mode, dest64, node.deployment["controllers"]["rate"], cfg["baud"])
        if verdict == "fail":
            node.log.error("the serial line cannot carry the commands: %s; set the XBee's BD and [radio_bridge] "
                           "baud higher (and [controllers] rate)", line)
            raise SystemExit(2)
        (node.log.warning if verdict == "warn" else node.log.info)("serial line: %s", line)
    motors_out = node.publisher(topics.MOTORS)
    status = node.publisher(topics.RADIO_STATUS, reliable=False)
    counts = {"sent": 0, "acked": 0, "failed": 0}
    outstanding: dict[int, float] = {}  # frame id -> wall time sent
    # held: the last motors passed while armed; out_at: when the last frame went out (node clock)
    last = {"seq": 0, "frame_id": 0, "held": ((0, 0, 0, 0), False), "out_at": -1.0, "answered": None, "raw": b""}
    key = radio_key(node.deployment)
    session = HostSession(key) if key else None  # the authenticated link: PROTOCOL.md 3.2
    if session is None and cfg["transport"] == "serial":
        node.log.warning("no radio key: the frames are open, anyone with an XBee on the channel and PAN ID can "
                         "command this blimp; set [radio_bridge] key_file (blimp radio provision)")
    failsafe = Failsafe(FailsafeConfig.from_section(node.deployment["failsafe"]))
    failsafe_out = node.publisher(topics.FAILSAFE)
    required = set(required_nodes(node))
    ultrasonic = node.deployment["vehicle"]["sensing"] == "ultrasonic"
    on_clock = stamps_on_clock(node.deployment) or ultrasonic  # range stamps are mapped onto our clock
    seen: set[str] = set()
    # the prototype: the board's range readings, from its telemetry, as altitude (blimp_core/rangefinder.py)
    ranges = node.publisher(topics.RANGE) if ultrasonic else None
    board_clock = BoardClock(fixed=node.deployment["time"]["mode"] == "sim")  # the simulator's board runs on its clock
    board = {"reading_seq": None, "rejected": None, "report": b""}

    def on_telemetry(rf: bytes) -> None:
        """A report of the board: its refusals counted (attacks), its range reading published."""
        try:
            telemetry = Telemetry.decode(rf, session)
        except FrameError as err:
            node.reject("radio/telemetry", str(err))
            return
        if session is not None and telemetry.version != TELEMETRY_VERSION and not telemetry.authenticated:
            # with a key only the board's MAC is trusted: anyone can send an open report (false altitudes,
            # board times, refusals), and the board sends them before a session: none of it is used
            node.events["range_unauthenticated"] += 1
            node.reject("radio/telemetry", "a range report without the session's MAC: not used")
            return
        node.events["telemetry"] += 1
        refused = telemetry.rejected - (board["rejected"] if board["rejected"] is not None else telemetry.rejected)
        if refused > 0:  # frames the board refused since its last report (a reboot starts again at 0)
            node.events["board_refused"] += refused
            node.log.warning("the board refused %d frame(s) (%d in all): forged, replayed, of another key, "
                             "or damaged", refused, telemetry.rejected)
        board["rejected"] = telemetry.rejected
        now = node.clock.now()
        board_clock.report(now, telemetry.board_ms, telemetry.last_seq, telemetry.command_age_ms)
        reading = telemetry.reading
        if not ultrasonic or reading is None:
            return
        repeated, board["report"] = rf == board["report"], rf
        if reading.seq == board["reading_seq"]:  # a reading already published; the very same report again:
            if repeated and board_clock.fixed:  # the lockstep simulator re-sent its unanswered step
                ranges.repeat(reading.seq)  # answered again as before
            return
        last = board["reading_seq"]
        if last is not None and reading.seq > last + 1:
            node.events["range_missed"] += reading.seq - last - 1  # reports lost on the radio
        board["reading_seq"] = reading.seq
        measured = reading_of(reading.width_us, cfg["ultrasonic_offset"])
        node.events["range_readings"] += 1
        if measured.problem:
            node.events[f"range_{measured.problem}"] += 1
        stamp = max(0.0, board_clock.host_time(reading.board_ms))
        ranges.put(Range(seq=ranges.next_seq(), stamp=stamp, board_seq=reading.seq, width_us=measured.width_us,
                         inches=measured.inches, z=measured.z, valid=measured.valid, problem=measured.problem,
                         delay=board_clock.delay, age=max(0.0, now - stamp)), answers=reading.seq)

    def on_board_rf(rf: bytes) -> bool:
        """The board's CHALLENGE or SESSION (True), answered; anything else is not the session's."""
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
            transmit(mode.wrap(reply, dest64, 0))
        else:
            node.events["radio_sessions"] += 1
            node.log.info("radio session %d with the board open (session %08x)", session.sessions,
                          session.session & 0xFFFFFFFF)
            publish_status()  # link up: the board takes our commands now
        return True

    asked = [-10.0]  # wall time of the last PROBE

    def handshake() -> None:
        """Ask the board for a session while there is none (a handshake in flight is given
        HANDSHAKE_PERIOD before it is started again: a second one would replace the first)."""
        if session is None or session.ready or not carrier_up() or elapsed() - asked[0] < HANDSHAKE_PERIOD:
            return
        asked[0] = elapsed()
        transmit(mode.wrap(session.start(), dest64, 0))

    def link_up() -> bool:
        """Can our commands reach the board and be taken? (With a key: a session is open.)"""
        return carrier_up() and (session is None or session.ready)

    if cfg["transport"] == "sim":
        frames = node.publisher(topics.RADIO_FRAME)

        def transmit(raw: bytes) -> bool:
            frames.put(raw)
            return True

        def carrier_up() -> bool:
            return True

        def on_board_frame(raw: bytes) -> None:  # what the simulated board sent, through the XBees
            try:
                data = parse_api_frame(raw, mode.escaped)
            except FrameError as err:
                node.reject("radio/rx", str(err))
                return
            received = receive_payload(data) if not mode.transparent else (None, data)
            if received is None:
                node.reject("radio/rx", "not a receive frame")
            elif not on_board_rf(received[1]):
                on_telemetry(received[1])

        if session is not None or ultrasonic:  # (handshakes carry no time: taken before the first clock sample too)
            node.radio_rx = node.session.declare_subscriber(
                node.key(topics.RADIO_RX), lambda s: node.inject(on_board_frame, s.payload.to_bytes()))
    else:
        from apps.serial_link import SerialLink

        module = {"identified": not detect, "answers": {}, "asked_at": -10.0, "said": ""}

        def on_board_report(rf: bytes) -> None:
            if not on_board_rf(rf):
                on_telemetry(rf)

        def on_frame(data: bytes) -> None:  # node loop
            if mode.transparent:  # the board's envelopes come as they are
                on_board_report(data)
                return
            try:
                status = mode.delivery(data)
            except FrameError as err:
                node.reject("radio/serial", str(err))
                return
            if status is not None:
                if outstanding.pop(status[0], None) is not None:
                    counts["acked" if status[1] else "failed"] += 1
            elif data[0] == AT_RESPONSE and len(data) >= 5:
                module["answers"][bytes(data[2:4])] = bytes(data[5:]) if data[4] == 0 else None
                identify()
            elif (received := receive_payload(data)) is not None:
                on_board_report(received[1])

        def say(level, text: str, *args) -> None:  # once per change of what is wrong
            line = text % args
            if line != module["said"]:
                module["said"] = line
                level("%s", line)

        def ask_module() -> None:
            """The module's HV, VR and AP (AT queries), every second until it answers."""
            if module["identified"] or not link.up or elapsed() - module["asked_at"] < 1.0:
                return
            if module["asked_at"] >= 0 and not module["answers"]:
                say(node.log.error, "the XBee on %s does not answer AT queries in API mode %d at %d baud: set its "
                    "AP and BD to [radio_bridge] api_mode and baud (XCTU), or set [radio_bridge] family",
                    link.port_name, cfg["api_mode"], cfg["baud"])
            module["asked_at"] = elapsed()
            for i, command in enumerate((b"HV", b"VR", b"AP")):
                link.send(api_frame(bytes((AT_COMMAND, 0xF0 + i)) + command, mode.escaped))

        def identify() -> None:
            nonlocal mode
            answers = module["answers"]
            if module["identified"] or not all(c in answers for c in (b"HV", b"VR", b"AP")):
                return
            found = identify_module(answers[b"HV"] or b"", answers[b"VR"] or b"")
            ap = answers[b"AP"][0] if answers[b"AP"] else None
            if ap != cfg["api_mode"]:
                say(node.log.error, "the XBee is in AP = %s but [radio_bridge] api_mode = %d: set one to the other",
                    ap, cfg["api_mode"])
                return
            if found is None:
                say(node.log.error, "unknown XBee (HV %s, VR %s): set [radio_bridge] family", answers[b"HV"].hex(),
                    answers[b"VR"].hex())
                return
            mode = XBeeMode(found[0], cfg["api_mode"])
            module["identified"] = True
            node.log.info("XBee: %s; %s", found[1], mode.describe())
            node.events[f"xbee_{found[0]}"] = 1
            on_link(True, f"{link.port_name}: {found[1]}")

        def on_link(up: bool, why: str) -> None:  # node loop
            if up and not module["identified"]:
                ask_module()  # up once it is known what it speaks
                return
            failsafe.on_link(up)
            if up and session is not None:  # the board may have restarted meanwhile: a new session
                session.session = None
                asked[0] = -10.0
                handshake()
            if up:
                node.log.info("radio link up: %s", why)
                if last["seq"]:  # back after a loss: whatever the board last got is old
                    send_frame(MotorPayload(last["seq"], False, False, (0, 0, 0, 0)))
            else:
                node.events["radio_link_losses"] += 1
                node.log.warning("radio link LOST: %s (reopening every %.1f s)", why, link.retry_period)
                module.update(identified=not detect, answers={}, asked_at=-10.0)  # another module may come back
            advance()
            publish_status()

        def on_error(why: str) -> None:  # node loop
            node.events["serial_open_failures"] += 1
            say(node.log.error, "serial port: %s", why)

        link = SerialLink(serial_port_path(node, cfg), cfg["baud"], mode.escaped,
                          on_frame=lambda d: node.inject(on_frame, d),
                          on_state=lambda up, why: node.inject(lambda a: on_link(*a), (up, why)),
                          on_error=lambda why: node.inject(on_error, why))
        link.start()
        node.on_close(link.stop)
        if detect:
            node.every(0.2, lambda: ask_module(), wall=True, counted=False)

        def transmit(raw: bytes) -> bool:
            return module["identified"] and link.send(raw)

        def carrier_up() -> bool:
            return link.up and module["identified"]

    def next_frame_id() -> int:
        if cfg["transport"] == "sim" or mode.transparent:
            return 0  # the simulator's board sends no status, nor does a module in transparent mode
        last["frame_id"] = last["frame_id"] % 255 + 1
        return last["frame_id"]

    def send_frame(payload: MotorPayload) -> None:
        if session is not None and not session.ready:  # nothing the board would take: no session yet
            node.events["frames_without_session"] += 1
            return
        frame_id = next_frame_id()
        rf = (session.command(payload.seq, payload.armed, payload.estop, payload.motors) if session is not None
              else payload.encode())
        raw = mode.wrap(rf, dest64, frame_id)
        last["raw"] = raw
        if transmit(raw):
            if payload.seq not in board_clock.sent_at:  # the first frame of a seq: what its round trip times
                board_clock.sent(payload.seq, node.clock.now())
            counts["sent"] += 1
            if frame_id:
                outstanding[frame_id] = elapsed()

    def clip(x: float) -> int:
        return int(max(-u_max, min(u_max, round(x))))

    def advance() -> str:
        """Step the failsafe now; publish, log and record its transitions."""
        now = node.clock.now()
        mode = failsafe.step(now)
        for tr in failsafe.transitions:
            (node.log.info if tr.after == "armed" else node.log.warning)(
                "failsafe %s -> %s at %.2f s [%s]: %s", tr.before, tr.after, tr.t, ",".join(tr.triggers), tr.why)
            node.events[f"failsafe_{tr.after}"] += 1
            failsafe_out.put(FailsafeStatus(seq=failsafe_out.next_seq(), stamp=max(0.0, tr.t), mode=tr.after,
                                            previous=tr.before, triggers=",".join(tr.triggers), why=tr.why))
            if node.recorder:
                node.recorder.log(max(0.0, tr.t), "failsafe", rr.TextLog(
                    f"{tr.before} -> {tr.after} [{','.join(tr.triggers)}]: {tr.why}",
                    level="INFO" if tr.after == "armed" else "WARN"))
        failsafe.transitions.clear()
        return mode

    def out(seq: int, stamp: float, motors: tuple, armed: bool, mode: str) -> None:
        """One frame to the board and its Motors sample."""
        send_frame(MotorPayload(seq, armed, False, motors))
        last["out_at"] = node.clock.now()
        why = "" if mode == "armed" else f"{mode}: {','.join(failsafe.triggers(node.clock.now()))}"[:64]
        motors_out.put(Motors(seq=motors_out.next_seq(), stamp=max(0.0, stamp), state_seq=seq, commands=motors,
                              armed=armed, failsafe=why))
        if node.recorder:
            node.recorder.scalars(stamp, **{f"motors/M{i + 1}": m for i, m in enumerate(motors)})

    def send(alt: AltitudeCommand, planar: PlanarCommand) -> None:
        if last["answered"] and last["answered"][0] == alt.state_seq:  # re-sent down the chain: the same
            node.events["frames_repeated"] += 1  # frame again, the failsafe not stepped on it twice
            transmit(last["answered"][1])
            return
        u_left = clip((planar.u + planar.v_spin) / 2)
        u_right = clip((planar.u - planar.v_spin) / 2)
        motors = mix_motors(clip(alt.u_z), u_left, u_right)
        armed = planar.mode != "off"
        now = node.clock.now()
        # the age of the measurement flown on: its age in the state, plus how late the pose came (a
        # latency spike) where the stamps are on our clock
        late = max(0.0, now - alt.stamp) if on_clock else 0.0
        failsafe.on_command(now, max(alt.state_age, planar.state_age) + late)
        mode = advance()
        last["seq"] = alt.state_seq
        if mode == "armed":
            last["held"] = (motors, armed)
        elif mode == "hold":
            motors, armed = last["held"]
        else:
            motors, armed = (0, 0, 0, 0), False
        out(alt.state_seq, alt.stamp, motors, armed, mode)
        last["answered"] = (alt.state_seq, last["raw"])  # the frame that answered this pose
        node.trace("handoff", alt.state_seq)  # the frame answering pose state_seq is with the transport

    def check() -> None:
        """Step the machine (every FAILSAFE_TICK); disarmed frames every failsafe_period while it says
        zero and no pair is answered (a pair in zero is answered by one). During a hold nothing is
        sent: the board keeps the last frame's motors (for at most its link_timeout), and a repeat
        would be refused as a replay."""
        mode = advance()
        now = node.clock.now()
        if mode in ("zero", "latched") and now - last["out_at"] >= cfg["failsafe_period"] - 1e-9:
            out(last["seq"], now, (0, 0, 0, 0), False, mode)

    def on_state(state: State) -> None:
        failsafe.on_state(node.clock.now())

    def on_alive(name: str, alive: bool) -> None:
        if name not in required:
            return
        if alive:
            seen.add(name)
        elif name in seen:  # a node that died; one not yet started is no trigger (nothing comes from it)
            node.log.warning("required node %s lost", name)
        failsafe.on_node(name, alive or name not in seen)
        advance()

    def on_operator(cmd: MissionCommand) -> str | None:
        """estop and arm are the failsafe's (the sequencer answers the rest). An arm that cannot take
        effect now (a trigger active) is refused with the triggers: the operator arms again once clear."""
        if cmd.command == "estop":
            failsafe.estop()
        elif cmd.command == "arm":
            failsafe.arm()
        else:
            return None
        node.log.warning("operator: %s", cmd.command)
        mode = advance()
        if cmd.command == "estop":
            return "estop: motors zero until blimp mission arm"
        if mode != "armed":
            raise Refused(f"arm: the failsafe stays {mode} while {', '.join(failsafe.triggers(node.clock.now()))} "
                          "last; arm again once they clear (blimp status)")
        return "armed: motors follow the commands"

    def publish_failsafe() -> None:  # the mode every second (a controller that started late learns it)
        failsafe_out.put(FailsafeStatus(seq=failsafe_out.next_seq(), stamp=max(0.0, node.clock.now()),
                                        mode=failsafe.mode, previous=failsafe.mode,
                                        triggers=",".join(failsafe.triggers(node.clock.now())), why="periodic"))

    def publish_status() -> None:
        now = elapsed()
        for frame_id, sent_at in list(outstanding.items()):
            if now - sent_at > STATUS_TIMEOUT:
                del outstanding[frame_id]
                counts["failed"] += 1
        status.put(RadioStatus(seq=status.next_seq(), stamp=max(0.0, node.clock.now()), link_up=link_up(),
                               sent=counts["sent"], acked=counts["acked"], failed=counts["failed"],
                               rejected=sum(node.rejected.values())))

    def send_altitude_only(alt: AltitudeCommand, sp: Setpoint) -> None:
        """No planar sensing (the prototype): no planar controller, the planar motors zero, armed by the set
        point's mode."""
        send(alt, PlanarCommand(seq=alt.seq, stamp=alt.stamp, state_seq=alt.state_seq, mode=sp.mode, u=0.0, v_spin=0.0,
                                d_s_hat=0.0, d_r_hat=0.0, d_psi_hat=0.0, state_age=alt.state_age))

    if ultrasonic:
        node.subscribe_pair(topics.CMD_ALTITUDE, lambda c: c.state_seq, topics.SETPOINT,
                            lambda s: s.state_seq, send_altitude_only)
    else:
        node.subscribe_pair(topics.CMD_ALTITUDE, lambda c: c.state_seq, topics.CMD_PLANAR,
                            lambda c: c.state_seq, send)
    node.subscribe(topics.STATE, on_state)
    node.answer(topics.MISSION_COMMAND, on_operator)
    node.watch_alive(node.key(topics.ALIVE, "*"), on_alive)
    node.every(min(FAILSAFE_TICK, cfg["failsafe_period"]), check, counted=False)  # its stamps say how late
    node.every(1.0, publish_status, wall=True)
    if session is not None:
        node.every(HANDSHAKE_PERIOD, handshake, wall=True, counted=False)
        handshake()
    node.every(1.0, publish_failsafe, wall=True)


if __name__ == "__main__":
    app_main("radio_bridge", build)
