"""Certificates: each bad one is named, with its file and fix, before anything starts
(rc 2, no traceback, no "no router"); deploy/make-certs.sh never breaks a working set, fails loudly,
keeps the CA key out of the folder the nodes read and writes IPv6 hosts as IP SANs; the secure lab and
multi-host deployments are whole (not half-secure) and their certificates check out per host."""

from __future__ import annotations

import hashlib
import shutil
import ssl
import subprocess
import sys

import pytest

from blimp_core.bus import certificates

from blimp_core.base import config
from conftest import ROOT, blimp

def script_identities() -> list[str]:
    """The identities deploy/make-certs.sh makes, as its identities=(...) array lists them."""
    import re

    text = (ROOT / "deploy" / "make-certs.sh").read_text()
    return re.search(r"identities=\(([^)]*)\)", text).group(1).split()


MADE = len(script_identities())


def test_make_certs_makes_an_identity_for_every_app_the_acl_knows():
    from blimp_core.bus.acl import IDENTITIES

    assert script_identities() == list(IDENTITIES)


def make_certs(out, *args, check=True) -> subprocess.CompletedProcess:
    result = subprocess.run(["bash", "deploy/make-certs.sh", str(out), *args], cwd=ROOT, capture_output=True, text=True)
    if check:
        assert result.returncode == 0, result.stderr
    return result


def digest(folder) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def secure(certs, *extra) -> config.Deployment:
    return config.load(ROOT / "deploy/sim-secure.toml", [f'zenoh.tls_root_ca="{certs / "ca.pem"}"',
                                                         f'zenoh.tls_identity_dir="{certs}"', *extra])


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    """Good certificates (router valid for 10.77.0.1 too), another CA's, and expired ones."""
    tmp = tmp_path_factory.mktemp("certs")
    make_certs(tmp / "good", "--host", "10.77.0.1")
    make_certs(tmp / "other")
    make_certs(tmp / "old", "--ca-dir", str(tmp / "good-ca"), "--days", "-1")  # same CA, expired yesterday
    return tmp


def test_make_certs_keeps_a_working_set_and_says_why_it_stops(tmp_path):
    out = tmp_path / "certs"
    made = make_certs(out)
    assert f"certificates for {MADE} identities" in made.stdout
    assert not (out / "ca.key").exists() and (tmp_path / "certs-ca" / "ca.key").exists()  # out of the nodes' folder
    before = digest(out)

    again = make_certs(out, check=False)  # a re-run: nothing overwritten without --force
    assert again.returncode == 2 and "--force" in again.stderr and "nothing was changed" in again.stderr
    assert digest(out) == before

    broken = make_certs(out, "--force", "--days", "99999999999", check=False)  # openssl refuses: loud, nothing lost
    assert broken.returncode != 0 and "failed at line" in broken.stderr and "outside integer range" in broken.stderr
    assert f"nothing in {out} was changed" in broken.stderr
    assert digest(out) == before

    forced = make_certs(out, "--force")  # the same CA: the other hosts' certificates stay valid
    assert "reusing the CA" in forced.stdout
    assert digest(out)["ca.pem"] == before["ca.pem"] and digest(out)["router.pem"] != before["router.pem"]
    assert all(f.ok for f in certificates.check(secure(out), ["router", "estimator", "operator"]))


def test_make_certs_moves_an_old_ca_key_out_and_refuses_a_ca_without_its_key(tmp_path):
    out, ca_dir = tmp_path / "certs", tmp_path / "certs-ca"
    make_certs(out)
    shutil.move(ca_dir / "ca.key", out / "ca.key")  # the layout of the old script: the CA key among the nodes'
    shutil.rmtree(ca_dir)
    moved = make_certs(out, "--force")
    assert "moved the CA key out" in moved.stdout
    assert not (out / "ca.key").exists() and (ca_dir / "ca.key").exists()

    (ca_dir / "ca.key").unlink()  # the CA key put away, as advised: no silent new CA over a working set
    refused = make_certs(tmp_path / "more", "--ca-dir", str(ca_dir), check=False)
    assert refused.returncode == 2 and "its key is not in" in refused.stderr
    assert not (tmp_path / "more").exists()


