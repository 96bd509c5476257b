"""Per-frame QP inverse kinematics with placo (solver ``placo``).

The same problem as :mod:`motionkit.retarget.mink_solver`, solved by placo's
``KinematicsSolver`` (C++: pinocchio kinematics, eiquadprog QP), warm-started
from the previous frame:

* soft tasks, weights from robot.toml: a position and an orientation task per
  world target, relative position/orientation tasks for ``relative_to``
  targets (placo weights are squared mink costs, so the objectives agree), a
  posture task toward the nominal pose (``posture_costs``; toward the smoothed
  first pass in the pipeline's refine pass, ``solve(reference=...)``), and
  ``damping`` as a regularisation task;
* hard joint limits and hard joint velocity limits (``enable_velocity_limits``
  with ``dt`` = the output frame time, plus the same per-frame clamp as mink);
* closed chains as hard constraints: a MuJoCo ``connect`` equality (Cassie) is a
  hard relative-position task that holds the two anchor frames together; a
  polynomial ``joint`` equality (Digit's achilles-rod coupling), which placo has
  no task for, is a hard joint-space constraint linearised at every QP step (a
  band of +-``1e-7`` around the linearised equality). After each frame
  :func:`~motionkit.retarget.mink_solver.project_equalities` removes what the
  linearisation left (a no-op below 1e-6);
* hard self-collision avoidance between the body pairs of ``[ik]
  self_collision_pairs`` (placo's ``AvoidSelfCollisionsConstraint`` on the MJCF
  collision geometry, on each frame's last QP step; ``self_collision=False``
  turns it off).

The model placo reads is the URDF written by :mod:`motionkit.urdf` from the IK
model (target sites and connect anchors as fixed frames). Its joint values
equal MuJoCo's qpos (a MuJoCo ball joint is three revolute joints there), so
the result is converted back to the MuJoCo IK model's qpos by name.
"""

from __future__ import annotations

import json
import math
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from motionkit.errors import ConfigError, MotionkitError
from motionkit.retarget.solver_common import clamp_step, collision_geom_pairs, common_settings, posture_costs, project_equalities
from motionkit.retarget.solver_common import SolveResult, initial_qpos, register
from motionkit.robot import RobotSpec
from motionkit.urdf import ball_to_xyz, equality_frames, robot_urdf, xyz_to_ball

_EQ_BAND = 1e-7  # half-width of the linearised joint-coupling band (rad)


def _load_placo():
    try:
        import placo
    except ImportError as e:  # pragma: no cover - placo is a declared dependency
        raise MotionkitError("solver 'placo' needs the placo package (pip install placo)") from e
    return placo


