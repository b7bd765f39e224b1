"""Plant simulator: the 6-DOF V2 blimp(s), their mocap and the board's firmware; owner of time.

Each step k (t = k / rate): publish blimp/clock (at most [sim] clock_rate Hz), then per vehicle the
mocap frame (seq k) on blimp/<v>/sim/mocap (or in a NatNet frame, [sim] mocap) and the truth on
blimp/<v>/sim/truth, and a row of truth.csv; in lockstep, wait until the radio frame answering pose k
has come for every vehicle (or step_timeout, counted), sending the step's clock and pose again every
resend_after (a node alive is not yet a subscription routed to its publishers: the first pose of a
run could be lost; each stage answers a repeat with its earlier answer, and the board takes one
answer per step, so a repeat changes nothing); hand the frames through the emulated XBee pair
(blimp_core/xbee_link.py: the host's module refuses what is not a transmit request, the blimp's hands
its UART the receive frame of [sim] board_xbee) to the board, the firmware's C core (blimp_core/board.py; or the emulated XBee on a pty, [sim] radio),
which drives the motors (Table B.1, link timeout); step the plant.
Free-running (lockstep = false) paces to the wall clock at [sim] speed instead. While a node of the
chain is dead (its liveliness token gone: killed, crashed, being restarted by the launcher), no
pose goes out (a latency spike holds them back) or the emulated serial cable is pulled, a lockstep
run paces to the wall clock in real time, so the outage lasts as long in simulated time as it does
on the wall and the failsafe is exercised as on the real blimp (counted: degraded_steps).

The prototype ([vehicle] sensing = "ultrasonic", [sim] plant = "altitude"): no mocap; each step the
simulated altitude is the range sensor's pulse, handed to the firmware core (its range input), whose
report goes through the XBees to the radio bridge on blimp/<v>/radio/rx: the step's sample.

It starts when every node of the chain is alive (liveliness), and ends (exit 0) when every vehicle's
mission is completed; exit 3 if [sim] duration passes first. <run>/sim.json has the figures.
"""

from __future__ import annotations

import csv
import json
import os
import signal
from dataclasses import asdict, dataclass, field
from pathlib import Path

import rerun as rr

from apps.mocap_bridge import rigid_body_of
from blimp_core import natnet, topics
from blimp_core.bus import Node, app_main
from blimp_core.disturbances import Disturbances, parse_disturbances
from blimp_core.board import Board
from blimp_core.config import radio_key
from blimp_core.messages import Clock, FaultCommand, MissionStatus, Pose, RadioStatus, Truth
from blimp_core.nominal import AltitudeOnlyPlant, NominalPlant3D
from blimp_core.params import ALTITUDE_SETS, DelaySpec, plant_params
from blimp_core.rangefinder import MAX_INCHES, US_PER_INCH, pulse_width_us
from blimp_core.planar import Q_DISTANCE
from blimp_core.recording import ENV_RUN_DIR, TRUE_COLOR
from blimp_core.sensors import Burst, Dropout, MocapSensor
from blimp_core.sixdof import SixDofPlant, quaternion_from_euler
from blimp_core.timing import elapsed
from blimp_core.xbee_link import HOST16, HOST64, XBeeLink, command_of, handshake_of

