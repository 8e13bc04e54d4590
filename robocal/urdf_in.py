"""URDF reader: the serial chain of a 6-joint arm (robocal.urdf_dh finds its DH table).

Reading (:func:`parse_urdf`): the chain from the root link to the last link; ``revolute`` / ``continuous`` joints
in order (exactly 6), ``fixed`` joints folded into the next joint's origin, any joint axis (URDF's default
``1 0 0`` when absent), metres and radians converted to mm and degrees, joint limits read (``continuous`` joints
have none: ±inf). Side branches of fixed joints only (sensor frames, a ROS ``base`` link) are ignored; after the
last moving joint the fixed links must form one path, whose end is the tool (or a leaf named ``tool0``, the
ROS-Industrial flange frame, when they branch). The XML is parsed with the standard library's expat (the parser
of ``xml.etree.ElementTree``, used directly for line numbers), after refusing any DOCTYPE or ENTITY declaration.
Every problem is one ValueError line naming the file and the element (with its line).

The joints' geometry is kept as URDF has it (:class:`UrdfChain`: joint origins and axes, mm and unit vectors),
with :func:`chain_fk` the URDF's own forward kinematics. This module imports no other robocal model (the
kinematics module dispatches ``.urdf`` files here through robocal.urdf_dh).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

N_JOINTS = 6
DEG = math.pi / 180.0
MAX_URDF_BYTES = 10_000_000  # a URDF with every visual and collision element is a few hundred kB
MOVING = ("revolute", "continuous")
KNOWN_TYPES = ("revolute", "continuous", "fixed", "prismatic", "floating", "planar")


def rpy_matrix(rpy_rad: FloatArray) -> FloatArray:
    """URDF's fixed-axis roll, pitch, yaw (rad) as a rotation (3, 3): Rz(y)·Ry(p)·Rx(r)."""
    r, p, y = (float(v) for v in rpy_rad)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


# ------------------------------------------------------------------------------------------------- XML reading


@dataclass
class _El:
    """An XML element with its source line (expat's, 1-based)."""

    tag: str
    attrib: dict[str, str]
    line: int
    children: list[_El] = field(default_factory=list)

    def find(self, tag: str) -> _El | None:
        return next((c for c in self.children if c.tag == tag), None)


_DECL = re.compile(rb"<!\s*(DOCTYPE|ENTITY)", re.IGNORECASE)


def _parse_xml(data: bytes, where: str) -> _El:
    """The element tree of ``data``; ValueError (one line) for broken XML or any DOCTYPE / ENTITY declaration."""
    from xml.parsers import expat

    m = _DECL.search(data)
    if m is not None:
        line = data.count(b"\n", 0, m.start()) + 1
        raise ValueError(f"{where}: line {line}: <!{m.group(1).decode().upper()}> declarations are refused "
                         "(entity expansion and external entities); a URDF needs none")
    parser = expat.ParserCreate()
    stack: list[_El] = []
    root: list[_El] = []

    def start(tag: str, attrib: dict[str, str]) -> None:
        el = _El(tag, dict(attrib), parser.CurrentLineNumber)
        (stack[-1].children if stack else root).append(el)
        stack.append(el)

    def end(tag: str) -> None:
        stack.pop()

    def refuse(*args: Any) -> None:  # a declaration the byte scan did not see (e.g. in another encoding)
        raise ValueError(f"{where}: line {parser.CurrentLineNumber}: DOCTYPE/ENTITY declarations are refused "
                         "(entity expansion and external entities); a URDF needs none")

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.StartDoctypeDeclHandler = refuse
    parser.EntityDeclHandler = refuse
    try:
        parser.Parse(data, True)
    except expat.ExpatError as exc:
        raise ValueError(f"{where}: not well-formed XML (line {exc.lineno}, column {exc.offset + 1}: "
                         f"{expat.ErrorString(exc.code)})") from None
    return root[0]


# ------------------------------------------------------------------------------------------------ the chain