class PlacoModel:
    """A placo robot built from the IK model's URDF and the qpos conversion both ways."""

    def __init__(self, spec: RobotSpec, pairs: list[tuple[str, str]] | None = None):
        placo = _load_placo()
        self.spec = spec
        self.mj = spec.ik_model
        frames, self.planar_loops = loop_frames(spec)
        self.urdf = robot_urdf(spec, meshes="convert" if pairs else "omit", with_targets=True,
                               extra_frames=frames)
        if pairs:
            # placo reads collisions.json next to the URDF (else it enables every pair and
            # reports the colliding ones): load from a private copy with the configured pairs.
            with tempfile.TemporaryDirectory() as tmp:
                (Path(tmp) / "robot.urdf").write_text(self.urdf.path.read_text())
                (Path(tmp) / "collisions.json").write_text(json.dumps([list(p) for p in pairs]))
                self.robot = placo.RobotWrapper(str(Path(tmp) / "robot.urdf"), 0)
            # MuJoCo collides a mesh as its convex hull: do the same (and GJK on hulls is
            # two orders of magnitude faster than distances between triangle soups).
            for go in self.robot.collision_model.geometryObjects:
                geo = go.geometry
                if hasattr(geo, "buildConvexRepresentation"):
                    geo.buildConvexRepresentation(False)
                    go.geometry = geo.convex
        else:
            self.robot = placo.RobotWrapper(str(self.urdf.path), placo.Flags.ignore_collisions)
        pm = self.robot.model
        self.nq = pm.nq
        u, m = self.urdf, self.mj
        if u.free_qposadr is None:
            raise MotionkitError(f"robot {spec.name}: the IK model needs a free root joint")
        self.free = u.free_qposadr

        def idx(joint: str) -> int:
            return int(self.robot.get_joint_offset(joint))

        self.scalar_p = np.array([idx(j) for j, _ in u.scalar], dtype=int)
        self.scalar_m = np.array([a for _, a in u.scalar], dtype=int)
        self.ball_p = [np.array([idx(n) for n in names]) for _, names in u.balls]
        self.ball_m = [a for a, _ in u.balls]
        # MuJoCo joint name of every URDF joint (ball sub-joints map to their ball)
        self.source = {j: m.joint(int(np.flatnonzero(m.jnt_qposadr == a)[0])).name for j, a in u.scalar}
        for a, names in u.balls:
            jn = m.joint(int(np.flatnonzero(m.jnt_qposadr == a)[0])).name
            self.source.update({n: jn for n in names})
        self._gather_indices()

    def _gather_indices(self) -> None:
        """The free root and scalar joints as one gather each way: ``x[_p] <-> qpos[_m]`` (placo stores the
        root quaternion xyzw, MuJoCo wxyz); ball joints go through their angle conversion."""
        a = self.free
        self._p = np.concatenate([[0, 1, 2, 6, 3, 4, 5], self.scalar_p]).astype(int)
        self._m = np.concatenate([np.arange(a, a + 7), self.scalar_m]).astype(int)
        self._quat = slice(a + 3, a + 7)

    def to_placo(self, qpos: np.ndarray) -> np.ndarray:
        """placo configuration (nq,) of the MuJoCo qpos ``qpos``."""
        x = np.zeros(self.nq)
        x[self._p] = qpos[self._m]
        for ip, am in zip(self.ball_p, self.ball_m):
            x[ip] = ball_to_xyz(qpos[am : am + 4])
        return x

    def to_mujoco(self, x: np.ndarray, out: np.ndarray) -> np.ndarray:
        """The MuJoCo qpos of placo configuration ``x``, written into ``out`` (root quaternion normalised)."""
        out[self._m] = x[self._p]
        q = out[self._quat]
        q /= math.sqrt(q.dot(q))  # = np.linalg.norm(q)
        for ip, am in zip(self.ball_p, self.ball_m):
            out[am : am + 4] = xyz_to_ball(x[ip])
        return out


def loop_frames(spec: RobotSpec) -> tuple[dict[str, tuple[str, np.ndarray, np.ndarray]], set[int]]:
    """Frames at both anchors of every connect equality (``mk_eq<k>_a`` on body1,
    ``mk_eq<k>_b`` on body2).

    A planar loop (Cassie's plantar rod) cannot move its anchors apart along the
    loop's normal at all: that constraint row is identically satisfied and makes
    the hard equality system rank-deficient. Such a direction, found by SVD of the
    connect Jacobian at the nominal pose, becomes the z axis of ``mk_eq<k>_a`` and
    the loop task keeps only its x and y rows. Returns the frames and the indices
    of such planar equalities.
    """
    m = spec.ik_model
    frames = equality_frames(m)
    planar: set[int] = set()
    if not frames:
        return frames, planar
    d = mujoco.MjData(m)
    d.qpos[:] = spec.nominal_qpos(m)
    mujoco.mj_forward(m, d)
    free = np.zeros(m.nv, dtype=bool)
    for j in range(m.njnt):
        if int(m.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_FREE):
            free[m.jnt_dofadr[j] : m.jnt_dofadr[j] + 6] = True
    for k in range(m.neq):
        if f"mk_eq{k}_a" not in frames:
            continue
        b1 = int(m.eq_obj1id[k])
        jacp1, jacp2 = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        p1 = d.xpos[b1] + d.xmat[b1].reshape(3, 3) @ m.eq_data[k, 0:3]
        mujoco.mj_jac(m, d, jacp1, None, p1, b1)
        b2 = int(m.eq_obj2id[k])
        p2 = d.xpos[b2] + d.xmat[b2].reshape(3, 3) @ m.eq_data[k, 3:6]
        mujoco.mj_jac(m, d, jacp2, None, p2, b2)
        J = (jacp1 - jacp2)[:, ~free]
        U, S, _ = np.linalg.svd(J)
        if S[-1] < 1e-6 * max(S[0], 1e-12) and S[1] > 1e-6 * S[0]:
            z = d.xmat[b1].reshape(3, 3).T @ U[:, -1]
            x = np.cross([0.0, 1.0, 0.0], z) if abs(z[1]) < 0.9 else np.cross([1.0, 0.0, 0.0], z)
            x /= np.linalg.norm(x)
            Rm = np.stack([x, np.cross(z, x), z], axis=1)
            q = np.zeros(4)
            mujoco.mju_mat2Quat(q, Rm.ravel())
            body, pos, _ = frames[f"mk_eq{k}_a"]
            frames[f"mk_eq{k}_a"] = (body, pos, q)
            planar.add(k)
    return frames, planar


