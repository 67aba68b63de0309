"""The round body of a posed RGB-only picture: a body of revolution fitted to its silhouette, and its handle.

A posed RGB-only reference is described by its *shadow footprint* (:mod:`gta_core.features.geometry`), whose
axis ``e1`` points to its thin end. For a mug seen from above that end is the handle stretched by the
shadows of the body's height: on the development seeds the shadow axis was 2-10 degrees off the handle, and
the virtual view that matches such a reference to a target with depth
(:mod:`gta_core.features.virtual_view`) places its virtual camera by that axis. One picture with a known
camera says more about a body standing on the table:

1. **Fit a body of revolution** (:func:`fit_body`): a vertical truncated cone on the table z = 0 (centre,
   foot radius, top radius, height) whose projection covers the silhouette and hardly leaves it
   (``body_outside_cost`` per body pixel off the silhouette, 1 per silhouette pixel off the body: the handle
   is what the body does not explain), whose top circle lies on the picture's edges (the rim, weight
   ``body_rim_weight``) and whose inner floor, where the open top shows it, does too (``body_floor_weight``,
   at ``body_floor_height`` of the height and ``body_floor_radius`` of the wall's radius). From above, the
   silhouette alone trades the body's height against its centre and taper; the rim and the floor pin them.
   A coarse grid of cylinders (centres on the shadow footprint, radii from the silhouette's widest inscribed
   disc) gives ``body_starts`` starts, each refined by Nelder-Mead; the lowest cost wins.
2. **The handle's azimuth** (:func:`handle_azimuth`): the silhouette's pixels off the body are the handle, a
   loop in a vertical plane through the axis. The azimuth is the plane where most of their rays cross it
   beside the body, searched around the mean direction of where they cross ``handle_height`` of the body's
   height (development seeds 0 and 3, references 3-5: within 3.1 degrees of the truth for all six mugs; the
   mean direction alone, 3.7-7.1 degrees, and 33 for a barrel).

:func:`handle_axis` gives the reference's frame that axis when the body is tall (``body_min_aspect``), its
projection lies on the silhouette (``body_min_inside``), it explains most of the silhouette
(``body_min_explained``: a spatula's or a screw's body covers 19-51% of it, a mug's 78-94% on the development
seeds) and the azimuth agrees with the shadow axis within ``handle_agree_deg`` (two estimates that disagree
say the fit went wrong). It also gives the handle's pixels, the silhouette's off the body, which the geometry
descriptor's ``protrusion`` group marks as the target's protrusion is marked in its depth: by their shadows
alone, the handle's top and the rim beside it lie in one place. Seen from above, a pan or a bowl passes too:
its height is what a view from above shows least. So the geometry backbone asks for the axis only when the
target's own depth shows a tall round body with its handle (:func:`handle_pair`,
:func:`~gta_core.features.canonical.tall_round_body`).

Where it fails: a handle in front of the body is inside the body's outline and is not found; a barrel's or
a patterned body's rim can be fitted to a stripe; a bare silhouette without a rim (a closed can) leaves the
height to the silhouette alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from gta_core.features.canonical import canonical_frame, protrusion_membership, tall_round_body
from gta_core.features.geometry_segment import ObjectGeometry
from gta_core.scene import Frame

#: The settings of this module (they are the geometry backbone's, and go into its feature maps' config).
ROUND_BODY_CONFIG: dict[str, Any] = {
    # A posed RGB-only reference of a tall round body, paired with a target that is one in its depth, takes its
    # handle's azimuth as e1 (handle_axis), and the target's virtual view keeps the target's own axis toward its
    # handle (virtual_view). Development seeds 0 and 3, mug pairs of 54: off 32, 33; on 39, 33.
    "handle_axis": True,
    "body_outside_cost": 2.0,
    "body_rim_weight": 1.0,
    "body_floor_weight": 1.0,
    "body_floor_height": 0.075,
    "body_floor_radius": 0.88,
    "body_starts": 4,
    "body_min_aspect": 1.0,
    "body_min_inside": 0.95,
    "body_min_explained": 0.6,
    "handle_height": 0.55,
    "handle_agree_deg": 20.0,
    # ... and its handle's pixels (off the fitted body) and the target's protrusion (its membership in depth,
    # canonical.protrusion_membership) share a descriptor column of this weight (geometry's ``protrusion``
    # group). Development seeds 0 and 3, RGB-only mug pairs of 27: 0: 17, 12; 0.5: 17, 14; 1: 17, 15;
    # 1.5: 16, 8; 3: 16, 4 (a handle keypoint then matches anywhere on the handle).
    "w_protrusion": 0.5,
}


@dataclass
class Body:
    """A vertical truncated cone standing on the table z = 0: ``centre`` (2,) world xy, ``radius`` at its foot,
    ``height`` and ``top_radius`` (metres; None: a cylinder)."""

    centre: np.ndarray
    radius: float
    height: float
    top_radius: float | None = None

    @property
    def slope(self) -> float:
        """Radius gained per metre of height."""
        top = self.radius if self.top_radius is None else self.top_radius
        return (top - self.radius) / max(self.height, 1e-9)

    def radius_at(self, z: float | np.ndarray) -> Any:
        """The body's radius at heights ``z``."""
        return self.radius + self.slope * np.asarray(z)


