"""Where a robot description comes from: the file, its xacro expansion, its packages and meshes.

A :class:`RobotSpec` names a ``.urdf`` or ``.xacro`` file and how to read it. :func:`read_description`
turns it into one URDF XML tree:

- a ``.xacro`` is expanded with the ``xacro`` package (PyPI), with ``xacro_args`` as its
  ``name:=value`` arguments; ``$(find pkg)`` resolves through the package search below;
- every ``<mesh filename=...>`` is rewritten to an absolute path:
  ``package://pkg/rel`` through ``package_paths`` (in order), then ``ROS_PACKAGE_PATH``;
  ``file:///abs`` as it is; a relative path against the file's folder.

A package folder is found under a search root as the root itself (its ``package.xml`` names the
package, or the folder has the package's name), ``root/pkg``, or any folder up to three levels
down whose ``package.xml`` names it (a workspace or a repository checkout holding several
packages). A mesh that cannot be found is a *warning*: kinematics need no meshes.
"""

from __future__ import annotations

import os
import re
import threading
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gta_core.errors import RobotDescriptionError, SchemaError

MAX_DESCRIPTION_BYTES = 20_000_000
_SEARCH_DEPTH = 3
_XACRO_LOCK = threading.Lock()  # xacro keeps its state in module globals


@dataclass(frozen=True)
class RobotSpec:
    """How to load a robot description (every field but ``urdf`` is optional).

    Attributes:
        urdf: the ``.urdf`` or ``.xacro`` file; None means the bundled GP4 description.
        package_paths: folders searched for ``package://`` and ``$(find)`` packages, before ``ROS_PACKAGE_PATH``.
        xacro_args: xacro arguments ``name -> value`` (``name:=value`` on the command line).
        base_link: the arm chain's first link (default: the tree's root).
        tcp_link: the arm chain's last link (default: a link named ``tcp``, else ``tool0``).
        camera_link: the wrist camera's optical frame (OpenCV axes); default ``camera_color_optical_frame``
            where the file has it.
        finger_joints: the gripper's finger joints (default: the prismatic joints below the wrist).
    """

    urdf: Path | None = None
    package_paths: tuple[Path, ...] = ()
    xacro_args: tuple[tuple[str, str], ...] = ()
    base_link: str | None = None
    tcp_link: str | None = None
    camera_link: str | None = None
    finger_joints: tuple[str, ...] | None = None

    def key(self) -> tuple[Any, ...]:
        """A hashable identity (the file's path and modification time included), for caching."""
        p = Path(self.urdf).resolve() if self.urdf is not None else None
        mtime = p.stat().st_mtime_ns if p is not None and p.is_file() else None
        env = os.environ.get("ROS_PACKAGE_PATH", "")
        return (str(p), mtime, tuple(str(x) for x in self.package_paths), self.xacro_args, env,
                self.base_link, self.tcp_link, self.camera_link, self.finger_joints)  # fmt: skip


@dataclass
class Description:
    """A description read into one URDF tree, mesh filenames made absolute.

    Attributes:
        path: the file it came from.
        root: the ``<robot>`` element (meshes rewritten).
        meshes: (link, original filename, resolved absolute path or None) for every mesh.
        warnings: one line per problem that does not stop the kinematics (a mesh not found).
    """

    path: Path
    root: ET.Element
    meshes: list[tuple[str, str, Path | None]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def xml(self) -> str:
        return ET.tostring(self.root, encoding="unicode")


def parse_xacro_arg(text: str) -> tuple[str, str]:
    """``"name:=value"`` -> ``("name", "value")``; raises RobotDescriptionError otherwise."""
    name, sep, value = text.partition(":=")
    if not sep or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_\-]*", name.strip()):
        raise RobotDescriptionError(f"--xacro-arg {text!r}: expected name:=value, e.g. prefix:=left_")
    return name.strip(), value


def search_roots(package_paths: Sequence[str | Path] = ()) -> list[Path]:
    """The package search roots: ``package_paths`` in order, then ``ROS_PACKAGE_PATH``'s entries."""
    env = [p for p in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if p]
    return [Path(p).expanduser() for p in (*package_paths, *env)]


