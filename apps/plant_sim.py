"""Plant simulator: the 6-DOF V2 blimp(s), their mocap and the board's firmware; owner of time.

Each step k (t = k / rate): publish blimp/clock (at most [sim] clock_rate Hz), then per vehicle the
mocap frame (seq k) on blimp/<v>/sim/mocap (or in a NatNet frame, [sim] mocap) and the truth on
blimp/<v>/sim/truth, and a row of truth.csv; in lockstep, wait until the radio frame answering pose k
has come for every vehicle (or step_timeout, counted), sending the step's clock and pose again every
resend_after (a node alive is not yet a subscription routed to its publishers: the first pose of a
run could be lost; each stage answers a repeat with its earlier answer, and the board takes one
answer per step, so a repeat changes nothing); hand the frames through the emulated XBee pair
(blimp_core/hw/xbee_link.py: the host's module refuses what is not a transmit request, the blimp's hands
its UART the receive frame of [sim] board_xbee) to the board, the firmware's C core (blimp_core/hw/board.py; or the emulated XBee on a pty, [sim] radio),
which drives the motors (Table B.1, link timeout); step the plant.
Free-running (lockstep = false) paces to the wall clock at [sim] speed instead. While a node of the
chain is dead (its liveliness token gone: killed, crashed, being restarted by the launcher), no
pose goes out (a latency spike holds them back) or the emulated serial cable is pulled, a lockstep
run paces to the wall clock in real time, so the outage lasts as long in simulated time as it does
on the wall and the failsafe is exercised as on the real blimp (counted: degraded_steps).

The prototype ([vehicle] sensing = "ultrasonic", [sim] plant = "altitude"): no mocap; each step the
simulated altitude is the range sensor's pulse, handed to the firmware core (its range input), whose
report goes through the XBees to the radio bridge on blimp/<v>/radio/rx: the step's sample.

Pipelined ([sim] loop_delay > 0, d steps): step k awaits the frame answering pose k - d, not pose k,
and a frame that comes early waits for its step; the poses of the next d steps go out meanwhile.

It starts when every node of the chain is alive (liveliness), and ends (exit 0) when every vehicle's
mission is completed; exit 3 if [sim] duration passes first. <run>/sim.json has the figures. The
step itself is apps/sim/simulator.py's (publish, answered, resend, apply), each vehicle
apps/sim/vehicle.py's; this module is the process: waiting for the chain, pacing, the loop.
"""

from __future__ import annotations

from pathlib import Path

from apps.sim.simulator import Simulator
from apps.sim.vehicle import Vehicle, serve_handshakes, windows
from blimp_core.base import topics
from blimp_core.base.sections import vehicle_value
from blimp_core.base.timing import elapsed
from blimp_core.bus.node import Node
from blimp_core.bus.process import app_main
from blimp_core.bus.rundir import in_run
from blimp_core.bus.stopping import stop_on_signals

READY_TIMEOUT = 60.0  # wall s for the chain to come up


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
    from apps.sim.natnet_server import NatNetServer

    bridge = node.deployment["mocap_bridge"]
    server = NatNetServer([v.body for v in vehicles], bridge["server"] or "127.0.0.1", bridge["command_port"],
                          multicast=bridge["multicast"], up_axis=bridge["up_axis"],
                          version=tuple(int(p) for p in cfg["natnet_version"].split(".")))
    server.restarts = sorted(cfg["natnet_restarts"])  # simulated s at which its clock restarts from 0
    node.on_close(server.close)
    start = elapsed()
    # one NatNet client per process of mocap bridges (composed bridges share one: a fleet's)
    clients = len({node.deployment.process_of(name) for name, p in node.deployment.processes.items()
                   if p["app"] == "mocap_bridge"})
    while len(server.modeldef_clients) < clients:
        if node.stop_event.is_set() or elapsed() - start > READY_TIMEOUT:
            return None
        server.serve()
        node.poll(0.02)
    node.log.info("NatNet emulator on %s:%d, %d client(s)", server.host, server.command_port,
                  len(server.modeldef_clients))
    return server


def start_boards(node: Node, vehicles: list[Vehicle], cfg: dict) -> None:
    """[sim] radio = "serial": each vehicle's board answers behind a host XBee emulated on a pty linked at its
    [radio_bridge] serial_port; the vehicles of one port share its host XBee (a fleet: each its own dest64)."""
    from apps.sim.board_emulator import BoardEmulator

    hosts: dict[str, BoardEmulator] = {}
    for v in vehicles:
        port = vehicle_value(node.deployment.sections, "radio_bridge", "serial_port", v.name)
        if port in hosts:
            hosts[port].add_board(v.firmware, v.radio)
        else:
            hosts[port] = BoardEmulator(v.firmware, v.radio, in_run(port, node.run_dir))
            node.on_close(hosts[port].close)
        v.board = hosts[port]
        v.serial_outages = windows(cfg, "serial_outages")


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
                    # step 0 of a chain up to READY_TIMEOUT: nothing flies yet, and a busy host (runs started
                    # at once) may route a fresh node's subscriptions seconds late; its pose is sent again
                    # meanwhile, where going on unanswered would make the flight another than the seed's
                    if elapsed() - waited > (READY_TIMEOUT if k == 0 and chain_size else cfg["step_timeout"]):
                        figures.lockstep_timeouts += 1
                        node.log.warning("step %d: no answering frame within %.1f s", k, elapsed() - waited)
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
        sim.write(node.run_dir or Path("."), elapsed() - start_wall)
    return code


FOLLOWS_CLOCK = True  # it owns the clock


def build(node: Node, cfg: dict) -> None:
    stop_on_signals(node.stop_event.set, node.name)  # stop between steps, write the files
    node.finish(main_loop(node, cfg))  # the simulator's own loop; node.run() then returns at once


def main() -> None:
    app_main("sim", build, follows_clock=FOLLOWS_CLOCK)


if __name__ == "__main__":
    main()
