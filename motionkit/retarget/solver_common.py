"""What every IK backend shares: the solver interface, the backend registry (:func:`register`) and the
helpers the backends have in common (initial pose, residuals, step clamp, equality projection, collision
pairs, posture costs).

A backend turns per-frame :class:`~motionkit.retarget.targets.Targets` into a
trajectory of full MuJoCo configurations of the robot's IK model. Ground
contact, velocities and the clip file are handled by the pipeline, the same for
every backend. The backends import this module only; :mod:`motionkit.retarget.solver`
(:func:`~motionkit.retarget.solver.make_solver`) imports the backends, so no import goes in a circle.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import mujoco
import numpy as np

from motionkit.errors import MotionkitError
from motionkit.robot import RobotSpec


@dataclass
class SolveResult:
    qpos: np.ndarray  # (T, nq) of spec.ik_model
    settings: dict[str, Any] = field(default_factory=dict)


class Solver(Protocol):
    name: str

    def solve(self, targets: "Targets", progress: Callable[[int], None] | None = None) -> SolveResult:  # noqa: F821
        ...


SOLVERS: dict[str, Callable[..., Solver]] = {}


def register(name: str) -> Callable[[type], type]:
    def deco(cls: type) -> type:
        SOLVERS[name] = cls
        cls.name = name
        return cls
    return deco


def initial_qpos(spec: RobotSpec, model: mujoco.MjModel, pelvis_pos: np.ndarray, pelvis_quat: np.ndarray) -> np.ndarray:
    """Nominal pose with the root placed at the first pelvis target (position and yaw)."""
    from motionkit import rotations as R

    q = spec.nominal_qpos(model)
    jid = model.body(spec.root_body).jntadr[0]
    a = model.jnt_qposadr[jid]
    yaw = float(R.yaw_of_quat(pelvis_quat))
    q[a : a + 2] = pelvis_pos[:2]
    q[a + 2] = max(float(pelvis_pos[2]), 0.0) if pelvis_pos[2] > 0 else q[a + 2]
    q[a + 3 : a + 7] = R.yaw_quat(yaw)
    return q


def target_residuals(
    spec: RobotSpec, site_pos: np.ndarray, site_mat: np.ndarray, targets
) -> tuple[np.ndarray, np.ndarray]:
    """Position error (m) and orientation error (rad) of every target in every frame.

    ``site_pos`` (T, K, 3) and ``site_mat`` (T, K, 3, 3) are the world poses of the
    target sites in ``spec.ik.targets`` order. A target without a position
    (orientation) objective reports 0 for it; relative targets are measured in
    their parent target's frame. Returns two (T, K) arrays.
    """
    from motionkit import rotations as R

    assert spec.ik is not None
    index = {tg.name: k for k, tg in enumerate(spec.ik.targets)}
    T, K = site_pos.shape[:2]
    pos_err = np.zeros((T, K))
    rot_err = np.zeros((T, K))
    for k, tg in enumerate(spec.ik.targets):
        p, Rs = site_pos[:, k], site_mat[:, k]
        if tg.relative_to is not None:
            j = index[tg.relative_to]
            Rp = site_mat[:, j]
            p = np.einsum("tji,tj->ti", Rp, p - site_pos[:, j])
            Rs = np.einsum("tji,tjk->tik", Rp, Rs)
        if tg.position_weight > 0:
            pos_err[:, k] = np.linalg.norm(p - targets.pos[tg.name], axis=-1)
        if tg.orientation_weight > 0:
            Rt = R.quat_to_matrix(targets.quat[tg.name])
            c = (np.einsum("tij,tij->t", Rt, Rs) - 1.0) / 2.0
            rot_err[:, k] = np.arccos(np.clip(c, -1.0, 1.0))
    return pos_err, rot_err


# ---------------------------------------------------------------- shared by every backend


def common_settings(name: str, ik, iterations: int) -> dict[str, Any]:
    """The [ik] settings every backend records in a clip's solver_settings."""
    return {
        "solver": name, "iterations": iterations, "max_iterations": ik.max_iterations,
        "step_tolerance": ik.step_tolerance, "first_frame_iterations": ik.first_frame_iterations,
        "posture_weight": ik.posture_weight, "damping": ik.damping,
        "refine_weight": ik.refine_weight, "smooth_hz": ik.smooth_hz,
    }


def clamp_step(q: np.ndarray, prev: np.ndarray, idx: np.ndarray, max_dq: np.ndarray) -> bool:
    """Velocity limits are per frame: clamp the joints ``idx`` of ``q`` (in place) to move at
    most ``max_dq`` from ``prev``. Returns whether anything was clamped."""
    dq = q[idx] - prev[idx]
    if not np.any(np.abs(dq) > max_dq):
        return False
    q[idx] = prev[idx] + np.clip(dq, -max_dq, max_dq)
    return True


