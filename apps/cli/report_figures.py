"""The figures of `blimp report` for one vehicle of a run (apps/cli/report_cmd.py): altitude z against
z_ref, Q against its reference, the disturbance estimates, the commands and motors, the path of Q from
above with the waypoints, the failsafe's transitions and the mission's phases marked on each, saved as
PNG files."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from blimp_core.analysis import report
from blimp_core.analysis import figures
from blimp_core.base import topics
from apps.cli.runfiles import ReportError


def pyplot():
    try:
        return figures.pyplot("blimp report")
    except figures.NoMatplotlib as err:
        raise ReportError(str(err)) from None


def _marks(axes, transitions: list[dict]) -> None:
    """The failsafe's transitions as vertical lines on every panel (red: to zero or latched)."""
    for tr in transitions:
        for ax in axes:
            ax.axvline(tr["time"], color="red" if tr["to"] in ("zero", "latched") else "orange", lw=0.8, alpha=0.6)


def _phases(axes, spans: list[tuple[float, float, str]]) -> None:
    """The near-point phases (set-point modes turn, return, yaw) shaded on every panel, labelled once."""
    labelled = set()
    for start, end, mode in spans:
        if mode in report.NEAR_POINT_MODES:
            color, label = report.NEAR_POINT_MODES[mode]
            for ax in axes:
                ax.axvspan(start, end, color=color, alpha=0.12, lw=0,
                           label=label if ax is axes[0] and mode not in labelled else None)
            labelled.add(mode)


def write_figure(plt, fig, path: Path, title: str) -> None:
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def save_figure(plt, fig, axes, path: Path, title: str) -> None:
    """A figure of panels over time: legends, grids, the time axis, written."""
    for ax in axes:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    write_figure(plt, fig, path, title)