def _poly(c: np.ndarray, x: float) -> tuple[float, float]:
    """Value and derivative of c0 + c1 x + ... + c4 x^4."""
    v = c[0] + x * (c[1] + x * (c[2] + x * (c[3] + x * c[4])))
    dv = c[1] + x * (2 * c[2] + x * (3 * c[3] + x * 4 * c[4]))
    return float(v), float(dv)


@register("placo")
class PlacoSolver:
    name = "placo"

    def __init__(self, spec: RobotSpec, iterations: int | None = None, self_collision: bool = True,
                 collision_margin: float = 0.005, collision_trigger: float = 0.05, precheck: bool = True):
        if spec.ik is None:
            raise ValueError(f"robot {spec.name} has no [ik] section")
        placo = _load_placo()
        self.spec = spec
        ik = spec.ik
        self.iterations = iterations or ik.iterations
        self.pairs = _collision_pairs(spec) if self_collision else []
        self.pm = PlacoModel(spec, pairs=self.pairs)
        m = self.model = spec.ik_model
        self.data = mujoco.MjData(m)
        self.joint_names = list(self.pm.urdf.joints)
        self._set_velocity_limits()
        self.solver = self._make_solver(placo)
        self._add_target_tasks()
        groups = self._posture_groups()
        self.posture_groups = sorted(groups.items())
        self._reference_joints(groups)
        self.urdf_joint = {self.pm.source[j]: j for j in self.joint_names}
        self._tail: list[Any] = []
        self._tail_kind: tuple[bool, bool] | None = None
        self._build_tail(refine=False, knees=False)
        self._add_closed_chains()
        self.collision_margin = collision_margin
        self.collision_trigger = collision_trigger
        self.fallbacks = 0
        self._init_precheck(precheck)
        joints = list(spec.hinge_joints)
        self.hinge_q = spec.qpos_indices(joints, m)
        h = np.asarray(self.hinge_q, dtype=int)
        # the hinges' qpos as a slice where they are one run (a view: the per-frame clamp check allocates less)
        self._hinge_sel = slice(int(h[0]), int(h[-1]) + 1) if h.size and np.array_equal(
            h, np.arange(h[0], h[-1] + 1)) else h
        self.vmax = spec.velocity_limits(joints)

    # ------------------------------------------------------------------ construction
    def _set_velocity_limits(self) -> None:
        """Velocity limits (rad/s) per URDF joint, from the MuJoCo joint it stands for."""
        for j in self.joint_names:
            self.pm.robot.set_velocity_limit(j, self.spec.gain(self.spec.velocity_limit, self.pm.source[j]))

    def _make_solver(self, placo: Any) -> Any:
        """placo's ``KinematicsSolver`` on the robot: floating base, hard joint limits, velocity limits off
        until ``solve`` turns them on."""
        solver = placo.KinematicsSolver(self.pm.robot)
        solver.mask_fbase(False)
        solver.enable_joint_limits(True)
        solver.enable_velocity_limits(False)
        solver.dt = self.spec.control_dt  # replaced by the clip's frame time (1 / targets.fps) in solve()
        return solver

    def _add_target_tasks(self) -> None:
        """Soft tasks per IK target, weights squared (placo weights are squared mink costs): position and
        orientation tasks for world targets, relative ones for ``relative_to`` targets; zero weights none."""
        ik = self.spec.ik
        assert ik is not None
        solver = self.solver
        by_name = {t.name: t for t in ik.targets}
        frame = self.pm.urdf.frames
        self.pos_tasks: dict[str, Any] = {}
        self.rot_tasks: dict[str, Any] = {}
        self.rel_pos: dict[str, Any] = {}
        self.rel_rot: dict[str, Any] = {}
        self.rot_weight: dict[str, float] = {}
        self.pos_weight: dict[str, float] = {}
        for t in ik.targets:
            site = frame[t.site]
            if t.relative_to is None:
                if t.position_weight > 0:
                    task = solver.add_position_task(site, np.zeros(3))
                    task.configure(f"{t.name}_pos", "soft", t.position_weight**2)
                    self.pos_tasks[t.name] = task
                    self.pos_weight[t.name] = t.position_weight
                if t.orientation_weight > 0:
                    task = solver.add_orientation_task(site, np.eye(3))
                    task.configure(f"{t.name}_rot", "soft", t.orientation_weight**2)
                    self.rot_tasks[t.name] = task
                    self.rot_weight[t.name] = t.orientation_weight
            else:
                parent = frame[by_name[t.relative_to].site]
                if t.position_weight > 0:
                    task = solver.add_relative_position_task(parent, site, np.zeros(3))
                    task.configure(f"{t.name}_relpos", "soft", t.position_weight**2)
                    self.rel_pos[t.name] = task
                if t.orientation_weight > 0:
                    task = solver.add_relative_orientation_task(parent, site, np.eye(3))
                    task.configure(f"{t.name}_relrot", "soft", t.orientation_weight**2)
                    self.rel_rot[t.name] = task

    def _posture_groups(self) -> dict[float, dict[str, float]]:
        """``{posture cost: {URDF joint: nominal value}}`` over the joints with a positive cost
        (mink's PostureTask costs, :func:`posture_costs`)."""
        m, robot = self.model, self.pm.robot
        cost = posture_costs(self.spec, m)
        nominal = self.pm.to_placo(self.spec.nominal_qpos(m))
        groups: dict[float, dict[str, float]] = {}
        for j in self.joint_names:
            jid = m.joint(self.pm.source[j]).id
            c = float(cost[m.jnt_dofadr[jid]])
            if c > 0:
                groups.setdefault(c, {})[j] = float(nominal[robot.get_joint_offset(j)])
        return groups

    def _reference_joints(self, groups: dict[float, dict[str, float]]) -> None:
        """The refine pass's reference task joints (the posture joints) and their placo indices."""
        robot = self.pm.robot
        self.ref_joints = [j for js in groups.values() for j in js]
        self.ref_idx = np.array([robot.get_joint_offset(j) for j in self.ref_joints], dtype=int)

    def _build_tail(self, *, refine: bool, knees: bool) -> None:
        """The soft joint-space tasks of a pass, after the target tasks, in the order the solver sums them:
        in a first pass one posture task toward the nominal pose per distinct posture cost (weight cost
        squared), in a refine pass the reference task (``[ik] refine_weight`` squared, its joints set every
        frame by _refine_frame); the knee task when the pass pulls knees (``Targets.joint_ref``, ``[ik]
        knee_weight`` squared); the regularisation task (``[ik] damping``).

        A task a pass does not use is not in the solver: a soft task at weight 0 still costs the QP its rows
        (the posture and the reference task each about a sixth of a G1 step). placo sums its tasks in the
        order they were added, so the tail is built anew, in this order, whenever a pass needs other tasks
        than the last one (the results equal those of every task in, at weight 0 where unused)."""
        if self._tail_kind == (refine, knees):
            return
        ik = self.spec.ik
        assert ik is not None
        solver = self.solver
        for task in self._tail:
            solver.remove_task(task)  # the solver's own task: deleted
        self.posture: list[Any] = []
        self.ref_task = self.knee_task = None
        if not refine:
            for k, (c, joints) in enumerate(self.posture_groups):
                task = solver.add_joints_task()
                task.set_joints(joints)
                task.configure(f"posture{k}", "soft", c**2)
                self.posture.append(task)
        else:
            self.ref_task = solver.add_joints_task()
            self.ref_task.configure("reference", "soft", float(getattr(ik, "refine_weight", 1.0)) ** 2)
        if knees:
            self.knee_task = solver.add_joints_task()
            self.knee_task.configure("knee_ref", "soft", ik.knee_weight ** 2)
        reg = solver.add_regularization_task(ik.damping)
        self._tail = [*self.posture, *(t for t in (self.ref_task, self.knee_task) if t is not None), reg]
        self._tail_kind = (refine, knees)

    def _add_closed_chains(self) -> None:
        """The model's active equalities as hard constraints: a connect equality as a relative-position task
        between its anchor frames (x and y only for a planar loop), a joint coupling as a row pair of the
        linearised coupling constraint (``_update_coupling``); any other kind is an error."""
        m, robot, solver = self.model, self.pm.robot, self.solver
        frame = self.pm.urdf.frames
        self.eq_tasks = []
        self.eq_joint: list[tuple[int, int, np.ndarray, float, float]] = []
        for k in range(m.neq):
            kind = int(m.eq_type[k])
            if not m.eq_active0[k]:
                continue
            if kind == int(mujoco.mjtEq.mjEQ_CONNECT) and f"mk_eq{k}_a" in frame:
                task = solver.add_relative_position_task(frame[f"mk_eq{k}_a"], frame[f"mk_eq{k}_b"], np.zeros(3))
                if k in self.pm.planar_loops:
                    task.mask.set_axises("xy", "task")
                task.configure(f"loop{k}", "hard", 1.0)
                self.eq_tasks.append(task)
            elif kind == int(mujoco.mjtEq.mjEQ_JOINT):
                self.eq_joint.append(self._joint_coupling(k))
            else:
                raise MotionkitError(f"robot {self.spec.name}: equality {k} ({mujoco.mjtEq(kind).name}) is not "
                                     "supported by the placo solver")
        self.coupling = None
        if self.eq_joint:
            n = len(self.eq_joint)
            self.coupling = solver.add_joint_space_half_spaces_constraint(np.zeros((2 * n, self.pm.nq)),
                                                                          np.zeros(2 * n))
            self.coupling.configure("joint_coupling", "hard", 1.0)

    def _joint_coupling(self, k: int) -> tuple[int, int, np.ndarray, float, float]:
        """Joint equality ``k`` as (placo index of joint 1, of joint 2, polynomial coefficients, their qpos0)."""
        m, robot = self.model, self.pm.robot
        j1, j2 = int(m.eq_obj1id[k]), int(m.eq_obj2id[k])
        if j2 < 0:
            raise MotionkitError(f"robot {self.spec.name}: single-joint equality {k} is not supported")
        i1 = int(robot.get_joint_offset(m.joint(j1).name))
        i2 = int(robot.get_joint_offset(m.joint(j2).name))
        q10 = float(m.qpos0[m.jnt_qposadr[j1]])
        q20 = float(m.qpos0[m.jnt_qposadr[j2]])
        return i1, i2, m.eq_data[k, :5].copy(), q10, q20

    def _init_precheck(self, precheck: bool) -> None:
        """The collision pre-check's state (see _step, _clear): the pairs' MuJoCo collision geoms as pairs of
        Python ints, a scratch MjData."""
        m = self.model
        self.precheck = precheck
        self.precheck_skipped = 0  # collision steps solved without the constraint (clear after the step)
        self.precheck_steps = 0
        self._geom_pairs = [(int(m.geom(a).id), int(m.geom(b).id))
                            for A, B in collision_geom_pairs(m, self.pairs) for a in A for b in B]
        self._cdata = mujoco.MjData(m)

    # ------------------------------------------------------------------ helpers
    def settings(self) -> dict[str, Any]:
        ik = self.spec.ik
        assert ik is not None
        return {
            **common_settings("placo", ik, self.iterations),
            "self_collision_pairs": [list(p) for p in self.pairs], "collision_margin": self.collision_margin,
            "qp_fallbacks": self.fallbacks, "loop_residual": getattr(self, "loop_residual", 0.0),
        }

    def _update_coupling(self) -> None:
        if self.coupling is None:
            return
        x = self.pm.robot.state.q
        n = len(self.eq_joint)
        A = np.zeros((2 * n, self.pm.nq))
        b = np.zeros(2 * n)
        for r, (i1, i2, c, q10, q20) in enumerate(self.eq_joint):
            v, dv = _poly(c, x[i2] - q20)
            res = x[i1] - q10 - v
            a = np.zeros(self.pm.nq)
            a[i1], a[i2] = 1.0, -dv
            target = a @ x - res  # a . q_next == target closes the linearised equality
            A[2 * r], b[2 * r] = a, target + _EQ_BAND
            A[2 * r + 1], b[2 * r + 1] = -a, -target + _EQ_BAND
        self.coupling.A = A
        self.coupling.b = b

    def _clear(self) -> bool:
        """Whether the robot's state keeps every geom pair of the self-collision pairs at least
        ``collision_margin`` apart: MuJoCo distances (meshes as convex hulls, as placo's hpp-fcl
        hulls). Every pair is asked: a pair farther apart than the margin costs mj_geomDistance about a
        microsecond, no more than a bounding-sphere test in numpy (or mj_collision on a model with only
        these pairs enabled, which measured the same per frame)."""
        m, d = self.model, self._cdata
        self.pm.to_mujoco(self.pm.robot.state.q, d.qpos)
        mujoco.mj_kinematics(m, d)
        thr = self.collision_margin
        distance = mujoco.mj_geomDistance
        for ga, gb in self._geom_pairs:
            if distance(m, d, ga, gb, thr, None) < thr:
                return False
        return True

    def _step(self, collide: bool = False) -> np.ndarray:
        """One QP step applied to the robot state; returns the step (placo's velocity vector, see
        ``_joint_change``).

        ``collide`` adds the self-collision constraint to this step. Only the state
        after a frame's last step is output, and that state is guarded by the last
        step's (linearised) constraint alone, so the solver asks for it on the last
        steps only: the distance queries are most of a step's cost.

        With ``precheck`` (default) a collision step is first solved without the constraint
        (a fifth of the cost); when the result keeps every pair ``collision_margin`` apart
        (``_clear``) it stands (the constraint would have held anyway), else the step is solved
        again from the same state with the constraint.
        """
        if self.coupling is not None:
            self._update_coupling()
        robot = self.pm.robot
        if collide and self.pairs and self.precheck:
            self.precheck_steps += 1
            x0 = robot.state.q.copy()  # state.q is a view of placo's vector
            dq = self.solver.solve(True)
            robot.update_kinematics()
            if self._clear():
                self.precheck_skipped += 1
                return dq
            robot.state.q = x0
            robot.update_kinematics()
        c = None
        if collide and self.pairs:
            c = self.solver.add_avoid_self_collisions_constraint()
            c.configure("self_collisions", "hard", 1.0)
            c.self_collisions_margin = self.collision_margin
            c.self_collisions_trigger = self.collision_trigger
        try:
            dq = self.solver.solve(True)
        except RuntimeError:
            # Infeasible with every hard constraint at once (a collision constraint against
            # a velocity or joint limit): make the collision constraint soft for this step.
            if c is None:
                raise
            self.fallbacks += 1
            c.configure("self_collisions", "soft", 1e4)
            dq = self.solver.solve(True)
        finally:
            if c is not None:
                self.solver.remove_constraint(c)
        robot.update_kinematics()
        return dq

    @staticmethod
    def _joint_change(dq: np.ndarray) -> float:
        """The largest joint change of step ``dq`` (the floating base's six velocities left out)."""
        return float(np.abs(dq[6:]).max()) if dq.size > 6 else 0.0

    # ------------------------------------------------------------------ solve
    def solve(self, targets, progress: Callable[[int], None] | None = None,
              reference: np.ndarray | None = None) -> SolveResult:
        """Solve every frame, warm-started from the previous one.

        With ``reference`` (T, nq), a smoothed first pass, every frame starts from
        the reference and the posture task pulls toward it with ``[ik]
        refine_weight`` (as the mink solver does).
        """
        m = self.model
        T = targets.num_frames
        dt = 1.0 / targets.fps
        self.solver.dt = dt
        max_dq = self.vmax * dt
        q0 = self._start_pose(targets, reference)
        qpos = np.empty((T, m.nq))
        cur = q0.copy()
        self.loop_residual = 0.0  # worst closed-chain residual placo leaves (after frame 0), before projection
        p = self._pass_targets(targets, reference)
        self._begin_pass(p, reference)
        try:
            for t in range(T):
                self._set_task_targets(p, t)
                if reference is not None:
                    self._refine_frame(reference[t])
                else:
                    self._solve_frame(t)
                self._settle_frame(t, cur, qpos, clamp=t > 0 and reference is None, max_dq=max_dq)
                qpos[t] = cur
                if progress is not None:
                    progress(1)
        finally:
            self._end_pass(p, reference)
        return SolveResult(qpos=qpos, settings=self.settings())

    def _start_pose(self, targets, reference: np.ndarray | None) -> np.ndarray:
        """The first frame's starting qpos (the reference's, else the nominal pose at the pelvis target),
        set as the robot's state."""
        spec = self.spec
        assert spec.ik is not None
        pelvis = next(t for t in spec.ik.targets if t.keypoint == "pelvis")
        q0 = reference[0].copy() if reference is not None else initial_qpos(
            spec, self.model, targets.pos[pelvis.name][0], targets.quat[pelvis.name][0])
        self.pm.robot.state.q = self.pm.to_placo(q0)
        self.pm.robot.update_kinematics()
        return q0

    def _pass_targets(self, targets, reference: np.ndarray | None) -> _PassTargets:
        """The targets in the tasks' terms: positions, rotation matrices, the cost scales of the tasks that
        have them, the first pass's knee pulls by URDF joint; and from them the per-frame work (which task
        attribute takes which array, which task weights follow which scale)."""
        p = _PassTargets(
            pos={n: np.ascontiguousarray(targets.pos[n]) for n in targets.pos},
            rot={n: _quat_mats(targets.quat[n]) for n in set(self.rot_tasks) | set(self.rel_rot)},
            oscale={n: targets.orientation_scale[n] for n in self.rot_tasks if n in targets.orientation_scale},
            pscale={n: targets.position_scale[n] for n in self.pos_tasks if n in targets.position_scale},
            knees=[(self.urdf_joint[j], np.asarray(v)) for j, v in getattr(targets, "joint_ref", {}).items()
                   if j in self.urdf_joint] if reference is None else [],
        )
        p.assign = [*((task, "target_world", p.pos[n]) for n, task in self.pos_tasks.items()),
                    *((task, "R_world_frame", p.rot[n]) for n, task in self.rot_tasks.items()),
                    *((task, "target", p.pos[n]) for n, task in self.rel_pos.items()),
                    *((task, "R_a_b", p.rot[n]) for n, task in self.rel_rot.items())]
        p.weights = [*((self.pos_tasks[n], f"{n}_pos", self.pos_weight[n], v) for n, v in p.pscale.items()),
                     *((self.rot_tasks[n], f"{n}_rot", self.rot_weight[n], v) for n, v in p.oscale.items())]
        p.last = [np.nan] * len(p.weights)
        if p.knees:
            cols = [(j, np.asarray(v, dtype=float).tolist()) for j, v in p.knees]
            p.knee_rows = [{j: c[t] for j, c in cols} for t in range(targets.num_frames)]
        return p

    def _begin_pass(self, p: _PassTargets, reference: np.ndarray | None) -> None:
        """The joint-space tasks of this pass (_build_tail): posture tasks in the first pass, the reference
        task in the refine pass, the knee task for the first pass's knee pulls."""
        self._build_tail(refine=reference is not None, knees=bool(p.knees))

    def _set_task_targets(self, p: _PassTargets, t: int) -> None:
        """Frame ``t``'s targets on every task, with the cost scales of the frame (a task reconfigured only
        where its scale changed)."""
        for task, attr, values in p.assign:
            setattr(task, attr, values[t])
        last = p.last
        for k, (task, name, weight, scale) in enumerate(p.weights):
            s = scale[t]
            if s != last[k]:
                task.configure(name, "soft", (weight * s) ** 2)
                last[k] = s
        if p.knee_rows:
            self.knee_task.set_joints(p.knee_rows[t])

    def _refine_frame(self, ref: np.ndarray) -> None:
        """A refine-pass frame: from the reference pose ``ref`` (nq,), toward it, without velocity limits; the
        collision constraint on the last step."""
        pm = self.pm
        x = pm.to_placo(ref)
        pm.robot.state.q = x
        pm.robot.update_kinematics()
        self.ref_task.set_joints(dict(zip(self.ref_joints, x[self.ref_idx].tolist())))
        self.solver.enable_velocity_limits(False)
        for it in range(self.iterations):
            self._step(collide=it + 1 == self.iterations)

    def _solve_frame(self, t: int) -> None:
        """A first-pass frame, warm-started: frame 0 without velocity limits for ``[ik] first_frame_iterations``
        steps (collision on the last five), later frames velocity-limited until the step is below ``[ik]
        step_tolerance`` (collision from the ``iterations``-th step on)."""
        ik = self.spec.ik
        assert ik is not None
        if t == 0:
            self.solver.enable_velocity_limits(False)
            n = ik.first_frame_iterations
            for it in range(n):
                self._step(collide=it + 5 >= n)
        else:
            self.solver.enable_velocity_limits(True)
            n = max(self.iterations, ik.max_iterations)
            for it in range(n):
                dq = self._step(collide=it + 1 >= self.iterations)
                # the step size only matters where another step could follow
                if self.iterations <= it + 1 < n and self._joint_change(dq) < ik.step_tolerance:
                    break

    def _settle_frame(self, t: int, cur: np.ndarray, qpos: np.ndarray, *, clamp: bool, max_dq: np.ndarray) -> None:
        """The frame's solution into ``cur`` (MuJoCo qpos): with ``clamp``, the frame's total joint change from
        ``qpos[t - 1]`` clamped to ``max_dq``; projected back onto the closed chains (their residual before that
        tracked in ``loop_residual`` after frame 0); the robot state updated when either changed it."""
        m, d, pm = self.model, self.data, self.pm
        pm.to_mujoco(pm.robot.state.q, cur)
        changed = False
        if clamp:
            # Velocity limits are per frame: clamp the frame's total joint change.
            prev, sel = qpos[t - 1], self._hinge_sel
            step = np.abs(cur[sel] - prev[sel])
            changed = bool((step > max_dq).any()) and clamp_step(cur, prev, self.hinge_q, max_dq)
        if m.neq > 0:
            # The clamp, or what the linearised loops leave, is projected back onto the chains.
            d.qpos[:] = cur
            before = project_equalities(m, d)
            if t > 0:
                self.loop_residual = max(self.loop_residual, before)
            if before > 1e-6:
                cur[:] = d.qpos
                changed = True
        if changed:
            pm.robot.state.q = pm.to_placo(cur)
            pm.robot.update_kinematics()

    def _end_pass(self, p: _PassTargets, reference: np.ndarray | None) -> None:
        """Put the position task weights back as the constructor set them (the next pass builds its own
        joint-space tasks)."""
        for n in p.pscale:
            self.pos_tasks[n].configure(f"{n}_pos", "soft", self.pos_weight[n] ** 2)


