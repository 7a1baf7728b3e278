"""URDF files to a :class:`~jaxarm.plants.serial.SerialArm` and back, and their joint effort limits."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from typing import Optional

import numpy as np

from jaxarm.plants.dh import _compose, _rx, _rz
from jaxarm.plants.serial import STANDARD_GRAVITY, SerialArm


def rpy_matrix(rpy) -> np.ndarray:
    """URDF's fixed-axis roll, pitch, yaw: Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = (float(v) for v in rpy)
    cp, sp = math.cos(p), math.sin(p)
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    return _rz(y) @ ry @ _rx(r)


def matrix_rpy(R) -> np.ndarray:
    """The roll, pitch, yaw of a rotation matrix (inverse of :func:`rpy_matrix`)."""
    R = np.asarray(R, float)
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    if abs(math.cos(pitch)) < 1e-12:  # gimbal lock: put it all in yaw
        return np.array([0.0, pitch, math.atan2(-R[0, 1], R[1, 1])])
    return np.array([math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])])


def _floats(el, attr, default, what):
    text = el.get(attr) if el is not None else None
    if text is None:
        return np.asarray(default, float)
    try:
        vals = np.asarray([float(x) for x in text.split()], float)
    except ValueError:
        raise ValueError(f"urdf: {what} {attr}={text!r} must be numbers") from None
    if vals.shape != np.shape(default):
        raise ValueError(f"urdf: {what} {attr}={text!r} must hold {np.size(default)} numbers")
    if not np.all(np.isfinite(vals)):
        raise ValueError(f"urdf: {what} {attr}={text!r} must be finite")
    return vals


def _origin(el, what):
    o = el.find("origin") if el is not None else None
    return rpy_matrix(_floats(o, "rpy", [0.0, 0.0, 0.0], f"{what} origin")), _floats(o, "xyz", [0.0, 0.0, 0.0],
                                                                                   f"{what} origin")