READY_TIMEOUT = 60.0  # wall s for the chain to come up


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
        self.key = radio_key(node.deployment)  # the simulated blimp is flashed with the deployment's key
        # the prototype: its board reads the range sensor and reports each reading (the lab's only altitude)
        self.ultrasonic = node.deployment["vehicle"]["sensing"] == "ultrasonic"
        self.ultrasonic_lost = windows(cfg, "ultrasonic_lost")
        self.ultrasonic_out_of_range = windows(cfg, "ultrasonic_out_of_range")
        self.telemetry_outages = windows(cfg, "telemetry_outages")
        self.firmware = Board(u_max=params.altitude.u_max, link_timeout=cfg["link_timeout"], link=board_link,
                              family="802.15.4" if cfg["board_xbee"].startswith("802") else "digimesh",
                              host64=0 if cfg["board_xbee"] == "802.15.4-16" else HOST64,
                              host16=HOST16 if cfg["board_xbee"] == "802.15.4-16" else 0xFFFE,
                              telemetry=(cfg["radio"] == "serial" and cfg["telemetry"]) or self.ultrasonic,
                              key=self.key, ultrasonic=self.ultrasonic,
                              boot_id=int.from_bytes(os.urandom(4), "big"))  # never the same twice
        self.radio = XBeeLink(host_escaped=host_escaped, board_form=cfg["board_xbee"],
                              host_family=cfg["host_xbee"],
                              host_transparent=bridge["api_mode"] == 0, board_escaped=board_link == "api2",
                              board64=int(bridge["dest64"], 16))
        self.not_taken = 0  # frames that reached the board and drove nothing
        self.handshake_frames = 0  # with a key: the host's PROBEs and HELLOs, taken at once
        self.rx_out = node.publisher(topics.RADIO_RX, vehicle=name)  # the board's answers
        self.mocap_out = node.publisher(topics.SIM_MOCAP, vehicle=name)
        self.truth_out = node.publisher(topics.SIM_TRUTH, vehicle=name)
        self.frames: list[tuple[int, bytes]] = []
        self.published = False  # a pose went out at this step (so its answer is awaited)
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

        self.board = None  # the emulated XBee + board on a pty, when [sim] radio = "serial"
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
    """Frames that drove nothing: refused by an XBee (not a whole transmit request, not for this
    blimp) or by the board's firmware (a frame without a valid command on its UART)."""
    return v.radio.refused_total + v.not_taken + (v.board.not_taken if v.board is not None else 0)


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
            v.firmware.receive(t, uart)  # a handshake drives nothing (a bad one is counted by the board)
            v.handshake_frames += 1
    v.frames[:] = rest
    for reply in v.radio.to_host(v.firmware.take_output(t)):
        v.rx_out.put(reply)


def answered(v: Vehicle, k: int, t: float) -> bool:
    """Has the frame answering pose k come? Over the emulated serial line the board takes it
    (and it cannot come while the cable is pulled). No pose went out (a latency spike): nothing to await."""
    serve_handshakes(v, t)
    if not v.published:
        return True
    if v.board is None:
        return any(s == k for s, _ in v.frames)
    if not v.board.plugged:
        return True
    v.board.poll(t)
    return v.firmware.last_seq is not None and v.firmware.last_seq >= k


def chain_nodes(node: Node) -> list[str]:
    """Key expressions of the liveliness tokens the simulator waits for."""
    return [topics.key(p["vehicle"], topics.ALIVE, name) for name, p in node.deployment.processes.items()
            if p["app"] not in ("router", "plant_sim")]


def watch_chain(node: Node, now, losses: list[dict]) -> set[str]:
    """The names of the chain's nodes alive now, kept up to date in the node loop; each loss and
    return is logged with the simulated time now() into `losses` (sim.json)."""
    alive: set[str] = set()
    wanted = {key.rsplit("/", 1)[-1] for key in chain_nodes(node)}

    def on_alive(name: str, up: bool) -> None:
        if name not in wanted:
            return
        if up:
            alive.add(name)
            lost = next((x for x in losses if x["node"] == name and x["back"] is None), None)
            if lost is not None:
                lost["back"] = now()
                node.log.info("chain node %s back at t = %.2f s", name, now())
        elif name in alive:
            alive.discard(name)
            losses.append({"node": name, "lost": now(), "back": None})
            node.log.warning("chain node %s lost at t = %.2f s: real-time pacing until it is back", name, now())

    node.watch_alive(topics.of_every_vehicle(topics.ALIVE, "*"), on_alive)
    return alive


def wait_ready(node: Node, wanted: list[str]) -> bool:
    start = elapsed()
    while not node.stop_event.is_set() and elapsed() - start < READY_TIMEOUT:
        replies = node.session.liveliness().get(topics.of_every_vehicle(topics.ALIVE, "*"), timeout=1.0)
        alive = {str(r.ok.key_expr) for r in replies if r.ok}
        if set(wanted) <= alive:
            return True
        node.poll(0.2)
    return False