@dataclass(frozen=True)
class UrdfChain:
    """The serial chain of a URDF, in mm and degrees.

    ``origins`` (6, 4, 4): moving joint i's frame in the previous moving link's frame (the root for i = 0), the
    fixed joints between folded in; ``axes`` (6, 3): unit joint axes in their joint frames; ``flange`` (4, 4):
    the first link fixed to the last moving link in that link's frame (identity when none); ``tool`` (4, 4): the
    end link in the last moving link's frame; ``limits_deg`` (6, 2): [lower, upper], ±inf for continuous joints.
    """

    name: str
    root_link: str
    tool_link: str
    flange_link: str
    joint_names: tuple[str, ...]
    origins: FloatArray
    axes: FloatArray
    flange: FloatArray
    tool: FloatArray
    limits_deg: FloatArray

    def joint_lines(self) -> tuple[FloatArray, FloatArray]:
        """Points (6, 3) mm and unit directions (6, 3) of the joint axes in the root link at q = 0."""
        T = np.eye(4)
        pts, dirs = np.empty((N_JOINTS, 3)), np.empty((N_JOINTS, 3))
        for i in range(N_JOINTS):  # loop over joints
            T = T @ self.origins[i]
            pts[i], dirs[i] = T[:3, 3], T[:3, :3] @ self.axes[i]
        return pts, dirs

    def at_zero(self) -> tuple[FloatArray, FloatArray]:
        """The flange and end links in the root link at q = 0, (4, 4) each."""
        T = np.eye(4)
        for i in range(N_JOINTS):
            T = T @ self.origins[i]
        return T @ self.flange, T @ self.tool


def chain_fk(chain: UrdfChain, q_deg: Any) -> FloatArray:
    """The end (tool) link in the root link, (N, 4, 4) mm, for joint values q (N, 6) deg: the URDF's own FK,
    T = O_1·Rot(u_1, q_1)·…·O_6·Rot(u_6, q_6)·Tool."""
    q = np.asarray(q_deg, dtype=float)
    q = q[None, :] if q.ndim == 1 else q
    if q.ndim != 2 or q.shape[1] != N_JOINTS:
        raise ValueError(f"joint angles: expected shape (N, 6), got {q.shape}")
    n = q.shape[0]
    T = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    for i in range(N_JOINTS):  # loop over joints, not samples
        T = T @ (chain.origins[i] @ _axis_rotations(chain.axes[i], q[:, i] * DEG))
    out: FloatArray = T @ chain.tool
    return out


def _axis_rotations(u: FloatArray, angles: FloatArray) -> FloatArray:
    """Rotations (N, 4, 4) about the unit axis u (3,) by ``angles`` (N,) rad (Rodrigues)."""
    K = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
    s, c = np.sin(angles)[:, None, None], np.cos(angles)[:, None, None]
    R = np.zeros((angles.shape[0], 4, 4))
    R[:, :3, :3] = np.eye(3) + s * K + (1.0 - c) * (K @ K)
    R[:, 3, 3] = 1.0
    return R


def _numbers(el: _El, key: str, n: int, default: str, what: str, where: str) -> FloatArray:
    text = el.attrib.get(key, default)
    parts = text.split()
    try:
        vals = np.array([float(p) for p in parts])
    except ValueError:
        vals = np.array([])
    if vals.shape != (n,) or not np.all(np.isfinite(vals)):
        hint = "; expand xacro macros first (xacro robot.urdf.xacro > robot.urdf)" if "$" in text else ""
        raise ValueError(f"{where}: line {el.line}: {what} <{el.tag} {key}=\"{text[:40]}\">: expected {n} finite "
                         f"numbers{hint}")
    return vals


def _origin(joint: _El, what: str, where: str) -> FloatArray:
    """The joint's <origin> as a (4, 4) transform, mm (identity when absent)."""
    T = np.eye(4)
    o = joint.find("origin")
    if o is not None:
        T[:3, 3] = _numbers(o, "xyz", 3, "0 0 0", what, where) * 1000.0
        T[:3, :3] = rpy_matrix(_numbers(o, "rpy", 3, "0 0 0", what, where))
    return T


@dataclass(frozen=True)
class _Joint:
    name: str
    kind: str
    parent: str
    child: str
    line: int
    origin: FloatArray
    axis: FloatArray
    limits_deg: tuple[float, float]