def _chord(o: np.ndarray, d: np.ndarray, body: Body) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where rays (origin (3,), unit directions (N, 3)) cross the body's infinite wall: entry and exit
    parameters t1 <= t2 (NaN for a miss) and whether they cross it."""
    q = o[:2] - body.centre
    k = body.slope
    s0 = body.radius + k * o[2]  # the wall's radius at the rays' origin height
    a = np.maximum((d[:, :2] ** 2).sum(axis=1) - (k * d[:, 2]) ** 2, 1e-12)
    b = 2.0 * d[:, :2] @ q - 2 * k * d[:, 2] * s0
    c = q @ q - s0**2
    disc = b * b - 4 * a * c
    ok = disc >= 0
    s = np.sqrt(np.where(ok, disc, 0.0))
    return np.where(ok, (-b - s) / (2 * a), np.nan), np.where(ok, (-b + s) / (2 * a), np.nan), ok


def body_hits(o: np.ndarray, d: np.ndarray, body: Body) -> np.ndarray:
    """(N,) bool: which rays meet the solid body (the camera above it, looking down)."""
    t1, t2, ok = _chord(o, d, body)
    z1, z2 = o[2] + t1 * d[:, 2], o[2] + t2 * d[:, 2]
    with np.errstate(invalid="ignore"):
        return ok & (t2 > 0) & (np.maximum(z1, z2) >= 0) & (np.minimum(z1, z2) <= body.height)


def _window_rays(
    frame: Frame, shape: tuple[int, int], origin_px: tuple[int, int], step: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """The camera's origin (3,) and the rays (N, 3) through every ``step``-th pixel of a window of ``shape``
    whose top-left pixel is ``origin_px`` = (row, column), in row-major order."""
    gv, gu = np.mgrid[0 : shape[0] : step, 0 : shape[1] : step]
    return frame.camera.ray(np.stack([gu.ravel() + origin_px[1], gv.ravel() + origin_px[0]], axis=1).astype(np.float64))


def _coarse_starts(
    o: np.ndarray, d: np.ndarray, inside: np.ndarray, r0: float, cost_out: float, n_best: int
) -> list[Body]:
    """The ``n_best`` best cylinders of a coarse grid, by the silhouette term alone: centres on the
    silhouette's shadow footprint (1 cm cells), radii and heights in proportion to ``r0``; no two share a
    centre cell, radius and height."""
    t = -o[2] / np.minimum(d[inside, 2], -1e-9)
    shadow = o[:2] + t[:, None] * d[inside, :2]
    cells = np.unique(np.floor(shadow / 0.01), axis=0) * 0.01 + 0.005
    radii = r0 * np.array([0.6, 0.75, 0.9, 1.05, 1.2, 1.4])
    heights = r0 * np.array([0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0])
    n_in = int(inside.sum())
    scored: list[tuple[float, Body]] = []
    for c in cells:
        for r in radii:
            t1, t2, ok = _chord(o, d, Body(c, float(r), 0.0))
            z_hi = np.where(ok & (t2 > 0), o[2] + t1 * d[:, 2], -np.inf)
            z_lo = np.where(ok & (t2 > 0), o[2] + t2 * d[:, 2], np.inf)
            for h in heights:
                hit = (z_hi >= 0) & (z_lo <= h)
                n_hit_in = int((hit & inside).sum())
                scored.append((cost_out * (int(hit.sum()) - n_hit_in) + (n_in - n_hit_in), Body(c, float(r), float(h))))
    scored.sort(key=lambda x: x[0])
    picked: list[Body] = []
    for _, b in scored:
        if all(
            np.abs(b.centre - p.centre).max() > 0.011 or b.radius != p.radius or b.height != p.height for p in picked
        ):
            picked.append(b)
        if len(picked) == n_best:
            break
    return picked


def _edge_distance(frame: Frame, mask: np.ndarray, origin_px: tuple[int, int]) -> np.ndarray:
    """Distance (pixels) of each pixel of the mask's window from the nearest image edge (Canny) or outline."""
    import cv2
    from scipy.ndimage import binary_erosion, distance_transform_edt

    y0, x0 = origin_px
    win = frame.color[y0 : y0 + mask.shape[0], x0 : x0 + mask.shape[1]]
    edges = cv2.Canny(cv2.cvtColor(np.ascontiguousarray(win), cv2.COLOR_RGB2GRAY), 30, 90) > 0
    edges |= mask & ~binary_erosion(mask)
    return distance_transform_edt(~edges)


