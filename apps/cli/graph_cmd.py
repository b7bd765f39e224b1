"""`blimp graph RUN_DIR`: the graph of a run's nodes as they declared themselves when they came up
(<run>/graph/: each node's outputs, inputs and answered requests), in Mermaid, which GitHub and most
Markdown viewers draw. An edge is a topic from the node that puts it to each node whose input matches
it; the operator's requests are dashed; nodes that ran in one process (composed) are boxed together.
The README's architecture picture is this command's output for `blimp sim` (tests/test_sim_flight.py
holds the two equal)."""

from __future__ import annotations

import ast
import re
import sys
from collections import defaultdict
from pathlib import Path

from blimp_core.base import topics
from blimp_core.bus.local_bus import matches
from blimp_core.bus.rundir import read_graph


def _id(entry: dict) -> str:
    return re.sub(r"\W", "_", f"{entry['vehicle']}_{entry['node']}")


def _topic(key: str) -> str:
    return key if key == topics.CLOCK else key.split("/", 2)[2]


def mermaid(entries: list[dict]) -> str:
    entries = sorted(entries, key=lambda e: (e["vehicle"], e["node"]))
    several = len({e["vehicle"] for e in entries}) > 1
    lines = ["flowchart LR"]
    processes: dict[int, list[dict]] = defaultdict(list)
    for e in entries:
        processes[e["pid"]].append(e)
    for members in sorted(processes.values(), key=lambda m: m[0]["node"]):
        names = [f"    {_id(e)}[{e['node']}{' ' + e['vehicle'] if several else ''}]" for e in members]
        if len(members) > 1:
            lines.append(f"  subgraph {_id(members[0])}_process [one process]")
            lines += ["  " + n for n in names]
            lines.append("  end")
        else:
            lines += [n[2:] for n in names]
    edges = set()
    for a in entries:
        for key in a["outputs"]:
            for b in entries:
                if b is not a and any(matches(expr, key) for expr in b["inputs"]):
                    edges.add(f"  {_id(a)} -->|{_topic(key)}| {_id(b)}")
    answered = {(_topic(key), _id(e)) for e in entries for key in e["answers"]}
    if answered:
        lines.append("  operator([operator: blimp mission, blimp fault])")
    lines += sorted(edges)
    lines += [f"  operator -.->|{topic}| {node}" for topic, node in sorted(answered)]
    return "\n".join(lines) + "\n"


def equation_index(root: Path = Path(__file__).resolve().parents[2] / "blimp_core") -> str:
    """The thesis's equations and the functions and classes of blimp_core that implement them, from the
    numbers in the first line of their docstrings (one equation, one function): a Markdown table."""
    found: dict[str, list[str]] = defaultdict(list)

    def walk(node, module: str, prefix: str = "") -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.ClassDef)):
                doc = ast.get_docstring(child)
                for number in re.findall(r"\((\d\.\d+[a-z]?)\)", doc.strip().splitlines()[0] if doc else ""):
                    found[number].append(f"`{module}.{prefix}{child.name}`")
                walk(child, module, f"{prefix}{child.name}.")

    for path in sorted(root.rglob("*.py")):  # named by its place in the library: gnc.planar.point_q
        walk(ast.parse(path.read_text()), ".".join(path.relative_to(root).with_suffix("").parts))

    def order(number: str) -> tuple:
        chapter, rest = number.split(".")
        return int(chapter), int(re.match(r"\d+", rest).group()), rest

    rows = ["| equation | implemented by |", "|---|---|"]
    rows += [f"| ({n}) | {', '.join(found[n])} |" for n in sorted(found, key=order)]
    return "\n".join(rows) + "\n"


def run_graph(run_dir: str) -> int:
    entries = read_graph(run_dir)
    if not entries:
        print(f"error: {run_dir}: no graph/ (a run directory of blimp sim or blimp launch from this version on)",
              file=sys.stderr)
        return 1
    print(mermaid(entries), end="")
    return 0