def _package_name(folder: Path) -> str | None:
    manifest = folder / "package.xml"
    if not manifest.is_file():
        return None
    try:
        name = ET.parse(manifest).getroot().findtext("name")
    except (ET.ParseError, OSError):
        return None
    return name.strip() if name else None


def find_package(name: str, roots: Iterable[Path]) -> Path | None:
    """The folder of package ``name`` under the first root that holds it, or None (see the module doc)."""
    for root in roots:
        if not root.is_dir():
            continue
        if _package_name(root) == name or (root.name == name and _package_name(root) is None):
            return root
        if (root / name).is_dir():
            return root / name
        level = [root]
        for _ in range(_SEARCH_DEPTH):
            nxt: list[Path] = []
            for d in level:
                try:
                    subs = sorted(s for s in d.iterdir() if s.is_dir() and not s.name.startswith("."))
                except OSError:
                    continue
                for s in subs:
                    if _package_name(s) == name:
                        return s
                nxt.extend(subs)
            level = nxt
    return None


def _expand_xacro(path: Path, args: Sequence[tuple[str, str]], roots: list[Path]) -> str:
    try:
        import xacro
        from xacro import substitution_args as subst
    except ImportError as e:  # pragma: no cover - xacro is a dependency
        raise RobotDescriptionError(f"{path}: expanding a xacro needs the 'xacro' package (pip install xacro)") from e

    def find(pkg: str) -> str:
        where = find_package(pkg, roots)
        if where is None:
            raise RobotDescriptionError(
                f"{path}: xacro $(find {pkg}): package not found under --package-path "
                f"({', '.join(str(r) for r in roots) or 'none given'}) or ROS_PACKAGE_PATH"
            )
        return str(where)

    with _XACRO_LOCK:
        saved = subst._eval_find, subst._eval_dict["find"]
        subst._eval_find = find
        subst._eval_dict["find"] = find
        try:
            doc = xacro.process_file(str(path), mappings=dict(args))
            return doc.toxml()
        except RobotDescriptionError:
            raise
        except Exception as e:  # noqa: BLE001 - xacro raises XacroException, XML, name and eval errors
            msg = " ".join(str(e).split()) or type(e).__name__
            raise RobotDescriptionError(f"{path}: malformed xacro, it could not be expanded: {msg}") from None
        finally:
            subst._eval_find, subst._eval_dict["find"] = saved


def _resolve_mesh(uri: str, base: Path, roots: list[Path]) -> tuple[Path | None, str]:
    """(absolute path or None, why not found)."""
    if uri.startswith("package://"):
        pkg, _, rel = uri[len("package://") :].partition("/")
        where = find_package(pkg, roots)
        if where is None:
            return None, f"package '{pkg}' not found under --package-path or ROS_PACKAGE_PATH"
        p = where / rel
    elif uri.startswith("file://"):
        rest = uri[len("file://") :]
        p = Path(rest) if rest.startswith("/") else base / rest
    elif re.match(r"^[a-z][a-z0-9+.-]*://", uri):
        return None, "only package:// and file:// URIs and paths are supported"
    else:
        p = Path(uri) if Path(uri).is_absolute() else base / uri
    p = p.resolve()
    return (p, "") if p.is_file() else (None, f"no file {p}")


def _owning_link(parents: dict[ET.Element, ET.Element], el: ET.Element) -> str:
    while el in parents:
        el = parents[el]
        if el.tag == "link":
            return el.get("name", "?")
    return "?"


