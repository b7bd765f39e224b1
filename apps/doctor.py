"""`blimp doctor --config deploy/lab.toml`: check each link of the lab before a flight, one line per
check, each failure with what to do about it. Exit 0 when every check passed, 1 otherwise.

Checks: the NatNet server answers (SERVERINFO) and streams (frames per second), each vehicle's rigid
body is in the stream and tracked; the serial port is there and opens; the host's XBee answers an AT
command in the configured API mode; the blimp's XBee acknowledges a frame (a disarmed one: motors zero,
so the check is safe with a blimp on the floor).
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass

from blimp_core import config as configmod
from blimp_core import radio
from blimp_core.radio import MotorPayload, motor_frame
from blimp_core.timing import elapsed

LISTEN = 2.0  # wall s of stream to measure


@dataclass
class Check:
    ok: bool
    name: str
    detail: str
    fix: str = ""

    def line(self) -> str:
        return f"{'ok  ' if self.ok else 'FAIL'}  {self.name}: {self.detail}" + ("" if self.ok else f"\n      fix: {self.fix}")


def check_natnet(deployment) -> list[Check]:
    from apps.mocap_bridge import rigid_body_of
    from apps.natnet_client import NatNetClient

    cfg = deployment["mocap_bridge"]
    where = f"{cfg['server'] or 'broadcast ' + cfg['discovery_address']}:{cfg['command_port']}"
    if cfg["source"] != "natnet":
        return [Check(True, "mocap", f"source is {cfg['source']!r}: no NatNet to check")]
    frames, infos = [], []
    got_info = threading.Event()
    client = NatNetClient(cfg["server"], cfg["command_port"], cfg["multicast"], cfg["interface"],
                          cfg["discovery_address"], on_frame=frames.append,
                          on_info=lambda info, addr: (infos.append((info, addr)), got_info.set()))
    client.start()
    try:
        if not got_info.wait(3.0):
            return [Check(False, "natnet server", f"no answer from {where} in 3 s",
                          "on the Motive PC: Streaming pane > Broadcast Frame Data on, Local Interface = the "
                          "address in [mocap_bridge] server, Command Port = command_port; let UDP 1510-1511 "
                          "through both firewalls")]
        info, addr = infos[0]
        checks = [Check(True, "natnet server", f"{info.app_name} at {addr[0]}:{addr[1]}, NatNet "
                        f"{'.'.join(map(str, info.natnet_version))}, {'multicast' if info.multicast else 'unicast'}")]
        if info.multicast != cfg["multicast"]:
            checks.append(Check(False, "natnet transmission", f"Motive streams {'multicast' if info.multicast else 'unicast'}"
                                f" but [mocap_bridge] multicast = {str(cfg['multicast']).lower()}",
                                "make them agree (Motive: Streaming pane > Transmission Type)"))
        start, n0 = elapsed(), len(frames)
        threading.Event().wait(LISTEN)
        rate = (len(frames) - n0) / (elapsed() - start)
        checks.append(Check(rate > 0, "natnet stream", f"{rate:.0f} frames/s" if rate > 0 else "no frames",
                            "Motive is not streaming: press Live, turn Broadcast Frame Data on, and stream "
                            "Rigid Bodies"))
        for vehicle in deployment.vehicles:
            wanted = rigid_body_of(deployment, vehicle)
            body_id = wanted if isinstance(wanted, int) else client.body_id(wanted)
            seen = [b for f in frames for b in f.rigid_bodies if b.id == body_id]
            tracked = sum(b.tracking_valid for b in seen)
            ids = sorted({b.id for f in frames[-5:] for b in f.rigid_bodies})
            checks.append(Check(bool(seen) and tracked > 0, f"rigid body of {vehicle}",
                                f"{wanted!r}: tracked in {tracked} of {len(seen)} frames" if seen else
                                f"{wanted!r} is not in the stream (bodies: {ids or 'none'}"
                                f"{', names: ' + str([b.name for b in client.bodies.values()]) if client.bodies else ''})",
                                "set [mocap_bridge] rigid_body to Motive's Streaming ID (or name) of the blimp, and "
                                "make sure its markers are seen" if not seen else
                                "the body is defined but not tracked: check the markers and the cameras' view"))
        return checks
    finally:
        client.stop()


def check_radio(deployment) -> list[Check]:
    import serial

    from apps.serial_link import SerialLink

    cfg = deployment["radio_bridge"]
    if cfg["transport"] != "serial":
        return [Check(True, "radio", f"transport is {cfg['transport']!r}: no serial port to check")]
    path = cfg["serial_port"]
    if not os.path.exists(path):
        return [Check(False, "serial port", f"{path} does not exist",
                      "plug the XBee in and look for it with: ls /dev/ttyUSB* /dev/serial/by-id/; set "
                      "[radio_bridge] serial_port")]
    try:
        serial.Serial(path, cfg["baud"]).close()
    except (serial.SerialException, OSError) as err:
        return [Check(False, "serial port", f"{path}: {err}",
                      "another program has it open, or this user may not use it: sudo usermod -aG dialout $USER "
                      "(then log in again)")]
    checks = [Check(True, "serial port", f"{path} opens at {cfg['baud']} baud")]
    escaped = cfg["api_mode"] == 2
    answers: dict[int, bytes] = {}
    arrived = threading.Event()

    def on_frame(data: bytes) -> None:
        answers[data[0]] = data
        arrived.set()

    link = SerialLink(path, cfg["baud"], escaped, on_frame=on_frame).start()
    try:
        deadline = elapsed() + 2.0
        while not link.up and elapsed() < deadline:
            threading.Event().wait(0.02)
        link.send(radio.api_frame(bytes((radio.AT_COMMAND, 1)) + b"AP", escaped))
        deadline = elapsed() + 1.0
        while radio.AT_RESPONSE not in answers and elapsed() < deadline:
            arrived.wait(0.05)
        at = answers.get(radio.AT_RESPONSE)
        if at is None:
            checks.append(Check(False, "xbee module", "no answer to an AT command in 1 s",
                                f"the module is not in API mode {cfg['api_mode']} at {cfg['baud']} baud: set AP and BD "
                                "with XCTU to match [radio_bridge] api_mode and baud"))
            return checks
        mode = at[5] if len(at) > 5 else None
        checks.append(Check(mode == cfg["api_mode"], "xbee module", f"answers, AP = {mode}",
                            f"set [radio_bridge] api_mode = {mode}, or AP = {cfg['api_mode']} on the module"))
        dest64 = int(cfg["dest64"], 16)
        link.send(motor_frame(MotorPayload(0, False, False, (0, 0, 0, 0)), dest64, 2, escaped))  # disarmed: safe
        deadline = elapsed() + 2.0
        while radio.TRANSMIT_STATUS not in answers and elapsed() < deadline:
            arrived.wait(0.05)
        status = answers.get(radio.TRANSMIT_STATUS)
        delivery = radio.parse_transmit_status(status)[1] if status else None
        checks.append(Check(delivery == 0, "blimp radio", f"{cfg['dest64']} acknowledged a disarmed frame"
                            if delivery == 0 else (f"delivery status {delivery:#04x}" if status else "no transmit status"),
                            "switch the blimp on and check [radio_bridge] dest64 = SH+SL of the blimp's XBee "
                            "(both modules on the same channel and PAN ID)"))
        return checks
    finally:
        link.stop()


def run_doctor(config_path: str, sets: list[str]) -> int:
    try:
        deployment = configmod.load(config_path, sets)
    except configmod.ConfigError as err:
        print(f"FAIL  config: {err}\n      fix: correct the file and run blimp doctor again")
        return 1
    print(f"ok    config: {config_path} ({deployment['deployment']['name']}, vehicles {', '.join(deployment.vehicles)})")
    checks = check_natnet(deployment) + check_radio(deployment)
    for c in checks:
        print(c.line(), flush=True)
    failed = [c for c in checks if not c.ok]
    print(f"{len(checks) - len(failed)} of {len(checks)} checks passed" + ("" if not failed else "; fix the FAIL lines first"))
    return 1 if failed else 0