def _link_inertial(link):
    """(mass, com, inertia about com) of a URDF link in its own frame."""
    name = link.get("name")
    inertial = link.find("inertial")
    if inertial is None:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    R, p = _origin(inertial, f"link {name!r} inertial")
    m_el = inertial.find("mass")
    m = float(_floats(m_el, "value", [0.0], f"link {name!r} mass")[0]) if m_el is not None else 0.0
    if m < 0:
        raise ValueError(f"urdf: link {name!r} mass must be >= 0 kg (got {m})")
    i_el = inertial.find("inertia")
    vals = {k: float(_floats(i_el, k, [0.0], f"link {name!r} inertia")[0]) if i_el is not None else 0.0
            for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
    I = np.array([[vals["ixx"], vals["ixy"], vals["ixz"]], [vals["ixy"], vals["iyy"], vals["iyz"]],
                  [vals["ixz"], vals["iyz"], vals["izz"]]])
    ev = np.linalg.eigvalsh(I)
    if ev[0] < -1e-9 * max(np.max(np.abs(I)), 1e-12):
        raise ValueError(f"urdf: link {name!r} inertia must be positive semidefinite (eigenvalues {ev.tolist()})")
    return m, p, R @ I @ R.T


def _merge(body, other, X):
    """Lump ``other`` (mass, com, inertia in its frame, placed by X = (R, p)) into ``body``."""
    (m1, c1, I1), (m2, c2, I2) = body, other
    R, p = X
    c2, I2 = R @ c2 + p, R @ I2 @ R.T
    m = m1 + m2
    if m == 0:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    c = (m1 * c1 + m2 * c2) / m

    def shift(I, mm, r):
        d = r - c
        return I + mm * (d @ d * np.eye(3) - np.outer(d, d))

    return m, c, shift(I1, m1, c1) + shift(I2, m2, c2)


def _parse_urdf(source: str, *, tip: Optional[str] = None, gravity_vector=(0.0, 0.0, -STANDARD_GRAVITY),
                fv=None, name: Optional[str] = None):
    """(the moving joints' XML elements in chain order, the SerialArm): :func:`from_urdf`'s parse."""
    text = source
    if not source.lstrip().startswith("<"):
        try:
            with open(source, encoding="utf-8") as f:
                text = f.read()
        except OSError as exc:
            raise ValueError(f"urdf: cannot read {source!r}: {exc.strerror or exc}") from None
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ValueError(f"urdf: not well-formed XML: {exc}") from None
    if root.tag != "robot":
        raise ValueError(f"urdf: the root element must be <robot> (got <{root.tag}>)")
    links = {}
    for link in root.findall("link"):
        lname = link.get("name")
        if not lname:
            raise ValueError("urdf: a <link> has no name")
        if lname in links:
            raise ValueError(f"urdf: link {lname!r} is defined twice")
        links[lname] = link
    joints, parent_of, children = {}, {}, {}
    for j in root.findall("joint"):
        jname = j.get("name") or "?"
        jtype = j.get("type")
        if jtype in ("floating", "planar"):
            raise ValueError(f"urdf: joint {jname!r} is {jtype}; only revolute, continuous, prismatic and fixed "
                             "joints of a fixed-base serial chain are supported")
        if jtype not in ("revolute", "continuous", "prismatic", "fixed"):
            raise ValueError(f"urdf: joint {jname!r} has unknown type {jtype!r}")
        if j.find("mimic") is not None:
            raise ValueError(f"urdf: joint {jname!r} mimics another joint; coupled joints are not supported")
        p, c = j.find("parent"), j.find("child")
        if p is None or c is None or not p.get("link") or not c.get("link"):
            raise ValueError(f"urdf: joint {jname!r} needs <parent link=...> and <child link=...>")
        pl, cl = p.get("link"), c.get("link")
        for ln in (pl, cl):
            if ln not in links:
                raise ValueError(f"urdf: joint {jname!r} names link {ln!r}, which is not defined")
        if cl in parent_of:
            raise ValueError(f"urdf: link {cl!r} is the child of two joints ({parent_of[cl]!r}, {jname!r}): "
                             "closed chains are not supported")
        parent_of[cl] = jname
        children.setdefault(pl, []).append(jname)
        joints[jname] = j
    roots = [ln for ln in links if ln not in parent_of]
    if len(roots) != 1:
        raise ValueError(f"urdf: expected one root link, found {len(roots)} ({roots}); the links must form one tree")
    # the path from the root to the tip
    if tip is None:
        path_links, ln = [roots[0]], roots[0]
        while children.get(ln):
            moving = [jn for jn in children[ln] if joints[jn].get("type") != "fixed"]
            if len(children[ln]) == 1:
                nxt = children[ln][0]
            elif len(moving) == 1:  # fixed side branches are lumped into this link
                nxt = moving[0]
            elif not moving:  # only fixed children: the chain ends here, they are lumped in
                break
            else:
                raise ValueError(f"urdf: link {ln!r} has several moving child joints ({moving}); serial chains "
                                 "only (give tip= to choose one, the other branches must be fixed)")
            ln = joints[nxt].find("child").get("link")
            path_links.append(ln)
    else:
        if tip not in links:
            raise ValueError(f"urdf: tip link {tip!r} is not defined")
        path_links, ln = [tip], tip
        while ln in parent_of:
            ln = joints[parent_of[ln]].find("parent").get("link")
            path_links.append(ln)
        path_links.reverse()
    on_path = set(path_links)

    def subtree(link_name, X):
        """Mass of everything hanging on fixed joints off the path from this link (in X's frame)."""
        body = (0.0, np.zeros(3), np.zeros((3, 3)))
        for jn in children.get(link_name, []):
            j = joints[jn]
            child = j.find("child").get("link")
            if child in on_path:
                continue
            if j.get("type") != "fixed":
                raise ValueError(f"urdf: joint {jn!r} moves a branch off the chain; serial chains only "
                                 f"(choose another tip, or make it fixed)")
            Xc = _compose(X, _origin(j, f"joint {jn!r}"))
            body = _merge(body, _link_inertial(links[child]), Xc)
            body = _merge(body, subtree(child, (np.eye(3), np.zeros(3))), Xc)
        return body

    origins, axes, types, bodies, damping, names = [], [], [], [], [], []
    X = (np.eye(3), np.zeros(3))  # the next joint's origin, relative to the current moving frame
    current = None  # index of the current moving body
    for k in range(1, len(path_links)):
        jn = parent_of[path_links[k]]
        j = joints[jn]
        child = path_links[k]
        Xj = _compose(X, _origin(j, f"joint {jn!r}"))
        child_body = _merge(_link_inertial(links[child]), subtree(child, (np.eye(3), np.zeros(3))),
                            (np.eye(3), np.zeros(3)))
        if j.get("type") == "fixed":
            if current is not None:  # lump into the current moving body, in its frame
                bodies[current] = _merge(bodies[current], child_body, Xj)
            X = Xj
            continue
        axis = _floats(j.find("axis"), "xyz", [1.0, 0.0, 0.0], f"joint {jn!r} axis")
        norm = np.linalg.norm(axis)
        if norm == 0:
            raise ValueError(f"urdf: joint {jn!r} axis must not be zero")
        origins.append(Xj)
        axes.append(axis / norm)
        types.append("prismatic" if j.get("type") == "prismatic" else "revolute")
        bodies.append(child_body)
        dyn = j.find("dynamics")
        damping.append(float(_floats(dyn, "damping", [0.0], f"joint {jn!r} dynamics")[0]) if dyn is not None else 0.0)
        names.append(jn)
        current = len(bodies) - 1
        X = (np.eye(3), np.zeros(3))
    if not types:
        raise ValueError("urdf: the chain has no moving joint")
    return [joints[jn] for jn in names], SerialArm(
        origin_rot=np.stack([o[0] for o in origins]), origin_pos=np.stack([o[1] for o in origins]),
        axis=np.stack(axes), mass=np.array([b[0] for b in bodies]), com=np.stack([b[1] for b in bodies]),
        inertia=np.stack([b[2] for b in bodies]), gravity_vector=np.asarray(gravity_vector, float),
        fv=np.asarray(damping) if fv is None else fv, tool_rot=X[0], tool_pos=X[1], joints=tuple(types),
        name=name or root.get("name") or "urdf arm", joint_names=tuple(names))


def from_urdf(source: str, *, tip: Optional[str] = None, gravity_vector=(0.0, 0.0, -STANDARD_GRAVITY),
              fv=None, name: Optional[str] = None) -> SerialArm:
    """A :class:`SerialArm` from a URDF file path or XML text (serial chains only).

    Revolute, continuous and prismatic joints move; fixed joints lump their child
    link into its parent.  The root link (the base) does not move.  ``tip``: the last
    link of the chain when the tree branches (other branches must hang on fixed
    joints).  Joint ``<dynamics damping>`` becomes viscous friction unless ``fv`` is
    given.  Floating and planar joints, mimic joints and closed chains are refused
    with the element named.
    """
    return _parse_urdf(source, tip=tip, gravity_vector=gravity_vector, fv=fv, name=name)[1]


def urdf_effort_limits(source: str, *, tip: Optional[str] = None):
    """The ``<limit effort>`` of each moving joint of the chain :func:`from_urdf` builds (N m, or N for a
    prismatic joint), in joint order; None where a joint has none (or a non-positive one)."""
    joints, _ = _parse_urdf(source, tip=tip)
    out = []
    for j in joints:
        lim = j.find("limit")
        e = _floats(lim, "effort", [0.0], f"joint {j.get('name')!r} limit")[0] if lim is not None else 0.0
        out.append(float(e) if e > 0 else None)
    return out


def urdf_joint_limits(source: str, *, tip: Optional[str] = None) -> dict:
    """The ``<limit lower upper velocity effort>`` of each moving joint of the chain :func:`from_urdf` builds,
    in joint order: arrays (n,) ``lower``, ``upper`` (rad or m; -inf, inf for a continuous joint or where
    none is given), ``velocity`` and ``effort`` (inf where none, or a non-positive one, is given)."""
    joints, _ = _parse_urdf(source, tip=tip)
    out = {k: [] for k in ("lower", "upper", "velocity", "effort")}
    for j in joints:
        lim = j.find("limit")
        where = f"joint {j.get('name')!r} limit"
        bounded = lim is not None and j.get("type") != "continuous" and "lower" in lim.attrib and "upper" in lim.attrib
        lo = _floats(lim, "lower", [0.0], where)[0] if bounded else -np.inf
        hi = _floats(lim, "upper", [0.0], where)[0] if bounded else np.inf
        if bounded and not lo < hi:
            raise ValueError(f"{where}: lower {lo:g} must be below upper {hi:g}")
        out["lower"].append(lo)
        out["upper"].append(hi)
        for k in ("velocity", "effort"):
            v = _floats(lim, k, [0.0], where)[0] if lim is not None and k in lim.attrib else 0.0
            out[k].append(float(v) if v > 0 else np.inf)
    return {k: np.asarray(v, float) for k, v in out.items()}


def to_urdf(arm: SerialArm, name: Optional[str] = None, limits: Optional[dict] = None) -> str:
    """The arm as URDF text (base link, one link per joint, a fixed tool link); viscous friction as damping.

    Armature and Coulomb friction have no URDF element and are left out.  ``limits``: per joint ``lower``,
    ``upper``, ``velocity``, ``effort`` (as :func:`urdf_joint_limits` returns them): each finite one is written, an
    infinite one left out (no limit declared: :func:`urdf_joint_limits` reads it back as infinite; a reader that
    requires ``effort`` and ``velocity``, as urdfdom does, refuses such a joint).  Without ``limits``, placeholder
    limits wide enough not to bind (effort and velocity 1e6, position +-1e3), for a kinematic and dynamic model."""
    fmt = lambda v: " ".join(repr(float(x)) for x in np.asarray(v, float))  # noqa: E731
    fv = np.broadcast_to(np.asarray(arm.fv, float), (arm.n_joints,))
    if limits is None:
        limit = ['<limit effort="1e6" velocity="1e6" lower="-1e3" upper="1e3"/>'] * arm.n_joints
    else:
        keys = ("effort", "velocity", "lower", "upper")
        vals = {k: np.broadcast_to(np.asarray(limits[k], float), (arm.n_joints,)) for k in keys}
        limit = []
        for i in range(arm.n_joints):
            attrs = " ".join(f'{k}="{float(vals[k][i])!r}"' for k in keys if np.isfinite(vals[k][i]))
            limit.append(f"<limit {attrs}/>" if attrs else "")
    out = [f'<robot name="{name or arm.name}">', '  <link name="base"/>']
    for i in range(arm.n_joints):
        I = np.asarray(arm.inertia[i], float).tolist()
        out.append(f'  <link name="link{i + 1}"><inertial><origin xyz="{fmt(arm.com[i])}" rpy="0 0 0"/>'
                   f'<mass value="{float(arm.mass[i])!r}"/>'
                   f'<inertia ixx="{I[0][0]!r}" ixy="{I[0][1]!r}" ixz="{I[0][2]!r}" iyy="{I[1][1]!r}" '
                   f'iyz="{I[1][2]!r}" izz="{I[2][2]!r}"/></inertial></link>')
        parent = "base" if i == 0 else f"link{i}"
        jtype = "revolute" if arm.joints[i] == "revolute" else "prismatic"
        jname = arm.joint_names[i] if arm.joint_names else f"joint{i + 1}"
        out.append(f'  <joint name="{jname}" type="{jtype}"><parent link="{parent}"/><child link="link{i + 1}"/>'
                   f'<origin xyz="{fmt(arm.origin_pos[i])}" rpy="{fmt(matrix_rpy(arm.origin_rot[i]))}"/>'
                   f'<axis xyz="{fmt(arm.axis[i])}"/>{limit[i]}'
                   f'<dynamics damping="{float(fv[i])!r}"/></joint>')
    out.append('  <link name="tool"/>')
    out.append(f'  <joint name="tool" type="fixed"><parent link="link{arm.n_joints}"/><child link="tool"/>'
               f'<origin xyz="{fmt(arm._tool_pos())}" rpy="{fmt(matrix_rpy(arm._tool_rot()))}"/></joint>')
    out.append("</robot>")
    return "\n".join(out) + "\n"
