"""One MJCF -> URDF exporter for every robot (PyBullet and pinocchio/placo read URDF).

The export works on the *compiled* MuJoCo model, so defaults, classes,
``childclass``, degree/radian settings and mesh recentring are already
resolved, and the URDF's kinematics equal MuJoCo's exactly:

* Links are MuJoCo bodies with the same names (unnamed bodies become
  ``body<id>``); a link's frame is its body's frame. Mass, centre of mass and
  inertia come from MuJoCo's principal-axes inertia (``body_ipos``,
  ``body_iquat``, ``body_inertia``), rotated into the link frame.
* Hinge and slide joints become ``revolute`` and ``prismatic`` joints with the
  same names, axes and limits. Their joint values equal MuJoCo's qpos values:
  a joint ``ref`` (qpos0) is folded into the joint origin. Unlimited hinges get
  the limits +-``UNLIMITED`` rad (``continuous`` would give pinocchio a
  two-coordinate joint). A joint away from its body's origin, or several joints
  in one body, produce massless intermediate links (``<body>__<joint>``).
* A ball joint becomes three revolute joints ``<name>_x``, ``<name>_y``,
  ``<name>_z`` (intrinsic X-Y-Z Euler angles, see :func:`ball_to_xyz`).
* The free joint of the root body is not exported: the URDF root link is the
  robot's root body, and URDF users (PyBullet, pinocchio with a free-flyer)
  give it a floating base whose pose is the root body's pose, i.e. MuJoCo's
  ``qpos[0:7]`` (mind the quaternion order: MuJoCo wxyz, pinocchio and PyBullet
  xyzw).
* Geoms with collisions enabled (contype or conaffinity) become ``<collision>``,
  the others ``<visual>``. Spheres, boxes and cylinders map to URDF primitives,
  a capsule to a cylinder and two spheres; meshes and ellipsoids are written as
  binary STL files (MuJoCo's compiled vertices, so the mesh frame is exact) next
  to the URDF, or omitted with ``meshes="omit"``.
* Sites (e.g. the IK target sites ``mk_target_*``) and any extra frames become
  massless links fixed to their body, so URDF tools can address them by name.

Closed chains cannot be expressed in URDF: equality constraints are not
exported (the chains are cut where the equality joins them). Solvers that read
the URDF either add them back themselves (placo: hard relative-position tasks
between frames at the connect anchors, see ``equality_frames``) or close them
afterwards on the MuJoCo model (``mink_solver.project_equalities``).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from motionkit.errors import MotionkitError

VERSION = 1  # bump when the output changes (cache key)
UNLIMITED = 1.0e3  # rad (or m): limits written for joints MuJoCo leaves unlimited
_HINGE, _SLIDE, _BALL, _FREE = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE),
                                int(mujoco.mjtJoint.mjJNT_BALL), int(mujoco.mjtJoint.mjJNT_FREE))


# ---------------------------------------------------------------------------- rotations
def _quat_to_mat(q: np.ndarray) -> np.ndarray:
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, dtype=float) / np.linalg.norm(q))
    return m.reshape(3, 3)


def _mat_to_rpy(R: np.ndarray) -> tuple[float, float, float]:
    """URDF rpy (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    cp = float(np.hypot(R[0, 0], R[1, 0]))
    pitch = float(np.arctan2(-R[2, 0], cp))
    if cp > 1e-9:
        roll = float(np.arctan2(R[2, 1], R[2, 2]))
        yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    else:  # gimbal lock: put everything in roll
        yaw = 0.0
        roll = float(np.arctan2(-R[1, 2], R[1, 1]))
    return roll, pitch, yaw


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, np.asarray(axis, dtype=float), float(angle))
    return _quat_to_mat(q)


