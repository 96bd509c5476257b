"""The robot model posed by the quality checks: the IK model with a floor plane at z = 0, its feet, and the
body pairs never counted as self-collision."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from motionkit.clip import RobotClip
from motionkit.errors import SchemaError
from motionkit.robot import RobotSpec, cached_model

SIDES = ("left", "right")


FLOOR_GEOM = "mk_quality_floor"


@dataclass
class _Context:
    model: mujoco.MjModel
    floor: int  # geom id
    feet: list[int]  # body ids, left/right
    points: list[np.ndarray]  # sole points per foot, body frame
    excluded: set[tuple[int, int]]  # body pairs never counted as self-collision (parent-child, same weld)
    nominal: set[tuple[int, int]]  # body pairs in contact at the nominal pose


_CONTEXTS: dict[int, tuple[RobotSpec, _Context]] = {}


def _floor_model(spec: RobotSpec) -> mujoco.MjModel:
    """The IK model (one site per IK target) with the floor plane ``FLOOR_GEOM`` at z = 0, compiled once and
    then read from the model cache (:func:`motionkit.robot.cached_model`; compiling G1's meshes takes 0.3-0.5 s,
    the first clip of every `motionkit retarget` process paid it for its collision check)."""

    def build() -> mujoco.MjModel:
        ms = spec.build_spec(with_targets=True)
        allbits = 0x7FFFFFFF
        ms.worldbody.add_geom(
            name=FLOOR_GEOM, type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.0, 0.0, 1.0],
            contype=allbits, conaffinity=allbits, group=5,
        )
        return ms.compile()

    return cached_model(spec, "quality-floor", build)


def _context(spec: RobotSpec) -> _Context:
    hit = _CONTEXTS.get(id(spec))
    if hit is not None and hit[0] is spec:
        return hit[1]
    m = _floor_model(spec)
    floor = m.geom(FLOOR_GEOM).id
    excluded = set()
    for b in range(1, m.nbody):
        p = int(m.body_parentid[b])
        if p > 0:
            excluded.add((min(b, p), max(b, p)))
    ctx = _Context(
        model=m, floor=floor,
        feet=[m.body(spec.feet[s].body).id for s in SIDES],
        points=[np.asarray(spec.feet[s].points, dtype=float) for s in SIDES],
        excluded=excluded, nominal=set(),
    )
    d = mujoco.MjData(m)
    d.qpos[:] = spec.nominal_qpos(m)
    mujoco.mj_kinematics(m, d)
    mujoco.mj_collision(m, d)
    for (b1, b2), dist in _self_contacts(ctx, d):
        if dist < 0:
            ctx.nominal.add((b1, b2))
    _CONTEXTS[id(spec)] = (spec, ctx)
    return ctx


def _self_contacts(ctx: _Context, d: mujoco.MjData) -> list[tuple[tuple[int, int], float]]:
    """(body pair, dist) of every contact between two robot bodies, excluded pairs dropped."""
    m = ctx.model
    n = d.ncon
    if n == 0:
        return []
    geom = d.contact.geom[:n]
    dist = d.contact.dist[:n]
    out = []
    weld = m.body_weldid
    for (g1, g2), dd in zip(geom, dist):
        if g1 == ctx.floor or g2 == ctx.floor:
            continue
        b1, b2 = int(m.geom_bodyid[g1]), int(m.geom_bodyid[g2])
        pair = (min(b1, b2), max(b1, b2))
        if b1 == b2 or weld[b1] == weld[b2] or pair in ctx.excluded:
            continue
        out.append((pair, float(dd)))
    return out


def self_collision_depths(spec: RobotSpec, qpos: np.ndarray, ignore_nominal: bool = True) -> dict[tuple[str, str], float]:
    """Deepest penetration (m, > 0) per body pair (names, sorted) over a (T, nq) trajectory of ``spec.ik_model``,
    counted as the self_collision check counts contacts: pairs on the same weld or on a parent and its child are
    left out, and with ``ignore_nominal`` the pairs already touching at the nominal pose."""
    ctx = _context(spec)
    m = ctx.model
    d = mujoco.MjData(m)
    worst: dict[tuple[int, int], float] = {}
    for q in np.asarray(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        for pair, dist in _self_contacts(ctx, d):
            if dist < 0 and not (ignore_nominal and pair in ctx.nominal):
                worst[pair] = max(worst.get(pair, 0.0), -dist)
    return {tuple(sorted((m.body(a).name, m.body(b).name))): v for (a, b), v in worst.items()}


def check_compatible(clip: RobotClip, spec: RobotSpec, path: str | Path | None = None) -> None:
    """Raise :class:`SchemaError` unless ``clip`` was made for this robot model."""
    m = spec.ik_model
    if clip.robot != spec.name:
        raise SchemaError(f"clip is for robot '{clip.robot}', not '{spec.name}'", path)
    if clip.qpos.shape[1] != m.nq:
        raise SchemaError(f"qpos has {clip.qpos.shape[1]} columns but robot {spec.name} has nq = {m.nq}", path)
    want = model_joints(m)
    if tuple(clip.joint_names) != want:
        raise SchemaError(
            f"joint_names ({len(clip.joint_names)}) do not match the {len(want)} hinge/slide joints of robot "
            f"{spec.name} in qpos order", path,
        )


def model_joints(m: mujoco.MjModel) -> tuple[str, ...]:
    """Hinge and slide joints of ``m`` in qpos order (the clip's joint_pos columns)."""
    kinds = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    return tuple(m.joint(i).name for i in range(m.njnt) if int(m.jnt_type[i]) in kinds)