def read_description(spec: RobotSpec, default_path: Path) -> Description:
    """Read, expand and parse ``spec.urdf`` (or ``default_path``); rewrite its mesh filenames.

    Raises:
        RobotDescriptionError: no such file, malformed XML or xacro, a ``<robot>``-less document.
    """
    path = Path(spec.urdf if spec.urdf is not None else default_path).expanduser()
    if not path.is_file():
        if spec.urdf is None:
            raise RobotDescriptionError(
                f"robot description {path} not found; regenerate it with `python -m gta_core.robot.description`"
            )
        raise RobotDescriptionError(f"--urdf {path}: file not found")
    if path.stat().st_size > MAX_DESCRIPTION_BYTES:
        raise RobotDescriptionError(f"{path}: larger than {MAX_DESCRIPTION_BYTES} bytes; not a robot description")
    path = path.resolve()
    roots = search_roots(spec.package_paths)
    if spec.xacro_args and not path.name.endswith(".xacro"):
        raise RobotDescriptionError(f"--xacro-arg given but {path.name} is not a .xacro file")
    if path.name.endswith(".xacro"):
        text = _expand_xacro(path, spec.xacro_args, roots)
    else:
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as e:
            raise RobotDescriptionError(f"{path}: cannot read as UTF-8 text ({e})") from None
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise RobotDescriptionError(f"{path}: malformed URDF, not valid XML: {e}") from None
    if root.tag != "robot":
        raise RobotDescriptionError(f"{path}: malformed URDF, the root element is <{root.tag}>, expected <robot>")
    desc = Description(path, root)
    parents = {c: p for p in root.iter() for c in p}
    for mesh in root.iter("mesh"):
        uri = (mesh.get("filename") or "").strip()
        link = _owning_link(parents, mesh)
        if not uri:
            desc.warnings.append(f"{path.name}: link '{link}': a <mesh> without a filename")
            desc.meshes.append((link, uri, None))
            continue
        resolved, why = _resolve_mesh(uri, path.parent, roots)
        desc.meshes.append((link, uri, resolved))
        if resolved is None:
            desc.warnings.append(f"{path.name}: link '{link}': mesh {uri} not found ({why}); kinematics still run")
        else:
            mesh.set("filename", str(resolved))
    return desc


# --------------------------------------------------------------------------- the task file's robot: entry

ROBOT_FIELDS = ("urdf", "package_path", "xacro_args", "base_link", "tcp_link", "camera_link", "finger_joints")


def spec_from_mapping(raw: Any, where: str, base: Path) -> RobotSpec:
    """A :class:`RobotSpec` from a task file's ``robot:`` mapping (paths relative to ``base``).

    ``robot: {urdf: FILE, package_path: DIR | [DIR...], xacro_args: {name: value}, base_link: L,
    tcp_link: L, camera_link: L, finger_joints: [J...]}``; only ``urdf`` is required.

    Raises:
        SchemaError: naming ``where`` (the file), the field and the problem.
    """
    if not isinstance(raw, dict):
        raise SchemaError(f"{where}: robot: expected a mapping {{urdf, package_path, tcp_link, ...}}")
    unknown = [k for k in raw if k not in ROBOT_FIELDS]
    if unknown:
        raise SchemaError(f"{where}: robot.{unknown[0]}: unknown field; expected one of {', '.join(ROBOT_FIELDS)}")
    if not isinstance(raw.get("urdf"), str) or not raw["urdf"].strip():
        raise SchemaError(f"{where}: robot.urdf: expected the path of a .urdf or .xacro file")

    def strings(key: str) -> tuple[str, ...] | None:
        v = raw.get(key)
        if v is None:
            return None
        v = [v] if isinstance(v, str) else v
        if not isinstance(v, list) or not all(isinstance(x, str) and x.strip() for x in v):
            raise SchemaError(f"{where}: robot.{key}: expected a string or a list of strings")
        return tuple(v)

    def name(key: str) -> str | None:
        v = raw.get(key)
        if v is not None and (not isinstance(v, str) or not v.strip()):
            raise SchemaError(f"{where}: robot.{key}: expected a link name")
        return v

    xargs = raw.get("xacro_args") or {}
    if not isinstance(xargs, dict):
        raise SchemaError(f"{where}: robot.xacro_args: expected a mapping {{name: value}}")
    return RobotSpec(
        urdf=base / raw["urdf"],
        package_paths=tuple(base / p for p in strings("package_path") or ()),
        xacro_args=tuple((str(k), str(v)) for k, v in xargs.items()),
        base_link=name("base_link"),
        tcp_link=name("tcp_link"),
        camera_link=name("camera_link"),
        finger_joints=strings("finger_joints"),
    )


def spec_from_task_file(path: str | Path) -> RobotSpec | None:
    """The ``robot:`` entry of a task YAML file, or None where it has none (the bundled robot)."""
    import yaml

    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
        raise SchemaError(f"{path}: cannot read its robot entry ({' '.join(str(e).split())})") from None
    if not isinstance(doc, dict) or doc.get("robot") is None:
        return None
    return spec_from_mapping(doc["robot"], str(path), path.parent)
