"""``geometry-sift``: the weights-free geometry descriptor fused with the dense-SIFT appearance branch.

The two families are fused the way SD-DINO fuses its two: each branch is L2-normalised per cell, weighted
(``w_geometry``, ``w_appearance``) and concatenated, so the cosine of two fused descriptors is the weighted
mean of the branches' cosines (weights squared, over their sum). The geometry branch
(:mod:`gta_core.features.geometry`) says where on the object a cell lies; the appearance branch
(:mod:`gta_core.features.appearance`: dense SIFT at a metric scale, plus colour) tells apart places at the same
normalised position that look different, and reads print and texture. The exact heatmap and the estimators do
not change: they see one more block of channels.

Pairs add a *registered-position* block. RGB-D pairs: the reference object's rigid alignment onto the target's
(coloured ICP); photo references: the photo's homography onto the target image (SIFT,
:func:`~gta_core.features.registration.register_images`), which carries each photo pixel to where it lands in
the target. Either way the block's dot product is a Gaussian kernel of the distance between where a reference
cell lands and a target cell, weighted by the registration's quality, and a zero block where nothing registers.

It is for same-instance and look-alike real pairs (the same pan or bottle in another frame), where a
normalised position alone is ambiguous. Between instances that look different (a white mug and a dark blue one)
both mislead: SIFT still matches edges and shading, and the coloured alignment settles on a wrong pose. So in an
RGB-D pair the appearance and registered blocks count in proportion to how alike the two objects' colours are
(:func:`~gta_core.features.appearance.colour_agreement`, between ``colour_agreement_low`` and
``colour_agreement_high``), and below that the geometry branch decides alone. On the development real pairs
with the target objects pointed at, this took the white mug -> dark blue mug pair from 0 to 2 of 3 keypoints
within 3 cm (7.8, 7.8, 7.4 cm -> 1.8, 0.3, 4.2 cm); the pairs whose colours agree by 0.3 or more are
unchanged, and the white mug -> pale green mug pair (0.25) moved by at most 0.3 cm.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from gta_core.errors import BackboneError
from gta_core.features.appearance import DEFAULT_APPEARANCE, appearance_channels, colour_agreement, describe_cells
from gta_core.features.base import FeatureMap
from gta_core.features.geometry import GeometryBackbone, ObjectGeometry, cell_map
from gta_core.features.kernels import fourier_features
from gta_core.features.registration import object_centre_and_diagonal, register_images, register_objects
from gta_core.scene import Frame

#: The fusion's own settings; the appearance branch's are ``app_<name>`` (see DEFAULT_APPEARANCE).
DEFAULT_FUSION: dict[str, Any] = {
    "w_geometry": 1.0,
    "w_appearance": 1.0,
    "w_registered": 4.0,  # the registered-position block, scaled by the registration's quality
    "sigma_registered": 0.015,  # m: its kernel width ...
    "registered_frequencies": 64,  # ... approximated by this many random Fourier frequencies
    "register": True,  # RGB-D pairs with focus objects: align the reference object onto the target's
    "register_photo": True,  # photo references: align the photo's object onto the target's image (SIFT homography)
    "sigma_registered_photo": 0.04,  # its kernel width, as a fraction of the target object's box diagonal
    # RGB-D pairs: the appearance and registered blocks count in proportion to how alike the two objects' colours
    # are (colour_agreement): fully at or above colour_agreement_high, not at all at or below colour_agreement_low
    # (0 and 0: always fully)
    "colour_agreement_low": 0.15,
    "colour_agreement_high": 0.3,
    **{f"app_{k}": v for k, v in DEFAULT_APPEARANCE.items() if k != "stride"},
}


class GeometrySiftBackbone(GeometryBackbone):
    """The geometry descriptor and dense SIFT + colour, each unit-norm, weighted and concatenated.

    Args:
        **config: geometry options (:data:`gta_core.features.geometry.DEFAULT_CONFIG`) and fusion options
            (:data:`DEFAULT_FUSION`).
    """

    name = "geometry-sift"
    extra_options = tuple(DEFAULT_FUSION)

    def __init__(self, **config: Any) -> None:
        fusion = {k: config.pop(k) for k in list(config) if k in DEFAULT_FUSION}
        super().__init__(**config)
        cfg = {**DEFAULT_FUSION, **fusion}
        for k in ("w_geometry", "w_appearance"):
            if not float(cfg[k]) >= 0:
                raise BackboneError(f"geometry-sift backbone: '{k}' must be a non-negative weight, got {cfg[k]!r}")
        if float(cfg["w_geometry"]) + float(cfg["w_appearance"]) <= 0:
            raise BackboneError("geometry-sift backbone: at least one of w_geometry, w_appearance must be positive")
        lo, hi = cfg["colour_agreement_low"], cfg["colour_agreement_high"]
        if not (isinstance(lo, int | float) and isinstance(hi, int | float) and 0 <= lo <= hi <= 1):
            raise BackboneError(
                "geometry-sift backbone: colour_agreement_low and colour_agreement_high must be numbers with "
                f"0 <= low <= high <= 1, got {lo!r} and {hi!r}"
            )
        self.config.update(cfg)

    def extract_pair(self, reference: Frame, target: Frame) -> tuple[FeatureMap, FeatureMap]:
        """Fused features of a pair; RGB-D pairs with focus objects and photo pairs add the registered-position block.

        The reference object is registered onto the target's (:func:`~gta_core.features.registration.
        register_objects`); a reference cell's block embeds its point, a target cell's block embeds its point
        carried back into the reference's frame, so their dot product is a Gaussian kernel (``sigma_registered``)
        of the distance between where a keypoint lands and the target's surface. The block's weight is
        ``w_registered`` times the registration's quality, so a poor alignment says little. A photo reference
        registers in the image plane instead (:meth:`_photo_block`). Other frames, and pairs that do not
        register, get a zero block (same channels, no effect on their cosines' order). In an RGB-D pair the
        appearance channels and the registered block of both maps are scaled by :meth:`_colour_scale` of the
        objects' :func:`~gta_core.features.appearance.colour_agreement` (both maps alike, so their cosines weigh
        the blocks less); the pair's ``registration`` record in the maps' config gives the agreement and the
        scale.
        """
        fr, ft = super().extract_pair(reference, target)
        nf, seed = int(self.config["registered_frequencies"]), int(self.config["seed"])
        width = 2 * nf
        blocks = [np.zeros((width, *fr.grid_size), np.float32), np.zeros((width, *ft.grid_size), np.float32)]
        info: dict[str, Any] = {"registered": False}
        reg = None
        on = float(self.config["w_registered"]) > 0
        if reference.is_photo:
            if self.config["register_photo"] and on:
                info = self._photo_block(reference, target, fr, ft, blocks)
        scale, agreement = 1.0, None
        if not reference.is_photo and reference.focus is not None and target.focus is not None:
            agreement = colour_agreement(reference, target)
            scale = self._colour_scale(agreement)
        if scale > 0 and on and self.config["register"] and agreement is not None:
            reg = register_objects(reference, target)
        if reg is not None:
            w = float(self.config["w_registered"]) * reg.quality * scale
            sig = np.full(3, float(self.config["sigma_registered"]))
            Tinv = np.linalg.inv(reg.T)
            for i, (fm, frame) in enumerate(((fr, reference), (ft, target))):
                valid = _valid_cells(fm)
                p = _cell_points(frame, fm, valid)
                if i == 1:
                    p = p @ Tinv[:3, :3].T + Tinv[:3, 3]
                emb = fourier_features(p, sig, nf, seed, 7) * w
                blocks[i][:, valid] = emb.T.astype(np.float32)
            info = {"registered": True, "fitness": round(reg.fitness, 4), "rmse_m": round(reg.rmse, 5)}
        if agreement is not None:
            info = {**info, "colour_agreement": round(agreement, 4), "appearance_scale": round(scale, 4)}
        n_app = appearance_channels(self.config["app_n_frequencies"])
        out = []
        for fm, b in zip((fr, ft), blocks, strict=True):
            cfg = {**fm.config, "registration": info}
            if reference.is_photo:  # silhouette maps (gta_core.features.photo): no block laid out
                grid = np.concatenate([fm.grid, b])
            else:  # described here, with a zero block; the map may be memoised, so never write into its grid
                grid = fm.grid.copy()
                grid[-width:] = b
                if scale < 1.0:  # the appearance channels lie just before the registered block
                    grid[-width - n_app : -width] *= np.float32(scale)
            out.append(FeatureMap(grid, fm.image_size, fm.scale, fm.offset, self.name, cfg, fm.valid, fm.pixel_mask))
        return out[0], out[1]

    def _colour_scale(self, agreement: float) -> float:
        """The appearance and registered blocks' factor for a pair whose objects' colours agree by ``agreement``:
        1 at or above ``colour_agreement_high``, 0 at or below ``colour_agreement_low``, linear between."""
        lo, hi = float(self.config["colour_agreement_low"]), float(self.config["colour_agreement_high"])
        if agreement >= hi:
            return 1.0
        if agreement <= lo:
            return 0.0
        return (agreement - lo) / (hi - lo)

    def _photo_block(
        self, photo: Frame, target: Frame, fr: FeatureMap, ft: FeatureMap, blocks: list[np.ndarray]
    ) -> dict[str, Any]:
        """Fill the registered blocks of a photo pair from the photo's homography onto the target's image.

        A photo cell embeds where the homography carries its pixel in the target image, a target cell its own
        pixel, both in units of ``sigma_registered_photo`` times the target object's box diagonal; the block's
        weight is ``w_registered`` times the registration's quality. Returns the registration's summary.
        """
        cells = [_valid_cells(fm) for fm in (fr, ft)]
        masks = [_valid_pixels(fm, v) for fm, v in zip((fr, ft), cells, strict=True)]
        reg = register_images(
            replace(photo, focus=masks[0]),
            replace(target, focus=target.focus if target.focus is not None else masks[1]),
        )
        if reg is None:
            return {"registered": False}
        _, diag = object_centre_and_diagonal(replace(target, focus=masks[1]))
        sig = np.full(2, max(3.0, float(self.config["sigma_registered_photo"]) * diag))
        nf, seed = int(self.config["registered_frequencies"]), int(self.config["seed"])
        w = float(self.config["w_registered"]) * reg.quality
        for i, (fm, valid) in enumerate(zip((fr, ft), cells, strict=True)):
            gy, gx = np.nonzero(valid)
            uv = fm.grid_to_pixel(np.stack([gx, gy], axis=1))
            if i == 0:
                uv = reg.apply(uv)
            blocks[i][:, valid] = (fourier_features(uv, sig, nf, seed, 8) * w).T.astype(np.float32)
        return {"registered": True, "inliers": reg.inliers, "matches": reg.matches, "quality": round(reg.quality, 4)}

    def extract(self, frame: Frame) -> FeatureMap:
        """Fused features of one frame (a zero registered block: registration needs a pair)."""
        fm = super().extract(frame)
        if not frame.is_photo:  # described here: the zero block is laid out already
            return fm
        width = 2 * int(self.config["registered_frequencies"])
        zero = np.zeros((width, *fm.grid_size), np.float32)
        grid = np.concatenate([fm.grid, zero])
        return FeatureMap(grid, fm.image_size, fm.scale, fm.offset, self.name, fm.config, fm.valid, fm.pixel_mask)

    def _appearance_config(self) -> dict[str, Any]:
        cfg = {k[4:]: v for k, v in self.config.items() if k.startswith("app_")}
        cfg["stride"] = int(self.config["stride"])
        return cfg

    def _describe(
        self,
        frame: Frame,
        geo: ObjectGeometry,
        planar_local: np.ndarray | None = None,
        fill_px: int = 0,
        on_object: bool = False,
        part: bool = True,
        protrusion: np.ndarray | None = None,
    ) -> FeatureMap:
        cells = self._cells(frame, geo, planar_local, fill_px, on_object, part, protrusion)
        g = cells.desc.astype(np.float64)
        g /= np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
        a = describe_cells(frame, cells.valid, self._appearance_config()).astype(np.float64)
        a /= np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-12)
        # Each block is weighted in float64 and rounded once into the float32 descriptor the grid holds.
        fused = np.empty((len(g), g.shape[1] + a.shape[1]), dtype=np.float32)
        fused[:, : g.shape[1]] = float(self.config["w_geometry"]) * g
        fused[:, g.shape[1] :] = float(self.config["w_appearance"]) * a
        # the zero registered-position block is laid out here, so one frame's map needs no second copy
        return cell_map(
            frame, fused, cells, self.name, self.config, extra=2 * int(self.config["registered_frequencies"])
        )


__all__ = ["DEFAULT_FUSION", "GeometrySiftBackbone"]


def _valid_cells(fm: FeatureMap) -> np.ndarray:
    """(Hg, Wg) bool: the map's cells that carry a descriptor (its ``valid``, else its non-zero cells)."""
    return fm.valid if fm.valid is not None else np.any(fm.grid != 0, axis=0)


def _valid_pixels(fm: FeatureMap, valid: np.ndarray) -> np.ndarray:
    """(H, W) bool: the pixels whose nearest grid cell is among ``valid`` (the object a map describes)."""
    h, w = fm.image_size
    hg, wg = valid.shape
    gx = np.clip(np.rint((np.arange(w) - fm.offset[0]) / fm.scale[0]).astype(int), 0, wg - 1)
    gy = np.clip(np.rint((np.arange(h) - fm.offset[1]) / fm.scale[1]).astype(int), 0, hg - 1)
    return valid[gy[:, None], gx[None, :]]


def _cell_points(frame: Frame, fm: FeatureMap, valid: np.ndarray) -> np.ndarray:
    """(N, 3) world point at the centre pixel of each ``valid`` cell of ``fm`` (nearest valid depth in a hole)."""
    gy, gx = np.nonzero(valid)
    stride = int(fm.scale[0])
    u = np.minimum(int(np.floor(fm.offset[0])) + gx * stride, frame.width - 1)
    v = np.minimum(int(np.floor(fm.offset[1])) + gy * stride, frame.height - 1)
    uv = np.stack([u, v], axis=1).astype(np.float64)
    z = frame.require_depth()[v, u].astype(np.float64)
    pts = np.empty((len(uv), 3))
    ok = z > 0
    pts[ok] = frame.camera.pixel_to_world(uv[ok], z[ok])  # what Frame.lift gives, without its per-pixel loop
    if (~ok).any():
        pts[~ok] = frame.lift(uv[~ok], max_radius=4 * stride)
    return pts
