"""Shared fixtures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gta_core.scene import Camera

ROOT = Path(__file__).resolve().parents[1]
REALDATA = ROOT.parent / "shared" / "realdata"
SAMPLE_DATA = ROOT / "sample_data"


@pytest.fixture(scope="session")
def realdata() -> Path:
    if not REALDATA.is_dir():
        pytest.skip("../shared/realdata is not present")
    return REALDATA


def top_camera(height: float = 0.45) -> Camera:
    """A 640x480 camera ``height`` metres above the table at (0.4, 0), looking straight down."""
    K = np.array([[430.0, 0, 319.5], [0, 430.0, 239.5], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking straight down at the table
    T[:3, 3] = [0.4, 0.0, height]
    return Camera(640, 480, K, 0.001, T)
