"""Access control: the stack of deploy/sim-secure.toml flies a short mission behind
mutual TLS and the router's ACL (deploy/zenoh/acl.json5), certificates made by deploy/make-certs.sh.
Rogue peers try to move the motors and abort the mission while it flies: one without a certificate
and one with a certificate of another CA are refused at the handshake; one with a valid certificate
without the rights (observer), and the altitude controller's own identity, put motor commands, radio
frames and mission commands that reach neither the radio bridge, the board nor the sequencer. The
operator's command does reach the sequencer (so the rights are not simply everything denied)."""

from __future__ import annotations

import json
import selectors
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest
import zenoh

from blimp_core.base import config
from blimp_core.bus.session import zenoh_config
from blimp_core.base.messages import AltitudeCommand, Answer, Clock, MissionCommand, Motors, MissionStatus, PlanarCommand
from blimp_core.hw.radio import MotorPayload, motor_frame
from apps.cli.operator_link import OperatorLink
from apps.cli.report_cmd import security_line
from conftest import ROOT, Isolation, ask, blimp, wait_for

pytestmark = pytest.mark.timeout(400)

ROGUE_SEQ = 10**9  # state seqs no real command has: any that reached the radio would show in motors


def _secure_sim(tmp, hold: float, *extra: str):
    """deploy/sim-secure.toml flying one waypoint held `hold` s, with its own certificates (and `extra`
    overrides)."""
    certs, other = tmp / "certs", tmp / "other"
    for out in (certs, other):
        subprocess.run(["bash", "deploy/make-certs.sh", str(out)], cwd=ROOT, check=True, capture_output=True)
    mission = tmp / "short.toml"
    mission.write_text('[mission]\nname = "short"\nspeed = 0.1\n[[waypoint]]\nname = "A"\n'
                       f'position = [0.4, 0.0, 1.7]\nthreshold = 0.1\nhold = {hold}\n')
    iso = Isolation(tmp)
    iso.overrides += [f'zenoh.connect=["tls/localhost:{iso.port}"]', f'zenoh.tls_root_ca="{certs / "ca.pem"}"',
                      f'zenoh.tls_identity_dir="{certs}"']
    iso.overrides += list(extra)
    dep = iso.deployment("deploy/sim-secure.toml")
    sim = subprocess.Popen([sys.executable, "-m", "apps.cli.main", "sim", "--config", "deploy/sim-secure.toml",
                            "--mission", str(mission), "--out", str(tmp / "run"), *iso.sets()],
                           cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return {"iso": iso, "dep": dep, "sim": sim, "certs": certs, "other": other, "run": tmp / "run"}


@pytest.fixture(scope="module")
def secure(tmp_path_factory):
    stack = _secure_sim(tmp_path_factory.mktemp("acl"), 12.0)
    yield stack
    if stack["sim"].poll() is None:
        stack["sim"].kill()
        stack["sim"].communicate()


def client(dep: config.Deployment, identity: str, certs=None) -> zenoh.Session:
    section = dict(dep["zenoh"])
    if certs is not None:
        section["tls_identity_dir"] = str(certs)
    return zenoh.open(zenoh_config(section, mode="client", identity=identity, wait_for_router=15.0))


def test_rogue_peers_are_refused_and_the_mission_completes(secure):
    dep, sim = secure["dep"], secure["sim"]
    observer = client(dep, "observer")  # a valid certificate, no right to put anything
    now, motors, statuses = [0.0], [], []
    subs = [observer.declare_subscriber("blimp/clock", lambda s: now.__setitem__(0, Clock.decode(s.payload.to_bytes()).stamp)),
            observer.declare_subscriber("blimp/v1/motors", lambda s: motors.append(Motors.decode(s.payload.to_bytes()))),
            observer.declare_subscriber("blimp/v1/mission/status",
                                        lambda s: statuses.append(MissionStatus.decode(s.payload.to_bytes())))]
    wait_for(lambda: now[0] > 3.0 and motors, 120, "the secure stack flying")

    # no client certificate (trusting the right CA), and a certificate of another CA: no session
    with pytest.raises(zenoh.ZError):
        zenoh.open(_without_certificate(dep))
    with pytest.raises(zenoh.ZError):
        zenoh.open(_foreign(dep, secure["other"]))

    # a valid certificate without the right: the observer, and the altitude controller's identity
    # (it may put cmd/altitude, nothing else)
    altitude = client(dep, "altitude_controller")
    frame = motor_frame(MotorPayload(ROGUE_SEQ, True, False, (1000, 1000, 1000, 1000)), 0xFFFF, 0, False)
    for k in range(100):
        seq = ROGUE_SEQ + k
        for session in (observer, altitude):
            session.put("blimp/v1/cmd/planar", PlanarCommand(
                seq=seq, stamp=now[0], state_seq=seq, mode="position", u=2000.0, v_spin=0.0, d_s_hat=0.0,
                d_r_hat=0.0, d_psi_hat=0.0, state_age=0.0).encode())
            session.put("blimp/v1/radio/frame", frame)
        observer.put("blimp/v1/cmd/altitude", AltitudeCommand(
            seq=seq, stamp=now[0], state_seq=seq, u_z=1000.0, z_hat=0.0, z_dot_hat=0.0, d_z_hat=0.0, d_z_pred=0.0,
            sigma_hat=1, state_age=0.0).encode())
        threading.Event().wait(0.01)
    # an operator's request from anyone else reaches no node (the router drops it): no answer, nothing done
    for session in (observer, altitude):
        assert ask(session, MissionCommand(seq=1, stamp=0.0, command="abort"), timeout=0.5) == []
    # the operator's gets through: a goto outside the room, which the sequencer refuses, saying why
    operator = client(dep, "operator")
    (answer,) = ask(operator, MissionCommand(seq=1, stamp=0.0, command="goto", target=(50.0, 0.0, 1.0)), timeout=10.0)
    assert answer.node == "sequencer" and not answer.accepted and "outside" in answer.text, answer
    out, _ = sim.communicate(timeout=300)
    for s in subs:
        s.undeclare()
    for session in (observer, altitude, operator):
        session.close()

    assert sim.returncode == 0, out
    assert statuses and statuses[-1].completed and all(s.state != "abort" for s in statuses)
    assert motors and all(m.state_seq < ROGUE_SEQ for m in motors)  # no rogue command was ever sent
    figures = json.loads((secure["run"] / "sim.json").read_text())
    assert figures["vehicles"]["v1"]["frames_rejected"] == 0  # no rogue frame reached the board
    (seq_health,) = (secure["run"] / "health").glob("sequencer.*.json")
    health = json.loads(seq_health.read_text())
    assert health["received"].get("blimp/v1/mission/command") == 1  # the operator's, no other
    assert health["rejected"].get("blimp/v1/mission/command") == 1  # ...which it refused (outside the room)
    (router_health,) = (secure["run"] / "health").glob("router.*.json")
    assert json.loads(router_health.read_text())["events"].get("tls_refused", 0) >= 2  # the two refused handshakes


def _without_certificate(dep: config.Deployment) -> zenoh.Config:
    cfg = zenoh_config({**dep["zenoh"], "tls_root_ca": ""}, mode="client")
    cfg.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(dep["zenoh"]["tls_root_ca"]))
    return cfg


