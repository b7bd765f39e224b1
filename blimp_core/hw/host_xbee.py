"""The host's XBee, bytes only: one serial link shared by every blimp of a process that names its port,
its API frames routed to the blimp each is for, and the module identified by its AT answers.

A fleet as a lab has it: one host XBee, each blimp its own dest64. Frame ids are the module's, so each
transmit status goes to the member whose frame it answers; a receive frame goes to the member of its
source address (a 16-bit-only 0x81 report cannot be told apart, so with several blimps it is refused,
named); AT responses and the link's state go to every member. The link (blimp_core/hw/serial_link.py)
calls from its reader thread: `hand` carries each call into the loop of the first member.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol

from blimp_core.hw.radio import AT_COMMAND, AT_RESPONSE, TRANSMIT_STATUS, TX_STATUS_802154, api_frame, \
    identify_module, receive_payload


class Member(Protocol):
    """One blimp's side of the host XBee (the radio bridge's serial transport)."""

    dest64: int
    outstanding: dict[int, float]  # frame id -> when it was sent, until its status comes

    def on_frame(self, data: bytes) -> None: ...
    def on_link(self, up: bool, why: str) -> None: ...
    def on_error(self, why: str) -> None: ...
    def refuse(self, why: str) -> None: ...


class HostXBee:
    """The host's XBee on one port: started with its first member, stopped after its last."""

    def __init__(self, port: str, link_of: Callable[..., object], hand: Callable[[Member, Callable, object], None]):
        """link_of(on_frame, on_state, on_error): the serial link; hand(member, handler, value): run
        handler(value) in the loop `member` lives in."""
        self.port = port
        self.members: list[Member] = []
        self.frame_id = 0
        self._hand = hand
        self.link = link_of(lambda data: self._handed(self.route, data),
                            lambda up, why: self._handed(self.link_state, (up, why)),
                            lambda why: self._handed(self.error, why))

    def _handed(self, handler: Callable, value) -> None:  # the serial reader's thread
        if self.members:
            self._hand(self.members[0], handler, value)

    def join(self, member: Member) -> bool:
        """Add a member; True when it is the first (the link is started for it)."""
        self.members.append(member)
        if len(self.members) == 1:
            self.link.start()
            return True
        return False

    def leave(self, member: Member) -> bool:
        """Remove a member; True when it was the last (the link is stopped)."""
        self.members.remove(member)
        if not self.members:
            self.link.stop()
            return True
        return False

    def next_frame_id(self) -> int:
        """1..255, then 1 again (0 asks the module for no status)."""
        self.frame_id = self.frame_id % 255 + 1
        return self.frame_id

    def route(self, data: bytes) -> None:
        """An API frame from the module to the member it is for."""
        members = self.members
        if not members or not data:  # every member gone (closing), or a frame of no bytes: nothing for anyone
            return
        if len(members) == 1:
            members[0].on_frame(data)
            return
        if data[0] == AT_RESPONSE:
            for member in members:
                member.on_frame(data)
            return
        if data[0] in (TRANSMIT_STATUS, TX_STATUS_802154) and len(data) > 1:
            owner = next((m for m in members if data[1] in m.outstanding), members[0])
            owner.on_frame(data)
            return
        received = receive_payload(data)
        if received is None:
            members[0].on_frame(data)  # not for any one blimp: the first says what it is
            return
        source = received[0]
        owner = next((m for m in members if m.dest64 == source), None)
        if owner is None:
            members[0].refuse("a report from " + (
                f"XBee {source:016X}, no blimp of this process has that address" if source is not None else
                "a 16-bit address only (0x81): with several blimps on one host XBee the boards' modules need "
                "64-bit addressing (MY = FFFE)"))
            return
        owner.on_frame(data)

    def link_state(self, change: tuple[bool, str]) -> None:
        for member in list(self.members):
            member.on_link(*change)

    def error(self, why: str) -> None:
        for member in list(self.members):
            member.on_error(why)


IDENTIFYING = (b"HV", b"VR", b"AP")  # hardware version, firmware version, API mode


@dataclass
class ModuleQuery:
    """The module identified from its AT answers (HV, VR, AP), asked with frame ids 0xF0.. ."""

    answers: dict[bytes, bytes | None] = field(default_factory=dict)

    @staticmethod
    def queries(escaped: bool) -> list[bytes]:
        """The API frames that ask the module for HV, VR and AP."""
        return [api_frame(bytes((AT_COMMAND, 0xF0 + i)) + command, escaped) for i, command in enumerate(IDENTIFYING)]

    def take(self, data: bytes) -> bool:
        """An AT response (0x88) kept as the answer to its command (None: the module said error); True when
        it was one."""
        if data[0] != AT_RESPONSE or len(data) < 5:
            return False
        self.answers[bytes(data[2:4])] = bytes(data[5:]) if data[4] == 0 else None
        return True

    def complete(self) -> bool:
        return all(command in self.answers for command in IDENTIFYING)

    def verdict(self, api_mode: int) -> tuple[str, str] | str:
        """(family, what it is) once every answer is in and the module's AP is `api_mode`; else why not (for
        the operator: what to set)."""
        found = identify_module(self.answers[b"HV"] or b"", self.answers[b"VR"] or b"")
        ap = self.answers[b"AP"][0] if self.answers[b"AP"] else None
        if ap != api_mode:
            return f"the XBee is in AP = {ap} but [radio_bridge] api_mode = {api_mode}: set one to the other"
        if found is None:
            return (f"unknown XBee (HV {(self.answers[b'HV'] or b'').hex()}, VR {(self.answers[b'VR'] or b'').hex()}): "
                    "set [radio_bridge] family")
        return found
