"""principal_direction(min_height=...): a thin object lying on the table, measured without the table."""

from __future__ import annotations

import numpy as np

from gta_core.grounding import principal_direction
from gta_core.scene import Camera, Frame


def _top_down_frame_with_rod(direction_deg: float) -> Frame:
    """A camera 0.4 m above the table z = 0 looking down; a 10 mm-high, 8 mm-wide rod along ``direction_deg``."""
    w, h = 320, 240
    K = np.array([[300.0, 0, w / 2], [0, 300.0, h / 2], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # camera z points down
    T[:3, 3] = [0.4, 0.0, 0.4]
    cam = Camera(w, h, K, 0.0001, T)
    v, u = np.mgrid[0:h, 0:w]
    rays = cam.camera_to_world(cam.backproject(np.stack([u.ravel(), v.ravel()], 1), np.ones(u.size))) - cam.position
    t = -cam.position[2] / rays[:, 2]
    ground = cam.position + rays * t[:, None]
    d = np.deg2rad(direction_deg)
    axis = np.array([np.cos(d), np.sin(d)])
    rel = ground[:, :2] - np.array([0.4, 0.0])
    along, across = rel @ axis, rel @ np.array([-axis[1], axis[0]])
    on_rod = (np.abs(along) < 0.04) & (np.abs(across) < 0.004)
    z = np.where(on_rod, 0.4 - 0.010, 0.4)  # the rod's top is 10 mm above the table
    # depth along the optical axis = distance down from the camera for this top-down view
    return Frame(np.zeros((h, w, 3), np.uint8), cam, z.reshape(h, w).astype(np.float32))


def test_min_height_ignores_the_table_and_finds_the_rod_axis() -> None:
    for deg in (0.0, 30.0, 75.0):
        frame = _top_down_frame_with_rod(deg)
        point = np.array([0.4, 0.0, 0.010])
        ax = principal_direction(
            frame,
            point,
            radius=0.03,
            min_height=0.005,
            toward=np.array([np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg)), 0.0]),
        )
        expect = np.array([np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg)), 0.0])
        angle = np.degrees(np.arccos(np.clip(ax.vector @ expect, -1, 1)))
        assert angle < 1.0, (deg, angle)


def test_table_noise_that_passes_the_height_cut_does_not_turn_the_axis() -> None:
    """Scattered table pixels on one side of a rod whose depth noise lifts them past ``min_height`` (one in
    ten) are isolated: dropped, the rod's axis stands (6.3 deg off with them)."""
    frame = _top_down_frame_with_rod(30.0)
    rng = np.random.default_rng(3)
    z = frame.depth.copy()
    v, _ = np.mgrid[: z.shape[0], : z.shape[1]]
    lifted = (z > 0.399) & (v < z.shape[0] // 2) & (rng.random(z.shape) < 0.1)
    z[lifted] -= rng.uniform(0.006, 0.009, int(lifted.sum())).astype(np.float32)
    noisy = Frame(frame.color, frame.camera, z)
    expect = np.array([np.cos(np.deg2rad(30.0)), np.sin(np.deg2rad(30.0)), 0.0])
    ax = principal_direction(noisy, np.array([0.4, 0.0, 0.010]), radius=0.05, min_height=0.005, toward=expect)
    assert np.degrees(np.arccos(np.clip(ax.vector @ expect, -1, 1))) < 2.0