@dataclass
class _PassTargets:
    """One solve pass's per-frame targets in the tasks' terms (see ``PlacoSolver._pass_targets``)."""

    pos: dict[str, np.ndarray]  # target -> (T, 3) position
    rot: dict[str, np.ndarray]  # target with an orientation task -> (T, 3, 3)
    oscale: dict[str, np.ndarray]  # orientation task -> (T,) cost scale
    pscale: dict[str, np.ndarray]  # position task -> (T,) cost scale
    knees: list[tuple[str, np.ndarray]]  # first pass: (URDF knee joint, (T,) angle)
    assign: list[tuple[Any, str, np.ndarray]] = field(default_factory=list)  # (task, attribute, (T, ...) values)
    weights: list[tuple[Any, str, float, np.ndarray]] = field(default_factory=list)  # (task, name, weight, (T,) scale)
    last: list[float] = field(default_factory=list)  # per entry of weights: the scale it was last configured with
    knee_rows: list[dict[str, float]] = field(default_factory=list)  # first pass: the knee task's joints per frame


def _collision_pairs(spec: RobotSpec) -> list[tuple[str, ...]]:
    """``[ik] self_collision_pairs`` as tuples, each checked to be a pair of the model's bodies."""
    assert spec.ik is not None
    pairs = [tuple(p) for p in spec.ik.self_collision_pairs]
    m = spec.ik_model  # the robot model's bodies (plus sites): the model this backend solves on
    bodies = {m.body(i).name for i in range(m.nbody)}
    for p in pairs:
        if len(p) != 2 or not set(p) <= bodies:
            raise ConfigError(f"[ik] self_collision_pairs: {list(p)} is not a pair of bodies",
                              spec.directory / "robot.toml")
    return pairs


def _quat_mats(quats: np.ndarray) -> np.ndarray:
    """Rotation matrices (T, 3, 3) of quaternions (T, 4) wxyz (MuJoCo's own conversion, row by row)."""
    q = np.ascontiguousarray(quats, dtype=float)
    out = np.empty((len(q), 9))
    quat2mat = mujoco.mju_quat2Mat
    for o, x in zip(out, q):
        quat2mat(o, x)
    return out.reshape(-1, 3, 3)
