"""The robot's MuJoCo model for training: its scene with every actuator made a PD position servo with the
robot.toml gains, and the ground-contact sensors the environment reads.

Every actuator becomes a position servo: gain ``kp``, bias ``(0, -kp, -kd)``, gear 1, so ``ctrl`` is the
joint target and ``tau = kp (ctrl - q) - kd qdot`` is evaluated by MuJoCo in every substep. A model whose
actuators are motors (bias none) is converted the same way; its torque limit (``ctrlrange * gear`` of the
motor, if limited) becomes the servo's ``forcerange`` and its ``ctrlrange`` becomes the joint range. A
position actuator keeps its force range; a gear g != 1 is folded in (ctrlrange / g, forcerange * g).
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from motionkit.errors import ConfigError
from motionkit.robot import RobotSpec


def _load_spec(robot: RobotSpec, fixed_base: bool) -> mujoco.MjSpec:
    """The robot's scene as an editable spec with robot.toml's timestep and integrator; ``fixed_base``
    deletes the root's free joint and the keyframes."""
    spec = mujoco.MjSpec.from_file(str(robot.scene_file))
    spec.option.timestep = robot.timestep
    spec.option.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{robot.integrator.upper()}")
    if fixed_base:
        free = [j for j in spec.body(robot.root_body).joints if j.type == mujoco.mjtJoint.mjJNT_FREE]
        for j in free:
            spec.delete(j)
        for k in list(spec.keys):
            spec.delete(k)
    return spec


def _add_contact_sensor(spec: mujoco.MjSpec, name: str, obj: str, subtree: bool,
                        intprm: tuple[int, int, int] = (1, 0, 1)) -> None:
    """A contact sensor ``name`` between body ``obj`` (its whole subtree when ``subtree``) and the world;
    ``intprm`` default: data = found, reduce = none, num = 1."""
    s = spec.add_sensor()
    s.name = name
    s.type = mujoco.mjtSensor.mjSENS_CONTACT
    s.objtype = mujoco.mjtObj.mjOBJ_XBODY if subtree else mujoco.mjtObj.mjOBJ_BODY
    s.objname = obj
    s.reftype = mujoco.mjtObj.mjOBJ_BODY
    s.refname = "world"
    s.intprm = list(intprm)


def _add_contact_sensors(spec: mujoco.MjSpec, robot: RobotSpec, allowed: list[str], feet: list[str]) -> None:
    """The ground-contact sensors the environment reads: the whole robot, each body allowed to touch the
    ground, each foot (counts), and each foot's net contact force in the world frame (MT contact term)."""
    _add_contact_sensor(spec, "mk_contact_all", robot.root_body, True)
    for b in allowed:
        _add_contact_sensor(spec, f"mk_contact_allowed_{b}", b, False)
    for side, b in zip(("left", "right"), feet):
        _add_contact_sensor(spec, f"mk_contact_foot_{side}", b, False)
    for side, b in zip(("left", "right"), feet):
        # data = force, reduce = netforce, num = 1
        _add_contact_sensor(spec, f"mk_contact_force_{side}", b, False, (2, 3, 1))


def _make_pd_servo(model: mujoco.MjModel, a: int, robot: RobotSpec) -> bool:
    """Make actuator ``a`` a PD position servo with robot.toml's gains for its joint (see the module
    docstring for the limits a motor or a geared actuator hands over). Returns whether it was a motor."""
    if model.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT:
        raise ConfigError(f"actuator {model.actuator(a).name} does not drive a joint", robot.model_file)
    jid = model.actuator_trnid[a, 0]
    joint = model.joint(jid).name
    kp, kd = robot.gain(robot.kp, joint), robot.gain(robot.kd, joint)
    gear = float(model.actuator_gear[a, 0])
    was_motor = int(model.actuator_biastype[a]) == int(mujoco.mjtBias.mjBIAS_NONE)
    if was_motor:
        if model.actuator_ctrllimited[a]:
            lim = np.abs(model.actuator_ctrlrange[a] * gear)
            model.actuator_forcerange[a] = (-lim.max(), lim.max())
            model.actuator_forcelimited[a] = 1
        if model.jnt_limited[jid]:
            model.actuator_ctrlrange[a] = model.jnt_range[jid]
            model.actuator_ctrllimited[a] = 1
        else:
            model.actuator_ctrllimited[a] = 0
    elif gear != 1.0 and gear != 0.0:
        model.actuator_ctrlrange[a] = np.sort(model.actuator_ctrlrange[a] / gear)
        model.actuator_forcerange[a] = np.sort(model.actuator_forcerange[a] * abs(gear))
    model.actuator_gear[a] = 0.0
    model.actuator_gear[a, 0] = 1.0
    model.actuator_gaintype[a] = int(mujoco.mjtGain.mjGAIN_FIXED)
    model.actuator_gainprm[a] = 0.0
    model.actuator_gainprm[a, 0] = kp
    model.actuator_biastype[a] = int(mujoco.mjtBias.mjBIAS_AFFINE)
    model.actuator_biasprm[a] = 0.0
    model.actuator_biasprm[a, 1] = -kp
    model.actuator_biasprm[a, 2] = -kd
    model.actuator_dyntype[a] = int(mujoco.mjtDyn.mjDYN_NONE)
    return was_motor


def build_model(robot: RobotSpec, fixed_base: bool = False) -> tuple[mujoco.MjModel, dict[str, Any]]:
    """The robot's scene with PD servos from robot.toml and ground contact sensors.

    ``fixed_base`` removes the root's free joint (the root body stays where the MJCF puts it, welded to
    the world) and the scene's keyframes: the servo-joint dynamics alone, for checks such as
    tests/test_physics_stability.py.

    Returns ``(model, info)``; ``info`` has the sensor addresses
    (``contact_all``, ``contact_allowed``, ``contact_feet``: contact counts; ``contact_force_feet``: net
    contact force of each foot, 3 values, world frame, the sign of the force on the world) and ``converted``
    (names of actuators that were motors).
    """
    spec = _load_spec(robot, fixed_base)
    allowed = list(robot.termination.get("ground_contact_allowed", []))
    feet = [robot.feet["left"].body, robot.feet["right"].body]
    _add_contact_sensors(spec, robot, allowed, feet)
    model = spec.compile()

    converted = [model.actuator(a).name for a in range(model.nu) if _make_pd_servo(model, a, robot)]
    d = mujoco.MjData(model)
    mujoco.mj_setConst(model, d)

    def adr(name: str) -> int:
        return int(model.sensor_adr[model.sensor(name).id])

    info = {
        "contact_all": adr("mk_contact_all"),
        "contact_allowed": np.array([adr(f"mk_contact_allowed_{b}") for b in allowed], dtype=np.int64),
        "contact_feet": np.array([adr(f"mk_contact_foot_{s}") for s in ("left", "right")], dtype=np.int64),
        "contact_force_feet": np.array([adr(f"mk_contact_force_{s}") for s in ("left", "right")], dtype=np.int64),
        "converted": converted,
    }
    return model, info
