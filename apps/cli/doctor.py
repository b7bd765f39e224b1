"""`blimp doctor --config deploy/lab.toml`: check each link of the lab before a flight, one line per
check, each failure with what to do about it. Exit 0 when every check passed, 1 otherwise.

Checks: the NatNet server answers (SERVERINFO) and streams (frames per second), each vehicle's rigid
body is in the stream and tracked; the serial port is there and opens (or why not: missing,
permission, busy and with whom); the serial rate carries the commands in the configured API mode; the
host's XBee answers HV, VR and AP in the configured API mode and is a family we speak (Series 1
802.15.4, DigiMesh, Zigbee, S2C, XBee3), matching [radio_bridge] family; the blimp's XBee acknowledges
a frame (a disarmed one: motors zero, so the check is safe with a blimp on the floor), or in
transparent mode the board answers it with telemetry; the radio's security (our key, the XBee's AES,
EE); the TLS certificates of the identities this host runs (present, key, CA, dates, common names,
the router's host names); the battery in the board's reports; with a teleop node, the gamepads this
machine sees and [teleop] device's sticks and buttons. With [vehicle] sensing = "ultrasonic" (the
prototype): the board's telemetry carries range readings at 10 Hz, and they are ranges (not lost, not at
the sensor's limits).
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass

from blimp_core.base import config as configmod
from blimp_core.base.sections import vehicle_value
from blimp_core.hw import radio
from blimp_core.hw.telemetry import SECTION_MAC, TELEMETRY_MAGIC, Telemetry
from blimp_core.hw.radio import MotorPayload
from blimp_core.base.timing import elapsed

LISTEN = 2.0  # wall s of stream to measure


@dataclass
class Check:
    ok: bool
    name: str
    detail: str
    fix: str = ""
    warn: bool = False  # passes, but says what to do (a second layer of security that is off)

    def line(self) -> str:
        label = "FAIL" if not self.ok else "WARN" if self.warn else "ok  "
        return f"{label}  {self.name}: {self.detail}" + ("" if self.ok and not self.warn else f"\n      fix: {self.fix}")


def check_certificates(deployment, host: str | None = None) -> list[Check]:
    """Each TLS identity a launch (on `host`) needs: present, its key, chained to the CA, valid now and
    for 30 days more, its common name, the router's for every address the nodes connect to."""
    from blimp_core.bus import certificates

    if not deployment["zenoh"]["tls_root_ca"]:
        return [Check(True, "certificates", "no TLS in [zenoh]: nothing to check", warn=True,
                      fix="anyone who reaches the router may command the stack: deploy/lab-secure.toml, "
                          "docs/security.md")]
    return [Check(f.ok, f"certificate {f.identity}", f.detail, f.fix)
            for f in certificates.check(deployment, certificates.identities(deployment, host))]


def radio_security(deployment, ee: bytes | None, vehicle: str | None = None) -> Check:
    """The radio's two layers: our SipHash key (blimp radio provision) and the XBee's AES (EE = 1, KY)."""
    key = configmod.radio_key_path(deployment, vehicle)
    aes_on = ee is not None and ee[:1] == b"\x01"
    aes = "unknown (no answer)" if ee is None else "on (EE = 1)" if aes_on else "off (EE = 0)"
    fix = ("set EE = 1 and the same 16-byte KY on both XBees with XCTU (AES of the air link: a second layer; it "
           "does not stop a replay on its own)")
    if key is None:
        return Check(True, "radio security", f"no radio key: anyone with an XBee on the channel can command the "
                     f"blimp; XBee AES {aes}", warn=True,
                     fix=f"blimp radio provision --config {deployment.path} --set radio_bridge.key_file=\"keys/v1.key\" "
                         f"and flash the board with the key it prints; and {fix}")
    detail = f"frames authenticated with the key of {key} (SipHash-2-4); XBee AES {aes}"
    return Check(True, "radio security", detail, fix, warn=not aes_on)


