"""`blimp status`: a table of the deployment's nodes from liveliness, health and the launcher."""

from __future__ import annotations

from apps.cli.operator_link import OperatorLink
from blimp_core.base import topics
from blimp_core.base.config import Deployment
from blimp_core.base.messages import DecodeError, Health, MissionStatus, ProcessStatus, attack_counts

COLUMNS = ("vehicle", "node", "alive", "state", "pid", "restarts", "rate_hz", "misses", "rejected", "attacks",
           "uptime_s")


def collect(deployment: Deployment, timeout: float = 1.0, flights: dict | None = None) -> list[dict]:
    """One row per node: union of live tokens, health replies and the launcher's process table; and into
    `flights`, each vehicle's last mission status (its sequencer's: who flies, which failsafes hold)."""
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
        if flights is not None:
            for reply in link.get(topics.of_every_vehicle(topics.MISSION_STATUS), timeout=timeout):
                try:
                    flights[reply.key.split("/")[-3]] = MissionStatus.decode(reply.payload)
                except (DecodeError, AttributeError, TypeError):
                    continue
    finally:
        link.close()
    return [rows[k] for k in sorted(rows)]


def flight_line(vehicle: str, status: MissionStatus) -> str:
    """One vehicle's flight in a line: the mission's state, who flies it, the set-point failsafes."""
    what = f"{status.state} {status.message}".strip()
    held = status.triggers.replace(",", ", ") or "none"
    return f"{vehicle}: {what}; flown by {status.flying}; set-point failsafes: {held}"


def attacks(events: dict) -> str:
    """The attack events of one node, e.g. "tls_refused=312,connection_flood=3" ("0" when none)."""
    return ",".join(f"{name}={n}" for name, n in attack_counts(events)) or "0"


def format_table(rows: list[dict]) -> str:
    if not rows:
        return "no nodes answered"
    cells = [COLUMNS] + [tuple(str(r[c]) for c in COLUMNS) for r in rows]
    widths = [max(len(line[i]) for line in cells) for i in range(len(COLUMNS))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(line, widths)).rstrip() for line in cells)