def _foreign(dep: config.Deployment, other) -> zenoh.Config:
    """The radio bridge's identity, but certified by another CA (and trusting that CA)."""
    section = {**dep["zenoh"], "tls_root_ca": str(other / "ca.pem"), "tls_identity_dir": str(other)}
    return zenoh_config(section, mode="client", identity="radio_bridge")


FLOOD = 300  # idle TCP connections to the router's TLS port, each re-opened as soon as the router drops it


class Flood:
    """An attacker without a certificate: holds FLOOD idle connections to the router (eclipse-zenoh/zenoh#2685)."""

    def __init__(self, port: int):
        self.port, self.stop, self.reopened = port, threading.Event(), 0
        self.selector = selectors.DefaultSelector()
        for _ in range(FLOOD):
            self._connect()
        self.thread = threading.Thread(target=self._hold, daemon=True)
        self.thread.start()

    def _connect(self) -> None:
        conn = socket.create_connection(("127.0.0.1", self.port))
        conn.setblocking(False)
        self.selector.register(conn, selectors.EVENT_READ)

    def _hold(self) -> None:
        while not self.stop.is_set():
            for key, _ in self.selector.select(0.1):
                try:
                    data = key.fileobj.recv(4096)
                except OSError:
                    data = b""
                if not data:  # the router gave up on it: open another
                    self.selector.unregister(key.fileobj)
                    key.fileobj.close()
                    self.reopened += 1
                    self._connect()
        for key in list(self.selector.get_map().values()):
            key.fileobj.close()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)


