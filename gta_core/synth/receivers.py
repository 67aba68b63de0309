"""Builders of the receiving classes (they stay on the table): pan, bowl, plate with a hole.

Each ``<class>(rng, seed)`` draws one instance's shape and colours and returns it through
:func:`gta_core.synth.parts.finish` (see :mod:`gta_core.synth.objects` for the conventions).
"""

from __future__ import annotations

import numpy as np

from gta_core.synth.classes import SynthObject
from gta_core.synth.mesh import Material, grid_surface, lathe, tube
from gta_core.synth.parts import STEEL, finish, handle_material, hsv, make_part, pick, uniform, wood


def pan(rng: np.random.Generator, seed: int) -> SynthObject:
    D = uniform(rng, 0.20, 0.28)
    Rt = D / 2
    Rb = Rt * uniform(rng, 0.72, 0.84)
    H = uniform(rng, 0.035, 0.06)
    t = uniform(rng, 0.003, 0.0045)
    rc = min(0.015, 0.5 * H)
    # outer profile: bottom, rounded corner, flared wall
    corner = [(Rb - rc + rc * np.sin(a), rc - rc * np.cos(a)) for a in np.linspace(0, np.pi / 2 * 0.6, 5)]
    wall = [(Rb + (Rt - Rb) * s, rc * 0.5 + (H - rc * 0.5) * s) for s in np.linspace(0.15, 1, 6)]
    outer = [(0.0, 0.0)] + corner + wall
    lip = [(Rt - t * 0.5, H + t * 0.35)]
    inner = [(r - t, z + (t if z < H * 0.5 else 0.0)) for r, z in reversed(outer[1:])]
    inner = [(max(r, 0.0), max(z, t * 1.2)) for r, z in inner] + [(0.0, t * 1.2)]
    prof = np.array(outer + lip + inner)
    # split outside / inside so they can have different finishes
    n_out = len(outer) + 1
    out_m = pick(
        rng,
        [
            Material(hsv(uniform(rng, 0.95, 1.05), 0.75, 0.65), "plain", specular=0.3, shininess=40),
            Material((0.12, 0.12, 0.13), "plain", specular=0.3, shininess=30),
            STEEL,
            Material(hsv(uniform(rng, 0.05, 0.08), 0.7, 0.7), "brushed", (0.5, 0.3, 0.2), 300, 0.5, 50),
            Material(hsv(uniform(rng, 0.5, 0.65), 0.6, 0.55), "plain", specular=0.3, shininess=40),
        ],
    )
    in_m = pick(
        rng,
        [
            Material((0.16, 0.16, 0.17), "speckle", (0.3, 0.3, 0.32), 900, specular=0.2, shininess=20),
            STEEL,
            Material((0.22, 0.2, 0.19), "speckle", (0.35, 0.33, 0.3), 600, specular=0.15, shininess=15),
        ],
    )
    v, f = lathe(prof[:n_out], 72)
    parts = [make_part(v, f, out_m, "outside")]
    v, f = lathe(prof[n_out - 1 :], 72)
    parts.append(make_part(v, f, in_m, "inside"))
    Lh = uniform(rng, 0.15, 0.20)
    tilt = np.radians(uniform(rng, 8, 22))
    hs = np.linspace(0, 1, 24)
    z0 = H * 0.7
    x0 = Rb + (Rt - Rb) * (z0 / H) - 0.004
    hp = np.c_[x0 + Lh * hs * np.cos(tilt), np.zeros_like(hs), z0 + Lh * hs * np.sin(tilt)]
    hr = uniform(rng, 0.005, 0.008)
    hw = uniform(rng, 0.009, 0.013)
    prof_h = (0.75 + 0.35 * hs) * np.sqrt(np.clip(1 - ((hs - 0.5) / 0.5) ** 10, 0.05, 1))
    parts.append(make_part(*tube(hp, hr * prof_h, 12, ry=hw * prof_h), handle_material(rng), "handle"))
    grip = hp[int(0.6 * (len(hp) - 1))]
    anchors = {
        "center": (np.array([0.0, 0.0, 0.0]), "down"),
        "handle": (grip, "down"),
        "rim": (np.array([Rt - t * 0.5, 0.0, 0.0]), "down"),
    }
    params = {"diameter": D, "height": H, "handle_length": Lh, "handle_tilt_deg": float(np.degrees(tilt))}
    return finish("pan", seed, parts, anchors, params, rest=False)


