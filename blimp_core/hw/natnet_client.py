"""NatNet client (our own codec, blimp_core/hw/natnet.py, which says why): finds the server, keeps the
stream alive, hands decoded frames to a callback from its own thread.

- Discovery by command port: with no server address, CONNECT is broadcast to
  discovery_address:command_port and the first SERVERINFO's sender is the server.
- Unicast: one socket; CONNECT and a keep-alive a second from it, and the server streams back to it
  (so several clients on one host never fight over a data port).
- Multicast: the data port and group come from SERVERINFO; the socket joins the group on `interface`,
  or, when that is 0.0.0.0, on the interface whose network reaches the server (the local address the
  routing table picks for it: on a host with two interfaces the default one may not be Motive's).
- The version: frames and MODELDEF are read in SERVERINFO's NatNet version, or in `bitstream` ("4.1")
  once Motive acknowledges a "Bitstream,x.y" request (unicast, NatNet 4 servers, as the SDK's clients
  ask); `version` says which is in use.
- A frame whose suffix says Motive's tracked models changed: MODELDEF is asked for again (names keep
  resolving), at most once a second.
- A stream silent for `reconnect_after` s (Motive restarted, cable pulled): CONNECT again.
"""

from __future__ import annotations

import select
import socket
import struct
import threading
from typing import Callable

from blimp_core.hw import natnet
from blimp_core.base.timing import elapsed

KEEPALIVE_PERIOD = 1.0  # wall s