def test_the_operators_estop_gets_through_a_connection_flood(tmp_path):
    stack = _secure_sim(tmp_path, 400.0)
    dep, sim = stack["dep"], stack["sim"]
    flood = None
    try:
        observer = client(dep, "observer")
        motors = []
        sub = observer.declare_subscriber("blimp/v1/motors", lambda s: motors.append((time.monotonic(),
                                                                                      Motors.decode(s.payload.to_bytes()))))
        wait_for(lambda: any(any(m.commands) for _, m in motors), 120, "the secure stack flying")

        flood = Flood(stack["iso"].port)
        # the flood works: within a minute no new session is admitted (the 10 s handshake timeouts
        # begin the 100 ms pauses that then starve admission), while the stack flies on
        refused = None
        deadline = time.monotonic() + 60
        while refused is None and time.monotonic() < deadline:
            section = {**dep["zenoh"], "connect": dep["zenoh"]["connect"]}
            try:
                zenoh.open(zenoh_config(section, mode="client", identity="operator", wait_for_router=2.0)).close()
                time.sleep(1.0)
            except zenoh.ZError as err:
                refused = err
        assert refused is not None, "the flood never blocked a new session: this test would prove nothing"
        flying = len(motors)
        wait_for(lambda: len(motors) > flying + 20, 30, "the stack flying through the flood")
        assert sim.poll() is None

        # the estop goes through the launcher's socket, over the operator's session opened at start
        link = OperatorLink(dep)
        assert link.via == "launcher socket"
        sent = time.monotonic()
        answers = link.get("blimp/v1/mission/command", timeout=5.0,
                           payload=MissionCommand(seq=1, stamp=0.0, command="estop").encode())
        assert sorted(Answer.decode(a.payload).node for a in answers) == ["radio", "sequencer"], answers
        wait_for(lambda: any(t > sent and "estop" in m.failsafe and not any(m.commands) for t, m in motors), 10,
                 "motors zero after the estop")
        stopped = min(t for t, m in motors if t > sent and "estop" in m.failsafe and not any(m.commands))
        assert stopped - sent < 0.2, f"estop took {stopped - sent:.3f} s"  # the bound
        # and the blimp command itself answers under the flood, through the same socket
        status = blimp("status", "--config", "deploy/sim-secure.toml", *stack["iso"].sets(), timeout=60)
        assert status.returncode == 0, status.stderr
        assert "radio" in status.stdout and "sequencer" in status.stdout, status.stdout
        (router_row,) = [line for line in status.stdout.splitlines() if line.split()[1:2] == ["router"]]
        assert "tls_refused=" in router_row and "connection_flood=" in router_row, status.stdout  # the attack, seen
        estop = blimp("mission", "estop", "--config", "deploy/sim-secure.toml", *stack["iso"].sets(), timeout=60)
        assert estop.returncode == 0 and "radio: estop: motors zero" in estop.stdout, estop.stderr
        assert flood.reopened > 0  # the router was dropping and re-admitting the flood all along
        sub.undeclare()
        observer.close()
    finally:
        if flood is not None:
            flood.close()
        sim.send_signal(signal.SIGINT)
        try:
            sim.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            sim.kill()
            sim.communicate()
    assert "connection flood" in (stack["run"] / "logs" / "router.log").read_text()
    assert "router: tls_refused" in security_line(stack["run"])  # and the report says so


def test_a_keyed_radio_link_flies_behind_the_acl(tmp_path):
    """The board's handshake answers (radio/rx, the simulator's) are among what the topic table lets the
    simulator put, so a keyed link opens its session behind the router's ACL and the flight completes."""
    import json

    key = tmp_path / "v1.key"
    key.write_text("00112233445566778899aabbccddeeff\n")
    key.chmod(0o600)
    stack = _secure_sim(tmp_path, 1.0, f'radio_bridge.key_file="{key}"')
    out = stack["sim"].communicate(timeout=300)[0]
    assert stack["sim"].returncode == 0 and "mission completed" in out, out
    (radio,) = [json.loads(p.read_text()) for p in (stack["run"] / "health").glob("radio.*.json")]
    assert radio["events"].get("radio_sessions", 0) >= 1 and not radio["events"].get("handshake_refused"), radio
    assert radio["events"].get("frames_without_session", 0) < 5, radio
