"""`blimp status`: a table of the deployment's nodes from liveliness, health and the launcher."""

from __future__ import annotations

import zenoh

from blimp_core.bus import zenoh_config
from blimp_core.config import Deployment
from blimp_core.messages import DecodeError, Health, ProcessStatus

COLUMNS = ("vehicle", "node", "alive", "state", "pid", "restarts", "rate_hz", "misses", "rejected", "uptime_s")


class NoStack(RuntimeError):
    """Nothing answers at the deployment's endpoints."""


def collect(deployment: Deployment, timeout: float = 1.0) -> list[dict]:
    """One row per node: union of live tokens, health replies and the launcher's process table."""
    z = deployment["zenoh"]
    try:
        session = zenoh.open(zenoh_config(z, mode="client"))
    except zenoh.ZError as err:
        raise NoStack(f"no Zenoh router answers at {', '.join(z['connect'])} ({err}); "
                      f"is a deployment running? start one with: blimp launch {deployment.path}") from None
    rows: dict[tuple[str, str], dict] = {}

    def row(vehicle: str, node: str) -> dict:
        return rows.setdefault((vehicle, node), {"vehicle": vehicle, "node": node, "alive": "no", "state": "-",
                                                 "pid": "-", "restarts": "-", "rate_hz": "-", "misses": "-",
                                                 "rejected": "-", "uptime_s": "-"})

    try:
        for reply in session.liveliness().get("blimp/*/alive/*", timeout=timeout):
            if reply.ok is not None:
                _, vehicle, _, node = str(reply.ok.key_expr).split("/")
                row(vehicle, node)["alive"] = "yes"
        for reply in session.get("blimp/*/health/*", timeout=timeout):
            if reply.ok is None:
                continue
            try:
                health = Health.decode(reply.ok.payload.to_bytes())
            except DecodeError:
                continue
            vehicle = str(reply.ok.key_expr).split("/")[1]
            r = row(vehicle, health.node)
            r.update(pid=health.pid, rate_hz=f"{health.rate_hz:.1f}", misses=health.deadline_misses,
                     rejected=sum(health.rejected.values()), uptime_s=f"{health.uptime:.1f}")
        for reply in session.get(f"blimp/launcher/{deployment.name}/*", timeout=timeout):
            if reply.ok is None:
                continue
            try:
                proc = ProcessStatus.decode(reply.ok.payload.to_bytes())
            except DecodeError:
                continue
            vehicle = proc.vehicle if proc.app != "router" else "-"
            r = row(vehicle, proc.name)
            r.update(state=proc.state, restarts=proc.restarts)
            if proc.app == "router" and proc.state == "running":
                r["alive"] = "yes"  # it answered: this session reached the stack through it
            if r["pid"] == "-" and proc.pid:
                r["pid"] = proc.pid
    finally:
        session.close()
    return [rows[k] for k in sorted(rows)]


def format_table(rows: list[dict]) -> str:
    if not rows:
        return "no nodes answered"
    cells = [COLUMNS] + [tuple(str(r[c]) for c in COLUMNS) for r in rows]
    widths = [max(len(line[i]) for line in cells) for i in range(len(COLUMNS))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(line, widths)).rstrip() for line in cells)