def start_natnet(node: Node, vehicles: list[Vehicle], cfg: dict):
    """The emulated Motive the mocap bridges connect to, once each of them has asked for the model."""
    from apps.natnet_server import NatNetServer

    bridge = node.deployment["mocap_bridge"]
    server = NatNetServer([v.body for v in vehicles], bridge["server"] or "127.0.0.1", bridge["command_port"],
                          multicast=bridge["multicast"], up_axis=bridge["up_axis"],
                          version=tuple(int(p) for p in cfg["natnet_version"].split(".")))
    server.restarts = sorted(cfg["natnet_restarts"])  # simulated s at which its clock restarts from 0
    node.on_close(server.close)
    start = elapsed()
    while len(server.modeldef_clients) < len(vehicles):
        if node.stop_event.is_set() or elapsed() - start > READY_TIMEOUT:
            return None
        server.serve()
        node.poll(0.02)
    node.log.info("NatNet emulator on %s:%d, %d client(s)", server.host, server.command_port,
                  len(server.modeldef_clients))
    return server


def start_boards(node: Node, vehicles: list[Vehicle], cfg: dict) -> None:
    """[sim] radio = "serial": the vehicle's board answers on a pty linked at [radio_bridge] serial_port."""
    from apps.board_emulator import BoardEmulator
    from apps.radio_bridge import serial_port_path

    if len(vehicles) != 1:
        raise SystemExit("error: [sim] radio = \"serial\" emulates one board; fly one vehicle")
    v = vehicles[0]
    v.board = BoardEmulator(v.firmware, v.radio, serial_port_path(node, node.deployment["radio_bridge"]))
    v.serial_outages = windows(cfg, "serial_outages")
    node.on_close(v.board.close)


def wait_radio_links(node: Node, vehicles: list[Vehicle]) -> bool:
    """Until each radio bridge says its link is up: the emulated serial link open, and with a radio key a
    session with the board (before the first step, so the flight is the one without keys)."""
    start = elapsed()
    while not all((v.board is None and v.key is None) or v.link_up for v in vehicles):
        if node.stop_event.is_set() or elapsed() - start > READY_TIMEOUT:
            return False
        for v in vehicles:
            if v.board is not None:
                v.board.poll(0.0)
            serve_handshakes(v, 0.0)
        node.poll(0.01)
    return True


def windows(cfg: dict, key: str, size: int = 2) -> list[tuple[float, ...]]:
    """[sim] <key> = [[start, duration(, value)], ...] in simulated seconds, checked."""
    out = []
    for w in cfg[key]:
        if not (isinstance(w, list) and len(w) == size and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                               and x >= 0 for x in w)):
            shape = "[start, duration]" if size == 2 else "[start, duration, delay]"
            raise SystemExit(f"error: [sim] {key}: {w!r} is not {shape} in seconds")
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


def natnet_frame(server, k: int, vehicles: list[Vehicle]) -> None:
    """One NatNet frame with every vehicle's body (its latest mocap sample, or untracked)."""
    poses, stamp = {}, None
    for v in vehicles:
        f = v.pending[-1] if v.pending else None
        stamp = f.stamp if f is not None else stamp
        poses[v.body.id] = (f.position, f.quaternion) if f is not None and f.valid else None
    if stamp is not None:  # Motive restarted at the last of [sim] natnet_restarts passed: its clock from 0
        restarted = max((r for r in server.restarts if r <= stamp), default=0.0)
        server.send_frame(k, stamp - restarted, poses)


@dataclass
class Figures:
    """What a run of the simulator counts (<run>/sim.json, in this order)."""

    steps: int = 0
    lockstep_timeouts: int = 0
    late_steps: int = 0  # free-running: the answer to pose k missed the next step (a deadline miss)
    degraded_steps: int = 0  # lockstep paced at real time: a node down, poses held back, the cable out
    completed: bool = False
    resent_steps: list[int] = field(default_factory=list)
    repeats_dropped: int = 0
    faults_injected: list[dict] = field(default_factory=list)
    chain_losses: list[dict] = field(default_factory=list)