def test_an_ipv6_host_is_an_ip_subject_alt_name(tmp_path):
    out = tmp_path / "certs"
    make_certs(out, "--host", "fd00::2", "--host", "[fd00::3]")
    sans = ssl._ssl._test_decode_cert(str(out / "router.pem"))["subjectAltName"]
    assert ("IP Address", "FD00:0:0:0:0:0:0:2") in sans and ("IP Address", "FD00:0:0:0:0:0:0:3") in sans
    assert ("DNS", "fd00::2") not in sans
    dep = secure(out, 'zenoh.connect=["tls/[fd00::2]:7448"]')
    assert certificates.router_hosts(dep) == ["fd00::2"]
    (router,) = certificates.check(dep, ["router"])
    assert router.ok, router.detail


def test_each_bad_certificate_is_named_with_its_file(sets, tmp_path):
    certs = tmp_path / "certs"
    shutil.copytree(sets / "good", certs)
    for name in ("operator.pem", "operator.key"):
        shutil.copy(sets / "old" / name, certs / name)  # expired
    for name in ("estimator.pem", "estimator.key"):
        shutil.copy(sets / "other" / name, certs / name)  # another CA
    shutil.copy(sets / "good" / "mocap_bridge.key", certs / "sequencer.key")  # a key of another certificate
    shutil.copy(sets / "good" / "altitude_controller.pem", certs / "planar_controller.pem")  # another identity's
    shutil.copy(sets / "good" / "altitude_controller.key", certs / "planar_controller.key")
    (certs / "radio_bridge.key").unlink()
    dep = secure(certs, 'zenoh.connect=["tls/localhost:7448", "tls/10.77.0.9:7448"]')  # an address it is not for
    found = {f.identity: f for f in certificates.check(dep, certificates.identities(dep))}
    bad = {name for name, f in found.items() if not f.ok}
    assert bad == {"operator", "estimator", "sequencer", "planar_controller", "radio_bridge", "router"}
    assert "operator.pem: certificate has expired" in found["operator"].detail
    assert "estimator.pem" in found["estimator"].detail and "not signed by the CA" in found["estimator"].detail
    assert "sequencer.pem: its key does not match it" in found["sequencer"].detail
    assert "common name 'altitude_controller'" in found["planar_controller"].detail
    assert f"no file {certs / 'radio_bridge.key'}" in found["radio_bridge"].detail
    assert "10.77.0.9" in found["router"].detail and "mismatch" in found["router"].detail
    assert all("make-certs.sh" in f.fix and "--host 10.77.0.9" in f.fix for f in found.values() if not f.ok)
    assert found["plant_sim"].ok and "valid until" in found["plant_sim"].detail


