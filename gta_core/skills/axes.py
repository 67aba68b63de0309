"""Grounding one axis definition of a lifted task or skill (:class:`~gta_core.skills.task_schema.AxisSpec`).

The axis kinds, one definition each (see :mod:`gta_core.skills.task_schema` for the YAML):

- ``global``: a fixed world direction;
- ``from_keypoints: [a, b]``: ``unit(b - a)``;
- ``normal_at: k``: the PCA surface normal of the target's points within ``radius`` of ``k``, toward the camera;
- ``support_at: k``: the normal of the dominant plane (RANSAC) within ``radius`` of ``k``: what the object
  stands on, when ``radius`` reaches past it;
- ``principal_at: k`` or ``[a, b]`` (centred mid-way): the largest-variance direction of the points within
  ``radius``, signed along ``toward: [a, b]``, above ``min_height`` when given;
- ``axis: other``: a copy; ``cross: [x, y]``: ``unit(x x y)``;

and on any of them ``project_onto: n`` (onto the plane normal to ``n``) and ``negate``.

:func:`ground_axis` grounds a definition and the axes it is built from, given the grounded keypoints;
the task grounding (:func:`gta_core.skills.tasks.ground_task`) and the evaluation both use it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

from gta_core import grounding as gr
from gta_core.errors import GroundingError
from gta_core.scene import Frame
from gta_core.skills.task_schema import AxisSpec

#: Neighbourhood radius (m) of a local-geometry axis that gives none: per kind.
DEFAULT_RADIUS = {"normal_at": 0.02, "principal_at": 0.02, "support_at": 0.15}


def _same(q: str) -> str:
    return q


def ground_axis(
    axes: Mapping[str, AxisSpec],
    name: str,
    point: Callable[[str], np.ndarray],
    frame: Callable[[str], Frame],
    done: dict[str, gr.GroundedAxis],
    label: Callable[[str], str] = _same,
) -> gr.GroundedAxis:
    """Ground axis ``name`` of ``axes`` (qualified names), and first the axes it is built from.

    Args:
        axes: the definitions, by qualified name (``"pan.scrape_dir"``).
        name: the axis to ground.
        point: qualified keypoint name -> its grounded (3,) world point in metres.
        frame: object name -> the target frame its local-geometry axes are measured on.
        done: axes grounded so far, by qualified name (world axes included); ``name`` and the axes it
            needs are added.
        label: how a qualified name reads in provenance and messages (default: as it is).

    Raises:
        GroundingError: a keypoint is missing, an axis is not defined, or the local geometry is degenerate.
    """
    if name in done:
        return done[name]
    if name not in axes:
        raise GroundingError(f"axis '{label(name)}' is not defined")
    spec = axes[name]
    if spec.project_onto is not None:  # the plane first, as a reader computes it
        ground_axis(axes, spec.project_onto, point, frame, done, label)
    a = _ground_kind(axes, spec, point, frame, done, label)
    if spec.project_onto is not None:
        a = gr.project_onto_plane(a, done[spec.project_onto], label(name))
    if spec.negate:
        a = gr.GroundedAxis(label(name), -a.vector, a.origin, f"-({a.provenance})")
    done[name] = a
    return a


def _ground_kind(
    axes: Mapping[str, AxisSpec],
    spec: AxisSpec,
    point: Callable[[str], np.ndarray],
    frame: Callable[[str], Frame],
    done: dict[str, gr.GroundedAxis],
    label: Callable[[str], str],
) -> gr.GroundedAxis:
    nm, args = label(spec.name), spec.args
    if spec.kind == "global":
        return gr.axis_global(nm, args)
    if spec.kind == "from_keypoints":
        return gr.axis_from_keypoints(nm, label(args[0]), point(args[0]), label(args[1]), point(args[1]))
    if spec.kind in DEFAULT_RADIUS:
        radius = spec.radius if spec.radius is not None else DEFAULT_RADIUS[spec.kind]
        at = args[0] if isinstance(args, list) else args
        target = frame(at.partition(".")[0])
        if spec.kind == "normal_at":
            return gr.surface_normal(target, point(args), radius=radius, name=nm, at=label(args))
        if spec.kind == "support_at":
            return gr.support_normal(target, point(args), radius, name=nm, at=label(args))
        if isinstance(args, list):
            centre, where = 0.5 * (point(args[0]) + point(args[1])), f"mid({label(args[0])},{label(args[1])})"
        else:
            centre, where = point(args), label(args)
        sign = None
        if spec.toward is not None:
            a, b = spec.toward
            sign = gr.axis_from_keypoints(f"{nm}.sign", label(a), point(a), label(b), point(b)).vector
        return gr.principal_direction(
            target, centre, radius, name=nm, at=where, toward=sign, min_height=spec.min_height
        )
    if spec.kind == "axis":
        src = ground_axis(axes, args, point, frame, done, label)
        return gr.GroundedAxis(nm, src.vector, src.origin, f"copy of {label(args)}")
    if spec.kind == "cross":
        x = ground_axis(axes, args[0], point, frame, done, label)
        y = ground_axis(axes, args[1], point, frame, done, label)
        return gr.GroundedAxis(nm, np.cross(x.vector, y.vector), x.origin, f"cross({label(args[0])}, {label(args[1])})")
    raise GroundingError(f"axis '{nm}': unknown kind '{spec.kind}'")  # pragma: no cover - the schema checks


def axis_keypoints(axes: Mapping[str, AxisSpec], name: str) -> tuple[str, ...]:
    """Qualified keypoints axis ``name`` is grounded from (through the axes it is built from), in first-use order."""
    spec = axes.get(name)
    if spec is None:
        return ()
    out: list[str] = []
    if spec.kind == "from_keypoints":
        out += list(spec.args)
    elif spec.kind in DEFAULT_RADIUS:
        out += list(spec.args) if isinstance(spec.args, list) else [spec.args]
        out += list(spec.toward or ())
    elif spec.kind == "axis":
        out += axis_keypoints(axes, spec.args)
    elif spec.kind == "cross":
        out += [*axis_keypoints(axes, spec.args[0]), *axis_keypoints(axes, spec.args[1])]
    if spec.project_onto is not None:
        out += axis_keypoints(axes, spec.project_onto)
    return tuple(dict.fromkeys(out))


def axis_text(axes: Mapping[str, AxisSpec], name: str, label: Callable[[str], str] = _same) -> str:
    """A short human-readable form of an axis definition, e.g. ``principal(mid(head,tip), r=3 cm, z>3 mm), head->tip``."""
    spec = axes.get(name)
    if spec is None:
        return label(name)
    a = spec.args
    if spec.kind == "global":
        s = f"[{', '.join(f'{x:g}' for x in a)}]"
    elif spec.kind == "from_keypoints":
        s = f"unit({label(a[1])} - {label(a[0])})"
    elif spec.kind in DEFAULT_RADIUS:
        r = f"r={100 * (spec.radius if spec.radius is not None else DEFAULT_RADIUS[spec.kind]):g} cm"
        if spec.kind == "normal_at":
            s = f"normal({label(a)}, {r})"
        elif spec.kind == "support_at":
            s = f"support({label(a)}, {r})"
        else:
            centre = f"mid({label(a[0])},{label(a[1])})" if isinstance(a, list) else label(a)
            z = f", z>{1000 * spec.min_height:g} mm" if spec.min_height is not None else ""
            sign = f", {label(spec.toward[0])}->{label(spec.toward[1])}" if spec.toward else ""
            s = f"principal({centre}, {r}{z}){sign}"
    elif spec.kind == "axis":
        s = axis_text(axes, a, label)
    else:
        s = f"{axis_text(axes, a[0], label)} x {axis_text(axes, a[1], label)}"
    if spec.project_onto is not None:
        s = f"{s} on the plane normal to {axis_text(axes, spec.project_onto, label)}"
    return f"-({s})" if spec.negate else s


def qualified_label(owner: str) -> Callable[[str], str]:
    """A ``label`` for :func:`ground_axis` that drops ``owner.`` (one object's names read bare)."""
    prefix = f"{owner}."

    def label(q: str) -> str:
        return q[len(prefix) :] if q.startswith(prefix) else q

    return label


__all__ = ["DEFAULT_RADIUS", "axis_keypoints", "axis_text", "ground_axis", "qualified_label"]
