"""Export a rollout for the robot side: CSV, or ``trajectory_msgs/JointTrajectory`` in a ROS 1 / ROS 2 bag.

The format follows the file name given:

- ``NAME.csv``: a header ``t,<joint>_pos...,<joint>_vel...`` and one row per sample; seconds, radians, rad/s;
- ``NAME.bag``: a ROS 1 bag;
- ``NAME`` with no suffix: a ROS 2 bag folder (sqlite3 storage, ``metadata.yaml`` inside).

A bag holds one ``trajectory_msgs/JointTrajectory`` on :data:`TOPIC`: the arm's joint names as in the URDF
(``joint_1_s`` ... ``joint_6_t`` for the GP4) and one point per sample with positions, velocities and
``time_from_start``. Velocities are the commands the rollout integrated: ``(q[i+1] - q[i]) / dt``, and 0 at the
last sample, where the arm stops. Every export is written to a temporary sibling and renamed into place.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from gta_core.errors import GTAError
from gta_core.io import atomic_write_text

TOPIC = "/joint_trajectory"
MSGTYPE = "trajectory_msgs/msg/JointTrajectory"


def export_kind(path: str | Path) -> str:
    """``"csv"``, ``"ros1"`` or ``"ros2"`` for an export path; :class:`GTAError` for anything else."""
    p = Path(path)
    if p.suffix == ".csv":
        return "csv"
    if p.suffix == ".bag":
        return "ros1"
    if p.suffix == "":
        if p.exists() and not (p / "metadata.yaml").is_file():
            raise GTAError(f"--export {p}: exists and is not a ROS 2 bag folder; choose a new name")
        return "ros2"
    raise GTAError(
        f"--export {p}: unknown format '{p.suffix}'; use NAME.csv, NAME.bag (ROS 1) or NAME (a ROS 2 bag folder)"
    )


def samples(traj: dict[str, Any]) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """(joint names, t (T,) s, q (T, n) rad, qd (T, n) rad/s) of a ``trajectory.json`` document."""
    names = [str(n) for n in traj["joint_names"]]
    t = np.asarray(traj["t"], dtype=np.float64).reshape(-1)
    q = np.asarray(traj["q"], dtype=np.float64).reshape(len(t), len(names))
    qd = np.zeros_like(q)
    if len(t) > 1:
        qd[:-1] = np.diff(q, axis=0) / np.diff(t)[:, None]
    return names, t, q, qd


def _csv(traj: dict[str, Any]) -> str:
    names, t, q, qd = samples(traj)
    header = ["t", *(f"{n}_pos" for n in names), *(f"{n}_vel" for n in names)]
    rows = [",".join(header)]
    for i in range(len(t)):
        rows.append(",".join(f"{v:.9g}" for v in (t[i], *q[i], *qd[i])))
    return "\n".join(rows) + "\n"


def _write_bag(traj: dict[str, Any], path: Path, stamp_ns: int) -> None:
    from gta_core.bagwrite import BagWriter, time_msg

    names, t, q, qd = samples(traj)
    with BagWriter(path) as bw:
        bw.add(TOPIC, MSGTYPE)
        points = [
            {
                "positions": q[i],
                "velocities": qd[i],
                "accelerations": np.zeros(0),
                "effort": np.zeros(0),
                "time_from_start": time_msg(int(round(t[i] * 1e9))),
            }
            for i in range(len(t))
        ]
        bw.write(TOPIC, stamp_ns, {"header": bw.header(stamp_ns, "base_link"), "joint_names": names, "points": points})


def export_trajectory(traj: dict[str, Any], path: str | Path, stamp_ns: int | None = None) -> Path:
    """Write the ``trajectory.json`` document ``traj`` to ``path`` (format from the name, see the module doc).

    ``stamp_ns`` is the bag message's header stamp and log time (default: now).
    """
    path = Path(path)
    kind = export_kind(path)
    if kind == "csv":
        return atomic_write_text(path, _csv(traj))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp_dir = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        tmp = tmp_dir / path.name
        _write_bag(traj, tmp, time.time_ns() if stamp_ns is None else stamp_ns)
        if path.is_dir():
            old = tmp_dir / ".old"
            os.replace(path, old)
        os.replace(tmp, path)
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)
    return path