def ball_to_xyz(quat: np.ndarray) -> np.ndarray:
    """MuJoCo ball-joint quaternion(s) (..., 4) wxyz -> angles (..., 3) with R = Rx(a) Ry(b) Rz(c)."""
    q = np.asarray(quat, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r02 = 2 * (x * z + w * y)
    r12 = 2 * (y * z - w * x)
    r22 = 1 - 2 * (x * x + y * y)
    r01 = 2 * (x * y - w * z)
    r00 = 1 - 2 * (y * y + z * z)
    b = np.arcsin(np.clip(r02, -1.0, 1.0))
    a = np.arctan2(-r12, r22)
    c = np.arctan2(-r01, r00)
    return np.stack([a, b, c], axis=-1)


def xyz_to_ball(angles: np.ndarray) -> np.ndarray:
    """Inverse of :func:`ball_to_xyz`: angles (..., 3) -> quaternions (..., 4) wxyz."""
    a = np.asarray(angles, dtype=float)
    h = 0.5 * a
    ca, sa = np.cos(h[..., 0]), np.sin(h[..., 0])
    cb, sb = np.cos(h[..., 1]), np.sin(h[..., 1])
    cc, sc = np.cos(h[..., 2]), np.sin(h[..., 2])
    # qx * qy * qz
    w = ca * cb * cc - sa * sb * sc
    x = sa * cb * cc + ca * sb * sc
    y = ca * sb * cc - sa * cb * sc
    z = ca * cb * sc + sa * sb * cc
    return np.stack([w, x, y, z], axis=-1)


# ---------------------------------------------------------------------------- result
@dataclass
class UrdfRobot:
    """An exported URDF and how its joints map onto the MuJoCo model's qpos."""

    path: Path
    root_link: str
    links: dict[str, str]  # MuJoCo body name -> URDF link name
    frames: dict[str, str]  # site / extra frame name -> URDF link name
    joints: list[str]  # movable URDF joints, in tree order
    # (URDF joint, MuJoCo qpos address) for hinge and slide joints
    scalar: list[tuple[str, int]] = field(default_factory=list)
    # (MuJoCo qpos address of the quaternion, (x, y, z) URDF joint names) for ball joints
    balls: list[tuple[int, tuple[str, str, str]]] = field(default_factory=list)
    free_qposadr: int | None = None  # qpos address of the root's free joint
    limits: dict[str, tuple[float, float]] = field(default_factory=dict)  # URDF joint -> (lower, upper)

    def joint_values(self, qpos: np.ndarray) -> dict[str, float]:
        """URDF joint values of one MuJoCo configuration."""
        out = {j: float(qpos[a]) for j, a in self.scalar}
        for a, names in self.balls:
            for n, v in zip(names, ball_to_xyz(qpos[a : a + 4])):
                out[n] = float(v)
        return out

    def set_qpos(self, qpos: np.ndarray, values: dict[str, float]) -> None:
        """Write URDF joint values into a MuJoCo configuration (in place)."""
        for j, a in self.scalar:
            if j in values:
                qpos[a] = values[j]
        for a, names in self.balls:
            if all(n in values for n in names):
                qpos[a : a + 4] = xyz_to_ball(np.array([values[n] for n in names]))


# ---------------------------------------------------------------------------- export
def _fmt(x: float) -> str:
    return repr(float(x)) if x != 0 else "0"


def _vec(v) -> str:
    return " ".join(_fmt(x) for x in v)


def _origin(parent: ET.Element, pos: np.ndarray, R: np.ndarray) -> None:
    if not np.any(pos) and np.array_equal(R, np.eye(3)):
        return
    ET.SubElement(parent, "origin", xyz=_vec(pos), rpy=_vec(_mat_to_rpy(R)))


def _write_stl(path: Path, vert: np.ndarray, face: np.ndarray) -> None:
    tri = vert[face]  # (F, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True).clip(1e-12)
    rec = np.zeros(len(face), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["n"] = n
    rec["v"] = tri
    with open(path, "wb") as f:
        f.write(b"motionkit urdf export".ljust(80, b" "))
        f.write(np.uint32(len(face)).tobytes())
        f.write(rec.tobytes())


def _convex_hull(vert: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Convex hull of points: (hull vertices, outward-oriented triangles)."""
    from scipy.spatial import ConvexHull

    h = ConvexHull(np.asarray(vert, dtype=float))
    used = np.unique(h.simplices)
    remap = -np.ones(len(vert), dtype=int)
    remap[used] = np.arange(len(used))
    v = np.asarray(vert, dtype=float)[used]
    f = remap[h.simplices]
    # orient every triangle along its facet's outward normal (h.equations)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    flip = np.einsum("ij,ij->i", n, h.equations[:, :3]) < 0
    f[flip] = f[flip][:, ::-1]
    return v, f


def _ellipsoid_mesh(radii: np.ndarray, n: int = 12) -> tuple[np.ndarray, np.ndarray]:
    th = np.linspace(0, np.pi, n + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, 2 * n, endpoint=False)
    ring = np.stack([np.sin(th)[:, None] * np.cos(ph), np.sin(th)[:, None] * np.sin(ph),
                     np.cos(th)[:, None] * np.ones_like(ph)], axis=-1).reshape(-1, 3)
    vert = np.vstack([[0, 0, 1], ring, [0, 0, -1]]) * radii
    m = len(ph)
    faces = []
    for j in range(m):
        faces.append([0, 1 + j, 1 + (j + 1) % m])
    for i in range(len(th) - 1):
        for j in range(m):
            a, b = 1 + i * m + j, 1 + i * m + (j + 1) % m
            c, d = a + m, b + m
            faces += [[a, c, b], [b, c, d]]
    last = len(vert) - 1
    base = 1 + (len(th) - 1) * m
    for j in range(m):
        faces.append([base + j, last, base + (j + 1) % m])
    return vert, np.asarray(faces)


def _local_frame(m: mujoco.MjModel, b: int, pos: np.ndarray, quat: np.ndarray, same: int) -> tuple[np.ndarray, np.ndarray]:
    """A site's or geom's pose in its body, as MuJoCo's kinematics use it: MuJoCo snaps
    frames within tolerance of the body (or inertial) frame onto it (``*_sameframe``)."""
    sf = mujoco.mjtSameFrame
    if same == int(sf.mjSAMEFRAME_BODY):
        return np.zeros(3), np.eye(3)
    if same == int(sf.mjSAMEFRAME_BODYROT):
        return pos.copy(), np.eye(3)
    if same == int(sf.mjSAMEFRAME_INERTIA):
        return m.body_ipos[b].copy(), _quat_to_mat(m.body_iquat[b])
    if same == int(sf.mjSAMEFRAME_INERTIAROT):
        return pos.copy(), _quat_to_mat(m.body_iquat[b])
    return pos.copy(), _quat_to_mat(quat)


def _effort_limits(m: mujoco.MjModel, given: dict[str, float] | None) -> dict[str, float]:
    """Effort limit per MuJoCo joint name: ``given``, else the force range of a force-limited actuator
    driving the joint."""
    effort_limits = dict(given or {})
    for a in range(m.nu):  # actuator force ranges as efforts
        if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT and m.actuator_forcelimited[a]:
            jn = m.joint(m.actuator_trnid[a, 0]).name
            effort_limits.setdefault(jn, float(np.abs(m.actuator_forcerange[a]).max()))
    return effort_limits


def _root_body_id(m: mujoco.MjModel, root_body: str | None) -> int:
    """The id of ``root_body``, or of the world's only child when None."""
    if root_body is not None:
        return m.body(root_body).id
    roots = [b for b in range(1, m.nbody) if m.body_parentid[b] == 0]
    if len(roots) != 1:
        raise MotionkitError(f"model has {len(roots)} top-level bodies; name root_body")
    return roots[0]


# one movable URDF joint of a body's joint chain:
# (name, URDF type, axis, ref, lower, upper, MuJoCo joint id or None for a ball's axes, anchor in the body frame)
_Step = tuple[str, str, np.ndarray, float, float, float, "int | None", np.ndarray]


class _UrdfWriter:
    """One export in progress: the ``<robot>`` element, the link and joint names taken, the mesh files
    written, and the :class:`UrdfRobot` mapping being filled; :meth:`add_body` walks the body tree."""

    def __init__(self, m: mujoco.MjModel, out_dir: Path, name: str, root: int, meshes: str, sites: bool,
                 extra_frames: dict[str, tuple[str, np.ndarray, np.ndarray]] | None,
                 velocity_limits: dict[str, float], effort_limits: dict[str, float]) -> None:
        self.m = m
        self.mesh_dir = out_dir / "meshes"
        self.meshes = meshes
        self.sites = sites
        self.extra_frames = extra_frames
        self.velocity_limits = velocity_limits
        self.effort_limits = effort_limits
        self.robot = ET.Element("robot", name=name)
        self.used: set[str] = set()  # link names
        self.used_joints: set[str] = set()
        self.mesh_files: dict[tuple[int, bool], str] = {}
        self.res = UrdfRobot(path=out_dir / "robot.urdf", root_link=self.bname(root), links={}, frames={}, joints=[])

    def bname(self, b: int) -> str:
        """Link name of body ``b`` (``body<b>`` when unnamed)."""
        return self.m.body(b).name or f"body{b}"

    def jname(self, j: int) -> str:
        """URDF name of joint ``j`` (``joint<j>`` when unnamed)."""
        return self.m.joint(j).name or f"joint{j}"

    def new_link(self, lname: str, massless: bool = True) -> ET.Element:
        """A new ``<link>``; ``massless`` gives it an explicit zero inertial."""
        if lname in self.used:
            raise MotionkitError(f"URDF export: duplicate link name '{lname}'")
        self.used.add(lname)
        el = ET.SubElement(self.robot, "link", name=lname)
        if massless:  # explicit zero inertia (PyBullet would assume 1 kg without it)
            inertial = ET.SubElement(el, "inertial")
            ET.SubElement(inertial, "mass", value="0")
            ET.SubElement(inertial, "inertia", ixx="0", ixy="0", ixz="0", iyy="0", iyz="0", izz="0")
        return el

    def joint_el(self, jn: str, jtype: str, parent: str, child: str, pos, R) -> ET.Element:
        """A new ``<joint>`` from ``parent`` to ``child`` with origin ``(pos, R)``."""
        if jn in self.used_joints:
            raise MotionkitError(f"URDF export: duplicate joint name '{jn}'")
        self.used_joints.add(jn)
        el = ET.SubElement(self.robot, "joint", name=jn, type=jtype)
        _origin(el, np.asarray(pos, dtype=float), R)
        ET.SubElement(el, "parent", link=parent)
        ET.SubElement(el, "child", link=child)
        return el

    def mesh_file(self, g: int, kind: int, tag: str) -> str:
        """The STL file name of mesh or ellipsoid geom ``g`` under ``meshes/``, written on first use (a
        collision mesh as its convex hull, as MuJoCo collides it)."""
        m = self.m
        self.mesh_dir.mkdir(exist_ok=True)
        if kind != int(mujoco.mjtGeom.mjGEOM_MESH):
            fname = f"ellipsoid_geom{g}.stl"
            _write_stl(self.mesh_dir / fname, *_ellipsoid_mesh(m.geom_size[g][:3]))
            return fname
        mid = int(m.geom_dataid[g])
        hull = tag == "collision"  # MuJoCo collides a mesh as its convex hull
        if (mid, hull) not in self.mesh_files:
            fname = f"{m.mesh(mid).name or f'mesh{mid}'}{'_hull' if hull else ''}.stl"
            va, vn = m.mesh_vertadr[mid], m.mesh_vertnum[mid]
            fa, fn = m.mesh_faceadr[mid], m.mesh_facenum[mid]
            vert, face = m.mesh_vert[va : va + vn], m.mesh_face[fa : fa + fn]
            if hull:
                vert, face = _convex_hull(vert)
            _write_stl(self.mesh_dir / fname, vert, face)
            self.mesh_files[(mid, hull)] = fname
        return self.mesh_files[(mid, hull)]

    def add_geometry(self, link: ET.Element, g: int) -> None:
        """Geom ``g`` as ``<collision>`` (collisions enabled) or ``<visual>`` of ``link``."""
        m = self.m
        kind = int(m.geom_type[g])
        tag = "collision" if (m.geom_contype[g] or m.geom_conaffinity[g]) else "visual"
        pos, R = _local_frame(m, int(m.geom_bodyid[g]), m.geom_pos[g], m.geom_quat[g], int(m.geom_sameframe[g]))
        size = m.geom_size[g]
        gname = m.geom(g).name

        def emit(p, shape: str, **attrs) -> None:
            el = ET.SubElement(link, tag, **({"name": gname} if gname else {}))
            _origin(el, p, R)
            geo = ET.SubElement(el, "geometry")
            ET.SubElement(geo, shape, **attrs)

        if kind == int(mujoco.mjtGeom.mjGEOM_SPHERE):
            emit(pos, "sphere", radius=_fmt(size[0]))
        elif kind == int(mujoco.mjtGeom.mjGEOM_BOX):
            emit(pos, "box", size=_vec(2 * size[:3]))
        elif kind == int(mujoco.mjtGeom.mjGEOM_CYLINDER):
            emit(pos, "cylinder", radius=_fmt(size[0]), length=_fmt(2 * size[1]))
        elif kind == int(mujoco.mjtGeom.mjGEOM_CAPSULE):
            emit(pos, "cylinder", radius=_fmt(size[0]), length=_fmt(2 * size[1]))
            for s in (1.0, -1.0):
                emit(pos + s * size[1] * R[:, 2], "sphere", radius=_fmt(size[0]))
        elif kind in (int(mujoco.mjtGeom.mjGEOM_MESH), int(mujoco.mjtGeom.mjGEOM_ELLIPSOID)):
            if self.meshes == "omit":
                return
            fname = self.mesh_file(g, kind, tag)
            emit(pos, "mesh", filename=str((self.mesh_dir / fname).resolve()))
        # planes, height fields and SDFs are not robot geometry: skipped

    def add_inertial(self, link: ET.Element, b: int) -> None:
        """Body ``b``'s mass, centre of mass and inertia (rotated into the link frame); none if massless."""
        m = self.m
        if m.body_mass[b] <= 0:
            return
        el = ET.SubElement(link, "inertial")
        ET.SubElement(el, "origin", xyz=_vec(m.body_ipos[b]), rpy="0 0 0")
        ET.SubElement(el, "mass", value=_fmt(m.body_mass[b]))
        Ri = _quat_to_mat(m.body_iquat[b])
        I = Ri @ np.diag(m.body_inertia[b]) @ Ri.T
        ET.SubElement(el, "inertia", ixx=_fmt(I[0, 0]), ixy=_fmt(I[0, 1]), ixz=_fmt(I[0, 2]),
                      iyy=_fmt(I[1, 1]), iyz=_fmt(I[1, 2]), izz=_fmt(I[2, 2]))

    def movable(self, jn: str, kind: str, parent: str, child: str, pos, R, axis, lo, hi, j: int | None) -> None:
        """A revolute or prismatic joint with axis, limits (effort and velocity from the per-joint
        tables) and dynamics; recorded in the mapping."""
        m = self.m
        el = self.joint_el(jn, kind, parent, child, pos, R)
        ET.SubElement(el, "axis", xyz=_vec(axis))
        src = self.jname(j) if j is not None else jn
        ET.SubElement(el, "limit", lower=_fmt(lo), upper=_fmt(hi),
                      effort=_fmt(self.effort_limits.get(src, 1000.0)),
                      velocity=_fmt(self.velocity_limits.get(src, 100.0)))
        if j is not None:
            dof = m.jnt_dofadr[j]
            if m.dof_damping[dof] > 0 or m.dof_frictionloss[dof] > 0:
                ET.SubElement(el, "dynamics", damping=_fmt(m.dof_damping[dof]),
                              friction=_fmt(m.dof_frictionloss[dof]))
        self.res.joints.append(jn)
        self.res.limits[jn] = (float(lo), float(hi))

    def joint_steps(self, js: list[int]) -> list[_Step]:
        """The movable URDF joints of a body's MuJoCo joints ``js``: a hinge or slide each, a ball three
        revolute axes (recorded in the mapping's ``balls``)."""
        m = self.m
        steps: list[_Step] = []
        for j in js:
            a = m.jnt_pos[j].copy()
            kind = int(m.jnt_type[j])
            lo, hi = (m.jnt_range[j] if m.jnt_limited[j] else (-UNLIMITED, UNLIMITED))
            if kind == _HINGE:
                steps.append((self.jname(j), "revolute", m.jnt_axis[j].copy(), float(m.qpos0[m.jnt_qposadr[j]]),
                              float(lo), float(hi), j, a))
            elif kind == _SLIDE:
                steps.append((self.jname(j), "prismatic", m.jnt_axis[j].copy(), float(m.qpos0[m.jnt_qposadr[j]]),
                              float(lo), float(hi), j, a))
            elif kind == _BALL:
                names = tuple(f"{self.jname(j)}_{c}" for c in "xyz")
                self.res.balls.append((int(m.jnt_qposadr[j]), names))  # type: ignore[arg-type]
                for k, n in enumerate(names):
                    steps.append((n, "revolute", np.eye(3)[k], 0.0, -UNLIMITED, UNLIMITED, None, a))
        return steps

    def add_joint_chain(self, b: int, lname: str, parent_link: str, js: list[int]) -> None:
        """Joints from ``parent_link`` to body ``b``'s link: body frame = T_pb * prod_i [Tr(a_i)
        Rot_i(q_i - ref_i) Tr(-a_i)], with massless intermediate links ``<body>__<joint>``; a fixed
        joint for a body without joints."""
        m = self.m
        if any(int(m.jnt_type[j]) == _FREE for j in js):
            raise MotionkitError(f"URDF export: free joint below the root (body '{lname}')")
        pos = m.body_pos[b].copy()
        R = _quat_to_mat(m.body_quat[b])
        prev, prev_anchor = parent_link, np.zeros(3)
        steps = self.joint_steps(js)
        for k, (jn, kind, axis, ref, lo, hi, j, a) in enumerate(steps):
            last = k == len(steps) - 1
            child = lname if (last and not a.any()) else f"{lname}__{jn}"
            if child != lname:
                self.new_link(child)
            # origin: (current offset) * Tr(a - prev_anchor) * Rot(axis, -ref) [or Tr(-axis*ref)]
            off = pos + R @ (a - prev_anchor)
            if kind == "revolute":
                Rj = R @ _axis_angle(axis, -ref)
                self.movable(jn, kind, prev, child, off, Rj, axis, lo, hi, j)
            else:
                self.movable(jn, kind, prev, child, off - R @ axis * ref, R, axis, lo, hi, j)
            if j is not None and int(m.jnt_type[j]) in (_HINGE, _SLIDE):
                self.res.scalar.append((jn, int(m.jnt_qposadr[j])))
            prev, prev_anchor = child, a
            pos, R = np.zeros(3), np.eye(3)
        if not steps:
            self.joint_el(f"{lname}_fixed", "fixed", parent_link, lname, pos, R)
        elif prev != lname:
            self.joint_el(f"{lname}_fixed", "fixed", prev, lname, -prev_anchor, np.eye(3))

    def add_body_frames(self, b: int, lname: str) -> None:
        """Body ``b``'s sites (with ``sites``) and the extra frames on it, as fixed massless links."""
        m = self.m
        if self.sites:
            for s in range(m.nsite):
                if m.site_bodyid[s] == b:
                    sn = m.site(s).name or f"site{s}"
                    self.add_frame(sn, lname, *_local_frame(m, b, m.site_pos[s], m.site_quat[s],
                                                            int(m.site_sameframe[s])))
        for fn, (body, p, q) in (self.extra_frames or {}).items():
            if body == m.body(b).name:
                self.add_frame(fn, lname, np.asarray(p, dtype=float), _quat_to_mat(np.asarray(q, dtype=float)))

    def add_body(self, b: int, parent_link: str | None) -> None:
        """Body ``b`` (the root when ``parent_link`` is None: a free joint or nothing) as a link with its
        inertial, geometry, joints from the parent and frames, then its children, depth first."""
        m = self.m
        lname = self.bname(b)
        link = self.new_link(lname, massless=m.body_mass[b] <= 0)
        self.res.links[m.body(b).name] = lname
        self.add_inertial(link, b)
        for g in range(m.body_geomadr[b], m.body_geomadr[b] + m.body_geomnum[b]):
            self.add_geometry(link, g)
        js = list(range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b])) if m.body_jntnum[b] else []
        if parent_link is None:  # root: a free joint or nothing
            for j in js:
                if int(m.jnt_type[j]) != _FREE:
                    raise MotionkitError(f"URDF export: root body '{lname}' may only have a free joint")
                self.res.free_qposadr = int(m.jnt_qposadr[j])
        else:
            self.add_joint_chain(b, lname, parent_link, js)
        self.add_body_frames(b, lname)
        for c in range(1, m.nbody):
            if m.body_parentid[c] == b and c != b:
                self.add_body(c, lname)

    def add_frame(self, fname: str, body_link: str, p: np.ndarray, R: np.ndarray) -> None:
        """A fixed massless link ``fname`` (``<fname>_frame`` if a link has that name) on ``body_link``."""
        ln = fname if fname not in self.used else f"{fname}_frame"
        if ln in self.used:
            raise MotionkitError(f"URDF export: frame name '{fname}' is taken")
        self.new_link(ln)
        self.res.frames[fname] = ln
        self.joint_el(f"{ln}_fixed", "fixed", body_link, ln, p, R)

    def write(self, out_dir: Path) -> None:
        """``robot.urdf`` and ``mapping.json`` (the :class:`UrdfRobot` fields) into ``out_dir``."""
        res = self.res
        ET.indent(self.robot)
        res.path.write_text('<?xml version="1.0"?>\n<!-- written by motionkit.urdf from the compiled MuJoCo model -->\n'
                            + ET.tostring(self.robot, encoding="unicode") + "\n")
        meta = {"root_link": res.root_link, "links": res.links, "frames": res.frames, "joints": res.joints,
                "scalar": res.scalar, "balls": [[a, list(n)] for a, n in res.balls],
                "free_qposadr": res.free_qposadr, "limits": res.limits}
        (out_dir / "mapping.json").write_text(json.dumps(meta, indent=1))


def export_urdf(
    model: mujoco.MjModel,
    out_dir: str | Path,
    *,
    name: str = "robot",
    root_body: str | None = None,
    meshes: str = "convert",
    sites: bool = True,
    extra_frames: dict[str, tuple[str, np.ndarray, np.ndarray]] | None = None,
    velocity_limits: dict[str, float] | None = None,
    effort_limits: dict[str, float] | None = None,
) -> UrdfRobot:
    """Write ``out_dir/robot.urdf`` (and ``out_dir/meshes/*.stl``) for ``model``.

    ``root_body``: the body whose subtree is exported (default: the world's only
    child). ``meshes``: ``"convert"`` (STL files) or ``"omit"``. ``sites``: add
    a fixed link per site. ``extra_frames``: name -> (body, pos, quat wxyz) of
    further fixed links. ``velocity_limits`` / ``effort_limits``: per MuJoCo
    joint name (defaults 100 rad/s and the actuator force range or 1000).
    """
    if meshes not in ("convert", "omit"):
        raise ValueError("meshes must be 'convert' or 'omit'")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    root = _root_body_id(model, root_body)
    w = _UrdfWriter(model, out_dir, name, root, meshes, sites, extra_frames, velocity_limits or {},
                    _effort_limits(model, effort_limits))
    w.add_body(root, None)
    w.write(out_dir)
    return w.res


def _load_mapping(out_dir: Path) -> UrdfRobot:
    meta = json.loads((out_dir / "mapping.json").read_text())
    return UrdfRobot(
        path=out_dir / "robot.urdf", root_link=meta["root_link"], links=meta["links"], frames=meta["frames"],
        joints=meta["joints"], scalar=[(j, int(a)) for j, a in meta["scalar"]],
        balls=[(int(a), tuple(n)) for a, n in meta["balls"]], free_qposadr=meta["free_qposadr"],
        limits={k: tuple(v) for k, v in meta["limits"].items()},
    )


def _digest(m: mujoco.MjModel, options: dict) -> str:
    h = hashlib.sha256(json.dumps({"version": VERSION, **options}, sort_keys=True, default=str).encode())
    h.update(Path(__file__).read_bytes())  # any change to the exporter invalidates the cache
    for attr in ("body_parentid", "body_pos", "body_quat", "body_ipos", "body_iquat", "body_mass", "body_inertia",
                 "jnt_type", "jnt_bodyid", "jnt_pos", "jnt_axis", "jnt_range", "jnt_limited", "qpos0",
                 "geom_type", "geom_bodyid", "geom_pos", "geom_quat", "geom_size", "geom_contype",
                 "geom_conaffinity", "geom_dataid", "mesh_vert", "mesh_face", "site_bodyid", "site_pos",
                 "site_quat", "dof_damping", "actuator_forcerange"):
        h.update(np.ascontiguousarray(getattr(m, attr)).tobytes())
    for kind, n in ((mujoco.mjtObj.mjOBJ_BODY, m.nbody), (mujoco.mjtObj.mjOBJ_JOINT, m.njnt),
                    (mujoco.mjtObj.mjOBJ_SITE, m.nsite)):
        h.update("|".join(mujoco.mj_id2name(m, kind, i) or "" for i in range(n)).encode())
    return h.hexdigest()[:16]


def cache_dir() -> Path:
    """Where generated URDFs live: ``$MOTIONKIT_CACHE/urdf`` or ``~/.cache/motionkit/urdf``."""
    base = os.environ.get("MOTIONKIT_CACHE")
    return (Path(base) if base else Path.home() / ".cache" / "motionkit") / "urdf"


def equality_frames(model: mujoco.MjModel) -> dict[str, tuple[str, np.ndarray, np.ndarray]]:
    """Frames at both anchors of every connect equality: ``mk_eq<k>_a`` on body1 and
    ``mk_eq<k>_b`` on body2 (they coincide when the constraint holds)."""
    out = {}
    for k in range(model.neq):
        if int(model.eq_type[k]) != int(mujoco.mjtEq.mjEQ_CONNECT) or model.eq_objtype[k] != mujoco.mjtObj.mjOBJ_BODY:
            continue
        b1, b2 = model.body(model.eq_obj1id[k]).name, model.body(model.eq_obj2id[k]).name
        ident = np.array([1.0, 0.0, 0.0, 0.0])
        out[f"mk_eq{k}_a"] = (b1, model.eq_data[k, 0:3].copy(), ident)
        out[f"mk_eq{k}_b"] = (b2, model.eq_data[k, 3:6].copy(), ident)
    return out


def robot_urdf(spec, *, meshes: str = "convert", with_targets: bool = True, with_equalities: bool = False,
               extra_frames: dict[str, tuple[str, np.ndarray, np.ndarray]] | None = None,
               directory: str | Path | None = None) -> UrdfRobot:
    """The URDF of a :class:`~motionkit.robot.RobotSpec` (its IK model when ``with_targets``,
    with the ``mk_target_*`` sites as links), cached under :func:`cache_dir` by content hash.

    ``with_equalities`` adds :func:`equality_frames`; ``extra_frames`` further
    fixed frames, name -> (body, pos, quat wxyz)."""
    m = spec.ik_model if with_targets else spec.model
    extra = equality_frames(m) if with_equalities else {}
    extra.update(extra_frames or {})
    vel = {j: float(v) for j, v in zip(spec.hinge_joints, spec.velocity_limits(spec.hinge_joints))}
    options = {"meshes": meshes, "extra": {k: [v[0], list(v[1]), list(v[2])] for k, v in extra.items()},
               "vel": vel, "root": spec.root_body}
    key = f"{spec.name}-{_digest(m, options)}"
    base = Path(directory) if directory is not None else cache_dir()
    out = base / key
    if (out / "mapping.json").is_file() and (out / "robot.urdf").is_file():
        return _load_mapping(out)
    base.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{key}-", dir=base))
    try:
        export_urdf(m, tmp, name=spec.name, root_body=spec.root_body, meshes=meshes, sites=True,
                    extra_frames=extra, velocity_limits=vel)
        # mesh paths inside the URDF are absolute: rewrite them for the final folder
        text = (tmp / "robot.urdf").read_text().replace(str(tmp.resolve()), str(out.resolve()))
        (tmp / "robot.urdf").write_text(text)
        try:
            os.replace(tmp, out)
        except OSError:  # another process won the race
            shutil.rmtree(tmp, ignore_errors=True)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return _load_mapping(out)
