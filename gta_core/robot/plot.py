"""The rollout plot: task errors per step, forces against their targets, joints against their limits."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from gta_core.io import atomic_write_bytes
from gta_core.robot.rollout import Trajectory


def plot_trajectory(traj: Trajectory, path: str | Path, title: str = "") -> Path:
    """Write a PNG (matplotlib Agg) with three panels; returns the path.

    Panels: (1) the final error of every controller per step, as a bar per controller (log scale, m / rad / N);
    (2) the measured push force (N) against each force step's target and its +-15% band;
    (3) every joint normalised to its limits, ``(q - q_min) / (q_max - q_min)`` (0 and 1 are the limits),
    plus the worst ``|qd| / v_max`` in the legend.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(10, 10), constrained_layout=True)
    ax_err, ax_f, ax_q = axes
    t = traj.t

    labels, values, colors = [], [], []
    palette = {"m": "tab:blue", "rad": "tab:orange", "N": "tab:green"}
    for s in traj.steps:
        for c in s.controllers:
            labels.append(f"{s.name}\n{c['type']} p{c['priority']}")
            values.append(max(abs(float(c["final_error"])), 1e-9))
            colors.append(palette.get(c["unit"], "tab:gray") if s.success else "tab:red")
    if values:
        ax_err.bar(range(len(values)), values, color=colors)
        ax_err.set_xticks(range(len(values)), labels, fontsize=7, rotation=30, ha="right")
        ax_err.set_yscale("log")
    ax_err.axhline(0.005, color="tab:blue", ls=":", lw=1, label="5 mm")
    ax_err.axhline(np.deg2rad(2.0), color="tab:orange", ls=":", lw=1, label="2 deg")
    ax_err.set_ylabel("final error (m | rad | N)")
    ax_err.set_title("controller errors at the end of each step (red: failed step)")
    ax_err.legend(fontsize=7, loc="upper right")

    ax_f.plot(t, traj.force, color="tab:green", lw=1, label="measured push (N)")
    for s in traj.steps:
        if s.force_target:
            ts = t[s.start : s.end + 1]
            ax_f.hlines(s.force_target, ts[0], ts[-1], color="k", ls="--", lw=1)
            ax_f.fill_between(ts, 0.85 * s.force_target, 1.15 * s.force_target, color="k", alpha=0.08)
    ax_f.set_ylabel("force (N)")
    ax_f.set_title("force along the ForceAlign axis vs target (band: +-15%)")
    ax_f.legend(fontsize=7, loc="upper left")

    span = np.where(traj.q_max - traj.q_min > 0, traj.q_max - traj.q_min, 1.0)
    qn = (traj.q - traj.q_min) / span
    vr = traj.limit_report()["max_velocity_ratio"]
    for j, name in enumerate(traj.joint_names):
        ax_q.plot(t, qn[:, j], lw=1, label=name)
    ax_q.axhline(0.0, color="r", lw=1)
    ax_q.axhline(1.0, color="r", lw=1)
    ax_q.set_ylim(-0.05, 1.05)
    ax_q.set_xlabel("t (s)")
    ax_q.set_ylabel("(q - q_min) / range")
    ax_q.set_title(f"joints within their limits (max |qd| / v_max = {vr:.2f})")
    ax_q.legend(fontsize=7, ncol=6, loc="upper center")
    for ax in (ax_f, ax_q):
        for s in traj.steps:
            ax.axvline(t[s.start], color="0.7", lw=0.8)
            ax.text(t[s.start], ax.get_ylim()[1], s.name, fontsize=6, va="top", rotation=90, color="0.4")
    if title:
        fig.suptitle(title)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())
