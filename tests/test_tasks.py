"""Task YAML: schema errors that name file/field/fix, grounding end to end, GroundedTask JSON."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import numpy as np
import pytest

from gta_core.errors import SchemaError
from gta_core.scene import Camera, Frame, save_frame, save_keypoints
from gta_core.skills.controllers import AxisAlign, ForceAlign, PosAlign, PosWaypoint
from gta_core.skills.grounded import GroundedTask
from gta_core.skills.tasks import ground_task, load_task, parse_task
from tests.fakes import ColourBackbone

H, W, F, Z = 120, 160, 150.0, 0.6
CAM_T = np.array([[1, 0, 0, 0.4], [0, -1, 0, 0.0], [0, 0, -1, Z], [0, 0, 0, 1.0]])  # looking straight down
# world points (on 1 cm tall patches) and colours of each keypoint
KPS = {
    "spatula": {"handle": (0.30, 0.15), "neck": (0.38, 0.15), "tip": (0.46, 0.15)},
    "pan": {"center": (0.42, -0.10), "handle": (0.28, -0.10), "rim": (0.34, -0.10)},
}
COLORS = [(255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 0), (255, 0, 255), (0, 255, 255)]


def _pixel(x: float, y: float, z: float = 0.01) -> tuple[float, float]:
    cam = Camera(W, H, np.array([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1]]), 0.001, CAM_T)
    uv, _ = cam.project(np.array([[x, y, z]]))
    return float(uv[0, 0]), float(uv[0, 1])


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("scene")
    K = np.array([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1]])
    color = np.full((H, W, 3), 90, np.uint8)
    depth = np.full((H, W), Z, np.float32)
    k = 0
    for obj, kps in KPS.items():
        pix = {}
        for name, (x, y) in kps.items():
            u, v = _pixel(x, y)
            ui, vi = int(round(u)), int(round(v))
            color[vi - 2 : vi + 3, ui - 2 : ui + 3] = COLORS[k]
            pix[name] = [u, v]
            k += 1
        # a raised slab under each object, so normals and clouds exist
        us = [p[0] for p in pix.values()]
        vs = [p[1] for p in pix.values()]
        depth[int(min(vs)) - 8 : int(max(vs)) + 9, int(min(us)) - 8 : int(max(us)) + 9] = Z - 0.01
        save_keypoints(root / f"{obj}_kps.json", pix)
    save_frame(Frame(color, Camera(W, H, K, 0.0001, CAM_T), depth, "scene"), root / "frame")
    return root


TASK = """
name: mini
description: a small scraping task
objects:
  spatula: {class: spatula, role: tool, reference: {frame: frame, keypoints: spatula_kps.json}, target: frame}
  pan: {class: pan, role: target, reference: {frame: frame, keypoints: pan_kps.json}, target: frame}
axes:
  world.gravity: {global: [0, 0, -2]}
  spatula.tip_dir: {from_keypoints: [neck, tip]}
  pan.surface_normal: {normal_at: center, radius: 0.02}
  pan.into: {axis: surface_normal, negate: true}
  pan.scrape_dir: {from_keypoints: [handle, center], project_onto: surface_normal}
  pan.tilted_scrape: {global: [1, 0, -1]}
  pan.side: {cross: [surface_normal, scrape_dir]}
steps:
  - name: pregrasp
    controllers:
      - AxisAlign: {a1: gripper.z, a2: world.down}
      - AxisAlign: {a1: gripper.x, a2: spatula.tip_dir}
      - PosAlign: {g1: gripper.tcp, g2: spatula.handle, theta: 0.08, alpha: world.up}
  - name: grasp
    controllers:
      - PosAlign: {g1: gripper.tcp, g2: spatula.handle}
    grasp: {object: spatula, at: handle}
  - name: align
    controllers:
      - AxisAlign: {a1: spatula.tip_dir, a2: pan.into, theta: [0, 0, 45], ref: pan.scrape_dir}
      - AxisAlign: {a1: gripper.y, a2: pan.scrape_dir}
      - PosAlign: {g1: spatula.tip, g2: pan.center, theta: 0.02, alpha: world.up}
    termination: {converged: {position: 0.004, rotation: 2}, timeout: 15}
  - name: scrape
    controllers:
      - ForceAlign: {a1: pan.into, theta: 5, at: spatula.tip}
      - PosWaypoint: {g1: spatula.tip, g2: pan.center, alpha: pan.tilted_scrape, theta: [0.0, 0.03]}
      - PosWaypoint: {g1: spatula.tip, g2: pan.center, alpha: pan.surface_normal, theta: [0.01]}
      - AxisAlign: {a1: spatula.tip_dir, a2: pan.into, theta: [0, 0, 45], ref: pan.scrape_dir}
    contact: {tool_point: spatula.tip, surface_point: pan.center, surface_normal: pan.surface_normal, stiffness: 3000}
    termination: {force: {tolerance: 0.15}, waypoints: true, timeout: 10}
    release: true