class Simulator:
    """The simulator's state and its step, in three parts the process's loop waits between (and an
    in-process graph settles between, apps/inprocess.py): `publish` step k's clock, truth and poses;
    the chain answers (`answered`, `resend`); `apply` the frames that came to the boards and step
    the plants. `disturbances` (per vehicle name) replaces [sim] disturbance (a scenario's own)."""

    def __init__(self, node: Node, cfg: dict, disturbances: dict | None = None):
        self.node, self.cfg = node, cfg
        self.vehicles = [Vehicle(node, name, i, cfg, (disturbances or {}).get(name))
                         for i, name in enumerate(node.deployment.vehicles)]
        self.clock = node.publisher(topics.CLOCK)
        self.period = 1.0 / cfg["rate"]
        self.clock_every = max(1, round(cfg["rate"] / cfg["clock_rate"]))
        self.figures = Figures()
        self.k = 0  # the step being flown
        self.server = None  # the emulated Motive, [sim] mocap = "natnet"

    def publish(self, k: int) -> None:
        """Step k begins: the clock (at most clock_rate Hz), each vehicle's faults, truth (and its
        truth.csv row), mocap pose or range reading, the NatNet frame, the serial cable's state."""
        self.k = k
        t, node = k * self.period, self.node
        if k % self.clock_every == 0:  # every node follows this; more than clock_rate Hz is wasted on it
            self.clock.put(Clock(seq=k, stamp=t, step=k, dt=self.period * self.clock_every), answers=k)
        for v in self.vehicles:
            apply_faults(v, t, self.figures.faults_injected)
            tr = v.truth
            v.rows.append([f"{t:.6f}", repr(tr.position[0]), repr(tr.position[1]), repr(tr.position[2]),
                           repr(tr.euler[2])])
            v.truth_out.put(Truth(seq=k, stamp=t, position=tr.position, euler=tr.euler, velocity=tr.velocity,
                                  angular_velocity=tr.angular_velocity, motors=tr.motors))
            v.published = range_reading(v, k, t) if v.ultrasonic else bool(v.pending)
            if v.pending and self.server is None and not v.ultrasonic:
                f = v.pending[-1]
                qx, qy, qz, qw = f.quaternion
                v.mocap_out.put(Pose(seq=k, stamp=f.stamp, x=f.position[0], y=f.position[1], z=f.position[2],
                                     qx=qx, qy=qy, qz=qz, qw=qw, valid=f.valid), answers=k)
            if node.recorder and k % 10 == 0:  # 10 Hz: logging costs ~0.1 ms
                v.path.append(tr.position)
                truth = f"/{v.name}/truth"  # each vehicle's own (the recorder's default is the first)
                node.recorder.scalars(t, **{f"{truth}/z": tr.position[2], f"{truth}/x": tr.position[0],
                                            f"{truth}/y": tr.position[1], f"{truth}/psi": tr.euler[2]})
                node.recorder.body(t, f"{truth}/body", tr.position, quaternion_from_euler(*tr.euler))
                if k % 100 == 0:  # the flown path so far, as one line (the 3D view shows it whole)
                    node.recorder.log(t, f"{truth}/path", rr.LineStrips3D([v.path]))
        if self.server is not None:
            natnet_frame(self.server, k, self.vehicles)
        for v in self.vehicles:
            if v.board is not None and inside(v.serial_outages, t) == v.board.plugged:  # the cable pulled, or back
                v.board.unplug() if v.board.plugged else v.board.plug()
                node.log.warning("serial link %s at t = %.2f s", "pulled" if not v.board.plugged else
                                 "plugged back", t)

    def answered(self, k: int) -> bool:
        """Has every vehicle's frame answering pose k come?"""
        return all(answered(v, k, k * self.period) for v in self.vehicles)

    def held_back(self) -> bool:
        """No pose went out for some vehicle (a latency spike) or its serial cable is out."""
        return not all(v.published for v in self.vehicles) or any(v.board is not None and not v.board.plugged
                                                                  for v in self.vehicles)

    def resend(self, k: int, after: float) -> None:
        """Step k's clock and poses again, for the vehicles whose answer has not come: the chain answers a
        repeat with what it answered before (Publisher.repeat) and processes a pose it never got, so a
        sample lost to a subscription routed late (at start-up) costs a delay, not a different run."""
        self.clock.repeat(k)
        if self.server is not None:
            natnet_frame(self.server, k, self.vehicles)  # one frame carries every vehicle
        for v in self.vehicles:
            if not any(seq == k for seq, _ in v.frames):
                if v.ultrasonic:
                    v.rx_out.repeat(k)  # the step's report again
                elif self.server is None:
                    v.mocap_out.repeat(k)
                v.resent.setdefault(k, None)
        if not self.figures.resent_steps or self.figures.resent_steps[-1] != k:  # k only grows
            self.figures.resent_steps.append(k)
            self.node.log.warning("step %d: no answering frame within %.2f s: its pose sent again", k, after)

    def apply(self, k: int) -> None:
        """Step k ends: the frames that came go through the XBees (and the injected faults) to each
        board, whose motors drive the plant one period on; the next poses are sampled."""
        t, node = k * self.period, self.node
        for v in self.vehicles:
            if v.board is not None:
                v.board.poll(t)
            for seq, raw in v.frames:
                if seq in v.resent:  # the answer to a re-sent pose may come twice: the board takes it once
                    if v.resent[seq] == raw:
                        self.figures.repeats_dropped += 1
                        continue
                    v.resent[seq] = v.resent[seq] or raw
                uart = v.radio.to_board(raw)  # None: the host's XBee refused it, or it is not for this blimp
                received = None if uart is None else v.faults.apply(t, uart)
                if received is None:
                    continue
                if not v.firmware.receive(t, received):
                    v.not_taken += 1
                elif received != uart:  # corrupted on the board's UART, yet taken
                    v.faults.check_accepted(raw, v.firmware.payload)
            v.frames.clear()
            node.events[f"{v.name}_frames_rejected"] = frames_rejected(v)  # in health, as it goes
            for done in [seq for seq in v.resent if seq < k - 100]:
                del v.resent[done]
            motors = v.firmware.motors(t)
            v.rows[-1].extend(repr(m) for m in motors)
            v.truth = v.plant.step(self.period, motors)
            v.pending = v.mocap.sample(v.truth)
        node.events["board_refused"] = sum(node.events[f"{v.name}_frames_rejected"] for v in self.vehicles)  # attacks
        self.figures.steps = k + 1

    def completed(self) -> bool:
        """Every vehicle's mission said completed (the run ends)."""
        self.figures.completed = all(v.completed_at is not None for v in self.vehicles)
        return self.figures.completed

    def steps_flown(self) -> int:
        """The steps of the run: up to the one at which the last mission completed (which step its
        status reached us in depends on timing, the step it answers does not: deterministic files)."""
        if not self.figures.completed:
            return self.figures.steps
        return round(max(v.completed_at for v in self.vehicles) / self.period) + 1

    def truth_rows(self, v: Vehicle) -> list[list[str]]:
        """The vehicle's truth.csv rows (of the steps flown)."""
        return v.rows[:self.steps_flown()] if self.figures.completed else v.rows

    def write(self, run_dir: Path, wall: float) -> None:
        """truth.csv (truth-<v>.csv for each of several vehicles) and sim.json."""
        figures = self.figures
        figures.steps = self.steps_flown()
        for v in self.vehicles:
            path = run_dir / ("truth.csv" if len(self.vehicles) == 1 else f"truth-{v.name}.csv")
            with open(path, "w", newline="") as f:
                writer = csv.writer(f)
                writer.writerow(TRUTH_COLUMNS)
                writer.writerows(self.truth_rows(v))
        out = asdict(figures)
        if self.server is not None:
            out["natnet_frames_sent"] = self.server.frames_sent
        for v in self.vehicles:
            if v.board is not None:  # bytes on the serial line that made no valid frame
                out["serial_bytes_discarded"] = v.board.reader.discarded
        out.update({"simulated_s": figures.steps * self.period, "wall_s": wall,
                    "sim_per_wall": figures.steps * self.period / wall if wall > 0 else 0.0,
                    "vehicles": {v.name: {"frames_accepted": v.firmware.accepted,
                                          "frames_rejected": frames_rejected(v),
                                          "radio_refusals": dict(v.radio.refused),
                                          "board_rejections": dict(v.firmware.rejected),
                                          "handshake_frames": v.handshake_frames,
                                          "sessions": v.firmware.stats.sessions,
                                          "board_bytes_discarded": v.firmware.discarded,
                                          "frames_dropped_injected": v.faults.dropped,
                                          "frames_lost_injected": v.faults.lost,
                                          "frames_corrupted_injected": v.faults.corrupted,
                                          "corrupted_accepted_intact": v.faults.accepted_intact,
                                          "corrupted_accepted_altered": v.faults.accepted_altered,
                                          "completed": v.completed_at is not None} for v in self.vehicles}})
        (run_dir / "sim.json").write_text(json.dumps(out, indent=1))


