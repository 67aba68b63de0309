"""The virtual view of the ``geometry`` backbone: an RGB-only reference matched to a target with depth.

An RGB-only reference is described by its *shadow footprint*: its pixels lifted to where their rays meet the
table (:mod:`gta_core.features.geometry`). A target with depth would be described by its own points, and the
two would not line up: the shadows of tall parts reach centimetres past the object, away from the camera. So
the target's planar coordinates become those of the shadows its points would cast, onto the table, from a
*virtual camera* placed relative to the target object as the reference camera was relative to the reference
object (:func:`virtual_view`):

- the virtual camera stands at the reference camera's place in the reference's canonical frame, scaled by
  the two objects' size ratio. The reference's footprint is longer than the object by its shadows, so the
  ratio is refined (``virtual_scale_iterations``): the target's virtual shadow footprint over the reference's
  shadow footprint, recomputed with the camera so placed, as in a scaled copy of the reference scene;
- the target's frame is then rebuilt from its virtual shadow footprint, as the reference's was from its
  shadows, keeping the sign of the target's own axis. An *isotropic* reference footprint (a bowl) took world
  x as its axis, a convention rather than a shape, so the target keeps its own axes: the virtual shadows
  stretch away from the virtual camera, and their major axis turned the target's frame (by 57 deg on a
  development bowl);
- a *flat round body with a protrusion* (a pan: lower than its radius) found in both shadow footprints gives
  both sides body-radius coordinates from the body's centre, as depth frames have
  (``round_body_frame``): extent-centred coordinates put a pan's centre a fifth of the handle's length
  toward the handle on a pan whose handle is longer for its size (seed 3: 7 of 54 pan pairs missed by
  2-3 cm). A tall body's shadow (a mug's) is stretched by its height and its circle is a poor fit there, so
  it keeps the extent-centred coordinates (development seeds: 4 mug pairs lost with it);
- a *tall round body with a protrusion* (a mug: taller than its radius, its handle found in the target's
  depth) keeps its own axis, toward its handle, when the reference's axis points at an end too (its thin end,
  its protrusion, or its handle's azimuth from :mod:`gta_core.features.round_body`): rebuilt from the virtual
  shadows by the reference's rules, the axis followed the shadows' thin end, 40 degrees off the handle for
  seed 0 ``reference_5``'s virtual view of ``target_v2_c1``, and every virtual shadow with it. It also
  matches only on the target's points that the virtual camera would see (:func:`hidden_from`): a virtual
  ray through the handle's top, or the near rim, goes on through the body's lower wall or far rim, which
  cast the same shadow, and the match slid there (seed 3 ``reference_3`` -> ``target_v2_c0``, exact clicks:
  the handle matched 7.0 cm below its top, 7.6 cm off; 0.9 cm with the z-buffer). Bowls keep every point: a
  target bowl deeper for its size than the reference hides its inner bottom from the virtual camera (seed 3:
  3 bowl pairs lost without the gate).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from gta_core.features.canonical import CanonicalFrame, canonical_frame, tall_round_body
from gta_core.features.geometry_segment import ObjectGeometry
from gta_core.scene import Frame


@dataclass
class VirtualView:
    """Planar coordinates of a virtual-view pair.

    Attributes:
        target: (H, W, 3) target canonical coordinates of its virtual shadow points (NaN off the object), in
            the target frame's units (its normalisation gives the virtual frame's normalised coordinates).
        reference: (H, W, 3) replacement planar coordinates of the reference (body-radius coordinates of a
            flat round body), or None when the reference keeps its own.
        hidden: (H, W) bool, the target's pixels whose points the virtual camera would not see (a tall round
            body's), or None.
    """

    target: np.ndarray
    reference: np.ndarray | None = None
    hidden: np.ndarray | None = None


def _in_units_of(frame: CanonicalFrame, by: CanonicalFrame, world: np.ndarray) -> np.ndarray:
    """Normalised coordinates in ``by`` of world points, scaled so that ``frame``'s normalisation returns them."""
    u = by.normalise(by.to_local(world))
    half = (frame.hi - frame.lo) / 2
    return np.column_stack([u[:, 0] * half[0], u[:, 1] * half[1], np.zeros(len(u))])