def project_equalities(model, data, iterations: int = 5, tol: float = 1e-6) -> float:
    """Move the joints (not the free root) onto the equality-constraint manifold by
    Gauss-Newton on the constraint residual, keeping joints that sit at a limit
    there. Returns the max |residual| found before projecting (0 when none)."""
    import mujoco

    free = np.zeros(model.nv, dtype=bool)
    hinge_q, hinge_v, lo, hi = [], [], [], []
    for j in range(model.njnt):
        kind = int(model.jnt_type[j])
        if kind == int(mujoco.mjtJoint.mjJNT_FREE):
            free[model.jnt_dofadr[j] : model.jnt_dofadr[j] + 6] = True
        elif kind in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)) and model.jnt_limited[j]:
            hinge_q.append(model.jnt_qposadr[j])
            hinge_v.append(model.jnt_dofadr[j])
            lo.append(model.jnt_range[j, 0])
            hi.append(model.jnt_range[j, 1])
    hinge_q, hinge_v, lo, hi = map(np.asarray, (hinge_q, hinge_v, lo, hi))
    initial = None
    for _ in range(iterations):
        movable = ~free
        if hinge_q.size:
            at_limit = (data.qpos[hinge_q] <= lo + 1e-9) | (data.qpos[hinge_q] >= hi - 1e-9)
            movable[hinge_v[at_limit]] = False
        mujoco.mj_fwdPosition(model, data)
        rows = np.flatnonzero(data.efc_type[: data.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY)
        if rows.size == 0:
            return 0.0
        r = data.efc_pos[rows]
        worst = float(np.abs(r).max())
        initial = worst if initial is None else initial
        if worst < tol:
            break
        J = np.zeros((data.nefc, model.nv))
        if mujoco.mj_isSparse(model):
            mujoco.mju_sparse2dense(J, data.efc_J, data.efc_J_rownnz, data.efc_J_rowadr, data.efc_J_colind)
        else:
            J[:] = data.efc_J[: data.nefc * model.nv].reshape(data.nefc, model.nv)
        J = J[rows][:, movable]
        dq = np.zeros(model.nv)
        dq[movable] = -np.linalg.lstsq(J, r, rcond=None)[0]
        mujoco.mj_integratePos(model, data.qpos, dq, 1.0)
        if hinge_q.size:
            data.qpos[hinge_q] = np.clip(data.qpos[hinge_q], lo, hi)
    return initial or 0.0


def collision_geom_pairs(model, body_pairs) -> list[tuple[list[str], list[str]]]:
    """[(geoms of body a, geoms of body b), ...] for robot.toml's [ik] self_collision_pairs:
    the bodies' colliding geoms (contype or conaffinity set), by name or id."""
    out = []
    for a, b in body_pairs:
        groups = []
        for body in (a, b):
            bid = model.body(body).id
            geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == bid
                     and (model.geom_contype[g] or model.geom_conaffinity[g])]
            groups.append([model.geom(g).name or g for g in geoms])
        if groups[0] and groups[1]:
            out.append((groups[0], groups[1]))
    return out


def pair_collision_depth(spec: RobotSpec, qpos: np.ndarray) -> float:
    """Deepest penetration (m, >= 0) between the bodies of ``[ik] self_collision_pairs`` over a
    (T, nq) trajectory of ``spec.ik_model`` (MuJoCo contacts; meshes collide as convex hulls)."""
    if spec.ik is None or not spec.ik.self_collision_pairs:
        return 0.0
    m = spec.ik_model
    pairs = {tuple(sorted((m.body(a).id, m.body(b).id))) for a, b in spec.ik.self_collision_pairs}
    d = mujoco.MjData(m)
    worst = 0.0
    for q in qpos:
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        n = d.ncon
        if n == 0:
            continue
        geom = d.contact.geom[:n]
        dist = d.contact.dist[:n]
        b1, b2 = m.geom_bodyid[geom[:, 0]], m.geom_bodyid[geom[:, 1]]
        hit = [(-x) for x, p, q2 in zip(dist, b1, b2) if x < -worst and (min(p, q2), max(p, q2)) in pairs]
        if hit:
            worst = max(hit)
    return float(worst)


def posture_costs(spec: RobotSpec, model) -> np.ndarray:
    """Per-dof posture weights: [ik] posture_weights globs over posture_weight; 0 on the free joint."""
    import fnmatch

    import mujoco

    assert spec.ik is not None
    cost = np.full(model.nv, spec.ik.posture_weight)
    for j in range(model.njnt):
        adr, name = model.jnt_dofadr[j], model.joint(j).name
        width = {int(mujoco.mjtJoint.mjJNT_FREE): 6, int(mujoco.mjtJoint.mjJNT_BALL): 3}.get(int(model.jnt_type[j]), 1)
        if width == 6:
            cost[adr : adr + 6] = 0.0
            continue
        for pattern, w in spec.ik.posture_weights.items():
            if fnmatch.fnmatchcase(name, pattern):
                cost[adr : adr + width] = w
                break
    return cost