def fit_body(frame: Frame, mask: np.ndarray, origin_px: tuple[int, int], cfg: dict[str, Any]) -> Body | None:
    """The body of revolution that best explains the object's silhouette ``mask`` (a window of the posed
    ``frame`` whose top-left pixel is ``origin_px`` = (row, column)); None for an empty mask. See the module
    docstring."""
    from scipy.ndimage import distance_transform_edt
    from scipy.optimize import minimize

    if not mask.any():
        return None
    y0, x0 = origin_px
    cam = frame.camera
    dist = distance_transform_edt(np.pad(mask, 1))[1:-1, 1:-1]
    iv, iu = np.unravel_index(int(np.argmax(dist)), mask.shape)
    oc, dc = cam.ray(np.array([[iu + x0, iv + y0]], dtype=np.float64))
    r0 = float(dist[iv, iu]) * (-oc[2] / min(float(dc[0, 2]), -1e-9)) / cam.fx  # widest inscribed disc, on the table

    cost_out = float(cfg["body_outside_cost"])
    o, d4 = _window_rays(frame, mask.shape, origin_px, 4)
    in4 = mask[::4, ::4].ravel()
    starts = _coarse_starts(o, d4, in4, r0, cost_out, int(cfg["body_starts"]))
    _, d2 = _window_rays(frame, mask.shape, origin_px, 2)
    in2 = mask[::2, ::2].ravel()
    edge_dist = _edge_distance(frame, mask, origin_px)
    ring = np.linspace(0, 2 * np.pi, 96, endpoint=False)

    def circle_cost(body: Body, radius: float, z: float, through_top: bool) -> float:
        """A horizontal circle about the axis, projected, against the picture's edges: its length (in pixel
        pairs, the silhouette term's unit) times its points' mean distance from an edge (at most 10 px);
        ``through_top``: only its points seen through the open top count."""
        pts = np.column_stack(
            [body.centre[0] + radius * np.cos(ring), body.centre[1] + radius * np.sin(ring), np.full(len(ring), z)]
        )
        uv, depth = cam.project(pts)
        uv = uv - [x0, y0]
        h, w = mask.shape
        ok = (depth > 0) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] < w - 1) & (uv[:, 1] < h - 1)
        if through_top:
            c0 = cam.position
            rd = pts - c0
            t_top = (body.height - c0[2]) / np.where(np.abs(rd[:, 2]) < 1e-12, -1e-12, rd[:, 2])
            ok &= np.linalg.norm(c0[:2] + t_top[:, None] * rd[:, :2] - body.centre, axis=1) < body.radius_at(
                body.height
            )
        if not ok.any():
            return 0.0 if through_top else 1e9
        iu, iv = np.round(uv[ok]).astype(int).T
        length = float(np.linalg.norm(np.diff(np.vstack([uv, uv[:1]]), axis=0), axis=1).sum())
        return length / 2 * float(np.minimum(edge_dist[iv, iu], 10.0).mean())

    def unpack(x: np.ndarray, start: Body) -> Body:
        r = start.radius * float(np.exp(x[2]))
        return Body(start.centre + x[:2] * start.radius, r, start.height * float(np.exp(x[3])), r * float(np.exp(x[4])))

    def loss(x: np.ndarray, start: Body) -> float:
        body = unpack(x, start)
        hit = body_hits(o, d2, body)
        out = float(cost_out * (hit & ~in2).sum() + (in2 & ~hit).sum())
        out += float(cfg["body_rim_weight"]) * circle_cost(body, float(body.radius_at(body.height)), body.height, False)
        zf = float(cfg["body_floor_height"]) * body.height
        rf = float(cfg["body_floor_radius"]) * float(body.radius_at(zf))
        return out + float(cfg["body_floor_weight"]) * circle_cost(body, rf, zf, True)

    simplex = np.vstack([np.zeros(5), 0.15 * np.eye(5)])
    best: tuple[float, Body] | None = None
    for start in starts:
        res = minimize(
            loss, np.zeros(5), args=(start,), method="Nelder-Mead", options={"initial_simplex": simplex, "maxfev": 500}
        )
        if best is None or float(res.fun) < best[0]:
            best = (float(res.fun), unpack(res.x, start))
    return None if best is None else best[1]


