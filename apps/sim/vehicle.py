"""The simulator's vehicles: each one's plant (6-DOF, nominal or the prototype's altitude), its mocap,
its board (the firmware's core) behind the emulated XBee pair, and the faults injected on its way
(blimp fault, [sim] windows). The parts of one step the Simulator (apps/sim/simulator.py) calls."""

from __future__ import annotations

import os

from blimp_core.base.keys import ConfigError
from blimp_core.base import topics
from blimp_core.base.config import radio_key, rigid_body_of
from blimp_core.base.sections import vehicle_value
from blimp_core.base.messages import FaultCommand, MissionStatus, RadioStatus
from blimp_core.bus.node import Node
from blimp_core.bus.recording import TRUE_COLOR
from blimp_core.gnc.planar import Q_DISTANCE
from blimp_core.hw import natnet
from blimp_core.hw.board import Board
from blimp_core.hw.rangefinder import MAX_INCHES, US_PER_INCH, pulse_width_us
from blimp_core.hw.xbee_link import HOST16, HOST64, XBeeLink, command_of, handshake_of
from blimp_core.models.battery import PackError, pack_from
from blimp_core.models.disturbances import Disturbances, parse_disturbances
from blimp_core.models.nominal import AltitudeOnlyPlant, NominalPlant3D
from blimp_core.models.params import ALTITUDE_SETS, DelaySpec, plant_params
from blimp_core.models.sensors import Burst, Dropout, MocapSensor
from blimp_core.models.sixdof import SixDofPlant


