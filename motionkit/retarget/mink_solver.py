"""Per-frame QP inverse kinematics with mink (solver ``mink``).

Each frame solves a few Gauss-Newton QP steps warm-started from the previous
frame: frame tasks for world targets, relative frame tasks for limb targets, a
posture task toward the nominal pose, joint position limits and joint velocity
limits as inequalities, and the model's equality constraints (closed chains,
e.g. Cassie) as hard equalities.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import mink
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


@register("mink")
class MinkSolver:
    name = "mink"

    def __init__(self, spec: RobotSpec, qp_solver: str = "daqp", iterations: int | None = None,
                 self_collision: bool = False):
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
        self.self_collision = self_collision
        pairs = collision_geom_pairs(m, spec.ik.self_collision_pairs) if self_collision else []
        if pairs:
            self.limits.append(mink.CollisionAvoidanceLimit(
                m, pairs, minimum_distance_from_collisions=COLLISION_MARGIN, collision_detection_distance=0.03))
        joints = list(spec.hinge_joints)
        self.vmax = spec.velocity_limits(joints)
        self.hinge_q = spec.qpos_indices(joints, m)
        self.limits_with_vel = self.limits + [mink.VelocityLimit(m, dict(zip(joints, self.vmax)))]
        self.constraints = [mink.EqualityConstraintTask(m, cost=1.0)] if m.neq > 0 else []

    def settings(self) -> dict[str, Any]:
        ik = self.spec.ik
        assert ik is not None
        return {**common_settings("mink", ik, self.iterations), "qp_solver": self.qp_solver,
                "self_collision": self.self_collision}

    def _step(self, conf: mink.Configuration, dt: float, limits: list) -> float:
        """One QP step; returns the largest joint change (rad)."""
        assert self.spec.ik is not None
        tasks = [*self.tasks.values(), self.posture]
        try:
            v = mink.solve_ik(conf, tasks, dt, self.qp_solver, damping=self.spec.ik.damping,
                              limits=limits, constraints=self.constraints)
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
        spec, m = self.spec, self.model
        assert spec.ik is not None
        T = targets.num_frames
        pelvis = next(t for t in spec.ik.targets if t.keypoint == "pelvis")
        start = reference[0] if reference is not None else initial_qpos(
            spec, m, targets.pos[pelvis.name][0], targets.quat[pelvis.name][0])
        conf = mink.Configuration(m, start)
        qpos = np.empty((T, m.nq))
        dt = 1.0 / targets.fps
        self.max_dq = self.vmax * dt
        se3 = np.empty(7)
        weights = {t.name: t.orientation_weight for t in spec.ik.targets}
        pweights = {t.name: t.position_weight for t in spec.ik.targets}
        pscale = targets.position_scale
        last: dict[tuple[str, str], float] = {}
        nominal = spec.nominal_qpos(m)
        base_cost = posture_costs(spec, m)
        if reference is not None:
            self.posture.set_cost(np.where(base_cost > 0, spec.ik.refine_weight, 0.0))
        # First pass: knee hinges pulled to the human's flexion ([ik] knee_weight) instead of the nominal
        # pose; the refine pass's reference carries it.
        knees = [(m.jnt_qposadr[m.joint(j).id], np.asarray(v)) for j, v in getattr(targets, "joint_ref", {}).items()]
        posture_target = nominal.copy()
        if knees and reference is None:
            cost = base_cost.copy()
            cost[[m.jnt_dofadr[m.joint(j).id] for j in targets.joint_ref]] = spec.ik.knee_weight
            self.posture.set_cost(cost)
        else:
            knees = []
        for t in range(T):
            self._frame = t
            for name, task in self.tasks.items():
                se3[:4] = targets.quat[name][t]
                se3[4:] = targets.pos[name][t]
                task.set_target(mink.SE3(wxyz_xyz=se3.copy()))
                if name in targets.orientation_scale:
                    # Swing feet: relax the orientation (a rigid foot cannot copy the toe break).
                    w = weights[name] * targets.orientation_scale[name][t]
                    if w != last.get((name, "rot")):  # setting a cost costs: only when it changes
                        task.set_orientation_cost(w)
                        last[(name, "rot")] = w
                if name in pscale:
                    # Planted feet: hold their place against the posture (reference) pull.
                    w = pweights[name] * pscale[name][t]
                    if w != last.get((name, "pos")):
                        task.set_position_cost(w)
                        last[(name, "pos")] = w
            if knees:
                for a, v in knees:
                    posture_target[a] = v[t]
                self.posture.set_target(posture_target)
            if reference is not None:
                conf.update(reference[t])
                self.posture.set_target(reference[t])
                for _ in range(spec.ik.refine_iterations):
                    self._step(conf, dt, self.limits)
            elif t == 0:
                for _ in range(spec.ik.first_frame_iterations):
                    self._step(conf, 1.0, self.limits)
            else:
                for it in range(max(self.iterations, spec.ik.max_iterations)):
                    step = self._step(conf, dt, self.limits_with_vel)
                    if it + 1 >= self.iterations and step < spec.ik.step_tolerance:
                        break
                # Velocity limits are per frame: clamp the frame's total joint change.
                q = conf.q.copy()
                if clamp_step(q, qpos[t - 1], self.hinge_q, self.max_dq):
                    conf.update(q)
            # The clamp above, or a QP made infeasible by the velocity limits, can leave the
            # closed chains open: project back onto them (a no-op when they hold).
            if m.neq > 0 and project_equalities(m, conf.data) > 1e-6:
                conf.update(conf.data.qpos.copy())
            qpos[t] = conf.q
            if progress is not None:
                progress(1)
        for name in pscale:
            self.tasks[name].set_position_cost(pweights[name])
        for name in targets.orientation_scale:
            self.tasks[name].set_orientation_cost(weights[name])
        if reference is not None or knees:
            self.posture.set_cost(base_cost)
            self.posture.set_target(nominal)
        return SolveResult(qpos=qpos, settings=self.settings())
