"""The rollout's plots as interactive Plotly figures (the CLI keeps the static PNG of :mod:`gta_core.robot.plot`).

Four figures, all against time in seconds so a hover or a click on any sample names a time the preview
can jump to (see :mod:`app.web.bridge`):

- joint positions against their limits (normalised: 0 = lower limit, 1 = upper limit);
- joint speeds against their limits (``|qd| / v_max``: 1 = the limit);
- every controller's final error of each step, as a fraction of its done-when limit (below 1 = done),
  drawn at the step's end time;
- the push force along the ForceAlign axis against its target and its band.

A vertical line marks the preview's current time (:func:`with_time_line`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: Done-when limits of the controller errors, by unit (the rollout's: 5 mm, 2 degrees, 15 % of the force target).
DONE_LIMITS = {"m": 0.005, "rad": float(np.deg2rad(2.0))}
FORCE_BAND = 0.15
UNIT_COLOURS = {"m": "#1f77b4", "rad": "#ff7f0e", "N": "#2ca02c"}

#: Titles, in the order :func:`rollout_figures` returns them.
TITLES = ("Joint positions vs limits", "Joint speeds vs limits", "Controller errors vs done-when", "Force vs target")


def _layout(go: Any, title: str, ytitle: str, log: bool = False) -> Any:
    return go.Layout(
        title={"text": title, "font": {"size": 12}},
        margin={"l": 44, "r": 8, "t": 30, "b": 32},
        xaxis={"title": {"text": "time (s)", "font": {"size": 10}}},
        yaxis={"title": {"text": ytitle, "font": {"size": 10}}, "type": "log" if log else "linear"},
        legend={"font": {"size": 9}, "orientation": "h", "y": -0.25},
        hovermode="x",
        showlegend=True,
    )


def _limit_line(go: Any, t: np.ndarray, y: float, name: str, show: bool = True) -> Any:
    return go.Scatter(
        x=[float(t[0]), float(t[-1])], y=[y, y], mode="lines", name=name, showlegend=show,
        line={"color": "black", "dash": "dash", "width": 1}, hoverinfo="skip",
    )  # fmt: skip


def controller_limit(unit: str, force_target: float | None) -> float:
    """The done-when limit of a controller error in ``unit`` (m, rad or N)."""
    if unit == "N":
        return FORCE_BAND * abs(float(force_target)) if force_target else 1.0
    return DONE_LIMITS.get(unit, 1.0)


def rollout_figures(traj: Any) -> list[Any]:
    """The four figures of a trajectory (see the module docstring), in :data:`TITLES` order."""
    import plotly.graph_objects as go

    t = np.asarray(traj.t, dtype=float)
    names = list(traj.joint_names)
    span = np.where(traj.q_max - traj.q_min > 0, traj.q_max - traj.q_min, 1.0)
    qn = (np.asarray(traj.q) - traj.q_min) / span
    pos = go.Figure(layout=_layout(go, TITLES[0], "position (0 = lower, 1 = upper limit)"))
    for j, n in enumerate(names):
        pos.add_trace(go.Scatter(x=t, y=qn[:, j], mode="lines", name=n, line={"width": 1.5}))
    pos.add_trace(_limit_line(go, t, 0.0, "limits"))
    pos.add_trace(_limit_line(go, t, 1.0, "limits", show=False))

    qd = traj.joint_velocities()
    vr = np.abs(qd) / np.where(traj.v_max > 0, traj.v_max, 1.0)
    tv = t[1 : 1 + len(vr)]
    vel = go.Figure(layout=_layout(go, TITLES[1], "|speed| / limit"))
    for j, n in enumerate(names):
        vel.add_trace(go.Scatter(x=tv, y=vr[:, j], mode="lines", name=n, line={"width": 1.5}))
    vel.add_trace(_limit_line(go, t, 1.0, "speed limit"))

    err = go.Figure(layout=_layout(go, TITLES[2], "final error / limit", log=True))
    for s in traj.steps:
        te = float(t[min(s.end, len(t) - 1)])
        xs, ys, text, cols = [], [], [], []
        for c in s.controllers:
            lim = controller_limit(str(c["unit"]), s.force_target)
            xs.append(te)
            ys.append(max(abs(float(c["final_error"])) / lim, 1e-6))
            text.append(f"{c['type']} p{c['priority']}: {float(c['final_error']):.4g} {c['unit']} (limit {lim:.3g})")
            cols.append(UNIT_COLOURS.get(str(c["unit"]), "gray") if s.success else "red")
        err.add_trace(
            go.Scatter(
                x=xs, y=ys, mode="markers", name=s.name + ("" if s.success else " (failed)"), text=text,
                marker={"size": 9, "color": cols, "line": {"width": 1, "color": "black"}},
                hovertemplate="%{text}<br>%{y:.3g} x limit<extra>" + s.name + "</extra>",
            )
        )  # fmt: skip
    err.add_trace(_limit_line(go, t, 1.0, "done-when limit"))

    frc = go.Figure(layout=_layout(go, TITLES[3], "force (N)"))
    frc.add_trace(go.Scatter(x=t, y=np.asarray(traj.force, dtype=float), mode="lines", name="measured push"))
    first = True
    for s in traj.steps:
        if not s.force_target:
            continue
        ts = t[s.start : s.end + 1]
        ft = float(s.force_target)
        band_x = np.concatenate([ts, ts[::-1]])
        band_y = np.concatenate([np.full(len(ts), (1 + FORCE_BAND) * ft), np.full(len(ts), (1 - FORCE_BAND) * ft)])
        frc.add_trace(
            go.Scatter(
                x=band_x, y=band_y, fill="toself", mode="lines", line={"width": 0}, fillcolor="rgba(0,0,0,0.1)",
                name=f"target +-{FORCE_BAND:.0%}", showlegend=first, hoverinfo="skip",
            )
        )  # fmt: skip
        frc.add_trace(
            go.Scatter(
                x=[float(ts[0]), float(ts[-1])], y=[ft, ft], mode="lines", name="target", showlegend=first,
                line={"color": "black", "dash": "dash", "width": 1},
            )
        )  # fmt: skip
        first = False
    return [pos, vel, err, frc]


def with_time_line(fig: Any, t: float) -> Any:
    """``fig`` with one vertical line at time ``t`` seconds (replacing an earlier one)."""
    fig.layout.shapes = ()
    fig.add_vline(x=float(t), line={"color": "#10808c", "width": 2})
    return fig
