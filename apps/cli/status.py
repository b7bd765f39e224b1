"""`blimp status`: a table of the deployment's nodes from liveliness, health and the launcher."""

from __future__ import annotations

from apps.cli.operator_link import OperatorLink
from blimp_core.base import topics
from blimp_core.base.config import Deployment
from blimp_core.base.messages import Battery, DecodeError, Health, MissionStatus, ProcessStatus, attack_counts

COLUMNS = ("vehicle", "node", "alive", "state", "pid", "restarts", "rate_hz", "misses", "rejected", "attacks",
           "uptime_s")


def collect(deployment: Deployment, timeout: float = 1.0, flights: dict | None = None) -> list[dict]:
    """One row per node: union of live tokens, health replies and the launcher's process table; and into
    `flights`, by vehicle, the last sample of each output its node serves (topics.SERVED_BY: the mission's
    status, who flies and which failsafes hold; the battery)."""
    link = OperatorLink(deployment)  # NoStack when nothing answers
    rows: dict[tuple[str, str], dict] = {}

    def row(vehicle: str, node: str) -> dict:
        return rows.setdefault((vehicle, node), {"vehicle": vehicle, "node": node, "alive": "no", "state": "-",
                                                 "pid": "-", "restarts": "-", "rate_hz": "-", "misses": "-",
                                                 "rejected": "-", "attacks": "-", "uptime_s": "-"})

    try:
        for reply in link.get(topics.of_every_vehicle(topics.ALIVE, "*"), timeout=timeout, liveliness=True):
            if reply.key is not None:
                _, vehicle, _, node = reply.key.split("/")
                row(vehicle, node)["alive"] = "yes"
        for reply in link.get(topics.of_every_vehicle(topics.HEALTH, "*"), timeout=timeout):
            if reply.payload is None:
                continue
            try:
                health = Health.decode(reply.payload)
            except DecodeError:
                continue
            vehicle = reply.key.split("/")[1]
            r = row(vehicle, health.node)
            r.update(pid=health.pid, rate_hz=f"{health.rate_hz:.1f}", misses=health.deadline_misses,
                     rejected=sum(health.rejected.values()), attacks=attacks(health.events),
                     uptime_s=f"{health.uptime:.1f}")
            if vehicle == "-":
                r["alive"] = "yes"  # the router: no liveliness token, its answer is its liveness
        for reply in link.get(topics.launcher_key(deployment.name), timeout=timeout):
            if reply.payload is None:
                continue
            try:
                proc = ProcessStatus.decode(reply.payload)
            except DecodeError:
                continue
            vehicle = proc.vehicle if proc.app != "router" else "-"
            if proc.app == "compose":  # a composed process: its state is its nodes' (it has no row of its own)
                for node in deployment.composed.get(proc.name, {}).get("nodes", []):
                    row(deployment.processes[node]["vehicle"], node).update(state=f"{proc.state} in {proc.name}",
                                                                          restarts=proc.restarts)
                continue
            r = row(vehicle, proc.name)
            r.update(state=proc.state, restarts=proc.restarts)
            if proc.app == "router" and proc.state == "running":
                r["alive"] = "yes"  # it answered: this session reached the stack through it
            if r["pid"] == "-" and proc.pid:
                r["pid"] = proc.pid
        for topic in topics.SERVED_BY if flights is not None else ():
            for reply in link.get(topics.of_every_vehicle(topic), timeout=timeout):
                try:
                    vehicle = reply.key.split("/")[-1 - topic.count("/") - 1]
                    flights.setdefault(vehicle, {})[topic] = topics.schema(topic).decode(reply.payload)
                except (DecodeError, AttributeError, TypeError, IndexError):
                    continue
    finally:
        link.close()
    return [rows[k] for k in sorted(rows)]


def flight_line(vehicle: str, served: dict) -> str:
    """One vehicle's flight in a line: the mission's state, who flies it, the set-point failsafes, the
    battery."""
    parts = []
    status: MissionStatus | None = served.get(topics.MISSION_STATUS)
    if status is not None:
        held = status.triggers.replace(",", ", ") or "none"
        parts.append(f"{f'{status.state} {status.message}'.strip()}; flown by {status.flying}; set-point "
                     f"failsafes: {held}")
    battery: Battery | None = served.get(topics.BATTERY)
    if battery is not None:
        parts.append(f"battery {battery.filtered:.2f} V ({battery.per_cell:.2f} V per cell of {battery.cells}), "
                     f"{battery.level}")
    return f"{vehicle}: {'; '.join(parts)}"


def attacks(events: dict) -> str:
    """The attack events of one node, e.g. "tls_refused=312,connection_flood=3" ("0" when none)."""
    return ",".join(f"{name}={n}" for name, n in attack_counts(events)) or "0"


def format_table(rows: list[dict]) -> str:
    if not rows:
        return "no nodes answered"
    cells = [COLUMNS] + [tuple(str(r[c]) for c in COLUMNS) for r in rows]
    widths = [max(len(line[i]) for line in cells) for i in range(len(COLUMNS))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(line, widths)).rstrip() for line in cells)
