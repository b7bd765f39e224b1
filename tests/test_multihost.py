"""Multi-host: deploy/multihost.toml over two Linux network namespaces joined by a
veth pair, one launcher in each (`blimp launch --host a|b`). Host a runs our Zenoh router, the
simulator and the mocap bridge; host b the estimator, the sequencer, the controllers and the radio
bridge, reaching the router only through the veth. The waypoints mission is flown to completion.
Skipped, saying why, where the kernel or the user may not create namespaces."""

from __future__ import annotations

import json
import random
import shutil
import signal
import subprocess
import sys
import uuid

import pytest

from conftest import ROOT

pytestmark = pytest.mark.timeout(500)


def sh(*cmd: str) -> subprocess.CompletedProcess:
    return subprocess.run(list(cmd), capture_output=True, text=True)


@pytest.fixture
def two_hosts():
    if shutil.which("ip") is None:
        pytest.skip("no `ip` command (iproute2) to make network namespaces")
    tag = uuid.uuid4().hex[:6]
    a, b = f"blimp-{tag}-a", f"blimp-{tag}-b"
    made = sh("ip", "netns", "add", a)
    if made.returncode != 0:
        pytest.skip(f"cannot create a network namespace here (needs root or CAP_SYS_ADMIN): {made.stderr.strip()}")
    sh("ip", "netns", "add", b)
    subnet = f"10.{random.randint(100, 250)}.{random.randint(0, 255)}"  # two runs at once do not collide
    steps = [("ip", "link", "add", f"va{tag}", "type", "veth", "peer", "name", f"vb{tag}"),
             ("ip", "link", "set", f"va{tag}", "netns", a), ("ip", "link", "set", f"vb{tag}", "netns", b),
             ("ip", "-n", a, "addr", "add", f"{subnet}.1/24", "dev", f"va{tag}"),
             ("ip", "-n", b, "addr", "add", f"{subnet}.2/24", "dev", f"vb{tag}"),
             ("ip", "-n", a, "link", "set", f"va{tag}", "up"), ("ip", "-n", b, "link", "set", f"vb{tag}", "up"),
             ("ip", "-n", a, "link", "set", "lo", "up"), ("ip", "-n", b, "link", "set", "lo", "up")]
    try:
        for step in steps:
            done = sh(*step)
            if done.returncode != 0:
                pytest.skip(f"cannot set up the veth pair ({' '.join(step)}): {done.stderr.strip()}")
        yield a, b, subnet, tag
    finally:
        sh("ip", "netns", "del", a)
        sh("ip", "netns", "del", b)


def launch(ns: str, host: str, subnet: str, out, extra=()) -> subprocess.Popen:
    sets = [f'zenoh.connect=["tcp/{subnet}.1:7447"]', "recording.enabled=false", *extra]
    cmd = ["ip", "netns", "exec", ns, sys.executable, "-m", "apps.cli.main", "launch", "deploy/multihost.toml",
           "--host", host, "--out", str(out)]
    for s in sets:
        cmd += ["--set", s]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def tx_bytes(ns: str, dev: str) -> int:
    return int(sh("ip", "netns", "exec", ns, "cat", f"/sys/class/net/{dev}/statistics/tx_bytes").stdout or 0)


def test_waypoints_over_two_hosts(two_hosts, tmp_path):
    a, b, subnet, tag = two_hosts
    host_b = launch(b, "b", subnet, tmp_path / "b")  # first: its nodes wait for the router
    host_a = launch(a, "a", subnet, tmp_path / "a")
    try:
        out_a, _ = host_a.communicate(timeout=420)
    finally:
        host_b.send_signal(signal.SIGTERM)
        out_b, _ = host_b.communicate(timeout=60)
        if host_a.poll() is None:
            host_a.kill()
            host_a.communicate()
    assert host_a.returncode == 0, out_a + "\n--- host b ---\n" + out_b
    figures = json.loads((tmp_path / "a" / "sim.json").read_text())
    assert figures["completed"] and figures["vehicles"]["v1"]["completed"]
    mission = json.loads((tmp_path / "b" / "mission-v1.json").read_text())  # written on host b
    assert mission["completed"] and [x["waypoint"] for x in mission["arrivals"]] == [f"W{i}" for i in range(1, 7)]
    # each launcher ran its own host's processes only, and the chain's traffic crossed the veth
    assert {p.stem for p in (tmp_path / "a" / "logs").glob("*.log")} == {"router", "sim", "mocap"}
    assert {p.stem for p in (tmp_path / "b" / "logs").glob("*.log")} == {"estimator", "sequencer", "altitude",
                                                                         "planar", "radio"}
    assert tx_bytes(b, f"vb{tag}") > 1_000_000  # host b's commands and health, 80 s of them at 100 Hz
