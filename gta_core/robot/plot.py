"""The rollout plot: task errors per step, forces against their targets, joints against their limits."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from gta_core.io import atomic_write_bytes
from gta_core.robot.rollout import Trajectory


def plot_trajectory(traj: Trajectory, path: str | Path, title: str = "") -> Path:
    """Write a PNG (matplotlib Agg) with four panels; returns the path.

    Panels: (1) the final error of every controller per step as a fraction of its done-when limit
    (5 mm, 2 deg, 15% of the force target; log scale, 1 = the limit); (2) the measured push force (N)
    against each force step's target and its +-15% band; (3) every joint normalised to its position
    limits, ``(q - q_min) / (q_max - q_min)`` (0 and 1 are the limits); (4) ``|qd| / v_max`` per joint
    (1 is the velocity limit). Step boundaries are grey lines, named along the top of panels 2-4.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    fig, axes = plt.subplots(4, 1, figsize=(11, 13), constrained_layout=True, height_ratios=[1.3, 1, 1, 1])
    ax_err, ax_f, ax_q, ax_v = axes
    t = traj.t

    labels, values, colors = [], [], []
    palette = {"m": "tab:blue", "rad": "tab:orange", "N": "tab:green"}
    for s in traj.steps:
        for c in s.controllers:
            unit = c["unit"]
            lim = {"m": 0.005, "rad": np.deg2rad(2.0)}.get(unit)
            if unit == "N":
                lim = 0.15 * abs(float(s.force_target)) if s.force_target else 1.0
            labels.append(f"{s.name}: {c['type']} p{c['priority']}")
            values.append(max(abs(float(c["final_error"])) / (lim or 1.0), 1e-6))
            colors.append(palette.get(unit, "tab:gray") if s.success else "tab:red")
    if values:
        ax_err.bar(range(len(values)), values, color=colors)
        ax_err.set_xticks(range(len(values)), labels, fontsize=7, rotation=35, ha="right")
        ax_err.set_yscale("log")
        ax_err.set_xlim(-0.6, len(values) - 0.4)
    ax_err.axhline(1.0, color="k", ls="--", lw=1)
    handles = [
        Patch(color="tab:blue", label="position (limit 5 mm)"),
        Patch(color="tab:orange", label="rotation (limit 2 deg)"),
        Patch(color="tab:green", label="force (limit 15% of target)"),
        Patch(color="tab:red", label="failed step"),
        plt.Line2D([], [], color="k", ls="--", label="the limit"),
    ]
    ax_err.set_ylim(top=60.0)
    ax_err.legend(handles=handles, fontsize=7, loc="upper center", ncol=5)
    ax_err.set_ylabel("final error / limit")
    ax_err.set_title("controller errors at the end of each step, as a fraction of the done-when limit (below 1 = ok)")

    ax_f.plot(t, traj.force, color="tab:green", lw=1.2, label="measured push (N)")
    first = True
    for s in traj.steps:
        if s.force_target:
            ts = t[s.start : s.end + 1]
            ax_f.hlines(s.force_target, ts[0], ts[-1], color="k", ls="--", lw=1, label="target" if first else None)
            ax_f.fill_between(
                ts, 0.85 * s.force_target, 1.15 * s.force_target, color="k", alpha=0.08,
                label="target +-15%" if first else None,
            )  # fmt: skip
            first = False
    ax_f.set_ylabel("force (N)")
    ax_f.set_title("push force along the ForceAlign axis vs its target")
    ax_f.legend(fontsize=7, loc="upper left")

    span = np.where(traj.q_max - traj.q_min > 0, traj.q_max - traj.q_min, 1.0)
    qn = (traj.q - traj.q_min) / span
    rep = traj.limit_report()
    for j, name in enumerate(traj.joint_names):
        ax_q.plot(t, qn[:, j], lw=1, label=name)
    ax_q.axhline(0.0, color="k", lw=1)
    ax_q.axhline(1.0, color="k", lw=1)
    ax_q.set_ylim(-0.05, 1.15)
    ax_q.set_ylabel("(q - q_min) / (q_max - q_min)")
    ax_q.set_title(
        f"joint positions within their limits (black lines; worst overshoot {rep['max_position_overshoot_rad']:.1e} rad; "
        "joint colours as below)"
    )

    qd = np.abs(traj.joint_velocities()) / np.where(traj.v_max > 0, traj.v_max, 1.0)
    if len(qd):
        tv = t[1:]
        for j, name in enumerate(traj.joint_names):
            ax_v.plot(tv, qd[:, j], lw=1, label=name)
    ax_v.axhline(1.0, color="k", lw=1, label="limit")
    ax_v.set_ylim(0, 1.12)
    ax_v.set_xlabel("t (s)")
    ax_v.set_ylabel("|qd| / v_max")
    ax_v.set_title(f"joint speeds against their limits (worst {rep['max_velocity_ratio']:.2f})")
    ax_v.legend(fontsize=7, ncol=7, loc="upper center")
    for ax in (ax_f, ax_q, ax_v):
        for s in traj.steps:
            ax.axvline(t[s.start], color="0.75", lw=0.8, zorder=0)
    for s in traj.steps:  # step names once, in the band above the position limit
        ax_q.text(t[s.start], 1.08, " " + s.name, fontsize=7, va="center", color="0.25", clip_on=True)
    if title:
        fig.suptitle(title)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())