def handle_azimuth(o: np.ndarray, d: np.ndarray, body: Body, height_fraction: float, min_pixels: int) -> float | None:
    """The handle's azimuth (radians, world frame, about the body's axis), from the rays (camera origin (3,),
    unit directions (N, 3)) of its pixels, the silhouette's off the body; None for fewer than ``min_pixels``.

    A first guess is the mean direction of where their rays cross ``height_fraction`` of the body's height
    (biased away from the camera: the rays of the handle's upper part cross that height beyond it). The
    handle is a loop in a vertical plane through the axis, so the azimuth is then the plane, within 45
    degrees of the guess (1-degree steps), where the most of those rays cross it beside the body: between
    0.9 and 2.2 of the body's radius out, between 0.1 and 0.95 of its height; the guess's nearest on a tie.
    """
    if len(d) < min_pixels:
        return None
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (height_fraction * body.height - o[2]) / d[:, 2]
    rel = o[:2] + t[:, None] * d[:, :2] - body.centre
    rel = rel[np.isfinite(rel).all(axis=1)]
    if len(rel) < min_pixels:
        return None
    mean = (rel / np.maximum(np.linalg.norm(rel, axis=1, keepdims=True), 1e-9)).sum(axis=0)
    guess = float(np.arctan2(mean[1], mean[0]))
    foot = np.array([body.centre[0], body.centre[1], 0.0])
    best, best_score = guess, (-1, 0.0)
    for phi in guess + np.radians(np.arange(-45, 46)):
        side = np.array([np.cos(phi), np.sin(phi), 0.0])
        n = np.array([-side[1], side[0], 0.0])  # the plane's normal: it holds the axis and ``side``
        with np.errstate(divide="ignore", invalid="ignore"):
            q = o + (((foot - o) @ n) / (d @ n))[:, None] * d
            out = (q - foot) @ side
            rz = body.radius_at(q[:, 2])
            beside = (
                (out >= 0.9 * rz) & (out <= 2.2 * rz) & (q[:, 2] >= 0.1 * body.height) & (q[:, 2] <= 0.95 * body.height)
            )
        score = (int(beside.sum()), float(np.cos(phi - guess)))
        if score > best_score:
            best, best_score = float(phi), score
    return best