def _joint(el: _El, where: str) -> _Joint:
    name = el.attrib.get("name", "")
    what = f"joint {name!r}" if name else "a <joint> without a name"
    kind = el.attrib.get("type", "")
    if kind not in KNOWN_TYPES:
        raise ValueError(f"{where}: line {el.line}: {what} has type {kind!r} (URDF types: {', '.join(KNOWN_TYPES)})")
    if kind not in MOVING + ("fixed",):
        raise ValueError(f"{where}: line {el.line}: {what} is {kind}; robocal calibrates arms of revolute joints "
                         "(revolute, continuous and fixed joints only)")
    if el.find("mimic") is not None:
        raise ValueError(f"{where}: line {el.find('mimic').line}: {what} is a mimic joint (coupled to another "  # type: ignore[union-attr]
                         "joint); robocal calibrates 6 independent joints")
    links = []
    for tag in ("parent", "child"):
        sub = el.find(tag)
        if sub is None or not sub.attrib.get("link"):
            raise ValueError(f"{where}: line {el.line}: {what} has no <{tag} link=\"...\">")
        links.append(sub.attrib["link"])
    if not name:
        raise ValueError(f"{where}: line {el.line}: a <joint> without a name")
    axis = np.array([1.0, 0.0, 0.0])
    lim = (-math.inf, math.inf)
    if kind in MOVING:
        ax = el.find("axis")
        if ax is not None:
            axis = _numbers(ax, "xyz", 3, "1 0 0", what, where)
            norm = float(np.linalg.norm(axis))
            if not norm > 1e-9:
                raise ValueError(f"{where}: line {ax.line}: {what} <axis xyz=\"{ax.attrib.get('xyz', '')}\">: a zero "
                                 "vector has no direction")
            axis = axis / norm
        le = el.find("limit")
        if kind == "revolute":
            if le is None:
                raise ValueError(f"{where}: line {el.line}: {what} is revolute without <limit lower=\"...\" "
                                 "upper=\"...\"> (rad); give its limits, or make it continuous")
            lo, hi = (float(_numbers(le, k, 1, "0", what, where)[0]) / DEG for k in ("lower", "upper"))
            if not lo < hi:
                raise ValueError(f"{where}: line {le.line}: {what} <limit lower=\"{le.attrib.get('lower', '0')}\" "
                                 f"upper=\"{le.attrib.get('upper', '0')}\">: lower must be below upper")
            lim = (lo, hi)
    return _Joint(name, kind, links[0], links[1], el.line, _origin(el, what, where), axis, lim)