def test_a_bad_certificate_stops_a_launch_a_node_the_router_and_the_cli_before_they_start(sets, tmp_path):
    certs = tmp_path / "certs"
    shutil.copytree(sets / "good", certs)
    for identity in ("operator", "estimator", "router"):
        for ext in ("pem", "key"):
            shutil.copy(sets / "old" / f"{identity}.{ext}", certs / f"{identity}.{ext}")
    tls = ["--set", f'zenoh.tls_root_ca="{certs / "ca.pem"}"', "--set", f'zenoh.tls_identity_dir="{certs}"',
           "--set", 'zenoh.connect=["tls/localhost:1"]']
    sim = blimp("sim", "--config", "deploy/sim-secure.toml", "--out", str(tmp_path / "run"), *tls, timeout=60)
    assert sim.returncode == 2, sim.stdout + sim.stderr
    for identity in ("operator", "estimator", "router"):
        assert f"certificate of {identity}: {certs / identity}.pem: certificate has expired" in sim.stderr
    assert "Traceback" not in sim.stderr and not (tmp_path / "run").exists()  # nothing started

    for app in ("estimator", "router"):  # each process on its own, as the launcher starts it
        alone = subprocess.run([sys.executable, "-m", f"apps.{app}", "--config", "deploy/sim-secure.toml", *tls],
                               cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert alone.returncode == 2 and f"{app}.pem: certificate has expired" in alone.stderr, alone.stderr
        assert "Traceback" not in alone.stderr and "Timeout" not in alone.stderr

    status = blimp("status", "--config", "deploy/sim-secure.toml", *tls, timeout=60)  # not "no router"
    assert status.returncode == 2 and "operator.pem: certificate has expired" in status.stderr, status.stderr
    estop = blimp("mission", "estop", "--config", "deploy/sim-secure.toml", *tls, timeout=60)
    assert estop.returncode == 2 and "operator.pem: certificate has expired" in estop.stderr, estop.stderr


def test_the_secure_lab_and_multihost_deployments_are_whole_and_check_per_host(sets, tmp_path):
    for name in ("lab-secure", "multihost-secure"):
        dep = config.load(ROOT / f"deploy/{name}.toml", check_key=False)  # not half-secure: it loads
        assert dep["zenoh"]["mode"] == "client" and dep["router"]["acl"] and dep["zenoh"]["tls_root_ca"]
        assert all(e.startswith("tls/") for e in dep["zenoh"]["connect"])
    assert config.load(ROOT / "deploy/lab-secure.toml", check_key=False)["radio_bridge"]["key_file"]

    good = ['--set', f'zenoh.tls_root_ca="{sets / "good" / "ca.pem"}"', "--set",
            f'zenoh.tls_identity_dir="{sets / "good"}"']
    # made with --host 10.77.0.1 (where b reaches the router): every identity of each host checks out
    for host, identities in (("a", ["router", "plant_sim", "mocap_bridge"]),
                             ("b", ["estimator", "sequencer", "radio_bridge"])):
        doctor = blimp("doctor", "--config", "deploy/multihost-secure.toml", "--host", host, *good, timeout=60)
        lines = [line for line in doctor.stdout.splitlines() if line[6:].startswith("certificate ")]
        assert all(line.startswith("ok") for line in lines), doctor.stdout
        named = {line.split(":")[0].split()[-1] for line in lines}
        assert set(identities) <= named and ("router" in named) == (host == "a"), doctor.stdout
    # made without --host, as the multi-host issue found them: the router's is named, with the fix
    plain = ['--set', f'zenoh.tls_root_ca="{sets / "other" / "ca.pem"}"', "--set",
             f'zenoh.tls_identity_dir="{sets / "other"}"']
    launch = blimp("launch", "--config", "deploy/multihost-secure.toml", "--host", "a", *plain, timeout=60)
    assert launch.returncode == 2, launch.stdout + launch.stderr
    assert "certificate of router" in launch.stderr and "10.77.0.1" in launch.stderr
    assert "--host 10.77.0.1 --force" in launch.stderr


def test_only_the_routers_certificate_is_a_servers_and_a_rogue_router_is_refused_by_everyone(tmp_path):
    """deploy/make-certs.sh gives server use and the host names to the router's certificate alone. A
    rogue router on the deployment's port showing another identity's certificate (a dashboard's
    observer, which it holds) is refused by every node, by the operator's CLI and by the launcher, each
    exiting 2 and naming what answered and why; the certificate check refuses an identity's certificate
    that could pass for the router's (as every one made by an older make-certs.sh could)."""
    import os

    import zenoh

    from blimp_core.bus.session import zenoh_config
    from conftest import Isolation

    certs = tmp_path / "certs"
    make_certs(certs)
    found = {f.identity: f for f in certificates.check(secure(certs), ["router", "observer", "estimator"])}
    assert all(f.ok for f in found.values()), found
    assert "the router's, for localhost" in found["router"].detail and "a client's" in found["observer"].detail
    iso = Isolation(tmp_path)
    iso.overrides += [f'zenoh.connect=["tls/localhost:{iso.port}"]', f'zenoh.tls_root_ca="{certs / "ca.pem"}"',
                      f'zenoh.tls_identity_dir="{certs}"']
    dep = iso.deployment("deploy/sim-secure.toml")
    rogue = zenoh.open(zenoh_config(dep["zenoh"], mode="router", listen=dep["zenoh"]["connect"], connect=[],
                                    namespace=False, identity="observer"))
    try:
        nodes = {name: subprocess.Popen([sys.executable, "-m", f"apps.{spec['app']}", "--config", "deploy/sim-secure.toml",
                                         "--process", name, *iso.sets()], cwd=ROOT, stdout=subprocess.PIPE,
                                        stderr=subprocess.STDOUT, text=True)
                 for name, spec in dep.processes.items() if spec["app"] != "router"}
        launch = subprocess.Popen([sys.executable, "-m", "apps.cli.main", "launch", "deploy/sim-secure.toml", "--out",
                                   str(tmp_path / "run"), *iso.sets("processes.router.enabled=false")], cwd=ROOT,
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        status = blimp("status", "--config", "deploy/sim-secure.toml", *iso.sets(), timeout=60)
        said = {name: (p.communicate(timeout=120)[0], p.returncode) for name, p in {**nodes, "launcher": launch}.items()}
    finally:
        rogue.close()
    said["operator"] = (status.stderr, status.returncode)
    why = f"refused the router: tls/localhost:{iso.port} answers with the certificate of 'observer'"
    assert len(said) == len(dep.processes) - 1 + 2
    for name, (out, code) in said.items():
        assert code == 2 and why in out and "Traceback" not in out, (name, out)
    # an identity's certificate with server use and the router's host names is refused by the check
    old = tmp_path / "old"
    shutil.copytree(certs, old)
    ext = tmp_path / "ext"
    ext.write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\nextendedKeyUsage=serverAuth,clientAuth\n")
    subprocess.run(["openssl", "x509", "-req", "-in", "/dev/stdin", "-CA", str(tmp_path / "certs-ca" / "ca.pem"),
                    "-CAkey", str(tmp_path / "certs-ca" / "ca.key"), "-days", "30", "-out", str(old / "observer.pem"),
                    "-extfile", str(ext), "-set_serial", "7"], check=True, capture_output=True,
                   input=subprocess.run(["openssl", "req", "-new", "-key", str(old / "observer.key"), "-subj",
                                         "/CN=observer"], check=True, capture_output=True).stdout)
    (finding,) = certificates.check(secure(old), ["observer"])
    assert not finding.ok and "could pass for the router's" in finding.detail and "make-certs.sh" in finding.fix
    assert os.stat(old / "observer.key").st_mode & 0o077 == 0


def test_a_session_of_an_identity_the_acl_does_not_know_is_counted_and_named(tmp_path):
    """A certificate of the deployment's CA with a common name the ACL does not know opens a session with
    no rights: the router counts it (unknown_identity, shown with the attacks in blimp status) and logs
    the name."""
    import json
    import os
    import signal

    import zenoh

    from blimp_core.bus import rundir
    from blimp_core.bus.session import zenoh_config
    from conftest import Isolation, wait_for

    certs = tmp_path / "certs"
    make_certs(certs)
    key, csr = certs / "intruder.key", tmp_path / "intruder.csr"
    subprocess.run(["openssl", "req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout",
                    str(key), "-out", str(csr), "-subj", "/CN=intruder"], check=True, capture_output=True)
    ext = tmp_path / "ext"
    ext.write_text("basicConstraints=CA:FALSE\nkeyUsage=digitalSignature\nextendedKeyUsage=clientAuth\n")
    subprocess.run(["openssl", "x509", "-req", "-in", str(csr), "-CA", str(tmp_path / "certs-ca" / "ca.pem"), "-CAkey",
                    str(tmp_path / "certs-ca" / "ca.key"), "-days", "300", "-out", str(certs / "intruder.pem"),
                    "-extfile", str(ext), "-set_serial", "9"], check=True, capture_output=True)
    iso = Isolation(tmp_path)
    iso.overrides += [f'zenoh.connect=["tls/localhost:{iso.port}"]', f'zenoh.tls_root_ca="{certs / "ca.pem"}"',
                      f'zenoh.tls_identity_dir="{certs}"']
    run = tmp_path / "run"
    (run / "logs").mkdir(parents=True)
    router = subprocess.Popen([sys.executable, "-m", "apps.router", "--config", "deploy/sim-secure.toml", "--process",
                               "router", *iso.sets()], cwd=ROOT, env={**os.environ, rundir.ENV_RUN_DIR: str(run)},
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        dep = iso.deployment("deploy/sim-secure.toml")
        intruder = zenoh.open(zenoh_config(dep["zenoh"], mode="client", identity="intruder", wait_for_router=15.0))
        intruder.put("blimp/v1/motors", b"\x80")  # refused by the ACL: it has no rights
        status = {}

        def counted() -> bool:
            said = blimp("status", "--config", "deploy/sim-secure.toml", *iso.sets(), timeout=60)
            status["out"] = said.stdout + said.stderr
            return "unknown_identity=1" in said.stdout

        wait_for(counted, 60, "blimp status to show the unknown identity", poll=0.5)
        intruder.close()
    finally:
        router.send_signal(signal.SIGTERM)
        out = router.communicate(timeout=30)[0]
    assert "a session of an identity the access control does not know (common name 'intruder')" in out, out
    (health,) = [json.loads(p.read_text()) for p in (run / "health").glob("router.*.json")]
    assert health["events"]["unknown_identity"] == 1, health