@dataclass
class HandleAxis:
    """A posed RGB-only frame's round body (:func:`handle_axis`).

    Attributes:
        geometry: the frame's analysis with ``e1`` toward the handle.
        body: the fitted body.
        handle: (h, w) float over the analysis's window: 1 on the silhouette's pixels off the body (the
            handle), 0 on the body's, NaN off the silhouette.
    """

    geometry: ObjectGeometry
    body: Body
    handle: np.ndarray


def handle_axis(frame: Frame, geo: ObjectGeometry, cfg: dict[str, Any]) -> HandleAxis | None:
    """A posed RGB-only frame's analysis with ``e1`` toward its handle (:func:`handle_azimuth` of a tall body
    that :func:`fit_body` fits, when it agrees with the shadow axis), or None (see the module docstring)."""
    seg = geo.segment
    region = seg.region
    if seg.has_depth or region.sum() < int(cfg["min_pixels"]):
        return None
    origin = (geo.box[0], geo.box[2])
    body = fit_body(frame, region, origin, cfg)
    if body is None or body.height < float(cfg["body_min_aspect"]) * body.radius:
        return None
    o, d = _window_rays(frame, region.shape, origin)
    hit = body_hits(o, d, body).reshape(region.shape)
    if not hit.any() or float(region[hit].mean()) < float(cfg["body_min_inside"]):
        return None
    if float(hit[region].mean()) < float(cfg["body_min_explained"]):  # a slender tool: no round body
        return None
    off = region & ~hit
    phi = handle_azimuth(o, d[off.ravel()], body, float(cfg["handle_height"]), int(cfg["part_min_points"]))
    e0 = geo.frame.R[:, 0]
    if phi is None or np.cos(phi - np.arctan2(e0[1], e0[0])) < np.cos(np.radians(float(cfg["handle_agree_deg"]))):
        return None
    axis = np.array([np.cos(phi), np.sin(phi), 0.0])
    pts = seg.points[region]
    flat = {**cfg, "round_body_frame": False}  # a shadow footprint, as the frame's own
    cf = canonical_frame(pts, seg.normal, seg.offset, flat, heights=seg.height[region], axis=axis)
    local = np.full(seg.points.shape, np.nan)
    loc = cf.to_local(pts)
    loc[:, 2] = 0.0
    local[region] = loc
    handle = np.where(region, off.astype(np.float64), np.nan)
    return HandleAxis(ObjectGeometry(seg, cf, local, geo.box, None), body, handle)


def handle_pair(
    reference: Frame, ref_geo: ObjectGeometry, tgt_geo: ObjectGeometry, cfg: dict[str, Any], memo: Any
) -> tuple[ObjectGeometry, np.ndarray | None, np.ndarray | None]:
    """A virtual-view pair's reference analysis and protrusion maps (reference, target): the reference's
    :func:`handle_axis` (``memo(frame, key, make)`` keeps it per frame) and the target's protrusion membership,
    when ``handle_axis`` is on and the target is a tall round body in its depth; else the reference's own
    analysis and no maps."""
    if not cfg["handle_axis"] or not tall_round_body(tgt_geo.frame):
        return ref_geo, None, None
    axis = memo(reference, ("handle",), lambda: handle_axis(reference, ref_geo, cfg))
    if axis is None:
        return ref_geo, None, None
    local = tgt_geo.local
    target = np.full(local.shape[:2], np.nan)
    ok = np.isfinite(local).all(axis=-1)
    target[ok] = protrusion_membership(local[ok], tgt_geo.frame, cfg)
    return axis.geometry, axis.handle, target


__all__ = [
    "ROUND_BODY_CONFIG",
    "Body",
    "HandleAxis",
    "body_hits",
    "fit_body",
    "handle_axis",
    "handle_azimuth",
    "handle_pair",
]