def virtual_view(
    config: dict[str, Any], reference: Frame, ref_geo: ObjectGeometry, tgt_geo: ObjectGeometry
) -> VirtualView:
    """The virtual view of an RGB-only reference and a target with depth (see the module docstring)."""
    rf, tf = ref_geo.frame, tgt_geo.frame
    c_ref = rf.to_local(reference.camera.position[None])[0]
    c_ref[:2] -= rf.extent_centre  # relative to the footprint extent's centre in both frames
    ratio = tf.size / max(rf.size, 1e-6)
    seg = tgt_geo.segment
    m, P = seg.region, tgt_geo.local[seg.region]
    solid = seg.mask[m]  # the frame from the object's own pixels: see-through holes only take coordinates
    flat = {**config, "round_body_frame": False}
    iso = rf.sign_source == "world-x" and rf.anisotropy < float(config["isotropy_ratio"])
    # the target's own axis: an isotropic reference's (a convention), or a tall round body's (its handle) when the
    # reference's axis points at an end too
    to_handle = config["handle_axis"] and tall_round_body(tf) and rf.sign_source in ("given", "thin-end", "round-body")
    axis = tf.R[:, 0] if iso or to_handle else None
    zeros = np.zeros(int(solid.sum()))
    for _ in range(int(config["virtual_scale_iterations"]) + 1):
        cam = c_ref * ratio  # virtual camera in target canonical coordinates
        cam[:2] += tf.extent_centre
        H = cam[2]
        S = cam + (P - cam) * (H / (H - np.minimum(P[:, 2], 0.9 * H)))[:, None]
        S[:, 2] = 0.0
        world = tf.to_world(S)
        cf2 = canonical_frame(world[solid], seg.normal, seg.offset, flat, zeros, axis)
        ratio = cf2.length / max(rf.size, 1e-6)  # a scaled copy of the reference scene casts shadows scaled alike
    hidden = None
    if tall_round_body(tf):
        hidden = np.zeros(m.shape, dtype=bool)
        hidden[m] = hidden_from(cam, P, float(config["virtual_hidden_m"]), float(config["virtual_hidden_bin_m"]))
    # Keep the original axes' orientation (a re-estimate may flip e1 on near-symmetric footprints).
    if cf2.R[:, 0] @ tf.R[:, 0] < 0:
        cf2.R[:, :2] *= -1
    out = np.full(tgt_geo.local.shape, np.nan)
    # Both footprints found a round body with a protrusion (the rule that gave e1). With round_body_frame the
    # same rules on the same points give the same axes, with the body's centre as origin and its radius as unit.
    if config.get("round_body_frame", False) and rf.sign_source == cf2.sign_source == "round-body":
        body = {**config, "round_body_frame": True}
        tf_body = canonical_frame(world[solid], seg.normal, seg.offset, body, zeros)
        if tf.height_scale < tf_body.hi[0]:  # a flat body: lower than its (shadow) radius
            tf_body.R[:, :2] = cf2.R[:, :2]  # cf2's orientation, its sign kept to the target's
            rs = ref_geo.segment
            rpts = rs.points[rs.region]
            rf_body = canonical_frame(rpts, rs.normal, rs.offset, body, np.zeros(len(rpts)))
            ref_out = np.full(ref_geo.local.shape, np.nan)
            ref_out[rs.region] = _in_units_of(rf, rf_body, rpts)
            out[m] = _in_units_of(tf, tf_body, world)
            return VirtualView(out, ref_out, hidden)
    out[m] = _in_units_of(tf, cf2, world)
    return VirtualView(out, None, hidden)


def hidden_from(camera: np.ndarray, points: np.ndarray, behind: float, bin_size: float) -> np.ndarray:
    """(N,) bool: which of the points (N, 3) lie more than ``behind`` metres further from ``camera`` than the
    nearest of them in the same viewing direction (a z-buffer of the points, in direction bins ``bin_size``
    metres wide at the points' median distance). Points not finite are not hidden."""
    d = points - camera
    t = np.linalg.norm(d, axis=1)
    ok = np.isfinite(t) & (t > 1e-6)
    out = np.zeros(len(points), dtype=bool)
    if ok.sum() < 2:
        return out
    z = d[ok].mean(axis=0)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0]) if abs(z[2]) < 0.999 else np.array([1.0, 0.0, 0.0]) - z[0] * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    dd = d[ok]
    uv = np.column_stack([dd @ x, dd @ y]) / np.maximum(dd @ z, 1e-6)[:, None]
    ij = np.floor(uv / (bin_size / float(np.median(t[ok])))).astype(np.int64)
    ij -= ij.min(axis=0)
    key = ij[:, 0] * (int(ij[:, 1].max()) + 1) + ij[:, 1]
    near = np.full(int(key.max()) + 1, np.inf)
    np.minimum.at(near, key, t[ok])
    out[ok] = t[ok] > near[key] + behind
    return out


__all__ = ["VirtualView", "hidden_from", "virtual_view"]
