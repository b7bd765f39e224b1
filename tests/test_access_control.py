"""Access control (issue 8, item 5): the stack of deploy/sim-secure.toml flies a short mission behind
mutual TLS and the router's ACL (deploy/zenoh/acl.json5), certificates made by deploy/make-certs.sh.
Rogue peers try to move the motors and abort the mission while it flies: one without a certificate
and one with a certificate of another CA are refused at the handshake; one with a valid certificate
without the rights (observer), and the altitude controller's own identity, put motor commands, radio
frames and mission commands that reach neither the radio bridge, the board nor the sequencer. The
operator's command does reach the sequencer (so the rights are not simply everything denied)."""

from __future__ import annotations

import json
import subprocess
import sys
import threading

import pytest
import zenoh

from blimp_core import config
from blimp_core.bus import zenoh_config
from blimp_core.messages import AltitudeCommand, Clock, MissionCommand, Motors, MissionStatus, PlanarCommand
from blimp_core.radio import MotorPayload, motor_frame
from conftest import ROOT, Isolation, wait_for

pytestmark = pytest.mark.timeout(400)

ROGUE_SEQ = 10**9  # state seqs no real command has: any that reached the radio would show in motors


@pytest.fixture(scope="module")
def secure(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("acl")
    certs, other = tmp / "certs", tmp / "other"
    for out in (certs, other):
        subprocess.run(["bash", "deploy/make-certs.sh", str(out)], cwd=ROOT, check=True, capture_output=True)
    mission = tmp / "short.toml"
    mission.write_text('[mission]\nname = "short"\nspeed = 0.1\n[[waypoint]]\nname = "A"\n'
                       'position = [0.4, 0.0, 1.7]\nthreshold = 0.1\nhold = 12.0\n')
    iso = Isolation(tmp)
    iso.overrides += [f'zenoh.connect=["tls/localhost:{iso.port}"]', f'zenoh.tls_root_ca="{certs / "ca.pem"}"',
                      f'zenoh.tls_identity_dir="{certs}"']
    dep = iso.deployment("deploy/sim-secure.toml")
    sim = subprocess.Popen([sys.executable, "-m", "apps.cli", "sim", "--config", "deploy/sim-secure.toml",
                            "--mission", str(mission), "--out", str(tmp / "run"), *iso.sets()],
                           cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    yield {"iso": iso, "dep": dep, "sim": sim, "certs": certs, "other": other, "run": tmp / "run"}
    if sim.poll() is None:
        sim.kill()
        sim.communicate()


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
            session.put("blimp/v1/mission/command", MissionCommand(seq=seq, stamp=0.0, command="abort").encode())
        observer.put("blimp/v1/cmd/altitude", AltitudeCommand(
            seq=seq, stamp=now[0], state_seq=seq, u_z=1000.0, z_hat=0.0, z_dot_hat=0.0, d_z_hat=0.0, d_z_pred=0.0,
            sigma_hat=1, state_age=0.0).encode())
        threading.Event().wait(0.01)
    # the operator's command gets through: a goto outside the room, which the sequencer refuses (counted)
    operator = client(dep, "operator")
    operator.put("blimp/v1/mission/command", MissionCommand(seq=1, stamp=0.0, command="goto",
                                                            target=(50.0, 0.0, 1.0)).encode())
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


def _without_certificate(dep: config.Deployment) -> zenoh.Config:
    cfg = zenoh_config({**dep["zenoh"], "tls_root_ca": ""}, mode="client")
    cfg.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(dep["zenoh"]["tls_root_ca"]))
    return cfg


def _foreign(dep: config.Deployment, other) -> zenoh.Config:
    """The radio bridge's identity, but certified by another CA (and trusting that CA)."""
    section = {**dep["zenoh"], "tls_root_ca": str(other / "ca.pem"), "tls_identity_dir": str(other)}
    return zenoh_config(section, mode="client", identity="radio_bridge")