TRUTH_COLUMNS = ("t", "x", "y", "z", "psi", "m1", "m2", "m3", "m4")  # m: what the board drives


def wait_real_time(node: Node, target: float, most: float | None = None) -> None:
    """Handle the node's events until the wall reaches `target` (in waits of at most `most` s)."""
    while elapsed() < target and not node.stop_event.is_set():
        wait = max(0.0, target - elapsed())
        node.poll(wait if most is None else min(most, wait))


def main_loop(node: Node, cfg: dict) -> int:
    """The process: wait for the chain, then fly step by step, in lockstep (each step's answer awaited)
    or free-running (paced to the wall at [sim] speed), until every mission completed (0) or [sim]
    duration passed (3)."""
    sim = Simulator(node, cfg)
    vehicles, period, figures = sim.vehicles, sim.period, sim.figures
    alive = watch_chain(node, lambda: sim.k * period, figures.chain_losses)
    chain_size = len(chain_nodes(node))
    if cfg["radio"] == "serial":
        start_boards(node, vehicles, cfg)
    if not wait_ready(node, chain_nodes(node)):
        node.log.error("the chain did not come up within %.0f s", READY_TIMEOUT)
        return 4
    if not wait_radio_links(node, vehicles):
        node.log.error("no radio bridge opened its link within %.0f s (the emulated serial link, or with a key a "
                       "session with the board: do the bridge and the simulated board have the same [radio_bridge] "
                       "key_file?)", READY_TIMEOUT)
        return 4
    if cfg["mocap"] == "natnet":
        sim.server = start_natnet(node, vehicles, cfg)
        if sim.server is None:
            node.log.error("no mocap bridge connected to the NatNet emulator within %.0f s", READY_TIMEOUT)
            return 4
    # the liveliness query said every node is up; our own watch of the tokens may not have heard them
    # all yet (a first run, while Python compiles): step 0 would then pace the wall instead of awaiting
    # its answer, and the flight would not be the seed's
    waited = elapsed()
    while len(alive) < chain_size and not node.stop_event.is_set() and elapsed() - waited < READY_TIMEOUT:
        node.poll(0.01)
    node.log.info("chain ready: %d vehicle(s), lockstep %s", len(vehicles), cfg["lockstep"])
    start_wall = elapsed()
    k, code = 0, 3
    try:
        while not node.stop_event.is_set():
            t = k * period
            sim.publish(k)
            # a node is down, a latency spike holds the poses back or the serial cable is out: real time,
            # answers or not (racing ahead, the clock would make every NatNet frame look late)
            if cfg["lockstep"] and (len(alive) < chain_size or sim.held_back()):
                figures.degraded_steps += 1
                wait_real_time(node, elapsed() + period)
            elif cfg["lockstep"]:
                waited = sent = elapsed()
                while not sim.answered(k):
                    if node.stop_event.is_set() or len(alive) < chain_size:
                        break
                    if elapsed() - waited > cfg["step_timeout"]:
                        figures.lockstep_timeouts += 1
                        node.log.warning("step %d: no answering frame within %.1f s", k, cfg["step_timeout"])
                        break
                    if elapsed() - sent > cfg["resend_after"]:
                        sent = elapsed()
                        sim.resend(k, cfg["resend_after"])
                    node.poll(0.05 if all(v.board is None for v in vehicles) else 0.0005)
                if cfg["pace"]:  # lockstep no faster than this (a live view): the same steps, later
                    wait_real_time(node, start_wall + (t + period) / cfg["pace"], 0.05)
            else:
                wait_real_time(node, start_wall + (t + period) / cfg["speed"], 0.05)
                node.poll(0.0)
                if not sim.answered(k):
                    figures.late_steps += 1
            node.poll(0.0)
            sim.apply(k)
            if sim.completed():
                code = 0
                break
            if t >= cfg["duration"]:
                node.log.error("the mission did not complete within %.0f s of simulated time", cfg["duration"])
                break
            k += 1
    finally:
        sim.write(Path(os.environ.get(ENV_RUN_DIR, ".")), elapsed() - start_wall)
    return code


def build(node: Node, cfg: dict) -> None:
    for sig in (signal.SIGINT, signal.SIGTERM):  # stop between steps, write the files
        signal.signal(sig, lambda *_: node.stop_event.set())
    node.finish(main_loop(node, cfg))  # the simulator's own loop; node.run() then returns at once


def main() -> None:
    app_main("sim", build)


if __name__ == "__main__":
    main()
