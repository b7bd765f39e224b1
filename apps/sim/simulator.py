"""The simulator's step in three parts the process's loop (apps/plant_sim.py) waits between, and an
in-process graph settles between (apps/cli/inprocess.py): publish step k, the chain answers, apply
the frames and step the plants; and the files of the run it writes at the end."""

from __future__ import annotations

import csv
import io
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path


from apps.sim.vehicle import Vehicle, answered, apply_faults, battery_step, frames_rejected, has_answer, inside, \
    range_reading
from blimp_core.base import topics
from blimp_core.base.sections import loop_delay_steps
from blimp_core.base.messages import Clock, Pose, Truth
from blimp_core.bus.node import Node
from blimp_core.bus.rundir import SIM_FIGURES, truth_path
from blimp_core.models.sixdof import quaternion_from_euler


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
    resends: int = 0  # steps' poses sent again, each time (resent_steps names each step once)
    repeats_dropped: int = 0
    faults_injected: list[dict] = field(default_factory=list)
    chain_losses: list[dict] = field(default_factory=list)
    loop_delay_steps: int = 0  # [sim] loop_delay: the steps from a pose to the step its frame drives


class Simulator:
    """The simulator's state and its step, in three parts the process's loop waits between (and an
    in-process graph settles between, apps/cli/inprocess.py): `publish` step k's clock, truth and poses;
    the chain answers (`answered`, `resend`); `apply` the frames that came to the boards and step
    the plants. `disturbances` (per vehicle name) replaces [sim] disturbance (a scenario's own)."""

    def __init__(self, node: Node, cfg: dict, disturbances: dict | None = None):
        self.node, self.cfg = node, cfg
        self.vehicles = [Vehicle(node, name, i, cfg, (disturbances or {}).get(name))
                         for i, name in enumerate(node.deployment.vehicles)]
        self.clock = node.publisher(topics.CLOCK)
        self.period = 1.0 / cfg["rate"]
        self.clock_every = max(1, round(cfg["rate"] / cfg["clock_rate"]))
        self.delay = loop_delay_steps(cfg)  # steps from a pose to the step its frame drives the motors
        self.figures = Figures(loop_delay_steps=self.delay)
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
            v.sent[k] = range_reading(v, k, t) if v.ultrasonic else bool(v.pending)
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
                    node.recorder.lines(t, f"{truth}/path", [v.path])
        if self.server is not None:
            natnet_frame(self.server, k, self.vehicles)
        for v in self.vehicles:
            if v.board is not None and inside(v.serial_outages, t) == v.board.plugged:  # the cable pulled, or back
                v.board.unplug() if v.board.plugged else v.board.plug()
                node.log.warning("serial link %s at t = %.2f s", "pulled" if not v.board.plugged else
                                 "plugged back", t)

    def due(self, k: int) -> int:
        """The pose whose frame drives the motors at step k: k, or k - loop_delay's steps (pipelined)."""
        return k - self.delay

    def awaited(self, k: int) -> int:
        """The pose whose frame step k waits for: the one due, and in the first steps of a pipelined run the
        first pose (a pose lost at start-up, to a subscription not yet routed, is sent again before any
        later one goes out: re-sent after them, the chain would take it out of order)."""
        return max(self.due(k), 0) if self.delay else k

    def answered(self, k: int) -> bool:
        """Has every vehicle's frame for step k come (the one answering pose awaited(k))?"""
        return all(answered(v, self.awaited(k), k * self.period) for v in self.vehicles)

    def held_back(self) -> bool:
        """No pose went out for some vehicle (a latency spike) or its serial cable is out."""
        return not all(v.sent[self.k] for v in self.vehicles) or any(v.board is not None and not v.board.plugged
                                                                  for v in self.vehicles)

    def resend(self, k: int, after: float) -> None:
        """Step k's clock and the awaited poses again, for the vehicles whose answer has not come: the
        chain answers a repeat with what it answered before (Publisher.repeat) and processes a pose it
        never got, so a sample lost to a subscription routed late (at start-up) costs a delay, not a
        different run."""
        self.clock.repeat(k)
        if self.server is not None:
            natnet_frame(self.server, k, self.vehicles)  # one frame carries every vehicle
        awaited = self.awaited(k)
        for v in self.vehicles:
            if not has_answer(v, awaited, k * self.period):
                if v.ultrasonic:
                    v.rx_out.repeat(awaited)  # the step's report again
                elif self.server is None:
                    v.mocap_out.repeat(awaited)
                v.resent.setdefault(awaited, None)
        self.figures.resends += 1
        if not self.figures.resent_steps or self.figures.resent_steps[-1] != k:  # k only grows
            self.figures.resent_steps.append(k)
            self.node.log.warning("step %d: no answering frame within %.2f s: its pose sent again", k, after)

    def apply(self, k: int) -> None:
        """Step k ends: the frames that came for it (answering poses up to due(k); one for a pose sent
        since is kept for its own step) go through the XBees (and the injected faults) to each board, whose
        motors drive the plant one period on; the next poses are sampled."""
        t, node = k * self.period, self.node
        due = self.due(k)
        for v in self.vehicles:
            if v.board is not None:
                v.board.poll(t)
            # a frame answering a pose published but not yet due waits for its step; any other (seq beyond
            # the poses sent: no honest answer, e.g. an attacker's) goes to the board at once, which refuses it
            later = []
            for seq, raw in v.frames:
                if due < seq <= k:
                    later.append((seq, raw))
                    continue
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
            v.frames[:] = later
            node.events[f"{v.name}_frames_rejected"] = frames_rejected(v)  # in health, as it goes
            for done in [seq for seq in v.resent if seq < k - 100]:
                del v.resent[done]
            v.sent.pop(due - 101, None)  # the window of steps whose pose may still be sent again
            v.rows[-1].extend(repr(m) for m in v.firmware.motors(t))  # what the board drives
            v.truth = v.plant.step(self.period, battery_step(v, k, self.period, t))  # what they give at the pack's voltage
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

    def truth_csv(self, v: Vehicle) -> str:
        """The vehicle's truth.csv, as its text."""
        text = io.StringIO()
        writer = csv.writer(text)
        writer.writerow(TRUTH_COLUMNS)
        writer.writerows(self.truth_rows(v))
        return text.getvalue()

    def write(self, run_dir: Path, wall: float) -> None:
        """truth.csv (truth-<v>.csv for each of several vehicles) and sim.json."""
        figures = self.figures
        figures.steps = self.steps_flown()
        for v in self.vehicles:
            truth_path(run_dir, v.name, len(self.vehicles)).write_text(self.truth_csv(v), newline="")
        out = asdict(figures)
        if self.server is not None:
            out["natnet_frames_sent"] = self.server.frames_sent
        for v in self.vehicles:
            if v.board is not None:  # bytes on the serial line that made no valid frame
                out["serial_bytes_discarded"] = v.board.reader.discarded
                out["serial_frames_unaddressed"] = v.board.unaddressed  # for no blimp behind the host XBee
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
        (run_dir / SIM_FIGURES).write_text(json.dumps(out, indent=1))


TRUTH_COLUMNS = ("t", "x", "y", "z", "psi", "m1", "m2", "m3", "m4")  # m: what the board drives
