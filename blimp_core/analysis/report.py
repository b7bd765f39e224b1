"""What `blimp report` shows of a run, computed from its decoded samples and progress files: the series
of each figure, the arrival and failsafe tables, and the HTML page (pure: no files, no plotting;
apps/cli/report_cmd.py reads the run and draws)."""

from __future__ import annotations

import html
import math
from dataclasses import dataclass, field

import numpy as np


def columns(samples: list, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The named fields of a list of samples as arrays, plus t (the stamps)."""
    out = {"t": np.array([s.stamp for s in samples], dtype=float)}
    for name in names:
        out[name] = np.array([getattr(s, name) for s in samples], dtype=float)
    return out


def setpoint_columns(setpoints: list) -> dict[str, np.ndarray]:
    """The set points' references, their modes, and whether each flies (mode off: the motors are to be zero)."""
    out = columns(setpoints, ("state_seq", "s", "r", "z", "psi"))
    out["mode"] = np.array([sp.mode for sp in setpoints], dtype=object)
    out["flying"] = out["mode"] != "off"
    return out


# The near-point phases (the set point's mode) shaded on the figures; "position" (the Q law) and "off" are not
NEAR_POINT_MODES = {"turn": ("tab:green", "turn (yaw, thrust holding the centre)"),
                    "return": ("tab:orange", "return (after a push)"), "yaw": ("tab:blue", "yaw hold (no thrust)")}


def mode_spans(t: np.ndarray, modes: np.ndarray) -> list[tuple[float, float, str]]:
    """(start, end, mode) of each run of one mode: a set point's mode holds until the next set point."""
    spans: list[tuple[float, float, str]] = []
    for i, mode in enumerate(modes):
        end = float(t[i + 1]) if i + 1 < len(t) else float(t[i])
        if spans and spans[-1][2] == mode:
            spans[-1] = (spans[-1][0], end, mode)
        else:
            spans.append((float(t[i]), end, str(mode)))
    return spans


def time_in_modes(spans: list[tuple[float, float, str]]) -> list[tuple[str, float, int]]:
    """Per mode: the seconds spent in it and how many times it was entered, in order of first use."""
    seconds: dict[str, float] = {}
    entered: dict[str, int] = {}
    for start, end, mode in spans:
        seconds[mode] = seconds.get(mode, 0.0) + end - start
        entered[mode] = entered.get(mode, 0) + 1
    return [(mode, seconds[mode], entered[mode]) for mode in seconds]


def paired(seq_a: np.ndarray, seq_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices (ia, ib) of the samples of a and b with the same sequence number (the chain pairs a state
    and the set point answering it by the pose's seq), the first of b for each; in a's order."""
    first_b: dict[int, int] = {}
    for i, s in enumerate(seq_b.astype(int).tolist()):
        first_b.setdefault(s, i)
    ia = [i for i, s in enumerate(seq_a.astype(int).tolist()) if s in first_b]
    return np.array(ia, dtype=int), np.array([first_b[int(seq_a[i])] for i in ia], dtype=int)


def tracking_errors(state: dict[str, np.ndarray], setpoint: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """z - z_ref and the planar distance |Q - Q_ref| of each state with its set point (mode off dropped)."""
    ia, ib = paired(state["pose_seq"], setpoint["state_seq"])
    flying = setpoint["flying"][ib]
    ia, ib = ia[flying], ib[flying]
    return {"t": state["t"][ia], "z": state["z"][ia] - setpoint["z"][ib],
            "q": np.hypot(state["s"][ia] - setpoint["s"][ib], state["r"][ia] - setpoint["r"][ib])}


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else float("nan")


def tracking_rows(err: dict[str, np.ndarray]) -> list[tuple]:
    """RMS and largest |z - z_ref| and |Q - Q_ref| over the flight, in cm (the numbers to compare runs by)."""
    return [(what, 100 * rms(err[k]), 100 * float(np.max(np.abs(err[k]))) if len(err[k]) else float("nan"))
            for what, k in (("altitude |z - z_ref|", "z"), ("planar |Q - Q_ref|", "q"))]


def time_not_armed(transitions: list[dict], end: float) -> float:
    """The time the failsafe spent out of armed (hold, zero, latched), up to `end`."""
    total, left = 0.0, None
    for tr in transitions:
        if tr["from"] == "armed" and tr["to"] != "armed":
            left = tr["time"]
        elif tr["to"] == "armed" and left is not None:
            total, left = total + tr["time"] - left, None
    return total + (end - left if left is not None else 0.0)


COMPARISON_HEADER = ("run", "mission", "arrivals", "flown (s)", "z RMS (cm)", "z largest (cm)", "Q RMS (cm)",
                     "Q largest (cm)", "out of armed (s)")


def comparison_row(label: str, progress: dict, err: dict[str, np.ndarray] | None, transitions: list[dict],
                   end: float) -> tuple:
    """One run's line in a comparison of runs (COMPARISON_HEADER): how its mission ended, the arrivals,
    how long it flew, the tracking errors of tracking_rows (none without set points), the time out of armed."""
    nan = float("nan")
    (_, z_rms, z_max), (_, q_rms, q_max) = tracking_rows(err) if err is not None else [(None, nan, nan)] * 2
    if not progress:
        outcome = "no mission"
    else:
        outcome = "completed" if progress.get("completed") else f"not completed ({progress.get('state', '?')})"
    return (label, outcome, len(progress.get("arrivals", [])), end, z_rms, z_max, q_rms, q_max,
            time_not_armed(transitions, end))


def arrival_rows(progress: dict, summary_vehicle: dict | None, t0: float) -> list[dict]:
    """One row per arrival of the sequencer's progress file, with the true error where the simulator
    gave one (summary.json), times from the run's first state."""
    true_errors = {}
    for a in (summary_vehicle or {}).get("arrivals", []):
        true_errors.setdefault((a["waypoint"], round(a["time"], 6)), a.get("error_true"))
    rows = []
    for a in progress.get("arrivals", []):
        rows.append({"waypoint": a["waypoint"], "target": a.get("target"), "time": a["time"] - t0,
                     "error": a["error"], "error_true": true_errors.get((a["waypoint"], round(a["time"], 6))),
                     "yaw_when_left": a.get("yaw_when_left")})
    return rows


def mission_waypoints(progress: dict) -> list[dict]:
    """The mission's waypoints (name, position, threshold): as the sequencer wrote them, else (a
    progress file of an older run) the targets of the arrivals."""
    listed = progress.get("waypoints") or [{"name": a["waypoint"], "position": a["target"], "threshold": None}
                                           for a in progress.get("arrivals", []) if a.get("target")]
    out = []
    for w in listed:  # KeyError, TypeError or ValueError on a file that is not the sequencer's
        position = tuple(float(c) for c in w["position"])
        if len(position) != 3:
            raise ValueError(f"waypoint {w['name']}: position {w['position']!r} is not [s, r, z]")
        out.append({"name": str(w["name"]), "position": position, "threshold": w.get("threshold")})
    return out


def failsafe_transitions(statuses: list, t0: float) -> list[dict]:
    """The failsafe's mode changes (the status it also publishes every second is left out)."""
    return [{"time": s.stamp - t0, "from": s.previous, "to": s.mode, "triggers": s.triggers, "why": s.why}
            for s in statuses if s.mode != s.previous]


def fmt(value, digits: int = 3) -> str:
    """A table cell: numbers rounded, lists as tuples, None as a dash."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    if isinstance(value, (list, tuple)):
        return "(" + ", ".join(fmt(v, 2) for v in value) + ")"
    return str(value)


@dataclass
class Table:
    caption: str
    header: tuple[str, ...]
    rows: list[tuple]
    empty: str = "none"  # shown in place of an empty table


@dataclass
class Figure:
    file: str  # relative to the page
    caption: str


@dataclass
class Section:
    title: str
    facts: list[tuple[str, str]] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)
    figures: list[Figure] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def _table(t: Table) -> str:
    if not t.rows:
        return f"<p><b>{html.escape(t.caption)}</b>: {html.escape(t.empty)}</p>"
    head = "".join(f"<th>{html.escape(h)}</th>" for h in t.header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(fmt(c))}</td>" for c in row) + "</tr>" for row in t.rows)
    return f"<table><caption>{html.escape(t.caption)}</caption><tr>{head}</tr>{body}</table>"


def _facts(facts: list[tuple[str, str]]) -> str:
    if not facts:
        return ""
    rows = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in facts)
    return f"<table class=\"facts\">{rows}</table>"


STYLE = """body{font-family:sans-serif;max-width:1100px;margin:1em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:0.8em 0}td,th{border:1px solid #bbb;padding:2px 8px;text-align:right}
th{background:#eee}table.facts th,table.facts td{text-align:left}caption{font-weight:bold;text-align:left;padding:4px 0}
figure{margin:1em 0}img{max-width:100%;border:1px solid #ddd}figcaption{font-size:90%;color:#555}"""


def page(title: str, facts: list[tuple[str, str]], sections: list[Section]) -> str:
    """The report as one self-contained HTML page (the figures are PNG files beside it)."""
    parts = [f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>"
             f"<style>{STYLE}</style></head><body><h1>{html.escape(title)}</h1>", _facts(facts)]
    for s in sections:
        parts.append(f"<section><h2>{html.escape(s.title)}</h2>{_facts(s.facts)}")
        parts += [f"<p>{html.escape(n)}</p>" for n in s.notes]
        parts += [_table(t) for t in s.tables]
        parts += [f"<figure><img src=\"{html.escape(f.file)}\" alt=\"{html.escape(f.caption)}\">"
                  f"<figcaption>{html.escape(f.caption)}</figcaption></figure>" for f in s.figures]
        parts.append("</section>")
    parts.append("</body></html>\n")
    return "\n".join(parts)