class Vehicle:
    def __init__(self, node: Node, name: str, index: int, cfg: dict, disturbances: Disturbances | None = None):
        params = plant_params(node.deployment["vehicle"], cfg)  # the simulated blimp, not the controllers' models
        x, y, z, yaw = cfg["start"]
        self.name = name
        if disturbances is None:
            disturbances = parse_disturbances(cfg["disturbance"], "[sim] disturbance")
        start = (x, y + index * cfg["spacing"], z)
        if cfg["plant"] == "altitude":  # the prototype: (3.1) with its delay, nothing planar
            self.plant = AltitudeOnlyPlant(ALTITUDE_SETS[cfg["altitude_plant"]], DelaySpec(*cfg["delay"]),
                                           disturbances, position=start, yaw=yaw)
        elif cfg["plant"] == "nominal":
            self.plant = NominalPlant3D(params.altitude, params.planar, disturbances, position=start, yaw=yaw)
        else:
            self.plant = SixDofPlant(params.physical, disturbances, position=start, yaw=yaw, floor=0.0)
        self.mocap = MocapSensor(rate=cfg["rate"], noise_std=cfg["mocap_noise"], yaw_noise_std=cfg["mocap_noise"],
                                 outlier_rate=cfg["outlier_rate"], outlier_distance=cfg["outlier_distance"],
                                 dropouts=tuple(Dropout(a, b) for a, b in windows(cfg, "mocap_dropouts")),
                                 latency_spikes=tuple(Burst(*w) for w in windows(cfg, "latency_spikes", 3)),
                                 seed=cfg["seed"] + index)
        self.faults = RadioFaults(cfg, index)
        chosen = rigid_body_of(node.deployment, name)  # what the bridge will look for
        self.body = natnet.RigidBodyDef(name if isinstance(chosen, int) else chosen,
                                        chosen if isinstance(chosen, int) else index + 1)
        bridge = node.deployment["radio_bridge"]
        host_escaped = bridge["api_mode"] == 2
        board_link = "transparent" if cfg["board_xbee"] == "transparent" else f"api{cfg['board_api_mode']}"
        # the board: the firmware's core, taking commands from the host's XBee only
        self.key = radio_key(node.deployment, name)  # the simulated blimp is flashed with its key of the deployment
        # the prototype: its board reads the range sensor and reports each reading (the lab's only altitude)
        self.ultrasonic = node.deployment["vehicle"]["sensing"] == "ultrasonic"
        self.ultrasonic_lost = windows(cfg, "ultrasonic_lost")
        self.ultrasonic_out_of_range = windows(cfg, "ultrasonic_out_of_range")
        self.telemetry_outages = windows(cfg, "telemetry_outages")
        try:  # the simulated pack: its voltage on the board's ADC, the thrust falling with it
            self.pack = pack_from(cfg["battery"], node.deployment["vehicle"]["model"])
        except PackError as err:
            raise ConfigError(str(err)) from None
        self.firmware = Board(u_max=params.altitude.u_max, link_timeout=cfg["link_timeout"], link=board_link,
                              family="802.15.4" if cfg["board_xbee"].startswith("802") else "digimesh",
                              host64=0 if cfg["board_xbee"] == "802.15.4-16" else HOST64,
                              host16=HOST16 if cfg["board_xbee"] == "802.15.4-16" else 0xFFFE,
                              telemetry=(cfg["radio"] == "serial" and cfg["telemetry"]) or self.ultrasonic
                              or self.pack is not None,
                              # a report at most every 20 ms, as the V2's firmware, when it carries the battery only
                              telemetry_period=0.02 if self.pack is not None and cfg["radio"] == "zenoh"
                              and not self.ultrasonic else 0.0,
                              key=self.key, ultrasonic=self.ultrasonic,
                              boot_id=int.from_bytes(os.urandom(4), "big"))  # never the same twice
        self.radio = XBeeLink(host_escaped=host_escaped, board_form=cfg["board_xbee"],
                              host_family=cfg["host_xbee"],
                              host_transparent=bridge["api_mode"] == 0, board_escaped=board_link == "api2",
                              board64=int(vehicle_value(node.deployment.sections, "radio_bridge", "dest64", name), 16))
        self.not_taken = 0  # frames that reached the board and drove nothing
        self.handshake_frames = 0  # with a key: the host's PROBEs and HELLOs, taken at once
        self.rx_out = node.publisher(topics.RADIO_RX, vehicle=name)  # the board's answers
        self.mocap_out = node.publisher(topics.SIM_MOCAP, vehicle=name)
        self.truth_out = node.publisher(topics.SIM_TRUTH, vehicle=name)
        self.frames: list[tuple[int, bytes]] = []
        self.sent: dict[int, bool] = {}  # step -> whether its pose went out (so its answer is awaited)
        self.resent: dict[int, bytes | None] = {}  # steps whose pose was sent again -> the frame taken for it
        self.injected: list[FaultCommand] = []  # faults injected at run time (blimp fault), applied at a step
        self.completed_at: float | None = None  # stamp of the first "completed" status
        self.rows: list[list[str]] = []
        self.path: list[tuple[float, float, float]] = []
        self.truth = self.plant.truth()
        if node.recorder and params.physical is not None:  # the simulated blimp's own hull
            node.recorder.hull(f"/{name}/truth/body", params.physical.semi_axis_long, params.physical.semi_axis_short,
                               Q_DISTANCE, TRUE_COLOR)
        self.pending = self.mocap.sample(self.truth)

        self.board = None  # the emulated host XBee on a pty (this board behind it), when [sim] radio = "serial"
        self.serial_outages: list[tuple[float, float]] = []
        self.link_up = False  # as the radio bridge last said

        def on_radio_status(status: RadioStatus) -> None:
            self.link_up = status.link_up

        node.subscribe(topics.RADIO_STATUS, on_radio_status, vehicle=name)

        def on_frame(raw: bytes) -> None:
            self.frames.append((seq_of(raw), raw))

        def on_status(status: MissionStatus) -> None:
            if status.completed and self.completed_at is None:
                self.completed_at = status.stamp

        def on_fault(fault: FaultCommand) -> str:
            self.injected.append(fault)
            value = (f", {fault.value:g} s late" if fault.kind == "latency" else "" if fault.kind in
                     ("mocap_dropout", "radio_outage") else f", {fault.value:.0%} of frames")
            return (f"{fault.kind}{value} on {name} for {fault.duration:g} s of simulated time from the next step "
                    f"(t = {node.clock.now():.2f} s)")

        node.subscribe(topics.RADIO_FRAME, on_frame, vehicle=name)
        node.answer(topics.SIM_FAULT, on_fault, vehicle=name)
        node.subscribe(topics.MISSION_STATUS, on_status, vehicle=name)