"""


def write_task(root: Path, text: str, name: str = "task.yaml") -> Path:
    p = root / name
    p.write_text(textwrap.dedent(text))
    return p


def test_load_valid_task(scene):
    t = load_task(write_task(scene, TASK))
    assert t.name == "mini" and [s.name for s in t.steps] == ["pregrasp", "grasp", "align", "scrape"]
    assert t.objects["spatula"].keypoint_names == ["handle", "neck", "tip"]
    assert t.steps[2].controllers[0].type == "AxisAlign"
    assert t.steps[1].grasp == {"object": "spatula", "at": "handle"}


def _mutate(old: str, new: str) -> str:
    assert old in TASK, old
    return TASK.replace(old, new, 1)


@pytest.mark.parametrize(
    "old, new, field, fix",
    [
        (
            "g2: pan.center, theta: 0.02",
            "g2: pan.centre, theta: 0.02",
            "steps[2].controllers[2].PosAlign.g2",
            "unknown keypoint 'centre' for object pan; known: center, handle, rim",
        ),
        (
            "from_keypoints: [neck, tip]",
            "from_keypoints: [neck, tipp]",
            "axes.spatula.tip_dir.from_keypoints[1]",
            "unknown keypoint 'tipp' for object spatula; known: handle, neck, tip",
        ),
        (
            "a2: pan.into, theta: [0, 0, 45], ref: pan.scrape_dir}\n      - AxisAlign: {a1: gripper.y",
            "a2: pan.surfac_dir, theta: [0, 0, 45], ref: pan.scrape_dir}\n      - AxisAlign: {a1: gripper.y",
            "steps[2].controllers[0].AxisAlign.a2",
            "unknown axis 'pan.surfac_dir'",
        ),
        (
            "- PosAlign: {g1: gripper.tcp, g2: spatula.handle}",
            "- PosAlgn: {g1: gripper.tcp, g2: spatula.handle}",
            "steps[1].controllers[0].PosAlgn",
            "expected one of PosAlign, PosWaypoint, AxisAlign, ForceAlign",
        ),
        ("role: target", "role: receiver", "objects.pan.role", "expected one of tool, target"),
        (
            "theta: [0, 0, 45], ref: pan.scrape_dir}\n      - AxisAlign",
            "theta: [0, 45], ref: pan.scrape_dir}\n      - AxisAlign",
            "steps[2].controllers[0].AxisAlign.theta",
            "expected a list of 3 numbers",
        ),
        (
            "ForceAlign: {a1: pan.into, theta: 5,",
            "ForceAlign: {a1: pan.into, theta: -5,",
            "steps[3].controllers[0].ForceAlign.theta",
            "positive",
        ),
        (
            "ForceAlign: {a1: pan.into, theta: 5,",
            "ForceAlign: {a1: pan.into, thetta: 5,",
            "steps[3].controllers[0].ForceAlign",
            "missing field 'theta'",
        ),
        (
            "{g1: gripper.tcp, g2: spatula.handle, theta: 0.08",
            "{g1: spatula.tip, g2: spatula.handle, theta: 0.08",
            "steps[0].controllers[2].PosAlign.g1",
            "moves only once 'spatula' is grasped",
        ),
        (
            "grasp: {object: spatula, at: handle}",
            "grasp: {object: pan, at: handle}",
            "steps[1].grasp.object",
            "only tools can be grasped",
        ),
        (
            "termination: {force: {tolerance: 0.15}",
            "termination: {forces: {tolerance: 0.15}",
            "steps[3].termination.forces",
            "expected one of converged, force, waypoints, timeout",
        ),
        ("    contact: {tool_point", "    contactt: {tool_point", "steps[3].contactt", "unknown field 'contactt'"),
        ("keypoints: pan_kps.json}", "keypoints: nope.json}", "objects.pan.reference.keypoints", "does not exist"),
        ("theta: [0.0, 0.03]}", "theta: [0.0, [0, 0, 1]]}", "steps[3].controllers[1].PosWaypoint.theta", "mix"),
    ],
)
def test_schema_errors_name_file_field_and_fix(scene, old, new, field, fix):
    p = write_task(scene, _mutate(old, new), "bad.yaml")
    with pytest.raises(SchemaError) as e:
        load_task(p)
    msg = str(e.value)
    assert str(p) in msg and field in msg and fix in msg, msg


def test_schema_error_bad_yaml_and_top_level(scene):
    p = write_task(scene, "name: [unclosed\n", "broken.yaml")
    with pytest.raises(SchemaError, match=r"broken\.yaml: not valid YAML at line"):
        load_task(p)
    with pytest.raises(SchemaError, match="missing field 'steps'"):
        parse_task({"name": "x", "objects": {}}, scene / "t.yaml")
    with pytest.raises(SchemaError, match="no such file"):
        load_task(scene / "missing.yaml")
    p = write_task(scene, "!!python/object/apply:os.system ['true']\n", "unsafe.yaml")
    with pytest.raises(SchemaError, match="not valid YAML"):
        load_task(p)


def test_ground_task_end_to_end(scene):
    g = ground_task(write_task(scene, TASK), backbone=ColourBackbone(), progress=False)
    assert g.backbone == "colour"
    for obj, kps in KPS.items():
        for name, (x, y) in kps.items():
            np.testing.assert_allclose(g.objects[obj].keypoints[name].point, [x, y, 0.01], atol=2e-3)
    o = g.objects["pan"]
    np.testing.assert_allclose(o.axes["surface_normal"].vector, [0, 0, 1], atol=1e-3)
    np.testing.assert_allclose(o.axes["into"].vector, [0, 0, -1], atol=1e-3)
    np.testing.assert_allclose(o.axes["scrape_dir"].vector, [1, 0, 0], atol=1e-2)
    np.testing.assert_allclose(o.axes["side"].vector, [0, 1, 0], atol=1e-2)
    assert "keypoints:pan.handle->pan.center" in o.axes["scrape_dir"].provenance
    np.testing.assert_allclose(g.world_axes["world.gravity"].vector, [0, 0, -1])
    assert 0 < len(o.cloud) <= 5000 and o.cloud.dtype == np.float32 and o.colors.dtype == np.uint8

    align = g.steps[2]
    assert [c.type for c in align.rotational] == ["AxisAlign", "AxisAlign"]
    assert [c.type for c in align.translational] == ["PosAlign"]
    t0, t1 = (c.fixed_axes["a2"] for c in align.rotational)
    np.testing.assert_allclose(t0, [np.sqrt(0.5), 0, -np.sqrt(0.5)], atol=2e-2)  # 45 deg from 'into' toward scrape
    assert abs(t0 @ t1) < 1e-9  # the lower target is projected orthogonal to the higher one
    assert align.controllers[0].tolerance == 2.0 and align.controllers[2].tolerance == 0.004

    scrape = g.steps[3]
    fa = scrape.controllers[0]
    assert isinstance(fa, ForceAlign) and fa.tolerance == 0.15
    wp = scrape.controllers[1]
    assert isinstance(wp, PosWaypoint)
    np.testing.assert_allclose(
        wp.fixed_axes["alpha"], [1, 0, 0], atol=2e-2
    )  # tilted scrape made orthogonal to the push
    assert len(wp.null_axes) == 1 and wp.rows(g.world_state(), 0.01).A.shape == (2, 6)
    # the second waypoint list along the surface normal is parallel to the force axis: dropped, reported
    assert len(scrape.controllers) == 3 and len(scrape.dropped) == 1
    assert any("PosWaypoint (priority 2)" in w and "dropped" in w for w in g.warnings)
    assert scrape.contact["stiffness"] == 3000 and scrape.release
    np.testing.assert_allclose(scrape.contact["normal"], [0, 0, 1], atol=1e-3)
    assert g.steps[1].grasp["point"] == pytest.approx([0.30, 0.15, 0.01], abs=2e-3)

    rows = g.summary()
    assert {r["step"] for r in rows} == {"pregrasp", "grasp", "align", "scrape"}
    assert any(r["type"] == "dropped" for r in rows)
    assert "ForceAlign" in g.summary_text()


def test_grounded_task_json_round_trip(scene):
    g = ground_task(write_task(scene, TASK), backbone=ColourBackbone(), progress=False)
    text = json.dumps(g.to_json(), allow_nan=False)
    back = GroundedTask.from_json(json.loads(text))
    _assert_same(back.to_json(), json.loads(text))
    assert isinstance(back.steps[2].controllers[0], AxisAlign)
    assert isinstance(back.steps[0].controllers[2], PosAlign)
    s = back.world_state(np.eye(4))
    for a, b in zip(g.steps[3].controllers, back.steps[3].controllers, strict=True):
        a.reset()
        b.reset()
        ra, rb = a.rows(g.world_state(np.eye(4)), 0.01), b.rows(s, 0.01)
        np.testing.assert_allclose(ra.A, rb.A)
        np.testing.assert_allclose(ra.b, rb.b)


def _assert_same(x, y, path="task"):
    """Equal structure and strings; numbers equal to 1e-12 (unit axes are renormalised on load)."""
    if isinstance(x, dict):
        assert set(x) == set(y), path
        for k in x:
            _assert_same(x[k], y[k], f"{path}.{k}")
    elif isinstance(x, list):
        assert isinstance(y, list) and len(x) == len(y), path
        for i, (a, b) in enumerate(zip(x, y, strict=True)):
            _assert_same(a, b, f"{path}[{i}]")
    elif isinstance(x, float) and not isinstance(x, bool):
        assert y == pytest.approx(x, abs=1e-12), path
    else:
        assert x == y, path


def test_step_done_semantics(scene):
    g = ground_task(write_task(scene, TASK), backbone=ColourBackbone(), progress=False)
    step = g.steps[1]  # PosAlign gripper.tcp -> spatula.handle, converged by default
    T = np.eye(4)
    T[:3, 3] = g.objects["spatula"].keypoints["handle"].point
    assert step.done(g.world_state(T))
    T[2, 3] += 0.05
    assert not step.done(g.world_state(T))


def test_targets_override_and_unknown(scene):
    with pytest.raises(SchemaError, match="unknown object 'spatul'"):
        ground_task(
            write_task(scene, TASK), targets={"spatul": scene / "frame"}, backbone=ColourBackbone(), progress=False
        )
