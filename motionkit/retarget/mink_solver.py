"""Per-frame QP inverse kinematics with mink (solver ``mink``).

Each frame solves a few Gauss-Newton QP steps warm-started from the previous
frame: frame tasks for world targets, relative frame tasks for limb targets, a
posture task toward the nominal pose, joint position limits and joint velocity
limits as inequalities, and the model's equality constraints (closed chains,
e.g. Cassie) as hard equalities.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import mink
import mujoco
import numpy as np

from motionkit.retarget.solver_common import (
    SolveResult,
    clamp_step,
    collision_geom_pairs,
    common_settings,
    initial_qpos,
    posture_costs,
    project_equalities,
    register,
)
from motionkit.errors import MotionkitError
from motionkit.robot import RobotSpec

# m, distance mink's collision avoidance keeps between the [ik] self_collision_pairs. Larger than the
# validator's 5 mm limit: the refine pass's pull to the smoothed first pass eats part of it.
COLLISION_MARGIN = 0.015
# m, pairs closer than this are constrained; a pair farther apart at the start of a step is not held back at
# all. Above what two legs close in one 30 Hz step on the runs (up to 71 mm, Digit's thigh and shin, measured
# without the limit's hold; the 0.03 m used before left such pairs free until they touched).
COLLISION_DETECTION = 0.1
# share of the gap beyond the margin a pair may close in one QP step (and of the depth inside the margin it
# must open again)
COLLISION_GAIN = 0.85


class StepCollisionLimit(mink.CollisionAvoidanceLimit):
    """mink's collision avoidance limit, with its bound in the units of the QP's variable.

    mink solves for the step ``dq`` (``G dq <= h``; its velocity and configuration limits bound ``dq``), but
    its collision limit (mink 1.3) bounds the approach of a pair in one step by ``gain * (d - margin) / dt``:
    at 30 Hz that lets a pair close 25 times the gap it has left (on the held-out runs the legs came 37-52 mm
    closer in one step from 20-26 mm apart, the QP's solution within that bound). Here a pair at distance ``d`` (m, negative when penetrating) may close at
    most ``gain * (d - margin)`` in a step, and a pair inside the margin must open by ``gain * (margin - d)``
    (``repel``; mink only stops it from closing further, so a pose that starts inside the margin, as the
    refine pass's smoothed reference can, stays there). With ``repel`` off the bound inside the margin is
    0, as mink's."""

    repel = True

    def compute_qp_inequalities(self, configuration, dt):
        from mink.limits.collision_avoidance_limit import compute_contact_normal_jacobian
        from mink.limits.limit import Constraint

        m, data = self.model, configuration.data
        h = np.full(self.max_num_contacts, np.inf)
        G = np.zeros((self.max_num_contacts, m.nv))
        dmax, dmin = self.collision_detection_distance, self.minimum_distance_from_collisions
        if self.broadphase and self.max_num_contacts >= self.broadphase_min_pairs:
            rows = self._broadphase_survivors(data)  # mink's own pre-filter: drops pairs farther than dmax only
        else:
            rows = range(self.max_num_contacts)
        for k in rows:
            g1, g2 = self.geom_id_pairs[k]
            d = mujoco.mj_geomDistance(m, data, g1, g2, dmax, self._fromto)
            if abs(d - dmax) < 1e-12:
                continue
            row = compute_contact_normal_jacobian(m, data, g1, g2, self._fromto, self._normal, self._jac1, self._jac2)
            gap = d - dmin
            h[k] = self.gain * gap if gap > 0 or self.repel else 0.0
            G[k] = (-1.0 if d >= 0 else 1.0) * row  # approach of the pair per unit of dq
        return Constraint(G=G, h=h)


@dataclass
class _Pass:
    """What one solve pass carries from frame to frame."""

    rot_weight: dict[str, float]  # target -> robot.toml orientation weight
    pos_weight: dict[str, float]  # target -> robot.toml position weight
    nominal: np.ndarray  # the posture task's own target (nq,)
    base_cost: np.ndarray  # the posture task's own costs (nv,)
    knees: list[tuple[int, np.ndarray]] = field(default_factory=list)  # first pass: (qpos address, angle per frame)
    last: dict[tuple[str, str], float] = field(default_factory=dict)  # cost last set per (target, "rot" / "pos")


@register("mink")
class MinkSolver:
    name = "mink"

    def __init__(self, spec: RobotSpec, qp_solver: str = "daqp", iterations: int | None = None,
                 self_collision: bool = False, collision_pairs: tuple = ()):
        if spec.ik is None:
            raise ValueError(f"robot {spec.name} has no [ik] section")
        self.spec = spec
        self.model = spec.ik_model
        self.qp_solver = qp_solver
        self.iterations = iterations or spec.ik.iterations
        m = self.model
        self.tasks: dict[str, Any] = {}
        by_name = {t.name: t for t in spec.ik.targets}
        for t in spec.ik.targets:
            if t.relative_to is None:
                task = mink.FrameTask(t.site, "site", position_cost=t.position_weight,
                                      orientation_cost=t.orientation_weight)
            else:
                task = mink.RelativeFrameTask(t.site, "site", by_name[t.relative_to].site, "site",
                                              position_cost=t.position_weight,
                                              orientation_cost=t.orientation_weight)
            self.tasks[t.name] = task
        self.posture = mink.PostureTask(m, cost=posture_costs(spec, m))
        self.posture.set_target(spec.nominal_qpos(m))
        self.limits = [mink.ConfigurationLimit(m)]
        self._frame = 0  # the frame being solved (named in solver errors)
        # Collision avoidance on [ik] self_collision_pairs is optional here: it halves the speed.
        # The pipeline turns it on for a clip whose first solution collides (collision repair);
        # placo enforces it on every clip.
        # ``collision_pairs``: body pairs avoided besides [ik] self_collision_pairs (the collision repair adds
        # the pairs it found interpenetrating).
        self.self_collision = self_collision
        self.collision_pairs = sorted({tuple(sorted(p)) for p in (*spec.ik.self_collision_pairs, *collision_pairs)})
        pairs = collision_geom_pairs(m, self.collision_pairs) if self_collision else []
        if pairs:
            self.limits.append(StepCollisionLimit(
                m, pairs, gain=COLLISION_GAIN, minimum_distance_from_collisions=COLLISION_MARGIN,
                collision_detection_distance=COLLISION_DETECTION))
        joints = list(spec.hinge_joints)
        self.vmax = spec.velocity_limits(joints)
        self.hinge_q = spec.qpos_indices(joints, m)
        self.limits_with_vel = self.limits + [mink.VelocityLimit(m, dict(zip(joints, self.vmax)))]
        self.constraints = [mink.EqualityConstraintTask(m, cost=1.0)] if m.neq > 0 else []

    def settings(self) -> dict[str, Any]:
        ik = self.spec.ik
        assert ik is not None
        out = {**common_settings("mink", ik, self.iterations), "qp_solver": self.qp_solver,
               "self_collision": self.self_collision}
        if self.self_collision:
            out["self_collision_pairs"] = [list(p) for p in self.collision_pairs]
        return out

    def _step(self, conf: mink.Configuration, dt: float, limits: list) -> float:
        """One QP step; returns the largest joint change (rad)."""
        assert self.spec.ik is not None
        tasks = [*self.tasks.values(), self.posture]
        repel = [lim for lim in limits if isinstance(lim, StepCollisionLimit)]
        try:
            try:
                v = mink.solve_ik(conf, tasks, dt, self.qp_solver, damping=self.spec.ik.damping,
                                  limits=limits, constraints=self.constraints)
            except Exception:
                if not repel:
                    raise
                # Opening a pair inside the margin can conflict with the joint and velocity limits: then only
                # keep it from closing further (mink's bound) for this step.
                for lim in repel:
                    lim.repel = False
                try:
                    v = mink.solve_ik(conf, tasks, dt, self.qp_solver, damping=self.spec.ik.damping,
                                      limits=limits, constraints=self.constraints)
                finally:
                    for lim in repel:
                        lim.repel = True
        except Exception as e:  # mink.NoSolutionFound and QP back-end failures: name the frame, not "internal error"
            raise MotionkitError(f"frame {self._frame}: the IK solver ({self.qp_solver}) found no solution "
                                 f"({type(e).__name__}); the targets of this frame are out of the robot's reach "
                                 "or inconsistent") from None
        conf.integrate_inplace(v, dt)
        return float(np.abs(v[6:]).max() * dt) if v.size > 6 else 0.0

    def solve(self, targets, progress: Callable[[int], None] | None = None,
              reference: np.ndarray | None = None) -> SolveResult:
        """Solve every frame, warm-started from the previous one.

        With ``reference`` (T, nq) — a smoothed first pass — the posture task pulls
        each frame toward it with ``[ik] refine_weight``: the tasks (feet!) are met
        again while the joints stay on the smooth trajectory.
        """
        m = self.model
        T = targets.num_frames
        conf = mink.Configuration(m, self._start_pose(targets, reference))
        qpos = np.empty((T, m.nq))
        dt = 1.0 / targets.fps
        self.max_dq = self.vmax * dt
        p = self._begin_pass(targets, reference)
        posture_target = p.nominal.copy()
        for t in range(T):
            self._frame = t
            self._set_task_targets(targets, t, p)
            if p.knees:
                for a, v in p.knees:
                    posture_target[a] = v[t]
                self.posture.set_target(posture_target)
            self._solve_frame(conf, t, dt, reference, qpos)
            # The clamp in _solve_frame, or a QP made infeasible by the velocity limits, can leave the
            # closed chains open: project back onto them (a no-op when they hold).
            if m.neq > 0 and project_equalities(m, conf.data) > 1e-6:
                conf.update(conf.data.qpos.copy())
            qpos[t] = conf.q
            if progress is not None:
                progress(1)
        self._end_pass(targets, reference, p)
        return SolveResult(qpos=qpos, settings=self.settings())

    def _start_pose(self, targets, reference: np.ndarray | None) -> np.ndarray:
        """The first frame's starting qpos: the reference's, else the nominal pose at the pelvis target."""
        spec = self.spec
        assert spec.ik is not None
        pelvis = next(t for t in spec.ik.targets if t.keypoint == "pelvis")
        return reference[0] if reference is not None else initial_qpos(
            spec, self.model, targets.pos[pelvis.name][0], targets.quat[pelvis.name][0])

    def _begin_pass(self, targets, reference: np.ndarray | None) -> _Pass:
        """Set the posture task's costs for this pass and return what the pass carries: in the refine pass
        ``[ik] refine_weight`` on every posed joint (toward ``reference``); in the first pass the knee hinges
        of ``targets.joint_ref`` pulled to the human's flexion ([ik] knee_weight instead of the nominal pose;
        the refine pass's reference carries it)."""
        spec, m = self.spec, self.model
        assert spec.ik is not None
        p = _Pass(rot_weight={t.name: t.orientation_weight for t in spec.ik.targets},
                  pos_weight={t.name: t.position_weight for t in spec.ik.targets},
                  nominal=spec.nominal_qpos(m), base_cost=posture_costs(spec, m))
        if reference is not None:
            self.posture.set_cost(np.where(p.base_cost > 0, spec.ik.refine_weight, 0.0))
        knees = [(m.jnt_qposadr[m.joint(j).id], np.asarray(v)) for j, v in getattr(targets, "joint_ref", {}).items()]
        if knees and reference is None:
            cost = p.base_cost.copy()
            cost[[m.jnt_dofadr[m.joint(j).id] for j in targets.joint_ref]] = spec.ik.knee_weight
            self.posture.set_cost(cost)
            p.knees = knees
        return p

    def _set_task_targets(self, targets, t: int, p: _Pass) -> None:
        """Frame ``t``'s target poses on the frame tasks, and their cost multipliers where they changed."""
        se3 = np.empty(7)
        pscale = targets.position_scale
        for name, task in self.tasks.items():
            se3[:4] = targets.quat[name][t]
            se3[4:] = targets.pos[name][t]
            task.set_target(mink.SE3(wxyz_xyz=se3.copy()))
            if name in targets.orientation_scale:
                # Swing feet: relax the orientation (a rigid foot cannot copy the toe break).
                w = p.rot_weight[name] * targets.orientation_scale[name][t]
                if w != p.last.get((name, "rot")):  # setting a cost costs: only when it changes
                    task.set_orientation_cost(w)
                    p.last[(name, "rot")] = w
            if name in pscale:
                # Planted feet: hold their place against the posture (reference) pull.
                w = p.pos_weight[name] * pscale[name][t]
                if w != p.last.get((name, "pos")):
                    task.set_position_cost(w)
                    p.last[(name, "pos")] = w

    def _solve_frame(self, conf: mink.Configuration, t: int, dt: float, reference: np.ndarray | None,
                     qpos: np.ndarray) -> None:
        """Frame ``t``'s QP steps on ``conf``: from the reference's pose in the refine pass; from scratch
        (unit time step, no velocity limits) on the first frame; else warm-started, velocity-limited, and the
        frame's total joint change from ``qpos[t - 1]`` clamped."""
        ik = self.spec.ik
        assert ik is not None
        if reference is not None:
            conf.update(reference[t])
            self.posture.set_target(reference[t])
            for _ in range(ik.refine_iterations):
                self._step(conf, dt, self.limits)
        elif t == 0:
            for _ in range(ik.first_frame_iterations):
                self._step(conf, 1.0, self.limits)
        else:
            for it in range(max(self.iterations, ik.max_iterations)):
                step = self._step(conf, dt, self.limits_with_vel)
                if it + 1 >= self.iterations and step < ik.step_tolerance:
                    break
            # Velocity limits are per frame: clamp the frame's total joint change.
            q = conf.q.copy()
            if clamp_step(q, qpos[t - 1], self.hinge_q, self.max_dq):
                conf.update(q)

    def _end_pass(self, targets, reference: np.ndarray | None, p: _Pass) -> None:
        """Put the task costs (and the posture target) back as the constructor set them."""
        for name in targets.position_scale:
            self.tasks[name].set_position_cost(p.pos_weight[name])
        for name in targets.orientation_scale:
            self.tasks[name].set_orientation_cost(p.rot_weight[name])
        if reference is not None or p.knees:
            self.posture.set_cost(p.base_cost)
            self.posture.set_target(p.nominal)
