"""The kinematic tree of a URDF and the arm chain the controller drives.

:func:`kinematic_tree` checks that the file is a tree (one root, every link the child of at
most one joint, every link reachable from the root: anything else is a *loop* or a malformed
file). :func:`select_chain` then picks, from the file alone:

- the **arm**: the actuated joints (revolute, continuous, prismatic) on the path from the base
  link (default: the root) to the TCP link (default: ``tcp``, else ``tool0``), base first;
- the **fingers**: the joints named by the caller, else the prismatic joints in the subtree of
  the *wrist* (the child link of the arm's last joint) that are not on the arm;
- the **camera**: the wrist camera's optical frame (default ``camera_color_optical_frame`` where
  present).

Every other movable joint is locked at its default (0, clipped into its limits). Each arm joint
needs its position limits (``<limit lower upper>``, not for a continuous joint, which is given
+-2 pi and reported) and a velocity limit (``<limit velocity>``): the QP's bounds are hard.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from gta_core.errors import RobotDescriptionError

ACTUATED = ("revolute", "continuous", "prismatic")
JOINT_TYPES = (*ACTUATED, "fixed", "floating", "planar")
DEFAULT_TCP_LINKS = ("tcp", "tool0")  # tried in this order when no TCP link is given
DEFAULT_CAMERA_LINK = "camera_color_optical_frame"
CONTINUOUS_RANGE = 2 * math.pi  # rad each way a continuous arm joint is given


@dataclass(frozen=True)
class JointInfo:
    """One URDF joint: type, links, limits (rad or m, rad/s or m/s; None where the file has none)."""

    name: str
    type: str
    parent: str
    child: str
    lower: float | None
    upper: float | None
    velocity: float | None
    mimic: bool = False


@dataclass
class KinematicTree:
    """Links and joints of a URDF, checked to be a tree.

    Attributes:
        name: the file's name (for messages).   root: the root link.
        links: link names in file order.   joints: joint name -> :class:`JointInfo`.
        parent_joint: child link -> the joint above it.
    """

    name: str
    root: str
    links: list[str]
    joints: dict[str, JointInfo]
    parent_joint: dict[str, str]

    def path_to(self, link: str) -> list[str]:
        """Links from the root down to ``link`` (both included)."""
        out = [link]
        while out[-1] in self.parent_joint:
            out.append(self.joints[self.parent_joint[out[-1]]].parent)
        return out[::-1]

    def subtree_joints(self, link: str) -> list[str]:
        """Joints below ``link``, depth first in file order."""
        children: dict[str, list[str]] = {}
        for j in self.joints.values():
            children.setdefault(j.parent, []).append(j.name)
        out: list[str] = []
        stack = list(reversed(children.get(link, [])))
        while stack:
            j = stack.pop()
            out.append(j)
            stack.extend(reversed(children.get(self.joints[j].child, [])))
        return out


@dataclass
class Chain:
    """What the controller drives, chosen from the file (see the module doc).

    Attributes:
        base_link, tcp_link, wrist_link: link names.   camera_link: optical frame, or None.
        arm: (n,) arm joint names, base first.   fingers: finger joint names.
        q_min, q_max: (n,) position limits (rad or m).   v_max: (n,) velocity limits (rad/s or m/s).
        finger_max: the fingers' common travel (m), or None without fingers.
        locked: joint name -> value (rad or m) for every other movable joint.
        warnings: notes that do not stop the kinematics.
    """

    base_link: str
    tcp_link: str
    wrist_link: str
    camera_link: str | None
    arm: tuple[str, ...]
    fingers: tuple[str, ...]
    q_min: np.ndarray
    q_max: np.ndarray
    v_max: np.ndarray
    finger_max: float | None
    locked: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


def _float(el: ET.Element | None, attr: str, where: str) -> float | None:
    if el is None or el.get(attr) is None:
        return None
    try:
        v = float(el.get(attr, ""))
    except ValueError:
        raise RobotDescriptionError(f"{where}: {attr}={el.get(attr)!r} is not a number") from None
    if not math.isfinite(v):
        raise RobotDescriptionError(f"{where}: {attr}={el.get(attr)!r} is not finite")
    return v


def kinematic_tree(root: ET.Element, name: str) -> KinematicTree:
    """Links and joints of ``root`` (a ``<robot>``), checked to be a connected tree.

    Raises:
        RobotDescriptionError: a malformed joint or link, or a kinematic loop.
    """
    links: list[str] = []
    for el in root.findall("link"):
        ln = el.get("name")
        if not ln:
            raise RobotDescriptionError(f"{name}: malformed URDF, a <link> without a name")
        if ln in links:
            raise RobotDescriptionError(f"{name}: malformed URDF, link '{ln}' is defined twice")
        links.append(ln)
    if not links:
        raise RobotDescriptionError(f"{name}: malformed URDF, it has no <link>")
    known = set(links)
    joints: dict[str, JointInfo] = {}
    parent_joint: dict[str, str] = {}
    for el in root.findall("joint"):
        jn = el.get("name")
        where = f"{name}: joint '{jn}'"
        if not jn:
            raise RobotDescriptionError(f"{name}: malformed URDF, a <joint> without a name")
        if jn in joints:
            raise RobotDescriptionError(f"{name}: malformed URDF, joint '{jn}' is defined twice")
        jt = el.get("type", "")
        if jt not in JOINT_TYPES:
            raise RobotDescriptionError(f"{where}: malformed URDF, type {jt!r} is not one of {', '.join(JOINT_TYPES)}")
        p_el, c_el = el.find("parent"), el.find("child")
        parent = p_el.get("link") if p_el is not None else None
        child = c_el.get("link") if c_el is not None else None
        if not parent or not child:
            raise RobotDescriptionError(f"{where}: malformed URDF, it needs <parent link=.../> and <child link=.../>")
        for role, ln in (("parent", parent), ("child", child)):
            if ln not in known:
                raise RobotDescriptionError(f"{where}: malformed URDF, its {role} link '{ln}' is not defined")
        if parent == child:
            raise RobotDescriptionError(f"{where}: kinematic loop, the joint connects link '{parent}' to itself")
        if child in parent_joint:
            raise RobotDescriptionError(
                f"{name}: kinematic loop, link '{child}' is the child of both joint '{parent_joint[child]}' and "
                f"joint '{jn}'; a URDF must be a tree (close loops in the controller, not in the file)"
            )
        lim = el.find("limit")
        joints[jn] = JointInfo(
            jn, jt, parent, child,
            _float(lim, "lower", where), _float(lim, "upper", where), _float(lim, "velocity", where),
            mimic=el.find("mimic") is not None,
        )  # fmt: skip
        parent_joint[child] = jn
    roots = [ln for ln in links if ln not in parent_joint]
    if not roots:
        raise RobotDescriptionError(f"{name}: kinematic loop, every link has a parent joint, so there is no root link")
    reached = set(roots)
    frontier = list(roots)
    children: dict[str, list[str]] = {}
    for j in joints.values():
        children.setdefault(j.parent, []).append(j.child)
    while frontier:
        for c in children.get(frontier.pop(), []):
            if c not in reached:
                reached.add(c)
                frontier.append(c)
    cut = [ln for ln in links if ln not in reached]
    if cut:
        raise RobotDescriptionError(
            f"{name}: kinematic loop through link(s) {', '.join(cut)}: they are not reachable from a root link"
        )
    if len(roots) > 1:
        raise RobotDescriptionError(
            f"{name}: malformed URDF, {len(roots)} unconnected root links ({', '.join(roots)}); join them with a joint"
        )
    return KinematicTree(name, roots[0], links, joints, parent_joint)


def _link_list(tree: KinematicTree, limit: int = 40) -> str:
    more = f", ... ({len(tree.links)} in all)" if len(tree.links) > limit else ""
    return ", ".join(tree.links[:limit]) + more


def _pick_link(tree: KinematicTree, given: str | None, flag: str, defaults: tuple[str, ...]) -> str:
    if given is not None:
        if given not in tree.links:
            raise RobotDescriptionError(
                f"{flag} {given!r}: no such link in {tree.name}; its links are {_link_list(tree)}"
            )
        return given
    for d in defaults:
        if d in tree.links:
            return d
    raise RobotDescriptionError(
        f"{tree.name}: no link named {' or '.join(repr(d) for d in defaults)}; name the TCP link with {flag} "
        f"(one of {_link_list(tree)})"
    )


def _limits(j: JointInfo, tree: KinematicTree, warnings: list[str]) -> tuple[float, float, float]:
    where = f"{tree.name}: arm joint '{j.name}'"
    if j.velocity is None or j.velocity <= 0:
        unit = "m/s" if j.type == "prismatic" else "rad/s"
        raise RobotDescriptionError(
            f'{where} has no velocity limit; add <limit velocity="..."/> ({unit}): the QP needs a hard bound'
        )
    if j.type == "continuous":
        warnings.append(f"{where} is continuous; limited to +-{math.degrees(CONTINUOUS_RANGE):.0f} deg")
        return -CONTINUOUS_RANGE, CONTINUOUS_RANGE, j.velocity
    lo, hi = j.lower if j.lower is not None else 0.0, j.upper if j.upper is not None else 0.0
    if not lo < hi:
        raise RobotDescriptionError(f"{where} has no position range (<limit lower={lo:g} upper={hi:g}>); lower < upper")
    return lo, hi, j.velocity


def select_chain(
    tree: KinematicTree,
    base_link: str | None = None,
    tcp_link: str | None = None,
    camera_link: str | None = None,
    finger_joints: tuple[str, ...] | None = None,
) -> Chain:
    """The arm, fingers, camera and locked joints of ``tree`` (see the module doc).

    Raises:
        RobotDescriptionError: an unknown link or joint, a TCP not below the base, an arm joint without
            limits, a mimic joint on the arm.
    """
    base = _pick_link(tree, base_link, "--base-link", (tree.root,))
    tcp = _pick_link(tree, tcp_link, "--tcp-link", DEFAULT_TCP_LINKS)
    path = tree.path_to(tcp)
    if base not in path:
        raise RobotDescriptionError(
            f"{tree.name}: tcp link '{tcp}' is not below base link '{base}' (its path from the root: {' > '.join(path)})"
        )
    path = path[path.index(base) :]
    warnings: list[str] = []
    arm = [tree.parent_joint[ln] for ln in path[1:] if tree.joints[tree.parent_joint[ln]].type in ACTUATED]
    for jn in arm:
        if tree.joints[jn].mimic:
            raise RobotDescriptionError(f"{tree.name}: arm joint '{jn}' is a mimic joint; the arm needs free joints")
    lims = [_limits(tree.joints[jn], tree, warnings) for jn in arm]
    wrist = tree.joints[arm[-1]].child if arm else base
    if finger_joints is None:
        fingers = [jn for jn in tree.subtree_joints(wrist) if tree.joints[jn].type == "prismatic" and jn not in arm]
    else:
        fingers = list(finger_joints)
        for jn in fingers:
            if jn not in tree.joints:
                raise RobotDescriptionError(f"--finger-joints: no joint '{jn}' in {tree.name}")
            if jn in arm or tree.joints[jn].type not in ACTUATED:
                raise RobotDescriptionError(
                    f"--finger-joints: joint '{jn}' of {tree.name} is {'on the arm' if jn in arm else 'not movable'}"
                )
    finger_max = None
    if fingers:
        travel = [tree.joints[f].upper for f in fingers if tree.joints[f].upper is not None]
        finger_max = float(min(travel)) if travel else None
    cam = camera_link
    if cam is not None and cam not in tree.links:
        raise RobotDescriptionError(
            f"--camera-link {cam!r}: no such link in {tree.name}; its links are {_link_list(tree)}"
        )
    if cam is None and DEFAULT_CAMERA_LINK in tree.links:
        cam = DEFAULT_CAMERA_LINK
    locked = {}
    for j in tree.joints.values():
        if j.type in ACTUATED and j.name not in arm:
            lo = j.lower if j.lower is not None and j.type != "continuous" else -math.inf
            hi = j.upper if j.upper is not None and j.type != "continuous" else math.inf
            locked[j.name] = float(np.clip(0.0, lo, hi)) if lo <= hi else 0.0
    return Chain(
        base_link=base,
        tcp_link=tcp,
        wrist_link=wrist,
        camera_link=cam,
        arm=tuple(arm),
        fingers=tuple(fingers),
        q_min=np.array([lo for lo, _, _ in lims], dtype=np.float64),
        q_max=np.array([hi for _, hi, _ in lims], dtype=np.float64),
        v_max=np.array([v for _, _, v in lims], dtype=np.float64),
        finger_max=finger_max,
        locked=locked,
        warnings=warnings,
    )


ROTATIONAL_CONTROLLERS = ("AxisAlign",)


def dof_needed(controller_types: Iterable[str]) -> int:
    """Degrees of freedom a skill needs: 6 when any controller sets an orientation, else 3 (position, force)."""
    return 6 if any(t in ROTATIONAL_CONTROLLERS for t in controller_types) else 3


def check_dof(chain: Chain, needed: int, tree_name: str, why: str = "the task") -> None:
    """Raise RobotDescriptionError when the arm has fewer than ``needed`` actuated joints."""
    if len(chain.arm) < needed:
        joints = ", ".join(chain.arm) or "none"
        raise RobotDescriptionError(
            f"{tree_name}: the chain {chain.base_link} -> {chain.tcp_link} has {len(chain.arm)} actuated joints "
            f"({joints}) but {why} needs {needed} degrees of freedom; choose --base-link/--tcp-link around a "
            f"{needed}-axis arm"
        )


def pinocchio_xml(root: ET.Element, chain: Chain) -> str:
    """The URDF text Pinocchio builds from: ``root`` with continuous arm joints made revolute.

    Pinocchio gives a continuous joint two configuration variables (cos, sin); the controller's ``q``
    is one angle per joint, so a continuous arm joint gets the chain's bounded range instead.
    """
    copy = ET.fromstring(ET.tostring(root, encoding="unicode"))
    arm = dict(zip(chain.arm, zip(chain.q_min, chain.q_max, strict=True), strict=True))
    for el in copy.findall("joint"):
        jn = el.get("name", "")
        if jn in arm and el.get("type") == "continuous":
            el.set("type", "revolute")
            lim = el.find("limit")
            if lim is None:
                lim = ET.SubElement(el, "limit")
            lim.set("lower", repr(float(arm[jn][0])))
            lim.set("upper", repr(float(arm[jn][1])))
            lim.set("effort", lim.get("effort", "0"))
    return ET.tostring(copy, encoding="unicode")


def rename_links(xml: str, mapping: dict[str, str]) -> str:
    """URDF text with links renamed (``<link name>``, ``<parent link>``, ``<child link>``); joints keep theirs."""
    root = ET.fromstring(xml)
    for el in root.iter():
        if el.tag == "link" and el.get("name") in mapping:
            el.set("name", mapping[el.get("name", "")])
        elif el.tag in ("parent", "child") and el.get("link") in mapping:
            el.set("link", mapping[el.get("link", "")])
    return ET.tostring(root, encoding="unicode")
