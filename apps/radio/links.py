"""The radio bridge's two links to its board: SimTransport (the frame bytes on blimp/<v>/radio/frame
for the simulator's board, its answers on radio/rx) and SerialTransport (one blimp's side of the host's
XBee, HostXBee: frames with ids and their transmit statuses, the module identified by AT queries, the
link's losses and returns). Each is given the bridge (apps/radio_bridge.RadioBridge: its node, config,
XBee mode, failsafe and session) and hands the board's reports back to it; both run on the node's loop."""

from __future__ import annotations

from blimp_core.base import topics
from blimp_core.base.sections import vehicle_value
from blimp_core.base.timing import elapsed
from blimp_core.bus.rundir import in_run
from blimp_core.hw.host_xbee import HostXBee, ModuleQuery
from blimp_core.hw.radio import FrameError, MotorPayload, XBeeMode, parse_api_frame, receive_payload


class SimTransport:
    """Frames on blimp/<v>/radio/frame for the simulator's board; its answers on radio/rx."""

    def __init__(self, bridge):
        self.bridge = bridge
        node = bridge.node
        self.frames = node.publisher(topics.RADIO_FRAME)
        # the board's answers: handshakes, reports (handshakes carry no time: a raw subscriber takes them
        # before the first clock sample)
        node.subscribe_raw(node.key(topics.RADIO_RX), self.on_board_frame)

    def transmit(self, raw: bytes) -> bool:
        self.frames.put(raw)
        return True

    def carrier_up(self) -> bool:
        return True

    def on_board_frame(self, raw: bytes) -> None:  # what the simulated board sent, through the XBees
        bridge = self.bridge
        try:
            data = parse_api_frame(raw, bridge.mode.escaped)
        except FrameError as err:
            bridge.node.reject("radio/rx", str(err))
            return
        received = receive_payload(data) if not bridge.mode.transparent else (None, data)
        if received is None:
            bridge.node.reject("radio/rx", "not a receive frame")
        else:
            bridge.on_board_report(received[1])


def host_xbee(bridge) -> HostXBee:
    """The host XBee of the bridge's serial port, shared by every bridge of the process that names it."""
    from blimp_core.hw.serial_link import SerialLink

    node, cfg = bridge.node, bridge.cfg
    port = vehicle_value(node.deployment.sections, "radio_bridge", "serial_port", node.vehicle)
    xbee = node.devices.get(f"xbee:{port}")
    if xbee is None:
        def link_of(on_frame, on_state, on_error) -> SerialLink:
            return SerialLink(in_run(port, node.run_dir), cfg["baud"], bridge.mode.escaped, on_frame=on_frame,
                              on_state=on_state, on_error=on_error)

        # the serial reader's thread hands each frame into the (composed) nodes' loop
        xbee = node.devices[f"xbee:{port}"] = HostXBee(port, link_of, lambda member, handler, value:
                                                       member.bridge.node.inject(handler, value))
    return xbee


class SerialTransport:
    """One blimp's side of the host's XBee (HostXBee): frames with ids and their transmit statuses, the
    module identified by AT queries (family "auto"), the link's losses and returns."""

    def __init__(self, bridge):
        self.bridge = bridge
        node = bridge.node
        self.identified = not bridge.detect
        self.query = ModuleQuery()
        self.asked_at = -10.0
        self.said = ""
        self.xbee = host_xbee(bridge)
        self.link = self.xbee.link
        if not self.xbee.join(self):
            node.log.info("the host XBee on %s serves %s too (dest64 %016X)", self.xbee.port, node.vehicle,
                          bridge.dest64)
        node.on_close(self.leave)
        if bridge.detect:
            node.every(0.2, self.ask_module, wall=True, counted=False)

    @property
    def dest64(self) -> int:
        return self.bridge.dest64

    @property
    def outstanding(self) -> dict[int, float]:
        return self.bridge.outstanding

    def leave(self) -> None:
        if self.xbee.leave(self):
            self.bridge.node.devices.pop(f"xbee:{self.xbee.port}", None)

    def refuse(self, why: str) -> None:
        self.bridge.node.reject("radio/serial", why)

    def transmit(self, raw: bytes) -> bool:
        return self.identified and self.link.send(raw)

    def carrier_up(self) -> bool:
        return self.link.up and self.identified

    def on_frame(self, data: bytes) -> None:  # node loop
        bridge = self.bridge
        if bridge.mode.transparent:  # the board's envelopes come as they are
            bridge.on_board_report(data)
            return
        try:
            status = bridge.mode.delivery(data)
        except FrameError as err:
            bridge.node.reject("radio/serial", str(err))
            return
        if status is not None:
            if bridge.outstanding.pop(status[0], None) is not None:
                bridge.counts["acked" if status[1] else "failed"] += 1
        elif self.query.take(data):
            self.identify()
        elif (received := receive_payload(data)) is not None:
            bridge.on_board_report(received[1])

    def say(self, level, text: str, *args) -> None:  # once per change of what is wrong
        line = text % args
        if line != self.said:
            self.said = line
            level("%s", line)

    def ask_module(self) -> None:
        """The module's HV, VR and AP (AT queries), every second until it answers."""
        bridge, link = self.bridge, self.link
        if self.identified or not link.up or elapsed() - self.asked_at < 1.0:
            return
        if self.asked_at >= 0 and not self.query.answers:
            self.say(bridge.node.log.error, "the XBee on %s does not answer AT queries in API mode %d at %d baud: set "
                     "its AP and BD to [radio_bridge] api_mode and baud (XCTU), or set [radio_bridge] family",
                     link.port_name, bridge.cfg["api_mode"], bridge.cfg["baud"])
        self.asked_at = elapsed()
        for query in self.query.queries(bridge.mode.escaped):
            link.send(query)

    def identify(self) -> None:
        bridge, node, cfg = self.bridge, self.bridge.node, self.bridge.cfg
        if self.identified or not self.query.complete():
            return
        verdict = self.query.verdict(cfg["api_mode"])
        if isinstance(verdict, str):
            self.say(node.log.error, "%s", verdict)
            return
        family, what = verdict
        bridge.mode = XBeeMode(family, cfg["api_mode"])
        self.identified = True
        node.log.info("XBee: %s; %s", what, bridge.mode.describe())
        node.events[f"xbee_{family}"] = 1
        self.on_link(True, f"{self.link.port_name}: {what}")

    def on_link(self, up: bool, why: str) -> None:  # node loop
        bridge, node = self.bridge, self.bridge.node
        if up and not self.identified:
            self.ask_module()  # up once it is known what it speaks
            return
        bridge.failsafe.on_link(up)
        if up and bridge.session is not None:  # the board may have restarted meanwhile: a new session
            bridge.session.session = None
            bridge.asked_at = -10.0
            bridge.handshake()
        if up:
            node.log.info("radio link up: %s", why)
            if bridge.last_seq:  # back after a loss: whatever the board last got is old
                bridge.send_frame(MotorPayload(bridge.last_seq, False, False, (0, 0, 0, 0)))
        else:
            node.events["radio_link_losses"] += 1
            node.log.warning("radio link LOST: %s (reopening every %.1f s)", why, self.link.retry_period)
            self.identified, self.query, self.asked_at = not bridge.detect, ModuleQuery(), -10.0  # another module may come back
        bridge.advance()
        bridge.publish_status()

    def on_error(self, why: str) -> None:  # node loop
        self.bridge.node.events["serial_open_failures"] += 1
        self.say(self.bridge.node.log.error, "serial port: %s", why)
