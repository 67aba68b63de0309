"""Contact models (plane, local cloud), the contact-onset integral reset and the held force phase."""

from __future__ import annotations

import numpy as np
import pytest

from gta_core.errors import NoSolutionFound, RobotError
from gta_core.robot.contact import CloudContact, ContactSpec, PlaneContact
from gta_core.robot.qp import QPConfig, _solve
from gta_core.robot.rollout import RolloutConfig, RolloutObject, RolloutStep, rollout
from gta_core.skills.controllers import AxisAlign, ForceAlign, PosAlign

RNG = np.random.default_rng(0)


def _table_cloud(z: float = 0.0, noise: float = 0.0, half: float = 0.05, center=(0.42, -0.06)) -> np.ndarray:
    g = np.linspace(-half, half, 41)
    xx, yy = np.meshgrid(g + center[0], g + center[1])
    zz = z + noise * RNG.standard_normal(xx.shape)
    return np.stack([xx.ravel(), yy.ravel(), zz.ravel()], axis=1)


def test_cloud_contact_on_a_flat_cloud_matches_the_plane():
    spec = ContactSpec("t", [0.42, -0.06, 0.01], [0, 0, 1], 2000.0, 30.0, object="pan")
    plane = PlaneContact(spec)
    cloud = CloudContact(spec, _table_cloud(0.01))
    for p in ([0.42, -0.06, 0.008], [0.45, -0.03, 0.0095], [0.40, -0.08, 0.02]):
        assert cloud.penetration(p) == pytest.approx(plane.penetration(p), abs=1e-9)
        np.testing.assert_allclose(cloud.force(p, [0, 0, -0.01]), plane.force(p, [0, 0, -0.01]), atol=1e-6)
    assert cloud.fallbacks == 0


def test_cloud_contact_follows_the_local_surface_not_the_grounded_plane():
    spec = ContactSpec("t", [0.42, -0.06, 0.0], [0, 0, 1], 2000.0, 0.0, object="pan")
    step = _table_cloud(0.0)
    step[step[:, 0] > 0.44, 2] = 0.003  # a 3 mm ledge the plane does not know about
    c = CloudContact(spec, step, radius=0.003)
    assert c.penetration([0.47, -0.06, 0.002]) == pytest.approx(0.001, abs=2e-4)  # 1 mm into the ledge
    assert PlaneContact(spec).penetration([0.47, -0.06, 0.002]) < 0  # the plane sees no contact
    # tilted patch: the force follows the local normal
    x = step[:, 0] - 0.42
    tilted = step.copy()
    tilted[:, 2] = 0.2 * x
    ct = CloudContact(spec, tilted)
    _, n = ct.local_surface([0.42, -0.06, 0.0])
    np.testing.assert_allclose(n, np.array([-0.2, 0, 1]) / np.hypot(0.2, 1), atol=1e-6)


def test_cloud_contact_off_the_cloud_falls_back_to_the_plane_and_rejects_empty_clouds():
    spec = ContactSpec("t", [0.42, -0.06, 0.0], [0, 0, 1], 2000.0, 0.0, object="pan")
    c = CloudContact(spec, _table_cloud(0.002, half=0.01))
    assert c.penetration([0.8, 0.5, -0.001]) == pytest.approx(0.001)
    assert c.fallbacks == 1
    with pytest.raises(RobotError, match="finite points"):
        CloudContact(spec, np.full((20, 3), np.nan))


def test_daqp_direct_raises_typed_errors():
    with pytest.raises(NoSolutionFound, match="empty"):
        _solve(np.eye(2), np.zeros(2), "daqp", None, np.array([1.0, 0.0]), np.array([0.0, 1.0]))
    x = _solve(np.eye(2), -np.ones(2), "daqp", None, -0.5 * np.ones(2), 0.5 * np.ones(2))
    np.testing.assert_allclose(x, [0.5, 0.5], atol=1e-9)
    with pytest.raises(RobotError, match="contact_surface"):
        RolloutConfig(contact_surface="mesh")
    assert QPConfig().solver == "daqp"


def _press_world(kp: float, ki: float, surface: str, noise: float = 0.0):
    pan = RolloutObject("pan", {"center": np.array([0.42, -0.06, 0.0])}, {}, _table_cloud(0.0, noise))
    tool = RolloutObject("tool", {}, {})
    spec = ContactSpec("gripper.tcp", [0.42, -0.06, 0.0], [0, 0, 1], 2000.0, 30.0, object="pan")
    steps = [
        RolloutStep(
            "above",
            [PosAlign("gripper.tcp", "pan.center", theta=0.02, alpha="world.z"), AxisAlign("gripper.z", "world.down")],
        ),
        RolloutStep(
            "press",
            [
                ForceAlign("world.down", 5.0, kp=kp, ki=ki),
                AxisAlign("gripper.z", "world.down", priority=1),
                PosAlign("gripper.tcp", "pan.center", priority=2),
            ],
            contact=spec,
        ),
    ]
    return steps, [pan, tool]


@pytest.mark.parametrize("surface", ["plane", "cloud"])
def test_press_holds_the_force_for_the_hold_window(surface):
    steps, objs = _press_world(0.004, 0.002, surface, noise=0.0003 if surface == "cloud" else 0.0)
    tr = rollout(steps, objs, config=RolloutConfig(contact_surface=surface), world_axes={"world.down": [0, 0, -1]})
    assert tr.success, [(s.name, s.reason) for s in tr.steps]
    press = tr.steps[1]
    n_hold = int(round(RolloutConfig().force_hold / tr.dt))
    assert len(press.force) > n_hold
    assert press.force_hold_error <= 0.08  # held with margin inside the 15% band
    assert np.all(np.abs(np.array(press.force[-n_hold:]) - 5.0) <= 0.1 * 5.0)  # the done band all through the hold


def test_contact_onset_reset_removes_the_approach_windup():
    over = {}
    for reset in (False, True):
        steps, objs = _press_world(0.004, 0.002, "plane")
        cfg = RolloutConfig(reset_force_integral_on_contact=reset, force_hold=1.0)
        tr = rollout(steps, objs, config=cfg, world_axes={"world.down": [0, 0, -1]})
        over[reset] = max(tr.steps[1].force) / 5.0 - 1.0
    assert over[True] < 0.08 < over[False]