def check_natnet(deployment) -> list[Check]:
    from blimp_core.base.config import rigid_body_of
    from blimp_core.hw.natnet_client import NatNetClient

    cfg = deployment["mocap_bridge"]
    where = f"{cfg['server'] or 'broadcast ' + cfg['discovery_address']}:{cfg['command_port']}"
    if cfg["source"] != "natnet":
        return [Check(True, "mocap", f"source is {cfg['source']!r}: no NatNet to check")]
    frames, infos = [], []
    got_info = threading.Event()
    client = NatNetClient(cfg["server"], cfg["command_port"], cfg["multicast"], cfg["interface"],
                          cfg["discovery_address"], bitstream=cfg["natnet_version"], on_frame=frames.append,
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
        if cfg["natnet_version"]:
            threading.Event().wait(0.3)  # its answer to the Bitstream request
        reading = ".".join(map(str, client.version))
        checks.append(Check(not cfg["natnet_version"] or reading == cfg["natnet_version"], "natnet version",
                            f"reading NatNet {reading}" + (f" (asked for {cfg['natnet_version']})"
                                                           if cfg["natnet_version"] else ""),
                            "Motive did not switch: a NatNet 4 Motive switches on request over unicast only; "
                            "set [mocap_bridge] natnet_version = \"\" to read what it streams"))
        if info.multicast != cfg["multicast"]:
            checks.append(Check(False, "natnet transmission", f"Motive streams {'multicast' if info.multicast else 'unicast'}"
                                f" but [mocap_bridge] multicast = {str(cfg['multicast']).lower()}",
                                "make them agree (Motive: Streaming pane > Transmission Type)"))
        start, n0 = elapsed(), len(frames)
        threading.Event().wait(LISTEN)
        rate = (len(frames) - n0) / (elapsed() - start)
        where = (f" on group {info.multicast_group}:{info.data_port}, joined on interface {client.joined}"
                 if info.multicast else "")
        checks.append(Check(rate > 0, "natnet stream", f"{rate:.0f} frames/s{where}" if rate > 0 else
                            f"no frames{where}",
                            ("Motive is not streaming: press Live, turn Broadcast Frame Data on, and stream Rigid "
                             "Bodies" + (f"; or it streams on another network than {client.joined}'s: set "
                                         "[mocap_bridge] interface to this host's address on Motive's network"
                                         if info.multicast else ""))))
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


def check_radio(deployment, vehicle: str | None = None) -> list[Check]:
    """The host's XBee on the vehicle's (the first's) serial port, and its blimp: a disarmed frame to its
    dest64 acknowledged (a fleet: each blimp in turn through the one module)."""
    import serial

    from blimp_core.hw.serial_link import SerialLink, open_failure

    cfg = deployment["radio_bridge"]
    if cfg["transport"] != "serial":
        return [Check(True, "radio", f"transport is {cfg['transport']!r}: no serial port to check")]
    vehicle = vehicle or deployment.vehicles[0]
    path = vehicle_value(deployment.sections, "radio_bridge", "serial_port", vehicle)
    address = vehicle_value(deployment.sections, "radio_bridge", "dest64", vehicle)
    try:
        serial.Serial(path, cfg["baud"], exclusive=True).close()
    except (serial.SerialException, OSError) as err:
        why = open_failure(path, err)
        return [Check(False, "serial port", why.split(": ", 1)[0] if ": " in why else why,
                      why.split(": ", 1)[1] if ": " in why else "see the error above")]
    checks = [Check(True, "serial port", f"{path} opens at {cfg['baud']} baud")]
    dest64 = int(address, 16)
    mode = radio.XBeeMode("digimesh" if cfg["family"] == "auto" else cfg["family"], cfg["api_mode"])
    verdict, line = radio.baud_check(mode, dest64, deployment["controllers"]["rate"], cfg["baud"])
    checks.append(Check(verdict != "fail", "serial rate", line + (" (warning)" if verdict == "warn" else ""),
                        "set the XBee's BD higher with XCTU (BD = 7: 115200 baud) and [radio_bridge] baud to match"))
    answers: dict[int, bytes] = {}
    at: dict[bytes, bytes | None] = {}
    arrived = threading.Event()

    reports: list[bytes] = []  # the board's telemetry, in order

    def on_frame(data: bytes) -> None:
        received = (None, data) if mode.transparent else radio.receive_payload(data)
        if received is not None and received[1][:1] == bytes((TELEMETRY_MAGIC,)):
            reports.append(received[1])
        if data[:1] == bytes((radio.AT_RESPONSE,)) and len(data) >= 5:
            at[bytes(data[2:4])] = bytes(data[5:]) if data[4] == 0 else None
        answers[data[0]] = data
        arrived.set()

    def wait(until, seconds: float) -> None:
        deadline = elapsed() + seconds
        while not until() and elapsed() < deadline:
            arrived.wait(0.05)
            arrived.clear()

    link = SerialLink(path, cfg["baud"], mode.escaped, on_frame=on_frame).start()
    try:
        wait(lambda: link.up, 2.0)
        disarmed = MotorPayload(0, False, False, (0, 0, 0, 0))  # motors zero: safe with a blimp on the floor
        if mode.transparent:
            checks.append(Check(True, "xbee module", "transparent mode (AP = 0): not asked (AT needs its command "
                                "mode); the board's telemetry tells"))
            link.send(mode.frame(disarmed, dest64))
            wait(lambda: TELEMETRY_MAGIC in answers, 2.0)
            telemetry = answers.get(TELEMETRY_MAGIC)
            checks.append(Check(telemetry is not None, "blimp radio", "the board answered a disarmed frame with its "
                                "telemetry" if telemetry else "no telemetry back in 2 s",
                                "switch the blimp on; both modules AP = 0 on one channel and PAN ID, this module's DH/DL "
                                "= the blimp's SH/SL and the blimp's DH/DL = this one's"))
            if deployment["vehicle"]["sensing"] == "ultrasonic":
                checks.append(check_ranges(deployment, reports, lambda: wait(lambda: False, LISTEN)))
            checks.append(check_battery(deployment, reports))
            return checks
        for i, command in enumerate((b"HV", b"VR", b"AP", b"EE")):
            link.send(radio.api_frame(bytes((radio.AT_COMMAND, i + 1)) + command, mode.escaped))
        wait(lambda: len(at) == 4, 1.0)
        if not at:
            checks.append(Check(False, "xbee module", "no answer to an AT command in 1 s",
                                f"the module is not in API mode {cfg['api_mode']} at {cfg['baud']} baud: set AP and BD "
                                "with XCTU to match [radio_bridge] api_mode and baud"))
            return checks
        ap = at.get(b"AP")[0] if at.get(b"AP") else None
        found = radio.identify_module(at.get(b"HV") or b"", at.get(b"VR") or b"")
        what = found[1] if found else f"unknown module (HV {(at.get(b'HV') or b'').hex()}, VR {(at.get(b'VR') or b'').hex()})"
        if ap != cfg["api_mode"]:
            checks.append(Check(False, "xbee module", f"{what}, AP = {ap}",
                                f"set [radio_bridge] api_mode = {ap}, or AP = {cfg['api_mode']} on the module"))
            return checks
        if found is None or (cfg["family"] != "auto" and cfg["family"] != found[0]):
            checks.append(Check(False, "xbee module", f"{what}, AP = {ap}" + (
                f": it speaks {found[0]} frames, [radio_bridge] family = {cfg['family']!r}" if found else ""),
                f"set [radio_bridge] family = \"{found[0] if found else 'digimesh'}\" (or \"auto\")"))
            return checks
        mode = radio.XBeeMode(found[0], cfg["api_mode"])
        checks.append(Check(True, "xbee module", f"{what}, AP = {ap}: {mode.describe()}"))
        checks.append(radio_security(deployment, at.get(b"EE"), vehicle))
        link.send(mode.frame(disarmed, dest64, 9))
        status_type = radio.TX_STATUS_802154 if found[0] == "802.15.4" else radio.TRANSMIT_STATUS
        wait(lambda: status_type in answers, 2.0)
        status = answers.get(status_type)
        delivered = mode.delivery(status) if status else None
        checks.append(Check(bool(delivered and delivered[1]), "blimp radio" + (
            f" {vehicle}" if len(deployment.vehicles) > 1 else ""), f"{address} acknowledged a "
                            "disarmed frame" if delivered and delivered[1] else
                            (f"delivery status {status[-2 if status_type == radio.TRANSMIT_STATUS else 2]:#04x}"
                             if status else "no transmit status"),
                            "switch the blimp on and check [radio_bridge] dest64 = SH+SL of the blimp's XBee "
                            "(both modules on the same channel and PAN ID)"))
        if deployment["vehicle"]["sensing"] == "ultrasonic":
            checks.append(check_ranges(deployment, reports, lambda: wait(lambda: False, LISTEN)))
        else:
            wait(lambda: bool(reports), 1.0)
        checks.append(check_battery(deployment, reports))
        return checks
    finally:
        link.stop()


def check_battery(deployment, reports: list[bytes]) -> Check:
    """The battery, as the board's last report with a battery section says (read without opening a
    session: with a key it is shown unauthenticated), against [battery]'s thresholds."""
    from blimp_core.gnc.battery import BatteryConfig

    mv, keyed = None, False
    for rf in reports:
        try:
            report = Telemetry.decode(rf, verify=False)
        except radio.FrameError:
            continue
        if report.battery_mv is not None:
            mv, keyed = report.battery_mv, bool(report.sections & SECTION_MAC)
    if mv is None:  # a blimp can fly without it, but no battery failsafe will land it
        return Check(True, "battery", "not measured: no report with a battery section" if reports else
                     "not measured: no telemetry to read it from", "fit the divider of firmware/README.md (pins) "
                     "and flash the image with BLIMP_BATTERY = 1, or nothing lands the blimp on a flat battery",
                     warn=True)
    config = BatteryConfig.from_section(deployment["battery"], deployment["vehicle"]["model"])
    per_cell = mv / 1000.0 / config.cells
    level = "critical" if per_cell < config.critical else "low" if per_cell < config.low else "ok"
    return Check(level == "ok", "battery", f"{mv / 1000.0:.2f} V, {per_cell:.2f} V per cell of {config.cells}: {level}"
                 + (" (its MAC unchecked: doctor opens no radio session)" if keyed else ""), f"charge the battery: below {config.low:g} V per cell the blimp lands ([battery] low)")


def check_ranges(deployment, reports: list[bytes], listen) -> Check:
    """The prototype's altitude: telemetry with a new range reading at 10 Hz (LISTEN s of it), and
    readings that are ranges. Reports of another session's MAC (version 3) are counted, not read."""
    from blimp_core.hw.rangefinder import RATE, reading_of

    del reports[:]
    listen()
    readings, problems, unreadable = {}, {}, 0
    for rf in reports:
        try:
            telemetry = Telemetry.decode(rf)
        except radio.FrameError:
            unreadable += 1  # version 3: the MAC of a session the bridge has open
            continue
        if telemetry.reading is not None and telemetry.reading.seq not in readings:
            measured = reading_of(telemetry.reading.width_us, deployment["radio_bridge"]["ultrasonic_offset"])
            readings[telemetry.reading.seq] = measured
            if measured.problem:
                problems[measured.problem] = problems.get(measured.problem, 0) + 1
    rate = len(readings) / LISTEN
    fix = ("the board's firmware reads the EZ1 on PB0 (its PW pin) and triggers it on PB1 (RX): check both wires "
           "and the sensor's 3.3 V; nothing closer than 15 cm or farther than 6.45 m below it")
    if rate < 0.85 * RATE:
        return Check(False, "ultrasonic", f"{rate:.1f} readings/s in the telemetry, expected {RATE:g}"
                     + (f" ({unreadable} reports of a session: stop the radio bridge first)" if unreadable else ""),
                     fix if readings else "flash the Fio with the prototype firmware (BLIMP_ULTRASONIC=1, its "
                     "default) and switch the blimp on")
    good = [r for r in readings.values() if r.valid]
    if len(good) < 0.9 * len(readings):
        return Check(False, "ultrasonic", f"{rate:.1f} readings/s, but {', '.join(f'{n} {p}' for p, n in problems.items())}"
                     f" of {len(readings)}", fix)
    heights = sorted(r.z for r in good)
    return Check(True, "ultrasonic", f"{rate:.1f} readings/s in the telemetry, altitude {heights[len(heights) // 2]:.2f} m "
                 f"(median; {len(readings) - len(good)} of {len(readings)} lost or out of range)")


def loaded(config_path: str, sets: list[str], command: str):
    """The deployment, its line printed; None after printing why it does not load."""
    try:
        deployment = configmod.load(config_path, sets)
    except configmod.ConfigError as err:
        print(f"FAIL  config: {err}\n      fix: correct the file and run blimp {command} again")
        return None
    print(f"ok    config: {config_path} ({deployment['deployment']['name']}, vehicles {', '.join(deployment.vehicles)})")
    return deployment


GAMEPAD_LISTEN = 2.0  # s of the gamepad's sticks read by doctor


def gamepad_name(path: str) -> str:
    """The device's name (JSIOCGNAME), or "" when it cannot be asked."""
    import fcntl

    buf = bytearray(128)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except OSError:
        return ""
    try:
        fcntl.ioctl(fd, (2 << 30) | (len(buf) << 16) | (ord("j") << 8) | 0x13, buf)  # _IOC(_IOC_READ, 'j', 0x13, len)
        return buf.split(b"\0", 1)[0].decode(errors="replace")
    except OSError:
        return ""
    finally:
        os.close(fd)


def check_gamepad(deployment) -> list[Check]:
    """With a teleop node: the gamepads this machine sees, and [teleop] device's sticks and buttons as they
    are now, read for GAMEPAD_LISTEN s through the node's own reader (move them to see them change)."""
    import glob

    from blimp_core.gnc.teleop import ACTS, TeleopConfig, sticks_of
    from blimp_core.hw.joystick import GamepadLost, open_device

    if not any(p["app"] == "teleop" for p in deployment.processes.values()):
        return []
    cfg = deployment["teleop"]
    seen = sorted(glob.glob("/dev/input/js*"))
    listed = ", ".join(f"{path} ({gamepad_name(path) or 'no name'})" for path in seen) or "none"
    # no gamepad is a warning: the stack flies its missions without one (the CLI is then the only control)
    checks = [Check(True, "gamepads", listed, "plug the gamepad in (a wireless one: its dongle, paired); "
                    "joydev makes /dev/input/jsN (modprobe joydev)", warn=not seen)]
    if cfg["script"]:
        return checks + [Check(True, "gamepad", "[teleop] script: a scripted gamepad, no device read")]
    try:
        reader = open_device(cfg["device"])
    except OSError as err:
        return checks + [Check(True, "gamepad", f"{cfg['device']}: {err.strerror}",
                               "set [teleop] device to one of the gamepads listed (its user may read it: the "
                               "input group)", warn=True)]
    config = TeleopConfig.from_section(cfg)
    pressed: set[int] = set()
    try:
        deadline = elapsed() + GAMEPAD_LISTEN
        pause = threading.Event()
        while elapsed() < deadline:
            state = reader.poll()
            pressed |= state.take_pressed()
            pause.wait(0.02)
    except GamepadLost as err:
        return checks + [Check(False, "gamepad", f"{cfg['device']} went away: {err}", "plug it in again")]
    finally:
        reader.close()
    sticks = sticks_of(state.axis, config)
    acts = [name for name in ACTS if config.buttons[name] in pressed]
    return checks + [Check(True, "gamepad", f"{cfg['device']} ({cfg['layout']}): throttle {sticks.throttle:+.2f}, yaw "
                           f"{sticks.yaw:+.2f}, surge {sticks.surge:+.2f} (dead zone {config.dead_zone:g}); pressed in "
                           f"{GAMEPAD_LISTEN:g} s: {', '.join(acts) or 'none'}")]


def link_checks(deployment, host: str | None = None) -> list[Check]:
    """The certificates, the NatNet stream and each blimp's radio (a fleet through one port: the module's
    checks said once), each line printed as it is known."""
    radio: list[Check] = []
    for vehicle in deployment.vehicles:
        radio += [c for c in check_radio(deployment, vehicle) if c not in radio]
    checks = check_certificates(deployment, host) + check_natnet(deployment) + radio + check_gamepad(deployment)
    for c in checks:
        print(c.line(), flush=True)
    return checks


def summary(checks: list[Check]) -> int:
    """The count line; 1 when any check failed."""
    failed = [c for c in checks if not c.ok]
    print(f"{len(checks) - len(failed)} of {len(checks)} checks passed" + ("" if not failed else "; fix the FAIL lines first"))
    return 1 if failed else 0


def run_doctor(config_path: str, sets: list[str], host: str | None = None) -> int:
    deployment = loaded(config_path, sets, "doctor")
    if deployment is None:
        return 1
    return summary(link_checks(deployment, host))
