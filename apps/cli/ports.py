"""The router's port, checked before a deployment starts: two stacks on one router fly one "v1" with
two plants and two chains.

A launch that starts a router takes this machine's port lock, checks each endpoint its routers will
listen on, and keeps the lock until its router's own process is seen listening on each of them
(`listens`, read from /proc; the Launcher then calls on_router), so that two launches at once cannot
both find a port free: a Zenoh session in peer mode opens without any router, so a session opened
proves nothing. `blimp launch` stops at once on a taken port, naming the process that holds it (from
/proc/net/tcp and /proc/<pid>/fd) and how to choose another; `blimp sim` and `blimp experiment` move a
port the user did not pin (with --set) to a free one and say so: separate routers are separate
networks (the nodes listen on port 0, scouting is off, each connects to its own router only).
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
from pathlib import Path

from apps.cli.runs import runtime_folder
from blimp_core.base.config import Deployment, parse_override


def router_endpoints(deployment: Deployment, host: str | None = None) -> list[str]:
    """The endpoints the deployment's routers on `host` (all, when None) listen on."""
    routers = [p for p in deployment.processes.values() if p["app"] == "router" and (host is None or p["host"] == host)]
    if not routers:
        return []
    return list(deployment["router"]["listen"] or deployment["zenoh"]["connect"])


def host_port(endpoint: str) -> tuple[str, int] | None:
    """(host, port) of a tcp/ or tls/ endpoint such as tcp/127.0.0.1:7447; None for others."""
    proto, _, rest = endpoint.partition("/")
    if proto not in ("tcp", "tls") or ":" not in rest:
        return None
    address = rest.split("?")[0].split("#")[0]
    host, _, port = address.rpartition(":")
    try:
        return host.strip("[]"), int(port)
    except ValueError:
        return None


def listening(host: str, port: int) -> bool:
    """Whether some socket listens on host:port (a bind with SO_REUSEADDR fails only then: a port left
    in TIME_WAIT by a stopped run is free)."""
    if port == 0:
        return False
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror:
        return False
    for family, kind, proto, _, address in infos:
        with socket.socket(family, kind, proto) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                probe.bind(address)
            except OSError as err:
                if err.errno == errno.EADDRINUSE:  # (not an address of this machine: the router's own error)
                    return True
    return False


def _listening_sockets(port: int) -> set[str]:
    """The sockets ("socket:[inode]", as /proc/<pid>/fd links name them) listening on TCP `port`."""
    inodes = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if len(fields) > 9 and fields[3] == "0A" and int(fields[1].rsplit(":", 1)[1], 16) == port:
                inodes.add(f"socket:[{fields[9]}]")
    return inodes


def listens(pid: int, port: int) -> bool:
    """Whether the process `pid` itself holds a socket listening on TCP `port`."""
    inodes = _listening_sockets(port)
    if not inodes:
        return False
    try:
        return any(os.readlink(fd) in inodes for fd in Path(f"/proc/{pid}/fd").iterdir())
    except OSError:  # gone, or its fds changed while read
        return False


def tcp_ports(deployment: Deployment, host: str | None = None) -> list[int]:
    """The TCP ports (tcp/ and tls/ endpoints) the deployment's routers on `host` listen on."""
    return sorted({hp[1] for hp in map(host_port, router_endpoints(deployment, host)) if hp})


def holder(port: int) -> str | None:
    """"pid N (its command line)" of the process listening on TCP `port`, when /proc says (Linux, and
    processes of this user); None otherwise."""
    inodes = _listening_sockets(port)
    if not inodes:
        return None
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if any(os.readlink(fd) in inodes for fd in (entry / "fd").iterdir()):
                command = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
                return f"pid {entry.name} ({command[:120]})"
        except OSError:
            continue
    return None


def free_port(host: str) -> int:
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def free_udp_port(host: str) -> int:
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def own_motive(deployment: Deployment, overrides: list[str]) -> str | None:
    """The override that gives a simulation's emulated Motive ([sim] mocap = "natnet") a free UDP command
    port, unless the user chose one with --set: two runs' emulators on one port (bound with SO_REUSEADDR,
    as a restarting Motive is) would each answer the other's mocap bridge, and checking the port cannot
    help, for the emulator binds it only once its run is under way. None when there is nothing to move."""
    simulated = any(p["app"] == "plant_sim" for p in deployment.processes.values())
    if not simulated or deployment["sim"]["mocap"] != "natnet" or any(
            parse_override(text)[0] == ["mocap_bridge", "command_port"] for text in overrides):
        return None
    return f"mocap_bridge.command_port={free_udp_port(deployment['mocap_bridge']['server'] or '127.0.0.1')}"


def pinned(overrides: list[str]) -> bool:
    """Whether the user chose the router's endpoints on the command line (--set zenoh.connect / router.listen)."""
    return any(parse_override(text)[0] in (["zenoh", "connect"], ["router", "listen"]) for text in overrides)


class PortLock:
    """This machine's lock over router ports: held from the check until the router listens (release).
    Taken only by a launch that starts a router here: one without (another machine's launcher of a
    deployment over several) would hold it while waiting for a router that waits for the lock."""

    def __init__(self, deployment: Deployment, host: str | None = None):
        self.file = None
        if not router_endpoints(deployment, host):
            return
        self.file = open(runtime_folder() / "router-ports.lock", "w")
        fcntl.flock(self.file, fcntl.LOCK_EX)

    def release(self) -> None:
        if self.file is not None and not self.file.closed:
            fcntl.flock(self.file, fcntl.LOCK_UN)
            self.file.close()


def taken(deployment: Deployment, host: str | None = None) -> list[tuple[str, str]]:
    """(endpoint, who holds it) of each router endpoint of `host` something already listens on."""
    out = []
    for endpoint in router_endpoints(deployment, host):
        hp = host_port(endpoint)
        if hp and listening(*hp):
            out.append((endpoint, holder(hp[1]) or "a process this user cannot see"))
    return out


def taken_message(deployment: Deployment, busy: list[tuple[str, str]]) -> str:
    endpoint, who = busy[0]
    host, port = host_port(endpoint)
    other = endpoint.replace(f":{port}", f":{free_port(host)}")
    return (f"{deployment.path}: the router's port {endpoint} is taken by {who}: another stack (or program) is "
            f"using it. Stop it, or choose another port: --set 'zenoh.connect={json.dumps([other])}'")


def moved(deployment: Deployment, busy: list[tuple[str, str]]) -> str:
    """The override that gives this run's router a free port in place of each taken one."""
    connect = list(deployment["zenoh"]["connect"])
    for endpoint, _ in busy:
        host, port = host_port(endpoint)
        connect[connect.index(endpoint)] = endpoint.replace(f":{port}", f":{free_port(host)}")
    return f"zenoh.connect={json.dumps(connect)}"