def seq_of(raw: bytes) -> int:
    """The payload seq of a frame the host wrote, or -1 when it does not parse (the XBees or the board
    will count it)."""
    command = command_of(raw)
    return -1 if command is None else command.seq


def frames_rejected(v: Vehicle) -> int:
    """Frames refused: by an XBee (not a whole transmit request, not for this blimp) or by the board's
    firmware (a frame without a valid command on its UART, or a handshake it refused)."""
    return v.radio.refused_total + v.not_taken + (v.board.not_taken_by(v.firmware) if v.board is not None else 0)


def serve_handshakes(v: Vehicle, t: float) -> None:
    """With a radio key: the host's PROBEs and HELLOs go to the board at once, and what it answers goes
    back on blimp/<v>/radio/rx, so a session opens within a step (every other frame, garbage included,
    takes the step's path: faults, counts)."""
    if v.key is None or v.board is not None:
        return
    rest = []
    for seq, raw in v.frames:
        if seq >= 0 or not handshake_of(raw):
            rest.append((seq, raw))
            continue
        uart = v.radio.to_board(raw)
        if uart is not None:
            refused = v.firmware.rejected_total
            v.firmware.receive(t, uart)  # a handshake drives nothing; one the board refused is counted as refused
            v.handshake_frames += 1
            v.not_taken += v.firmware.rejected_total > refused
    v.frames[:] = rest
    for reply in v.radio.to_host(v.firmware.take_output(t)):
        v.rx_out.put(reply)


def taken(v: Vehicle, raw: bytes, t: float) -> bool:
    """Whether the board would take this frame of the host's now (looked at, not sent: nothing counted)."""
    uart = v.radio.to_board(raw, count=False)
    return uart is not None and v.firmware.would_take(t, uart)


def has_answer(v: Vehicle, k: int, t: float) -> bool:
    """Whether a frame answering pose k has come: one of its seq that the board would take (a replayed or
    forged one carrying the seq is no answer; over the serial line the board itself decides)."""
    return any(s == k and (v.board is not None or taken(v, raw, t)) for s, raw in v.frames)


def answered(v: Vehicle, k: int, t: float) -> bool:
    """Has the frame answering pose k come? Over the emulated serial line the board takes it
    (and it cannot come while the cable is pulled). No pose went out (a latency spike), or none yet
    (k < 0: the first steps of a pipelined run): nothing to await."""
    serve_handshakes(v, t)
    if not v.sent.get(k, False):
        return True
    if v.board is None:
        return has_answer(v, k, t)
    if not v.board.plugged:
        return True
    v.board.poll(t)
    return v.firmware.last_seq is not None and v.firmware.last_seq >= k


def windows(cfg: dict, key: str, size: int = 2) -> list[tuple[float, ...]]:
    """[sim] <key> = [[start, duration(, value)], ...] in simulated seconds, checked."""
    out = []
    for w in cfg[key]:
        if not (isinstance(w, list) and len(w) == size and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                               and x >= 0 for x in w)):
            shape = "[start, duration]" if size == 2 else "[start, duration, delay]"
            raise ConfigError(f"[sim] {key}: {w!r} is not {shape} in seconds")
        out.append(tuple(float(x) for x in w))
    return out


def range_reading(v: Vehicle, k: int, t: float) -> bool:
    """The prototype's step: the board's hardware layer times the range sensor's pulse for the altitude
    now (none in an ultrasonic_lost window, the 255-inch limit in an ultrasonic_out_of_range one) and its
    core reports it; over [sim] radio = "zenoh" the report goes out here, on blimp/<v>/radio/rx (over the
    emulated serial line the emulator sends it), answered by the command of seq k. In a telemetry_outages
    window the report is lost on the radio: False (no answer to await)."""
    if inside(v.ultrasonic_lost, t):
        width = 0
    elif inside(v.ultrasonic_out_of_range, t):
        width = MAX_INCHES * US_PER_INCH
    else:
        width = pulse_width_us(v.truth.position[2])
    v.firmware.range_reading(t, width)
    if v.board is not None:
        return True
    lost = inside(v.telemetry_outages, t)
    while out := v.firmware.take_output(t):
        for reply in v.radio.to_host(out):
            if not lost:
                v.rx_out.put(reply, answers=k)
    return not lost


