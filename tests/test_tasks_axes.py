"""Task YAML axis kinds measured on the target (support plane, principal direction with a sign and a height
cut) and skills that bring their own axes."""

from __future__ import annotations

import numpy as np
import pytest

from gta_core.errors import SchemaError
from gta_core.skills.tasks import ground_task, load_task
from tests.fakes import ColourBackbone
from tests.test_tasks import TASK, scene, write_task  # noqa: F401  (scene is a fixture)

EXTRA = """  pan.up: {support_at: center, radius: 0.15}
  pan.length: {principal_at: [handle, center], toward: [handle, center], radius: 0.05, min_height: 0.005}
  pan.back: {principal_at: center, toward: [center, handle], radius: 0.05, min_height: 0.005}
"""


def _task(extra: str = EXTRA) -> str:
    anchor = "  pan.side: {cross: [surface_normal, scrape_dir]}\n"
    assert anchor in TASK
    return TASK.replace(anchor, anchor + extra, 1)


def test_support_and_principal_axes_ground_in_a_task(scene):  # noqa: F811
    t = load_task(write_task(scene, _task()))
    length = t.axes["pan.length"]
    assert length.args == ["pan.handle", "pan.center"] and length.toward == ("pan.handle", "pan.center")
    assert length.min_height == 0.005 and t.axes["pan.up"].kind == "support_at"
    g = ground_task(t, backbone=ColourBackbone(), progress=False)
    o = g.objects["pan"]
    np.testing.assert_allclose(o.axes["up"].vector, [0, 0, 1], atol=1e-3)  # the table, toward the camera
    assert o.axes["up"].provenance.startswith("support@pan.center")
    # The raised slab under the pan's keypoints runs along x; the sign follows handle -> center.
    np.testing.assert_allclose(o.axes["length"].vector, [1, 0, 0], atol=0.05)
    assert o.axes["length"].provenance.startswith("principal@mid(pan.handle,pan.center)")
    np.testing.assert_allclose(o.axes["back"].vector, [-1, 0, 0], atol=0.05)


@pytest.mark.parametrize(
    "extra, field, fix",
    [
        (
            "  pan.a: {normal_at: center, toward: [handle, center]}\n",
            "axes.pan.a.toward",
            "only applies to principal_at",
        ),
        ("  pan.a: {support_at: center, min_height: 0.01}\n", "axes.pan.a.min_height", "only applies"),
        ("  pan.a: {principal_at: [center]}\n", "axes.pan.a.principal_at", "a keypoint or two"),
        ("  pan.a: {principal_at: center, toward: [center, center]}\n", "axes.pan.a.toward", "the same"),
        ("  pan.a: {principal_at: center, toward: [center, lid]}\n", "axes.pan.a.toward[1]", "unknown keypoint 'lid'"),
        ("  pan.a: {from_keypoints: [handle, center], radius: 0.1}\n", "axes.pan.a.radius", "radius only applies"),
    ],
)
def test_new_axis_options_are_checked(scene, extra, field, fix):  # noqa: F811
    with pytest.raises(SchemaError) as e:
        load_task(write_task(scene, _task(extra)))
    assert field in str(e.value) and fix in str(e.value)


SKILL = """
skill: scrape
roles: [tool, surface]
axes:
  tool.blade: {from_keypoints: [neck, tip]}
  surface.normal: {normal_at: center, radius: 0.02}
steps:
  - name: touch
    controllers:
      - AxisAlign: {a1: gripper.z, a2: surface.normal}
      - PosAlign: {g1: gripper.tcp, g2: surface.center}
"""


def test_a_skill_brings_its_axes_into_the_task(scene):  # noqa: F811
    write_task(scene, SKILL, "scrape_skill.yaml")
    text = TASK.replace("steps:\n", "steps:\n  - {use: scrape_skill.yaml, bind: {tool: spatula, surface: pan}}\n", 1)
    t = load_task(write_task(scene, text, "uses_skill.yaml"))
    assert t.axes["spatula.blade"].args == ["spatula.neck", "spatula.tip"]
    assert t.axes["pan.normal"].kind == "normal_at" and t.steps[0].name == "scrape.touch"
    g = ground_task(t, backbone=ColourBackbone(), progress=False)
    np.testing.assert_allclose(g.objects["pan"].axes["normal"].vector, [0, 0, 1], atol=1e-3)
    # A task axis of the same name must agree with the skill's.
    clash = text.replace("  pan.side:", "  pan.normal: {normal_at: center, radius: 0.05}\n  pan.side:", 1)
    with pytest.raises(SchemaError, match="also defined, differently, by a skill"):
        load_task(write_task(scene, clash, "clash.yaml"))
    bad = SKILL.replace("surface.normal:", "other.normal:")
    write_task(scene, bad, "scrape_skill.yaml")
    with pytest.raises(SchemaError, match="a skill's axes are '<role>.<axis>'"):
        load_task(write_task(scene, text, "uses_skill.yaml"))


def test_a_target_choice_warning_reaches_the_task_warnings(scene, monkeypatch):  # noqa: F811
    """What the target choice says (a close call between two objects) is in the grounded task's warnings, named
    by its object, for `gta preview` and the app's grounding panel to show."""
    import gta_core.correspondence as C
    from gta_core.correspondence.objects import ObjectChoice

    real = C.transfer

    def transfer(*a, **k):
        tr = real(*a, **k)
        tr.target_object = ObjectChoice(0, "best match", score=0.5, runner_up=(1, 0.49), warnings=["a close call"])
        return tr

    monkeypatch.setattr(C, "transfer", transfer)
    g = ground_task(load_task(write_task(scene, _task())), backbone=ColourBackbone(), progress=False)
    assert "pan: a close call" in g.warnings
