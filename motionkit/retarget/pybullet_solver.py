"""PyBullet inverse kinematics per end effector (solver ``pybullet``): the baseline.

The approach of the AMP-for-hardware style retargeting scripts: the robot base
is placed from the pelvis target (PyBullet's IK never moves a floating base),
then ``calculateInverseKinematics2`` moves the joints so that several end
effectors (feet, knees, hands, elbows: every target with a position weight)
reach their positions, and ``calculateInverseKinematics`` turns each foot to
its target orientation (applied to that leg's joints only). PyBullet's damped
least squares takes one step per call; each frame makes a few passes
(``passes``; ``first_passes`` on the first frame), warm-started from the previous
frame, and clamps the joints to their limits after every step.

What it does not do, and the QP solvers (mink, placo) do: weight the targets
against each other, hold joint limits exactly (the result is clamped), limit
joint velocities, keep a posture, close kinematic loops (URDF cannot express
them: Cassie's and Digit's loops are closed afterwards on the MuJoCo model by
:func:`~motionkit.retarget.mink_solver.project_equalities`), or avoid
self-collisions. The robot comes from :mod:`motionkit.urdf` (the IK model with
its target sites as links), loaded in a DIRECT (headless) client.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np

from motionkit.errors import MotionkitError
from motionkit.retarget.solver_common import project_equalities
from motionkit.retarget.solver_common import SolveResult, initial_qpos, register
from motionkit.robot import RobotSpec
from motionkit.urdf import robot_urdf


def _pybullet():
    try:
        import pybullet
    except ImportError as e:  # pragma: no cover - pybullet is a declared dependency
        raise MotionkitError("solver 'pybullet' needs the pybullet package (pip install pybullet)") from e
    return pybullet


def _mat(q: np.ndarray) -> np.ndarray:
    out = np.empty(9)
    mujoco.mju_quat2Mat(out, np.asarray(q, dtype=float))
    return out.reshape(3, 3)


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R).ravel())
    return q


@register("pybullet")
class PyBulletSolver:
    name = "pybullet"

    def __init__(self, spec: RobotSpec, passes: int = 4, first_passes: int = 30, foot_orientation: bool = True,
                 self_collision: bool = False):
        if spec.ik is None:
            raise ValueError(f"robot {spec.name} has no [ik] section")
        if self_collision:
            raise MotionkitError("solver 'pybullet' cannot avoid self-collisions (use --solver placo or mink)")
        p = self.p = _pybullet()
        self.spec = spec
        self.model = spec.ik_model
        self.data = mujoco.MjData(self.model)
        # PyBullet's IK takes one damped least-squares step per call (its internal
        # iterations do not update the kinematics), so each pass is one call per task.
        self.passes = passes
        self.first_passes = first_passes
        self.foot_orientation = foot_orientation
        self.urdf = robot_urdf(spec, meshes="omit", with_targets=True)
        self.cid = p.connect(p.DIRECT)
        self.body = p.loadURDF(str(self.urdf.path), useFixedBase=False, physicsClientId=self.cid)
        n = p.getNumJoints(self.body, physicsClientId=self.cid)
        self.link = {}  # link name -> pybullet link index
        self.parent = {}
        movable, self.joint_index = [], {}
        lower, upper = [], []
        for i in range(n):
            info = p.getJointInfo(self.body, i, physicsClientId=self.cid)
            jname, jtype, link = info[1].decode(), info[2], info[12].decode()
            self.link[link] = i
            self.parent[i] = info[16]
            if jtype in (p.JOINT_REVOLUTE, p.JOINT_PRISMATIC):
                self.joint_index[jname] = i
                movable.append(jname)
                lo, hi = self.urdf.limits[jname]
                lower.append(lo)
                upper.append(hi)
        self.movable = movable  # IK output order
        # PyBullet poses a base by its inertial frame, not its URDF link frame.
        dyn = p.getDynamicsInfo(self.body, -1, physicsClientId=self.cid)
        x, y, z, w = dyn[4]
        self.base_inertial = (np.array(dyn[3]), _mat(np.array([w, x, y, z])))
        self.lower, self.upper = np.array(lower), np.array(upper)
        m = self.model
        self.col = {j: k for k, j in enumerate(movable)}

        ik = spec.ik
        self.pelvis = next(t for t in ik.targets if t.keypoint == "pelvis")
        root_sites = {t.name for t in ik.targets if t.body == spec.root_body and t.relative_to is None}
        if self.pelvis.name not in root_sites:
            raise MotionkitError(f"robot {spec.name}: the pelvis target must sit on the root body for pybullet")
        sid = m.site(self.pelvis.site).id
        self.T_root_site = (m.site_pos[sid].copy(), _mat(m.site_quat[sid]))
        # End effectors: every positional target but the pelvis (the base carries it).
        self.effectors = [t for t in ik.targets if t.position_weight > 0 and t.name != self.pelvis.name]
        self.ee_links = [self.link[self.urdf.frames[t.site]] for t in self.effectors]
        self.by_name = {t.name: t for t in ik.targets}
        self.feet = [t for t in ik.targets if t.keypoint in ("left_foot", "right_foot") and t.orientation_weight > 0]
        self.leg_joints = {}
        for t in self.feet:
            link, chain = self.link[self.urdf.frames[t.site]], []
            while link >= 0:
                info = p.getJointInfo(self.body, link, physicsClientId=self.cid)
                if info[1].decode() in self.col:
                    chain.append(self.col[info[1].decode()])
                link = self.parent[link]
            self.leg_joints[t.name] = np.array(sorted(chain), dtype=int)

    def __del__(self):
        try:
            self.p.disconnect(self.cid)
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass

    def settings(self) -> dict[str, Any]:
        return {"solver": "pybullet", "passes": self.passes, "first_passes": self.first_passes,
                "foot_orientation": self.foot_orientation,
                "effectors": [t.name for t in self.effectors]}

    # ------------------------------------------------------------------ helpers
    def _set_joints(self, q: np.ndarray) -> None:
        p = self.p
        for j, v in zip(self.movable, q):
            p.resetJointState(self.body, self.joint_index[j], float(v), physicsClientId=self.cid)

    def _site_pose(self, site: str) -> tuple[np.ndarray, np.ndarray]:
        st = self.p.getLinkState(self.body, self.link[self.urdf.frames[site]], computeForwardKinematics=True,
                                 physicsClientId=self.cid)
        x, y, z, w = st[5]  # URDF link frame (st[0:2] is the inertial frame)
        return np.array(st[4]), _mat(np.array([w, x, y, z]))

    def _world_target(self, t, frame: int, targets) -> np.ndarray:
        if t.relative_to is None:
            return targets.pos[t.name][frame]
        parent = self.by_name[t.relative_to]
        p, R = self._site_pose(parent.site)
        return p + R @ targets.pos[t.name][frame]

    # ------------------------------------------------------------------ solve
    def solve(self, targets, progress: Callable[[int], None] | None = None) -> SolveResult:
        p, spec, m, d = self.p, self.spec, self.model, self.data
        T = targets.num_frames
        pel = self.pelvis
        q_mj = initial_qpos(spec, m, targets.pos[pel.name][0], targets.quat[pel.name][0])
        jv = self.urdf.joint_values(q_mj)
        q = np.array([jv[j] for j in self.movable])
        self._set_joints(q)
        out = np.empty((T, m.nq))
        free = self.urdf.free_qposadr
        sp, sR = self.T_root_site
        # Plain damped least squares from the body's current joint state: PyBullet's
        # null-space variant (limits, rest pose) converged worse here, and its
        # currentPositions argument mis-reads floating-base bodies. Limits are clamped.
        kw = dict(maxNumIterations=1, physicsClientId=self.cid)
        for t in range(T):
            # Base from the pelvis target: T_world_root = T_target * T_root_site^-1.
            Rt = _mat(targets.quat[pel.name][t])
            Rb = Rt @ sR.T
            pb = targets.pos[pel.name][t] - Rb @ sp
            qb = _quat(Rb)
            ip, iR = self.base_inertial
            qc = _quat(Rb @ iR)
            p.resetBasePositionAndOrientation(self.body, (pb + Rb @ ip).tolist(), [qc[1], qc[2], qc[3], qc[0]],
                                              physicsClientId=self.cid)
            passes = self.first_passes if t == 0 else self.passes
            for _ in range(passes):
                goals = [self._world_target(e, t, targets).tolist() for e in self.effectors]
                sol = p.calculateInverseKinematics2(self.body, self.ee_links, goals, **kw)
                q = np.clip(np.array(sol), self.lower, self.upper)
                self._set_joints(q)
                if self.foot_orientation:
                    for f in self.feet:
                        qf = targets.quat[f.name][t]
                        sol = p.calculateInverseKinematics(
                            self.body, self.link[self.urdf.frames[f.site]], targets.pos[f.name][t].tolist(),
                            [qf[1], qf[2], qf[3], qf[0]], **kw)
                        leg = self.leg_joints[f.name]
                        q[leg] = np.clip(np.array(sol)[leg], self.lower[leg], self.upper[leg])
                        self._set_joints(q)
            row = q_mj.copy()
            row[free : free + 3] = pb
            row[free + 3 : free + 7] = qb
            self.urdf.set_qpos(row, dict(zip(self.movable, q.tolist())))
            if m.neq > 0:
                # Close the loops URDF could not express on the MuJoCo model, and continue
                # from the closed pose (the next frame's IK starts there).
                d.qpos[:] = row
                project_equalities(m, d, iterations=20)
                row = d.qpos.copy()
                values = self.urdf.joint_values(row)
                q = np.array([values[j] for j in self.movable])
                self._set_joints(q)
            out[t] = row
            if progress is not None:
                progress(1)
        return SolveResult(qpos=out, settings=self.settings())