BATTERY_PERIOD = 0.1  # s between the board's battery measurements (its hardware layers: every 100 ms)


def battery_step(v: Vehicle, k: int, period: float, t: float) -> tuple[float, float, float, float]:
    """The pack through one step at the board's duties: its voltage on the board's ADC every BATTERY_PERIOD,
    the thrust the motors give at it; the board's report of it goes back on blimp/<v>/radio/rx over [sim]
    radio = "zenoh" (the emulated serial line sends its own). The motors' commands, scaled."""
    motors = v.firmware.motors(t)
    if v.pack is None:
        return motors
    if k % max(1, round(BATTERY_PERIOD / period)) == 0:
        v.firmware.battery_reading(v.pack.voltage * 1000.0)
    factor = v.pack.thrust_factor
    v.pack.step(period, [d.duty for d in v.firmware.drives(t)])
    if v.board is None and not v.ultrasonic and not inside(v.telemetry_outages, t):
        while out := v.firmware.take_output(t):
            for reply in v.radio.to_host(out):
                v.rx_out.put(reply)
    return tuple(m * factor for m in motors)


def apply_faults(v: Vehicle, t: float, log: list[dict]) -> None:
    """The faults injected at run time (blimp fault) start now, at step time t."""
    for f in v.injected:
        if f.kind == "mocap_dropout":
            v.mocap.dropouts.append(Dropout(t, f.duration))
        elif f.kind == "latency":
            v.mocap.latency_spikes.append(Burst(t, f.duration, f.value))
        elif f.kind == "outliers":
            v.mocap.outlier_bursts.append(Burst(t, f.duration, min(1.0, f.value)))
        elif f.kind == "radio_outage":
            v.faults.outages.append((t, f.duration))
        elif f.kind == "corruption":
            v.faults.bursts.append(Burst(t, f.duration, min(1.0, f.value)))
        elif f.kind == "frame_loss":
            v.faults.loss_bursts.append(Burst(t, f.duration, min(1.0, f.value)))
        log.append({"vehicle": v.name, "kind": f.kind, "t": t, "duration": f.duration, "value": f.value})
    v.injected.clear()


def inside(spans: list[tuple[float, float]], t: float) -> bool:
    return any(start <= t < start + duration for start, duration in spans)


class RadioFaults:
    """Injected on the simulated radio, after lockstep has seen the frame arrive (so the run goes on):
    outages drop every frame, a share of frames is lost, a share gets one to three bits flipped."""

    def __init__(self, cfg: dict, index: int):
        import numpy as np

        self.outages = windows(cfg, "radio_outages")
        self.corruption = cfg["frame_corruption"]
        self.loss = cfg["frame_loss"]
        self.bursts: list = []  # of corruption, injected at run time (sensors.Burst)
        self.loss_bursts: list = []  # of frame loss, likewise
        self.lost = 0
        self.rng = np.random.default_rng(cfg["seed"] + 1000 + index)
        self.dropped = self.corrupted = 0
        self.accepted_intact = self.accepted_altered = 0  # corrupted frames the board took anyway

    def check_accepted(self, original: bytes, taken) -> None:
        """A corrupted frame passed every check: were its motor commands still the ones sent?"""
        if command_of(original) == taken:
            self.accepted_intact += 1
        else:
            self.accepted_altered += 1

    def apply(self, t: float, raw: bytes) -> bytes | None:
        if inside(self.outages, t):
            self.dropped += 1
            return None
        loss = max([self.loss] + [b.at(t) for b in self.loss_bursts])
        if loss and self.rng.random() < loss:
            self.lost += 1
            return None
        corruption = max([self.corruption] + [b.at(t) for b in self.bursts])
        if corruption and self.rng.random() < corruption:
            self.corrupted += 1
            data = bytearray(raw)
            for _ in range(int(self.rng.integers(1, 4))):
                bit = int(self.rng.integers(0, 8 * len(data)))
                data[bit // 8] ^= 1 << (bit % 8)
            return bytes(data)
        return raw
