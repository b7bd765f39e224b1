"""A NatNet server emulator: plays Motive on loopback (or any interface) so the real NatNet path can
be flown and tested without cameras. Used by the plant simulator ([sim] mocap = "natnet") and by the
tests; `python -m apps.sim.natnet_server` streams a slow circle for trying a client by hand.

Behaviour: answers CONNECT with SERVERINFO (its `version`: NatNet 3.1 by default, which the third-party
clients of the tests read; 4.1 as current Motive streams) before it streams
anything to a client, answers REQUEST_MODELDEF with the rigid bodies, streams FRAMEOFDATA
- multicast: to group:data_port;
- unicast: to the address a client's keep-alives come from (the `natnet` package and our client), and
  to client-ip:data_port for a client that asked for the MODELDEF but sends no keep-alives
  (libmotioncapture, which takes the next packet on its command socket as the MODELDEF reply).
Keep-alive clients silent for CLIENT_TIMEOUT are dropped, as Motive does. A NatNet 4 server answers a
"Bitstream,x.y" request (unicast) by streaming that version from then on.
"""

from __future__ import annotations

import argparse
import math
import socket
import struct

from blimp_core.hw import natnet
from blimp_core.base.timing import elapsed

CLIENT_TIMEOUT = 5.0  # wall s


class NatNetServer:
    def __init__(self, bodies: list[natnet.RigidBodyDef], host: str = "127.0.0.1",
                 command_port: int = natnet.DEFAULT_COMMAND_PORT, data_port: int = natnet.DEFAULT_DATA_PORT,
                 multicast: bool = False, multicast_group: str = natnet.DEFAULT_MULTICAST_GROUP,
                 up_axis: str = "y", clock_frequency: int = 10_000_000,
                 version: tuple[int, ...] = natnet.NATNET_VERSION):
        self.bodies = bodies
        self.host = host
        self.up_axis = up_axis
        self.multicast = multicast
        self.multicast_group = multicast_group
        self.command = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.command.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.command.bind((host, command_port))
        self.command.setblocking(False)
        self.command_port = self.command.getsockname()[1]
        self.data: socket.socket | None = None  # multicast only: unicast frames leave from the command socket
        if multicast:
            self.data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(host))
            self.data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            self.data.bind((host, 0))
        self.data_port = data_port
        version = tuple(version) + (0,) * (4 - len(version))
        self.info = natnet.ServerInfo("Motive (blimp emulator)", (3, 1, 0, 0) if version[0] < 4 else (3, 1, 1, 0),
                                      version, clock_frequency, data_port, multicast, multicast_group)
        self.version = natnet.layout(version)  # of the stream: SERVERINFO's, or what a Bitstream request set
        self.keepalive_clients: dict[tuple[str, int], float] = {}  # address -> wall time last heard
        self.dataport_clients: set[tuple[str, int]] = set()  # command addresses of clients without keep-alives
        self.modeldef_clients: set[tuple[str, int]] = set()  # who asked for the model: a client that will parse
        self.frames_sent = 0
        self.requests = 0

    @property
    def has_clients(self) -> bool:
        return self.multicast or bool(self.keepalive_clients or self.dataport_clients)

    def serve(self) -> None:
        """Answer every pending request (non-blocking)."""
        while True:
            try:
                data, addr = self.command.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionError:  # an ICMP error from an earlier send: not a request
                continue
            self.requests += 1
            try:
                message_id, payload = natnet.split_message(data)
            except natnet.NatNetError:
                continue
            if message_id == natnet.REQUEST:  # "Bitstream,x.y": a NatNet 4 server switches, answering 0
                command = payload.split(b"\0")[0].decode("ascii", "replace")
                asked = command.split(",", 1)[1] if command.startswith("Bitstream,") else ""
                wanted = tuple(int(p) for p in asked.split(".")) if asked.replace(".", "").isdigit() else ()
                ok = self.info.natnet_version[0] >= 4 and not self.multicast and wanted[:2] in natnet.VERSIONS
                if ok:
                    self.version = wanted[:2]
                self.command.sendto(natnet.message(natnet.RESPONSE, struct.pack("<i", 0 if ok else 1)), addr)
            elif message_id == natnet.CONNECT:
                self.command.sendto(natnet.encode_serverinfo(self.info), addr)
            elif message_id == natnet.REQUEST_MODELDEF:
                self.command.sendto(natnet.encode_modeldef(self.bodies, self.version), addr)
                self.modeldef_clients.add(addr)
                if addr not in self.keepalive_clients and not self.multicast:
                    self.dataport_clients.add(addr)
            elif message_id == natnet.KEEPALIVE and not self.multicast:
                self.keepalive_clients[addr] = elapsed()
                self.dataport_clients.discard(addr)

    def send_frame(self, number: int, timestamp: float, poses: dict[int, tuple | None],
                   models_changed: bool = False) -> None:
        """Stream one frame in the stream's version: poses maps a rigid body id to (position, quaternion)
        in the world frame, or None when the body is not tracked in this frame."""
        self.serve()
        bodies = []
        for body_id, pose in poses.items():
            if pose is None:
                bodies.append(natnet.RigidBody(body_id, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), 0.0, False))
            else:
                position, quaternion = natnet.from_world(pose[0], pose[1], self.up_axis)
                bodies.append(natnet.RigidBody(body_id, position, quaternion, 0.0002, True))
        ticks = round(timestamp * self.info.clock_frequency)
        raw = natnet.encode_frame(natnet.Frame(number, tuple(bodies), timestamp, ticks, ticks, ticks,
                                               precision=(int(timestamp), round(timestamp % 1 * 1e6)),
                                               models_changed=models_changed), self.version)
        now = elapsed()
        for addr, heard in list(self.keepalive_clients.items()):
            if now - heard > CLIENT_TIMEOUT:
                del self.keepalive_clients[addr]
        if self.data is not None:
            sock, targets = self.data, [(self.multicast_group, self.data_port)]
        else:
            sock = self.command
            targets = list(self.keepalive_clients) + sorted({(ip, self.data_port) for ip, _ in self.dataport_clients})
        for addr in targets:
            try:
                sock.sendto(raw, addr)
            except OSError:
                pass  # a client gone away: UDP has nobody to tell
        self.frames_sent += 1

    def close(self) -> None:
        self.command.close()
        if self.data is not None:
            self.data.close()


def main(argv: list[str] | None = None) -> None:
    """Stream body 1 ("v1") on a 1 m circle at 1.5 m, 100 Hz, until interrupted."""
    import threading

    from blimp_core.models.sixdof import quaternion_from_euler
    from blimp_core.base.timing import RateLoop, WallClock

    parser = argparse.ArgumentParser(prog="python -m apps.sim.natnet_server", description=main.__doc__)
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--command-port", type=int, default=natnet.DEFAULT_COMMAND_PORT)
    parser.add_argument("--multicast", action="store_true")
    args = parser.parse_args(argv)
    server = NatNetServer([natnet.RigidBodyDef("v1", 1)], args.host, args.command_port, multicast=args.multicast)
    print(f"NatNet emulator on {args.host}:{server.command_port} ({'multicast' if args.multicast else 'unicast'})")
    loop = RateLoop(WallClock(), 0.01, threading.Event())
    k = 0
    try:
        while loop.sleep():
            t = k / 100.0
            server.send_frame(k, t, {1: ((math.cos(0.2 * t), math.sin(0.2 * t), 1.5),
                                         quaternion_from_euler(0.0, 0.0, 0.2 * t + math.pi / 2))})
            k += 1
    except KeyboardInterrupt:
        pass
    finally:
        server.close()


if __name__ == "__main__":
    main()
