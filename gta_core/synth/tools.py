"""Builders of the tool-like classes (carried by the gripper): spatula, whisk, mug, screw, screwdriver.

Each ``<class>(rng, seed)`` draws one instance's shape and colours and returns it through
:func:`gta_core.synth.parts.finish` (see :mod:`gta_core.synth.objects` for the conventions).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gta_core.synth.classes import SynthObject
from gta_core.synth.mesh import Z_TO_X, Material, extrude, lathe, tube
from gta_core.synth.parts import STEEL, finish, handle_material, hsv, make_part, pick, plastic, rest_on_table, uniform


def spatula(rng: np.random.Generator, seed: int) -> SynthObject:
    total = uniform(rng, 0.26, 0.31)
    Lb = uniform(rng, 0.085, 0.12)
    wt = uniform(rng, 0.06, 0.09)
    wn = uniform(rng, 0.02, 0.03)
    n_exp = pick(rng, [2.0, 4.0, 8.0])  # round paddle .. square turner
    thick = uniform(rng, 0.0025, 0.004)
    e = min(uniform(rng, 0.2, 0.5) * Lb, 0.045)
    xs = np.linspace(0, Lb - e, 24)
    s = np.clip(xs / (0.45 * Lb), 0, 1)
    h = wn / 2 + (wt / 2 - wn / 2) * (3 * s**2 - 2 * s**3)
    th = np.linspace(-np.pi / 2, np.pi / 2, 33)[1:-1]
    cap_x = Lb - e + e * np.sign(np.cos(th)) * np.abs(np.cos(th)) ** (2 / n_exp)
    cap_y = (wt / 2) * np.sign(np.sin(th)) * np.abs(np.sin(th)) ** (2 / n_exp)
    outline = np.concatenate([np.c_[xs, -h], np.c_[cap_x, cap_y], np.c_[xs[::-1], h[::-1]]])
    blade_m = pick(
        rng,
        [STEEL, plastic(rng), Material(hsv(uniform(rng, 0, 1), 0.6, 0.7), "plain", specular=0.15, shininess=15)],
    )
    parts = [make_part(v, f, blade_m, "blade") for v, f in extrude(outline, 0.0, thick)]
    # neck: bends up from the blade, then the handle continues at a shallow angle
    rise = uniform(rng, 0.015, 0.03)
    Ln = uniform(rng, 0.03, 0.045)
    t = np.linspace(0, 1, 12)
    neck = np.c_[-Ln * t + 0.01, np.zeros_like(t), thick / 2 + rise * (3 * t**2 - 2 * t**3)]
    parts.append(make_part(*tube(neck, 0.003, 10, ry=uniform(rng, 0.006, 0.009)), blade_m, "neck"))
    Lh = total - Lb - Ln + 0.01
    ang = np.radians(uniform(rng, 1, 6))
    hs = np.linspace(0, 1, 24)
    start = neck[-1]
    hp = start + np.c_[-Lh * hs * np.cos(ang), np.zeros_like(hs), Lh * hs * np.sin(ang)]
    hr = uniform(rng, 0.006, 0.009)
    hw = uniform(rng, 0.009, 0.013)
    style = pick(rng, ["straight", "bulb", "taper"])
    prof = np.ones_like(hs)
    if style == "bulb":
        prof = 0.8 + 0.35 * np.sin(np.pi * hs**1.5)
    elif style == "taper":
        prof = 0.7 + 0.4 * hs
    prof = prof * np.sqrt(np.clip(1 - ((hs - 0.5) / 0.5) ** 8, 0.05, 1))  # rounded ends
    handle_m = handle_material(rng)
    parts.append(make_part(*tube(hp, hr * prof, 14, ry=hw * prof), handle_m, "handle"))
    grip = hp[int(0.55 * (len(hp) - 1))]
    anchors = {
        "handle": (grip, "down"),
        "neck": (np.array([0.006, 0.0, 0.0]), "down"),
        "tip": (np.array([Lb - 0.008, 0.0, 0.0]), "down"),
    }
    params = {"length": total, "blade_length": Lb, "blade_width": wt, "blade_shape": n_exp, "handle_style": style}
    # the blade lies flat on the table; the handle rises from the bend
    return finish("spatula", seed, parts, anchors, params, rest=False)


def whisk(rng: np.random.Generator, seed: int) -> SynthObject:
    total = uniform(rng, 0.25, 0.31)
    Lh = uniform(rng, 0.10, 0.13)
    rh = uniform(rng, 0.010, 0.014)
    Lw = total - Lh
    R = uniform(rng, 0.025, 0.036)
    n_loops = int(rng.integers(4, 8))
    wr = uniform(rng, 0.0009, 0.0013)
    rn = 0.55 * rh
    style = pick(rng, ["cylinder", "bulb", "flared"])
    zs = np.linspace(0, 1, 20)
    if style == "cylinder":
        rr = np.ones_like(zs)
    elif style == "bulb":
        rr = 0.85 + 0.3 * np.sin(np.pi * zs)
    else:
        rr = 0.8 + 0.35 * zs
    rr = rr * np.sqrt(np.clip(1 - ((zs - 0.5) / 0.5) ** 10, 0.0, 1))
    prof = np.c_[np.r_[0, rh * rr[1:-1], 0.7 * rh, 0], np.r_[-Lh, -Lh + zs[1:-1] * (Lh - 0.02), -0.004, 0]]
    prof[0, 1] = -Lh
    handle_m = handle_material(rng)
    v, f = lathe(prof, 32)
    parts = [make_part(v, f, handle_m, "handle", R=Z_TO_X)]
    fv, ff = lathe(np.array([[0, -0.022], [rh * 0.75, -0.022], [rh * 0.7, -0.002], [rn, 0.004], [0, 0.004]]), 32)
    parts.append(make_part(fv, ff, STEEL, "ferrule", R=Z_TO_X))
    c = 0.6
    xi = np.linspace(0, 1, 40)
    r = np.where(
        xi <= c,
        rn + (R - rn) * np.sin(np.pi / 2 * np.clip(xi / c, 0, 1)),
        R * np.sqrt(np.clip(1 - ((xi - c) / (1 - c)) ** 2, 0, 1)),
    )
    for k in range(n_loops):
        phi = np.pi / 2 + np.pi * k / n_loops  # loop 0 lies in the vertical plane
        x = np.r_[xi, xi[::-1][1:]] * Lw
        rr2 = np.r_[r, -r[::-1][1:]]
        path = np.c_[x, rr2 * np.cos(phi), rr2 * np.sin(phi)]
        parts.append(make_part(*tube(path, wr, 6), STEEL, f"wire{k}"))
    anchors = {
        "handle": (np.array([-0.5 * Lh, 0, 0]), "down"),
        "neck": (np.array([-0.01, 0, 0]), "down"),
        "tip": (np.array([Lw, 0, 0]), "tip_closest"),
    }
    params = {"length": total, "handle_length": Lh, "balloon_radius": R, "loops": n_loops, "handle_style": style}
    pts = {k: a for k, (a, _) in anchors.items()}
    parts, pts = rest_on_table(parts, pts)
    # the tip is snapped from just above the crossing of the wires (after resting)
    anchors2 = {k: (pts[k], h) for k, (_, h) in anchors.items()}
    # the tip: on top of the vertical wire loop, just short of its far end
    anchors2["tip"] = (
        pts["tip"] - 0.004 * (pts["tip"] - pts["neck"]) / np.linalg.norm(pts["tip"] - pts["neck"]),
        "down",
    )
    return finish("whisk", seed, parts, anchors2, params, rest=False)


def mug(rng: np.random.Generator, seed: int) -> SynthObject:
    Ro = uniform(rng, 0.036, 0.046)
    H = uniform(rng, 0.085, 0.105)
    t = uniform(rng, 0.004, 0.0055)
    tb = uniform(rng, 0.006, 0.009)
    shape = pick(rng, ["straight", "tapered", "barrel"])

    def r_at(z: float | np.ndarray) -> Any:
        s = np.asarray(z) / H
        if shape == "tapered":
            return Ro * (0.84 + 0.16 * s)
        if shape == "barrel":
            return Ro * (0.9 + 0.14 * np.sin(np.pi * s))
        return Ro * np.ones_like(s)

    zs = np.linspace(0.004, H, 14)
    outer = [(0.0, 0.0), (float(r_at(0)) - 0.003, 0.0), (float(r_at(0)), 0.003)] + [(float(r_at(z)), z) for z in zs]
    lip = [(float(r_at(H)) - t / 2, H + t * 0.4)]
    inner = [(float(r_at(z)) - t, max(z, tb)) for z in zs[::-1]] + [(0.0, tb)]
    prof = np.array(outer + lip + inner)
    body_c = pick(
        rng,
        [
            hsv(uniform(rng, 0, 1), uniform(rng, 0.5, 0.85), uniform(rng, 0.5, 0.9)),
            hsv(uniform(rng, 0, 1), 0.05, 0.93),
            (0.1, 0.1, 0.12),
        ],
    )
    pattern = pick(rng, ["plain", "plain", "stripes", "dots"])
    c2 = hsv(uniform(rng, 0, 1), 0.3, 0.95)
    body_m = Material(body_c, pattern, c2, uniform(rng, 40, 80), specular=0.45, shininess=50)
    in_m = Material(pick(rng, [body_c, (0.92, 0.92, 0.9)]), "plain", specular=0.45, shininess=50)
    n_out = len(outer) + 1
    v, f = lathe(prof[:n_out], 64)
    parts = [make_part(v, f, body_m, "body")]
    v, f = lathe(prof[n_out - 1 :], 64)
    parts.append(make_part(v, f, in_m, "inside"))
    hstyle = pick(rng, ["round", "square", "ear"])
    w = uniform(rng, 0.022, 0.034)
    z_top = H * uniform(rng, 0.75, 0.88)
    z_bot = H * uniform(rng, 0.15, 0.32)
    zc, hz = (z_top + z_bot) / 2, (z_top - z_bot) / 2
    th = np.linspace(-np.pi / 2, np.pi / 2, 30)
    ex = 2.0 if hstyle == "round" else (6.0 if hstyle == "square" else 2.0)
    cx = np.sign(np.cos(th)) * np.abs(np.cos(th)) ** (2 / ex)
    cz = np.sign(np.sin(th)) * np.abs(np.sin(th)) ** (2 / ex)
    if hstyle == "ear":
        cx = cx * (1 + 0.35 * np.sin(th))
    zp = zc - hz * cz[::-1]
    xp = r_at(zp) - 0.003 + w * cx[::-1]
    path = np.c_[xp, np.zeros_like(xp), zp][::-1]  # from top to bottom
    hr = uniform(rng, 0.004, 0.0055)
    parts.append(
        make_part(*tube(path, uniform(rng, 0.005, 0.007), 12, up=np.array([0, 1.0, 0]), ry=hr), body_m, "handle")
    )
    top_k = int(0.22 * (len(path) - 1))
    anchors = {
        "handle": (path[top_k] + np.array([0.0, 0.0, 0.02]), "closest:handle"),
        "rim": (np.array([-(float(r_at(H)) - t / 2), 0.0, 0.0]), "down"),
        "center": (np.array([0.0, 0.0, H + t * 0.4]), "air"),
        "bottom": (np.array([0.0, 0.0, 0.0]), "down"),
    }
    params = {"radius": Ro, "height": H, "shape": shape, "handle_style": hstyle, "pattern": pattern}
    obj = finish("mug", seed, parts, anchors, params, rest=False)
    return obj


def screw(rng: np.random.Generator, seed: int) -> SynthObject:
    L = uniform(rng, 0.06, 0.08)
    rM = uniform(rng, 0.0045, 0.0055)
    rm = rM * uniform(rng, 0.75, 0.82)
    pitch = uniform(rng, 0.0025, 0.0035)
    Lt = uniform(rng, 0.006, 0.009)
    head = pick(rng, ["pan", "hex", "flat"])
    hh = uniform(rng, 0.005, 0.0065)
    rh = uniform(rng, 0.0078, 0.0095)
    mat = pick(
        rng,
        [
            STEEL,
            Material((0.78, 0.68, 0.35), "brushed", (0.6, 0.5, 0.2), 300, 0.6, 60),
            Material((0.16, 0.16, 0.17), "brushed", (0.1, 0.1, 0.1), 300, 0.5, 50),
            Material((0.8, 0.62, 0.35), "brushed", (0.6, 0.45, 0.25), 300, 0.6, 60),
        ],
    )
    Ls = L - hh
    zs = np.arange(0.0, Ls + 1e-9, pitch / 8)
    zs[-1] = Ls

    def rf(k: np.ndarray, phi: np.ndarray) -> np.ndarray:
        z = zs[np.clip(k, 0, len(zs) - 1)]
        frac = np.mod(z / pitch + phi / (2 * np.pi), 1.0)
        tri = 1 - np.abs(2 * frac - 1)
        r = rm + (rM - rm) * tri
        taper = np.clip(z / Lt, 0, 1)
        return r * (0.15 + 0.85 * taper) * np.where(z <= 1e-9, 0.0, 1.0)

    v, f = lathe(np.c_[np.ones_like(zs), zs], 32, rf)
    parts = [make_part(v, f, mat, "shaft", R=Z_TO_X)]
    if head == "hex":
        ang = np.linspace(0, 2 * np.pi, 7)[:-1]
        for v, f in extrude(np.c_[rh * np.cos(ang), rh * np.sin(ang)], Ls, L):
            parts.append(make_part(v, f, mat, "head", R=Z_TO_X))
    else:
        if head == "pan":
            hp = [(rm, Ls), (rh, Ls), (rh, Ls + hh * 0.45)]
            hp += [(rh * np.cos(a), Ls + hh * 0.45 + hh * 0.55 * np.sin(a)) for a in np.linspace(0.3, np.pi / 2, 6)]
        else:
            hp = [(rm, Ls), (rh, L - 0.0012), (rh, L), (0.0, L)]
        hp[-1] = (0.0, L)
        v, f = lathe(np.array(hp), 40)
        slot_m = Material(mat.color, "slot", tuple(0.25 * c for c in mat.color), 1.0, mat.specular, mat.shininess)
        slot_m.params = {"axis": "x", "width": 0.0012, "length": rh * 1.6, "cross": bool(rng.integers(2))}
        part = make_part(v, f, slot_m, "head", R=Z_TO_X)
        parts.append(part)
    # head: centre of the head's end face (on the axis); tip: top of the point, 2.5 mm from its end
    anchors = {"head": (np.array([L + 0.003, 0, 0]), "closest"), "tip": (np.array([0.0025, 0, 0]), "down")}
    params = {"length": L, "diameter": 2 * rM, "pitch": pitch, "head": head}
    return finish("screw", seed, parts, anchors, params, rest=True)


def screwdriver(rng: np.random.Generator, seed: int) -> SynthObject:
    total = uniform(rng, 0.18, 0.23)
    Lh = uniform(rng, 0.085, 0.11)
    rh = uniform(rng, 0.013, 0.017)
    Ls = total - Lh
    rs = uniform(rng, 0.0025, 0.0035)
    tip = pick(rng, ["slotted", "phillips"])
    zs = np.linspace(0, Ls, 40)

    def rf(k: np.ndarray, phi: np.ndarray) -> np.ndarray:
        z = zs[np.clip(k, 0, len(zs) - 1)]
        s = np.clip(z / 0.012, 0, 1)
        if tip == "slotted":
            a = 1.0 + 0.5 * (1 - s)
            b = 0.25 + 0.75 * s
            return 1 / np.sqrt((np.cos(phi) / a) ** 2 + (np.sin(phi) / b) ** 2)
        return (0.3 + 0.7 * s) * (1 - 0.35 * (1 - s) * np.abs(np.cos(2 * phi)) ** 4) + 0 * phi

    prof = np.c_[np.full_like(zs, rs), zs]
    prof[0, 0] = rs * (0.9 if tip == "slotted" else 0.15)
    v, f = lathe(prof, 24, rf)
    parts = [make_part(v, f, STEEL, "shaft", R=Z_TO_X)]
    flutes = int(rng.integers(0, 2)) * int(rng.integers(5, 9))
    hz = np.linspace(0, 1, 30)
    style = pick(rng, ["straight", "bulb"])
    rr = np.where(hz < 0.12, 0.55 + 0.45 * hz / 0.12, 1.0)
    if style == "bulb":
        rr = rr * (0.9 + 0.15 * np.sin(np.pi * hz))
    rr = rr * np.sqrt(np.clip(1 - ((hz - 0.5) / 0.5) ** 12, 0.0, 1))
    hprof = np.c_[rh * rr, Ls - 0.005 + hz * Lh]
    hprof[0, 0] = rs * 1.5

    def fl(k: np.ndarray, phi: np.ndarray) -> np.ndarray:
        return 1 - 0.09 * np.maximum(0, np.cos(flutes * phi)) ** 2 if flutes else np.ones(np.broadcast(k, phi).shape)

    v, f = lathe(hprof, 48, fl)
    hm = plastic(rng, dark_ok=True)
    hm.pattern = pick(rng, ["plain", "stripes"])
    hm.color2 = hsv(uniform(rng, 0, 1), 0.8, 0.3)
    hm.scale = uniform(rng, 25, 45)
    parts.append(make_part(v, f, hm, "handle", R=Z_TO_X))
    anchors = {
        "handle": (np.array([Ls + 0.5 * Lh, 0, 0]), "down_after_rest"),
        "tip": (np.array([0.003, 0, 0]), "down_after_rest"),  # top of the blade, 3 mm from its end
    }
    params = {"length": total, "handle_length": Lh, "handle_radius": rh, "tip": tip, "flutes": flutes}
    pts = {k: a for k, (a, _) in anchors.items()}
    parts, pts = rest_on_table(parts, pts)
    anchors2 = {"handle": (pts["handle"], "down"), "tip": (pts["tip"], "down")}
    return finish("screwdriver", seed, parts, anchors2, params, rest=False)