def parse_urdf(data: bytes, where: str = "URDF") -> UrdfChain:
    """The serial chain of URDF bytes (see the module docstring); one ValueError line per problem."""
    root = _parse_xml(data, where)
    if root.tag != "robot":
        raise ValueError(f"{where}: line {root.line}: the root element is <{root.tag}>, not <robot>: not a URDF")
    macro = next((el for el in root.children if el.tag.startswith("xacro:")), None)
    if macro is not None:
        raise ValueError(f"{where}: line {macro.line}: <{macro.tag}> is a xacro macro; expand it first "
                         "(xacro robot.urdf.xacro > robot.urdf)")
    name = root.attrib.get("name", "robot") or "robot"
    links: dict[str, int] = {}
    for el in root.children:
        if el.tag == "link":
            ln = el.attrib.get("name", "")
            if not ln:
                raise ValueError(f"{where}: line {el.line}: a <link> without a name")
            if ln in links:
                raise ValueError(f"{where}: line {el.line}: link {ln!r} is defined twice (first on line {links[ln]})")
            links[ln] = el.line
    joints = [_joint(el, where) for el in root.children if el.tag == "joint"]
    seen: dict[str, _Joint] = {}
    parent_of: dict[str, _Joint] = {}
    children: dict[str, list[_Joint]] = {}
    for j in joints:
        if j.name in seen:
            raise ValueError(f"{where}: line {j.line}: joint {j.name!r} is defined twice (first on line "
                             f"{seen[j.name].line})")
        seen[j.name] = j
        for ln in (j.parent, j.child):
            if ln not in links:
                raise ValueError(f"{where}: line {j.line}: joint {j.name!r} names link {ln!r}, which has no <link>")
        if j.child in parent_of:
            raise ValueError(f"{where}: line {j.line}: link {j.child!r} has two parent joints ({parent_of[j.child].name!r} "
                             f"and {j.name!r}): a closed loop, not a serial chain")
        parent_of[j.child] = j
        children.setdefault(j.parent, []).append(j)
    moving = [j for j in joints if j.kind in MOVING]
    if len(moving) != N_JOINTS:
        names = ", ".join(repr(j.name) for j in moving[:10]) + (", ..." if len(moving) > 10 else "")
        raise ValueError(f"{where}: {len(moving)} moving (revolute/continuous) joints ({names or 'none'}); robocal "
                         f"calibrates arms of exactly {N_JOINTS}")
    roots = [ln for ln in links if ln not in parent_of]
    if not roots:
        raise ValueError(f"{where}: every link has a parent joint: the joints form a loop, there is no root link")
    if len(roots) > 1:
        # links without any joint (a lone <link name="world"/>) are not chains
        used = [ln for ln in roots if ln in children]
        if len(used) != 1:
            shown = ", ".join(repr(r) for r in (used or roots)[:5])
            raise ValueError(f"{where}: several chains (root links {shown}); a URDF for robocal holds one arm")
        roots = used
    base = roots[0]

    def has_moving(link: str) -> bool:
        stack = [link]
        while stack:  # iterative: a deep chain cannot overflow the stack
            for j in children.get(stack.pop(), []):
                if j.kind in MOVING:
                    return True
                stack.append(j.child)
        return False

    # walk from the root along the one branch that holds moving joints
    path: list[_Joint] = []
    link = base
    reached = {base}
    while True:
        kids = children.get(link, [])
        ahead = [j for j in kids if j.kind in MOVING or has_moving(j.child)]
        if len(ahead) > 1:
            shown = ", ".join(repr(j.name) for j in ahead)
            raise ValueError(f"{where}: line {links[link]}: link {link!r} branches into several chains of moving joints "
                             f"(joints {shown}); robocal calibrates one serial arm")
        if not ahead:
            break
        path.append(ahead[0])
        link = ahead[0].child
        if link in reached:  # cannot happen with one parent per link and a root, kept as a guard
            raise ValueError(f"{where}: link {link!r} is reached twice: a loop")
        reached.add(link)
    # after the last moving joint: the fixed links must form one path to the tool
    last_moving = link
    flange_link, tool_path = last_moving, []
    while children.get(link):
        kids = children[link]
        if len(kids) > 1:
            tool0 = [j for j in kids if _leaf_named(j.child, "tool0", children)]
            if len(tool0) != 1:
                shown = ", ".join(repr(j.child) for j in kids)
                raise ValueError(f"{where}: line {links[link]}: link {link!r} after the last moving joint has several "
                                 f"fixed children ({shown}): which one is the tool is ambiguous (keep one, or name the "
                                 "tool link tool0)")
            kids = tool0
        tool_path.append(kids[0])
        link = kids[0].child
    if tool_path:
        flange_link = tool_path[0].child
    on_path = [j for j in path if j.kind in MOVING]
    if len(on_path) != N_JOINTS:
        off = [j.name for j in moving if j not in on_path]
        raise ValueError(f"{where}: joint {off[0]!r} is not on the chain from the root link {base!r}: its links form "
                         "a loop detached from the arm")
    origins = np.empty((N_JOINTS, 4, 4))
    T = np.eye(4)
    k = 0
    for j in path:
        T = T @ j.origin
        if j.kind in MOVING:
            origins[k], T, k = T, np.eye(4), k + 1
    tool = np.eye(4)
    for j in tool_path:
        tool = tool @ j.origin
    flange = tool_path[0].origin if tool_path else np.eye(4)
    return UrdfChain(
        name=name, root_link=base, tool_link=link, flange_link=flange_link,
        joint_names=tuple(j.name for j in on_path), origins=origins, axes=np.stack([j.axis for j in on_path]),
        flange=flange, tool=tool, limits_deg=np.array([j.limits_deg for j in on_path], dtype=float),
    )


def _leaf_named(link: str, name: str, children: dict[str, list[_Joint]]) -> bool:
    """Whether the fixed subtree from ``link`` holds a link called ``name``."""
    stack = [link]
    while stack:
        ln = stack.pop()
        if ln == name:
            return True
        stack.extend(j.child for j in children.get(ln, []))
    return False
