"""`gta preview`: ground a task on its target frames and roll it out on the GP4.

Usage::

    gta preview --task sample_data/tasks/scraping.yaml --out out/scraping
    gta preview --task T.yaml --target spatula=DIR --target pan=DIR2 --out OUT
    gta preview --task T.yaml --target DIR1 DIR2 --out OUT     # positional: in the task's object order
    gta preview --task T.yaml --urdf cell.xacro --package-path ~/ws/src --tcp-link tool0 --out OUT
    gta preview --task T.yaml --out OUT --export OUT/traj.bag  # also .csv, or a ROS 2 bag folder (no suffix)

Writes ``OUT/grounding.json`` (the grounded task), ``OUT/trajectory.json`` (joints,
gripper, carried-object poses, per-step controller errors and forces) and
``OUT/trajectory.png``, and prints a step summary.

Exit codes: 0 when every step succeeds; 1 when a step fails (the files are still
written, and the failed step and its reason are printed); 2 on bad input (one
``error:`` line).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from app.cli_args import parse_target_objects, parse_targets
from app.robot_args import add_robot_arguments, load_task_robot
from gta_core.errors import GTAError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", required=True, help="task YAML (e.g. sample_data/tasks/scraping.yaml)")
    p.add_argument(
        "--target",
        action="extend",
        nargs="+",
        default=[],
        metavar="[OBJECT=]DIR",
        help="target frame per object: OBJECT=DIR, or bare DIRs in the task's object order (default: the task's own)",
    )
    p.add_argument(
        "--target-object",
        action="append",
        default=[],
        metavar="[OBJECT=]U,V",
        help="a pixel on an object's target in a scene of several (default: the best match to its reference)",
    )
    p.add_argument(
        "--backbone",
        default="auto",
        help="feature backbone: auto|geometry|geometry-sift|sift|dinov2|sd|sd-dino (default auto)",
    )
    p.add_argument("--solver", default="daqp", help="QP solver: daqp (default), proxqp, osqp, quadprog")
    p.add_argument("--mode", default="strict", choices=["strict", "weighted"], help="priority mode (default strict)")
    p.add_argument("--dt", type=float, default=0.01, help="control period in seconds (default 0.01)")
    p.add_argument(
        "--contact",
        default="plane",
        choices=["plane", "cloud"],
        help="contact surface: the grounded plane (default) or the target's local point cloud",
    )
    p.add_argument(
        "--force-hold",
        type=float,
        default=0.5,
        help="seconds a force step keeps holding once its force is reached (default 0.5; the hold is measured)",
    )
    p.add_argument(
        "--export",
        metavar="FILE",
        help="also write the rollout for the robot side: FILE.csv, FILE.bag (ROS 1) or FILE (a ROS 2 bag folder)",
    )
    p.add_argument("--out", required=True, help="output folder")
    add_robot_arguments(p)


def run(args: argparse.Namespace) -> int:
    from gta_core.io import write_json
    from gta_core.robot.plot import plot_trajectory
    from gta_core.robot.qp import QPConfig
    from gta_core.robot.rollout import RolloutConfig, rollout_task
    from gta_core.skills.tasks import ground_task, load_task

    if not (args.dt > 0 and args.dt <= 0.1):
        raise GTAError(f"--dt {args.dt}: expected a control period in (0, 0.1] seconds")
    task_path = Path(args.task)
    if not task_path.is_file():
        raise GTAError(f"--task {task_path}: file not found")
    lifted = load_task(task_path)
    targets = parse_targets(list(args.target), list(lifted.objects), str(task_path))
    picks = parse_target_objects(list(args.target_object), list(lifted.objects), str(task_path))
    if not (args.force_hold >= 0 and args.force_hold <= 10):
        raise GTAError(f"--force-hold {args.force_hold}: expected 0 to 10 seconds")
    cfg = RolloutConfig(
        dt=args.dt,
        qp=QPConfig(solver=args.solver, mode=args.mode),
        contact_surface=args.contact,
        force_hold=args.force_hold,
    )
    out = Path(args.out)
    robot = load_task_robot(args, task_path, lifted)
    if args.export:
        from gta_core.robot.export import export_kind

        export_kind(args.export)  # a bad name fails before the grounding runs

    t0 = time.perf_counter()
    grounded = ground_task(lifted, targets, backbone=args.backbone, progress=False, target_objects=picks or None)
    t_ground = time.perf_counter() - t0
    write_json(out / "grounding.json", grounded.to_json())
    if getattr(grounded, "backbone_reason", ""):
        print(f"backbone: {grounded.backbone} ({grounded.backbone_reason})")
    for w in grounded.warnings:
        print(f"warning: {w}", file=sys.stderr)

    t1 = time.perf_counter()
    traj = rollout_task(grounded, config=cfg, robot=robot)
    t_roll = time.perf_counter() - t1
    traj.save(out / "trajectory.json")
    plot_trajectory(traj, out / "trajectory.png", title=f"{lifted.name}: {args.mode} / {args.solver}")
    if args.export:
        from gta_core.robot.export import export_trajectory

        print(f"exported {export_trajectory(traj.to_json(), args.export)}")

    print(
        f"task {lifted.name}: {len(traj.steps)}/{len(grounded.steps)} steps run, dt {args.dt:g} s, {args.mode}/{args.solver}"
    )
    for s in traj.steps:
        dur = float(traj.t[s.end] - traj.t[s.start])
        errs = ", ".join(f"{c['type']} {c['final_error']:.3g} {c['unit']}" for c in s.controllers)
        force = f", force hold {s.force_hold_error:.1%} of {s.force_target:g} N" if s.force_target else ""
        print(f"  [{'ok' if s.success else 'FAIL'}] {s.name} ({dur:.2f} s): {errs}{force}")
    rep = traj.limit_report()
    qp_ms = sum(s.qp_time_ms for s in traj.steps) / max(len(traj.steps), 1)
    print(
        f"limits: max |qd|/v_max {rep['max_velocity_ratio']:.2f}, position overshoot {rep['max_position_overshoot_rad']:.1e} rad; "
        f"QP {qp_ms:.3f} ms/step; grounding {t_ground:.1f} s, rollout {t_roll:.1f} s"
    )
    print(f"wrote {out / 'grounding.json'}, {out / 'trajectory.json'}, {out / 'trajectory.png'}")
    failed = traj.failed_step
    if failed is not None or len(traj.steps) < len(grounded.steps):
        name = failed.name if failed else "?"
        reason = failed.reason if failed else "not run"
        print(f"step '{name}' failed: {reason}", file=sys.stderr)
        return 1
    return 0
