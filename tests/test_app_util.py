"""Small synthetic frames for the app tests (and a check that they load)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from gta_core.scene import load_frame


def make_frame_dir(
    path: Path,
    centre: tuple[float, float] = (0.40, 0.18),
    yaw: float = 0.0,
    size: tuple[int, int] = (160, 120),
    depth: bool = True,
    seed: int = 0,
) -> Path:
    """Write a top-down RGB-D frame of a long box (a 'tool') lying on a table at z = 0.

    The camera is 0.35 m above ``centre`` looking straight down; the box is 0.16 x 0.04 x 0.02 m,
    coloured with a gradient along its length so that features differ from end to end.
    """
    w, h = size
    f = 1.3 * w
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    R = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    C = np.array([centre[0], centre[1], 0.35])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = C
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / f, (v - K[1, 2]) / f, np.ones_like(u)], axis=-1) @ R.T
    top = 0.02
    t_top = (top - C[2]) / rays[..., 2]
    p_top = C + t_top[..., None] * rays
    c, s = np.cos(yaw), np.sin(yaw)
    rel = p_top[..., :2] - np.array(centre)
    along = rel[..., 0] * c + rel[..., 1] * s
    across = -rel[..., 0] * s + rel[..., 1] * c
    on_box = (np.abs(along) < 0.08) & (np.abs(across) < 0.02)
    t_table = (0.0 - C[2]) / rays[..., 2]
    z = np.where(on_box, t_top, t_table)
    rng = np.random.default_rng(seed)
    color = np.zeros((h, w, 3), np.uint8)
    color[...] = (150, 130, 105)
    color = np.clip(color + rng.normal(0, 6, color.shape), 0, 255).astype(np.uint8)
    g = np.clip((along + 0.08) / 0.16, 0, 1)
    box_rgb = np.stack([40 + 200 * g, 60 + 80 * (1 - g), 200 - 150 * g], axis=-1)
    color[on_box] = box_rgb[on_box].astype(np.uint8)
    path.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path / "color.png"), cv2.cvtColor(color, cv2.COLOR_RGB2BGR))
    if depth:
        cv2.imwrite(str(path / "depth.png"), np.round(z * 1000).astype(np.uint16))
    cam = {"width": w, "height": h, "K": K.tolist(), "depth_scale": 0.001, "T_world_camera": T.tolist()}
    (path / "camera.json").write_text(json.dumps(cam))
    # Keypoints at the two ends and the middle of the box (projected).
    ends = {
        "handle": (centre[0] - 0.06 * c, centre[1] - 0.06 * s),
        "neck": (centre[0], centre[1]),
        "tip": (centre[0] + 0.06 * c, centre[1] + 0.06 * s),
    }
    kps = {}
    Tinv = np.linalg.inv(T)
    for name, (x, y) in ends.items():
        pc = Tinv[:3, :3] @ np.array([x, y, top]) + Tinv[:3, 3]
        kps[name] = {"pixel": [float(K[0, 0] * pc[0] / pc[2] + K[0, 2]), float(K[1, 1] * pc[1] / pc[2] + K[1, 2])]}
    (path / "keypoints.json").write_text(json.dumps({"keypoints": kps}))
    return path


def test_synthetic_frame_loads_with_box_on_table(tmp_path: Path) -> None:
    d = make_frame_dir(tmp_path / "f")
    fr = load_frame(d)
    pts, cols, px = fr.point_cloud()
    assert pts.shape[0] == 160 * 120
    assert np.isclose(pts[:, 2].min(), 0.0, atol=2e-3) and np.isclose(pts[:, 2].max(), 0.02, atol=2e-3)
    kp = json.loads((d / "keypoints.json").read_text())["keypoints"]["neck"]["pixel"]
    assert np.allclose(kp, [79.5, 59.5], atol=0.5)