def from_above(plt, top, waypoints: list[dict]) -> None:
    """The waypoints and their arrival thresholds on a view of the plane from above, its axes set."""
    for w in waypoints:
        x, y, _ = w["position"]
        top.plot([x], [y], "r.", ms=8)
        top.annotate(w["name"], (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
        if w.get("threshold"):
            top.add_patch(plt.Circle((x, y), w["threshold"], fill=False, color="red", lw=0.6))
    top.set_xlabel("s (m)")
    top.set_ylabel("r (m)")
    top.set_aspect("equal", adjustable="datalim")
    top.grid(alpha=0.3)
    top.legend(loc="best", fontsize=8)


def tracked(logs: dict, t0: float):
    """The measured states, the set points (None when not recorded) and the errors between them."""
    st = report.columns([s for s in logs[topics.STATE] if not s.stale], ("pose_seq", "z", "s", "r"))
    st["t"] = st["t"] - t0
    sp = report.setpoint_columns(logs[topics.SETPOINT]) if logs.get(topics.SETPOINT) else None
    if sp is None:
        return st, None, None
    sp["t"] = sp["t"] - t0
    return st, sp, report.tracking_errors(st, sp)


def draw_vehicle(plt, out: Path, v: str, logs: dict, series, truth, waypoints: list[dict],
                 transitions: list[dict], t0: float) -> list[report.Figure]:
    """The figures of one vehicle, drawn into out/<v>-*.png."""
    st, sp, err = series
    spans = []
    if sp is not None:
        ref = {k: np.where(sp["flying"], sp[k], np.nan) for k in ("s", "r", "z")}
        spans = report.mode_spans(sp["t"], sp["mode"])
    figures = []

    def save(fig, axes, what: str, title: str, caption: str) -> None:
        """The near-point phases shaded and the failsafe's transitions marked, out/<v>-<what>.png written
        and listed for the page."""
        _phases(axes, spans)
        _marks(axes, transitions)
        path = out / f"{v}-{what}.png"
        save_figure(plt, fig, axes, path, f"{v}: {title}")
        figures.append(report.Figure(path.name, f"{v}: {caption}"))

    panels = 1 if sp is None else 2
    fig, axes = plt.subplots(panels, 1, figsize=(9, 3 * panels + 0.5), sharex=True, squeeze=False)
    axes = axes[:, 0]
    axes[0].plot(st["t"], st["z"], label="z (measured)")
    if truth is not None:
        axes[0].plot(truth["t"] - t0, truth["z"], lw=0.8, alpha=0.7, label="z (true)")
    axes[0].set_ylabel("altitude (m)")
    if sp is not None:
        axes[0].plot(sp["t"], ref["z"], "--", label="z_ref")
        axes[1].plot(err["t"], 100 * err["z"], label="z - z_ref")
        axes[1].set_ylabel("error (cm)")
    save(fig, axes, "altitude", "altitude z and its reference",
         "altitude z (measured, and true where simulated) against z_ref; the tracking error (as Figures 5.12 "
         "and 5.14)")

    panels = 2 if sp is None else 3
    fig, axes = plt.subplots(panels, 1, figsize=(9, 2.7 * panels), sharex=True)
    for ax, name in zip(axes, ("s", "r")):
        ax.plot(st["t"], st[name], label=f"{name} (measured)")
        if truth is not None:
            ax.plot(truth["t"] - t0, truth[name], lw=0.8, alpha=0.7, label=f"{name} (true)")
        if sp is not None:
            ax.plot(sp["t"], ref[name], "--", label=f"{name}_ref")
        ax.set_ylabel(f"Q {name} (m)")
    if sp is not None:
        axes[2].plot(err["t"], 100 * err["q"], label="|Q - Q_ref| (plane)")
        axes[2].set_ylabel("error (cm)")
    save(fig, axes, "planar", "the point Q and its reference",
         "Q = (s, r) against its reference, and the planar distance between them (as Figure 5.16); shaded, "
         "the near-point phases: turn (green), return after a push (orange), yaw hold (blue)")

    alt, pl = logs.get(topics.CMD_ALTITUDE), logs.get(topics.CMD_PLANAR)
    if alt or pl:
        a = report.columns(alt or [], ("u_z", "d_z_hat", "d_z_pred"))
        p = report.columns(pl or [], ("u", "v_spin", "d_s_hat", "d_r_hat", "d_psi_hat"))
        a["t"], p["t"] = a["t"] - t0, p["t"] - t0
        fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
        axes[0].plot(a["t"], a["d_z_hat"], label="d_z_hat")
        axes[0].plot(a["t"], a["d_z_pred"], alpha=0.7, label="d_z_hat(t + tau)")
        axes[0].set_ylabel("altitude")
        axes[1].plot(p["t"], p["d_s_hat"], label="d_s_hat")
        axes[1].plot(p["t"], p["d_r_hat"], label="d_r_hat")
        axes[1].set_ylabel("planar (m/s^2)")
        axes[2].plot(p["t"], p["d_psi_hat"], label="d_psi_hat")
        axes[2].set_ylabel("yaw (rad/s^2)")
        save(fig, axes, "disturbances", "disturbance estimates",
             "the controllers' disturbance estimates (as Figures 5.15 and 5.17)")

        motors = logs.get(topics.MOTORS)
        fig, axes = plt.subplots(3 if motors else 2, 1, figsize=(9, 8 if motors else 6), sharex=True)
        axes[0].plot(a["t"], a["u_z"], label="u_z")
        axes[0].set_ylabel("altitude command")
        axes[1].plot(p["t"], p["u"], label="u")
        axes[1].plot(p["t"], p["v_spin"], label="v (spin)")
        axes[1].set_ylabel("planar commands")
        if motors:
            t = np.array([m.stamp for m in motors]) - t0
            m = np.array([m.commands for m in motors], dtype=float)
            for i in range(4):
                axes[2].plot(t, m[:, i], lw=0.8, label=f"M{i + 1}")
            axes[2].set_ylabel("motors sent")
        save(fig, axes, "commands", "commands",
             "the controllers' commands and the four motor commands the radio bridge sent (as Figure 5.13; red "
             "lines: the failsafe zeroed the motors)")

    fig = plt.figure(figsize=(11, 5))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    top = fig.add_subplot(1, 2, 2)
    ax3.plot(st["s"], st["r"], st["z"], lw=1.0, label="Q (measured)")
    top.plot(st["s"], st["r"], lw=1.0, label="Q (measured)")
    if len(st["t"]):
        ax3.scatter([st["s"][0]], [st["r"][0]], [st["z"][0]], marker="^", color="k", label="start")
        top.plot([st["s"][0]], [st["r"][0]], "k^", label="start")
    for w in waypoints:
        x, y, z = w["position"]
        ax3.scatter([x], [y], [z], color="red", s=25)
        ax3.text(x, y, z, " " + w["name"], fontsize=8)
    ax3.set_xlabel("s (m)")
    ax3.set_ylabel("r (m)")
    ax3.set_zlabel("z (m)")
    from_above(plt, top, waypoints)
    path = out / f"{v}-path.png"
    write_figure(plt, fig, path, f"{v}: path of Q with the waypoints ({len(waypoints)})")
    figures.append(report.Figure(path.name, f"{v}: the path of Q in 3D and seen from above, with the mission's "
                                 "waypoints and their arrival thresholds (as Figure 5.18)"))
    return figures
