"""Robot descriptions made by the tests: the bundled GP4 with renamed links, STL meshes in a ROS package."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from gta_core.robot.chain import rename_links
from gta_core.robot.description import generate_urdf

ET.register_namespace("xacro", "http://www.ros.org/wiki/xacro")  # keep xacro: prefixes when a test edits a xacro
RENAMED = {"tcp": "my_tcp", "tool0": "my_tool0"}
PACKAGE = "cell_description"


def write_ascii_stl(path: Path, size: float = 0.05) -> Path:
    """A closed cube of edge ``size`` m as ASCII STL (12 triangles)."""
    c = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float) * size - size / 2
    faces = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1),
             (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]  # fmt: skip
    lines = ["solid cube"]
    for f in faces:
        a, b, d = c[list(f)]
        n = np.cross(b - a, d - a)
        n /= np.linalg.norm(n)
        lines += [f"  facet normal {n[0]:.6f} {n[1]:.6f} {n[2]:.6f}", "    outer loop"]
        lines += [f"      vertex {v[0]:.6f} {v[1]:.6f} {v[2]:.6f}" for v in (a, b, d)]
        lines += ["    endloop", "  endfacet"]
    lines.append("endsolid cube")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


def make_package(root: Path, name: str = PACKAGE) -> Path:
    """``root/src/<name>`` with a package.xml and ``meshes/link.stl``; returns the package folder."""
    pkg = root / "src" / name
    (pkg / "meshes").mkdir(parents=True, exist_ok=True)
    (pkg / "package.xml").write_text(f'<?xml version="1.0"?>\n<package format="3"><name>{name}</name></package>\n')
    write_ascii_stl(pkg / "meshes" / "link.stl")
    return pkg


def add_meshes(xml: str, uri: str, links: tuple[str, ...] = ("link_1_s", "link_2_l", "link_3_u")) -> str:
    """Give ``links`` one more visual: the mesh at ``uri``."""
    root = ET.fromstring(xml)
    for link in root.findall("link"):
        if link.get("name") in links:
            vis = ET.SubElement(link, "visual")
            geo = ET.SubElement(vis, "geometry")
            ET.SubElement(geo, "mesh", filename=uri)
    return ET.tostring(root, encoding="unicode")


def renamed_cell(tmp: Path, uri: str = f"package://{PACKAGE}/meshes/link.stl") -> tuple[Path, Path]:
    """The bundled GP4 with tcp -> my_tcp, tool0 -> my_tool0 and package:// STL meshes.

    Returns (URDF path, the folder to pass as --package-path).
    """
    make_package(tmp / "ws")
    urdf = tmp / "cell" / "my_cell.urdf"
    urdf.parent.mkdir(parents=True, exist_ok=True)
    urdf.write_text(add_meshes(rename_links(generate_urdf(), RENAMED), uri))
    return urdf, tmp / "ws"


def edit_joint(xml: str, joint: str, **attrs: str | None) -> str:
    """Set (or with None, remove) attributes of ``joint``: ``type``, or ``limit_<attr>`` on its <limit>."""
    root = ET.fromstring(xml)
    for el in root.findall("joint"):
        if el.get("name") != joint:
            continue
        for k, v in attrs.items():
            target, key = (el.find("limit"), k[len("limit_") :]) if k.startswith("limit_") else (el, k)
            assert target is not None
            if v is None:
                target.attrib.pop(key, None)
            else:
                target.set(key, v)
    return ET.tostring(root, encoding="unicode")