class NatNetClient:
    def __init__(self, server: str, command_port: int = natnet.DEFAULT_COMMAND_PORT, multicast: bool = False,
                 interface: str = "0.0.0.0", discovery_address: str = "255.255.255.255",
                 on_frame: Callable[[natnet.Frame], None] = lambda f: None,
                 on_reject: Callable[[str], None] = lambda reason: None,
                 on_info: Callable[[natnet.ServerInfo, tuple], None] = lambda info, addr: None,
                 reconnect_after: float = 3.0, bitstream: str = ""):
        self.server = server
        self.command_port = command_port
        self.multicast = multicast
        self.interface = interface
        self.discovery_address = discovery_address
        self.on_frame, self.on_reject, self.on_info = on_frame, on_reject, on_info
        self.reconnect_after = reconnect_after
        self.info: natnet.ServerInfo | None = None
        self.server_addr: tuple[str, int] | None = None
        self.bodies: dict[int, natnet.RigidBodyDef] = {}
        self.bitstream = tuple(int(p) for p in bitstream.split(".")) if bitstream else None
        self.version: tuple[int, int] = natnet.NATNET_VERSION[:2]  # of the stream being read
        self.joined = ""  # the local address the multicast group was joined on
        self._modeldef_asked = -10.0
        self.frames = 0
        self.rejected = 0
        self.stop_event = threading.Event()
        self.command = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.command.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        self.command.bind((interface if not multicast else "0.0.0.0", 0))
        self.data: socket.socket | None = None
        self.thread = threading.Thread(target=self._run, name="natnet", daemon=True)
        self._last_frame = 0.0

    def start(self) -> "NatNetClient":
        self.thread.start()
        return self

    def stop(self) -> None:
        self.stop_event.set()
        if self.thread.is_alive():
            self.thread.join(2.0)
        self.command.close()
        if self.data is not None:
            self.data.close()

    def body_id(self, name: str) -> int | None:
        """The id of the rigid body called `name` in the server's MODELDEF (None until it is known)."""
        return next((b.id for b in self.bodies.values() if b.name == name), None)

    # ------------------------------------------------------------ the thread

    def _send(self, message_id: int) -> None:
        target = self.server_addr or (self.server or self.discovery_address, self.command_port)
        try:
            self.command.sendto(natnet.message(message_id), target)
        except OSError as err:  # no route yet (interface down): try again at the next turn
            self.on_reject(f"natnet: cannot send to {target[0]}:{target[1]}: {err}")

    def _join(self, info: natnet.ServerInfo) -> None:
        if self.data is not None:
            self.data.close()
        data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        data.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # several clients on one host
        data.bind(("", info.data_port))
        interface = self.interface if self.interface != "0.0.0.0" else interface_towards(self.server_addr[0])
        membership = struct.pack("4s4s", socket.inet_aton(info.multicast_group), socket.inet_aton(interface))
        data.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
        self.data, self.joined = data, interface

    def _ask_modeldef(self) -> None:
        if elapsed() - self._modeldef_asked >= 1.0:
            self._modeldef_asked = elapsed()
            self._send(natnet.REQUEST_MODELDEF)

    def _run(self) -> None:
        next_connect = next_keepalive = 0.0
        while not self.stop_event.is_set():
            now = elapsed()
            silent = self.info is not None and now - self._last_frame > self.reconnect_after
            if (self.info is None or silent) and now >= next_connect:  # silent: the server may have restarted
                self._send(natnet.CONNECT)
                next_connect = now + 1.0
            if self.info is not None and not self.multicast and now >= next_keepalive:
                self._send(natnet.KEEPALIVE)
                next_keepalive = now + KEEPALIVE_PERIOD
            sockets = [self.command] + ([self.data] if self.data is not None else [])
            try:
                ready, _, _ = select.select(sockets, [], [], 0.1)
            except (OSError, ValueError):
                return  # closed under us: stopping
            for sock in ready:
                try:
                    raw, addr = sock.recvfrom(65535)
                except (BlockingIOError, ConnectionError):
                    continue
                except OSError:
                    return
                self._handle(raw, addr)

    def _handle(self, raw: bytes, addr: tuple) -> None:
        try:
            message_id, payload = natnet.split_message(raw)
            if message_id == natnet.SERVERINFO:
                info = natnet.decode_serverinfo(payload)
                if info != self.info or self.server_addr is None:
                    self.info, self.server_addr = info, (addr[0], self.command_port)
                    self.version = natnet.layout(info.natnet_version)
                    if self.multicast:
                        self._join(info)
                    if self.bitstream and self.bitstream != self.version and not self.multicast \
                            and info.natnet_version[0] >= 4:
                        self.command.sendto(natnet.request(f"Bitstream,{self.bitstream[0]}.{self.bitstream[1]}"),
                                            self.server_addr)
                    self._modeldef_asked = -10.0
                    self._ask_modeldef()
                    self.on_info(info, self.server_addr)
                self._last_frame = elapsed()
            elif message_id == natnet.RESPONSE and self.bitstream and len(payload) == 4:
                if struct.unpack("<i", payload)[0] == 0:  # Motive took the Bitstream request
                    self.version = natnet.layout(self.bitstream)
                    self._modeldef_asked = -10.0
                    self._ask_modeldef()
                    self.on_info(self.info, self.server_addr)
                else:
                    self.on_reject(f"natnet: Motive refused Bitstream,{self.bitstream[0]}.{self.bitstream[1]}; "
                                   f"reading its NatNet {self.version[0]}.{self.version[1]}")
            elif message_id == natnet.MODELDEF:
                self.bodies = {b.id: b for b in natnet.decode_modeldef(payload, self.version)}
            elif message_id == natnet.FRAMEOFDATA:
                if self.info is None:
                    return  # not connected yet: the version is not known
                frame = natnet.decode_frame(payload, self.version)
                self._last_frame = elapsed()
                self.frames += 1
                if frame.models_changed:
                    self._ask_modeldef()
                self.on_frame(frame)
        except natnet.NatNetError as err:
            self.rejected += 1
            self.on_reject(str(err))


def interface_towards(host: str) -> str:
    """The local address this host's routing table uses to reach `host` (no packet is sent)."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.connect((host, natnet.DEFAULT_COMMAND_PORT))
        return probe.getsockname()[0]
    except OSError:
        return "0.0.0.0"
    finally:
        probe.close()