def bowl(rng: np.random.Generator, seed: int) -> SynthObject:
    R = uniform(rng, 0.07, 0.09)
    H = uniform(rng, 0.05, 0.075)
    Rf = R * uniform(rng, 0.33, 0.45)
    hf = uniform(rng, 0.006, 0.01)
    t = uniform(rng, 0.004, 0.0055)
    e = uniform(rng, 0.7, 1.6)
    th0 = float(np.arcsin(Rf / R))
    ths = np.linspace(th0, np.pi / 2, 16)
    outer = [(0.0, 0.0), (Rf * 0.95, 0.0), (Rf, 0.003)]
    outer += [(R * np.sin(a), H - (H - hf) * np.cos(a) ** e) for a in ths]
    lip = [(R - t / 2, H + t * 0.35)]
    ths_i = np.linspace(np.pi / 2, 0, 18)
    inner = [((R - t) * np.sin(a), H - (H - hf - t) * np.cos(a) ** e) for a in ths_i]
    prof = np.array(outer + lip + inner)
    c = hsv(uniform(rng, 0, 1), uniform(rng, 0.1, 0.8), uniform(rng, 0.55, 0.95))
    pattern = pick(rng, ["plain", "rings", "speckle"])
    c2 = hsv(uniform(rng, 0, 1), 0.6, 0.5)
    out_m = Material(c, pattern, c2, uniform(rng, 30, 60), specular=0.35, shininess=40)
    in_m = Material(pick(rng, [c, (0.93, 0.92, 0.88)]), "plain", specular=0.35, shininess=40)
    n_out = len(outer) + 1
    v, f = lathe(prof[:n_out], 72)
    parts = [make_part(v, f, out_m, "outside")]
    v, f = lathe(prof[n_out - 1 :], 72)
    parts.append(make_part(v, f, in_m, "inside"))
    anchors = {"center": (np.zeros(3), "down"), "rim": (np.array([R - t / 2, 0.0, 0.0]), "down")}
    params = {"radius": R, "height": H, "foot_radius": Rf, "curve": e, "pattern": pattern}
    return finish("bowl", seed, parts, anchors, params, rest=False)


def plate_hole(rng: np.random.Generator, seed: int) -> SynthObject:
    Sx = uniform(rng, 0.13, 0.17)
    Sy = Sx * uniform(rng, 0.9, 1.1)
    T = uniform(rng, 0.012, 0.018)
    rhole = uniform(rng, 0.0065, 0.009)
    hx = uniform(rng, -1, 1) * max(Sx / 2 - 0.045, 0.0)
    hy = uniform(rng, -1, 1) * max(Sy / 2 - 0.045, 0.0)
    c = np.array([hx, hy])
    base = np.linspace(-np.pi, np.pi, 72, endpoint=False)
    corners = np.arctan2(np.array([Sy, Sy, -Sy, -Sy]) / 2 - hy, np.array([Sx, -Sx, -Sx, Sx]) / 2 - hx)
    ang = np.unique(np.r_[base, corners])
    d = np.c_[np.cos(ang), np.sin(ang)]
    with np.errstate(divide="ignore"):
        tx = np.where(d[:, 0] > 0, (Sx / 2 - hx) / d[:, 0], (-Sx / 2 - hx) / d[:, 0])
        ty = np.where(d[:, 1] > 0, (Sy / 2 - hy) / d[:, 1], (-Sy / 2 - hy) / d[:, 1])
    tt = np.minimum(np.abs(tx), np.abs(ty))
    rect = c + d * tt[:, None]
    circ = c + d * rhole
    mat = pick(
        rng,
        [
            wood(rng),
            Material((0.75, 0.76, 0.78), "brushed", (0.6, 0.6, 0.62), 250, 0.5, 40),
            Material(hsv(uniform(rng, 0, 1), 0.7, 0.75), "plain", specular=0.35, shininess=50),
            Material((0.35, 0.36, 0.38), "speckle", (0.5, 0.5, 0.5), 500, 0.2, 20),
        ],
    )
    parts = []
    for z in (T, 0.0):
        rows = np.stack([circ + (rect - circ) * s for s in np.linspace(0, 1, 4)])
        pts = np.concatenate([rows, np.full(rows.shape[:2] + (1,), z)], axis=2)
        v, f = grid_surface(pts, wrap=True)
        parts.append(make_part(v, f, mat, "top" if z > 0 else "bottom"))
    cornersxy = np.array([[Sx, Sy], [-Sx, Sy], [-Sx, -Sy], [Sx, -Sy]]) / 2
    for i in range(4):
        a, b = cornersxy[i], cornersxy[(i + 1) % 4]
        v = np.array([[*a, 0], [*b, 0], [*b, T], [*a, T]])
        parts.append(make_part(v, np.array([[0, 1, 2], [0, 2, 3]]), mat, f"side{i}"))
    hole_m = Material(tuple(0.6 * x for x in mat.color), "plain", specular=0.1, shininess=10)
    v, f = lathe(np.array([[rhole, 0.0], [rhole, T]]), 48)
    parts.append(make_part(v + np.r_[c, 0], f, hole_m, "hole"))
    anchors = {
        "hole": (np.array([hx, hy, T]), "air"),
        "corner": (np.array([Sx / 2 - 0.005, Sy / 2 - 0.005, 0.0]), "down"),
    }
    params = {"size": [Sx, Sy], "thickness": T, "hole_diameter": 2 * rhole, "hole_offset": [hx, hy]}
    return finish("plate_hole", seed, parts, anchors, params, rest=False)
