"""Preview tab: the grounded task rolled out on the robot, played back in the scene, and its plots.

The panel owns the robot cell (:mod:`app.web.robot_cell`: the loaded arm under ``/robot`` and its table),
shown from the moment the Grounding or Preview tab opens and hidden on the others, and ``/preview``: the
grounded objects' clouds, which follow the gripper after a grasp. The plots are interactive Plotly
figures (:mod:`app.web.rollout_plots`); a hover or a click on a sample moves the time there
(:mod:`app.web.bridge`), and a vertical line follows the time slider. It keeps the
latest grounding from :class:`~app.web.panels.events.GroundingDone`; a rollout without one grounds
first, through the ``ground`` callable the session hands it. A player thread advances the time at
30 Hz while playing; the slider scrubs.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from app.web import rollout_plots, scene_views
from app.web.grounding_view import GroundingViewData
from app.web.panels.context import Panel, PanelContext
from app.web.panels.events import GroundingDone
from app.web.panels.widgets import safe_name
from app.web.robot_cell import RobotCell
from gta_core.errors import GTAError

log = logging.getLogger("gta.app")


def dense_mask(points: np.ndarray, radius: float = 0.006, min_neighbours: int = 4) -> np.ndarray:
    """(N,) bool: points (N, 3) with more than ``min_neighbours`` others within ``radius`` metres (display only).

    Keeps everything when that would drop more than 70 % of the cloud.
    """
    if len(points) < 50:
        return np.ones(len(points), dtype=bool)
    from scipy.spatial import cKDTree

    counts = cKDTree(points).query_ball_point(points, radius, return_length=True)
    keep = np.asarray(counts) > min_neighbours
    return keep if keep.sum() >= 0.3 * len(points) else np.ones(len(points), dtype=bool)


class PreviewPanel(Panel):
    """Rollout, play/pause, the time slider, the step list and the error/force plot."""

    tab = ("Preview", viser.Icon.ROBOT)

    def __init__(self, ctx: PanelContext, ground: Callable[[], GroundingViewData]) -> None:
        super().__init__(ctx)
        self._ground = ground
        self.grounding: GroundingViewData | None = None
        self.trajectory: Any = None
        self.cell = RobotCell(ctx.client, ctx.notify)
        self.figures: list[Any] = []
        self.jumps = 0
        self._line_at = -1.0
        self._line_time = 0.0
        self._cell_camera_done = False
        self.object_nodes: dict[str, Any] = {}
        self.frames_shown = 0
        self.tool_moved = 0.0
        self._play_thread: threading.Thread | None = None
        gui = ctx.client.gui
        b_roll = gui.add_button("Run rollout", icon=viser.Icon.PLAYER_PLAY)
        b_roll.on_click(lambda _: ctx.background("Rollout", self.rollout))
        self.play_btn = gui.add_button("Play / pause", icon=viser.Icon.PLAYER_PAUSE)
        self.play_btn.on_click(self.on("Play", self._toggle_play))
        self.time_sl = gui.add_slider("Time (s)", 0.0, 1.0, 0.01, 0.0)
        self.time_sl.on_update(lambda _: ctx.guarded("Scrub", self.show_time, float(self.time_sl.value)))
        self.frames_cb = gui.add_checkbox("Show camera frames during preview", False)
        self.frames_cb.on_update(lambda _: ctx.groups.set_visible(bool(self.frames_cb.value)))
        self.steps_md = gui.add_markdown("_No rollout yet._")
        self.plots: list[Any] = []  # made with the first rollout (viser sends plotly.js with the first plot)
        self.plots_folder = gui.add_folder("Plots (hover or click a sample to jump there)", expand_by_default=True)
        with self.plots_folder:
            self.plots_md = gui.add_markdown("_Run the rollout to plot its joints, errors and forces._")
        ctx.events.subscribe(GroundingDone, self._on_grounding)

    def _on_grounding(self, event: GroundingDone) -> None:
        self.grounding = event.data

    # ------------------------------------------------------------------ rollout

    def on_tab(self, title: str) -> None:
        """The user opened tab ``title``: the robot cell shows on Grounding and Preview only.

        There the reference is hidden (the target and the task objects stand where grounding puts them);
        on Preview after a rollout, the camera frames follow their checkbox and the carried objects show.
        """
        on = title in ("Grounding", "Preview")
        groups = self.ctx.groups
        self.ctx.guarded("Robot", self.cell.show, on)
        playing_view = title == "Preview" and self.trajectory is not None
        if not on:
            groups.set_visible(True)
        elif playing_view:
            groups.set_visible(bool(self.frames_cb.value))
        else:
            groups.set_visible(True)
            groups.show("/reference", False)
        for handle in self.object_nodes.values():
            handle.visible = playing_view
        if on and not self._cell_camera_done and self.trajectory is None:
            self._cell_camera_done = True
            self._camera()
        self.ctx.update_probe()

    def jump_to(self, t: float) -> None:
        """Move the preview to time t seconds (a plot hover or click): pause, pose, move the slider."""
        if self.trajectory is None:
            return
        t_end = float(self.trajectory.t[-1])
        t = float(np.clip(t, 0.0, t_end))
        self.ctx.state.playing = False
        self.jumps += 1
        self.ctx.guarded("Preview", self.show_time, t)
        self.time_sl.value = round(t, 3)

    def rollout(self) -> None:
        """Roll the grounded task out on the robot (grounding first if needed) and start playing it."""
        self.cell.show(True)
        try:
            from gta_core.robot import rollout as rollout_mod
        except ImportError:
            self.steps_md.content = "_The rollout is not available yet (gta_core.robot.rollout)._"
            self.ctx.notify("Preview", "the robot rollout is not available yet; showing the GP4 at home", "yellow", 6)
            return
        if self.grounding is None:
            self._ground()
        assert self.grounding is not None
        traj = None
        raw = self.grounding.raw
        if raw is not None and hasattr(rollout_mod, "rollout_task"):
            traj = rollout_mod.rollout_task(raw, robot=self.cell.robot)
        if traj is None:
            traj = self._fallback_rollout(rollout_mod)
        self.trajectory = traj
        self._show_rollout(traj)

    def _fallback_rollout(self, rollout_mod: Any) -> Any:
        """Without task rollouts: move the TCP to 8 cm above the first grounded keypoint."""
        from gta_core.skills.controllers import PosAlign

        data = self.grounding
        if data is None or not data.keypoints:
            raise GTAError("nothing grounded to preview: ground the task (or annotate keypoints) first")
        kp = data.keypoints[0]
        obj = rollout_mod.RolloutObject("target", points={"kp": kp.point})
        step = rollout_mod.RolloutStep(
            f"approach {kp.name}", [PosAlign("gripper.tcp", "target.kp", theta=0.08, alpha="world.z")], timeout=6.0
        )
        self.ctx.notify(
            "Preview", "task rollout unavailable: previewing an approach to the first keypoint", "yellow", 6
        )
        return rollout_mod.rollout([step], [obj], robot=self.cell.robot)

    def _show_rollout(self, traj: Any) -> None:
        ctx = self.ctx
        t = np.asarray(traj.t, dtype=float)
        self.time_sl.max = float(max(t[-1], 0.01))
        self.time_sl.step = float(max(t[-1] / 200, 0.01))
        lines = []
        for st in traj.steps:
            ok = "[ok]" if st.success else "[FAILED]"
            lines.append(f"- {ok} **{st.name}**" + ("" if st.success else f": {st.reason}"))
        failed = getattr(traj, "failed_step", None)
        failed = failed() if callable(failed) else failed
        if failed is not None:
            ctx.notify("Step failed", f"{failed.name}: {failed.reason}", "red", None)
        self.steps_md.content = "**Steps**\n\n" + "\n".join(lines) + f"\n\nduration {t[-1]:.2f} s, {len(t)} samples"
        try:
            self._plot(traj)
        except Exception as e:  # noqa: BLE001 - a plot failure must not hide the rollout
            log.warning("plot failed: %s", e)
        self._draw_object_clouds()
        ctx.groups.set_visible(bool(self.frames_cb.value))
        self._camera()
        self.show_time(0.0)
        ctx.state.playing = True
        self._start_player()

    def _plot(self, traj: Any) -> None:
        """The trajectory's four interactive figures (joints, speeds, errors, forces)."""
        self.figures = rollout_plots.rollout_figures(traj)
        if not self.plots:
            gui = self.ctx.client.gui
            with self.plots_folder:
                for fig in self.figures:
                    self.plots.append(gui.add_plotly(rollout_plots.with_time_line(fig, 0.0), aspect=0.6))
        for handle, fig in zip(self.plots, self.figures, strict=True):
            handle.figure = rollout_plots.with_time_line(fig, 0.0)
            handle.visible = True
        self._line_at = 0.0
        self.plots_md.content = "Hover or click a sample: the preview jumps to its time."

    def _move_time_line(self, t: float) -> None:
        """The plots' time line at t seconds: at most 3 times a second, and not while playing."""
        now = time.perf_counter()
        if not self.figures or self.ctx.state.playing or abs(t - self._line_at) < 1e-3:
            return
        if now - self._line_time < 0.33:
            return
        self._line_time, self._line_at = now, t
        for handle, fig in zip(self.plots, self.figures, strict=True):
            handle.figure = rollout_plots.with_time_line(fig, t)

    def _camera(self) -> None:
        """Look at the robot and the task objects from the front left."""
        objs = getattr(self.grounding.raw, "objects", {}) if self.grounding else {}
        pts = [np.asarray(o.cloud) for o in (objs or {}).values() if getattr(o, "cloud", None) is not None]
        c = np.concatenate(pts).mean(axis=0) if pts and sum(len(p) for p in pts) else np.array([0.4, 0.05, 0.0])
        target = np.array([0.5 * c[0], 0.5 * c[1], 0.18])  # between the robot base and the objects
        camera = self.ctx.client.camera
        camera.up_direction = (0.0, 0.0, 1.0)
        camera.position = tuple(float(x) for x in target + np.array([0.75, -0.75, 0.45]))
        camera.look_at = tuple(float(x) for x in target)

    def _draw_object_clouds(self) -> None:
        """Grounded object clouds, each under its own node so it can follow the gripper."""
        raw = self.grounding.raw if self.grounding else None
        objects = getattr(raw, "objects", {}) or {}
        for name, obj in objects.items() if isinstance(objects, dict) else []:
            cloud = getattr(obj, "cloud", None)
            if cloud is None or len(cloud) == 0:
                continue
            cols = getattr(obj, "colors", None)
            cols = cols if cols is not None else np.full((len(cloud), 3), 200, np.uint8)
            keep = dense_mask(np.asarray(cloud, np.float64))  # drop depth-noise speckles around the object
            cloud, cols = np.asarray(cloud)[keep], np.asarray(cols)[keep]
            self.object_nodes[name] = self.ctx.client.scene.add_point_cloud(
                f"/preview/{safe_name(name)}",
                np.asarray(cloud, np.float32),
                np.asarray(cols, np.uint8),
                point_size=0.003,
            )

    # ------------------------------------------------------------------ playback

    def _start_player(self) -> None:
        if self._play_thread is not None and self._play_thread.is_alive():
            return
        ctx = self.ctx

        def loop() -> None:
            last = time.perf_counter()
            while ctx.client.client_id in ctx.app.sessions and self.trajectory is not None:
                time.sleep(1 / 30)
                now = time.perf_counter()
                if ctx.state.playing:
                    t_end = float(self.trajectory.t[-1])
                    t = ctx.state.preview_time + (now - last)
                    if t > t_end:
                        t = t_end
                        ctx.state.playing = False
                    ctx.guarded("Preview", self.show_time, t)
                    self.time_sl.value = round(t, 3)
                last = now

        self._play_thread = threading.Thread(target=loop, daemon=True, name=f"gta-play-{ctx.client.client_id}")
        self._play_thread.start()

    def _toggle_play(self) -> None:
        state = self.ctx.state
        if self.trajectory is None:
            raise GTAError("run the rollout first")
        if not state.playing and state.preview_time >= float(self.trajectory.t[-1]) - 1e-6:
            state.preview_time = 0.0
        state.playing = not state.playing
        self._start_player()

    def show_time(self, t: float) -> None:
        """Pose the robot and the carried objects at time t, seconds."""
        self.ctx.state.preview_time = float(t)
        traj = self.trajectory
        if traj is None or self.cell.view is None:
            return
        ts = np.asarray(traj.t, dtype=float)
        i = int(np.clip(np.searchsorted(ts, t), 0, len(ts) - 1))
        grip = getattr(traj, "gripper", None)
        self.cell.pose(np.asarray(traj.q[i], dtype=np.float64), float(grip[i]) if grip is not None else 0.0)
        self._move_time_line(float(t))
        for name, poses in (getattr(traj, "objects", {}) or {}).items():
            h = self.object_nodes.get(name)
            if h is not None:
                T = np.asarray(poses[i])
                self.tool_moved = max(self.tool_moved, float(np.linalg.norm(T[:3, 3])))
                h.wxyz = scene_views.rot_to_wxyz(T[:3, :3])
                h.position = tuple(float(x) for x in T[:3, 3])
        self.frames_shown += 1
        self.ctx.update_probe()

    def probe(self) -> dict[str, Any]:
        state = self.ctx.state
        return {
            "preview_time": state.preview_time,
            "preview_frames": self.frames_shown,
            "playing": state.playing,
            "tool_moved": self.tool_moved,
            "plots": sum(1 for h in self.plots if h.visible),
            "jumps": self.jumps,
            "cell_visible": self.cell.visible,
            **self.cell.probe(),
        }
