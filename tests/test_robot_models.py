"""Checks of the Menagerie-derived robot folders robots/g1, robots/bhl, robots/cassie.

Structure and mass must match the original Menagerie models (the meshes were
decimated, see each PROVENANCE.md), the nominal pose must put the feet on the
floor, the PD hold of robot.toml must keep each robot standing, and every name
robot.toml mentions must exist in the model.
"""

from __future__ import annotations

import fnmatch
import shutil
import math
import tomllib
from pathlib import Path

import mujoco
import numpy as np
import pytest

from motionkit.robot import RobotSpec

ROBOTS = Path(__file__).resolve().parents[1] / "robots"
NAMES = ("g1", "bhl", "cassie")

# Measured with mujoco 4.0.1 on the originals in shared/assets/robots (MuJoCo Menagerie):
# unitree_g1/g1.xml, berkeley_humanoid/berkeley_humanoid.xml, agility_cassie/cassie.xml.
ORIGINAL = {
    "g1": dict(nq=36, nv=35, nu=29, neq=0, nbody=31, njnt=30, mass=33.341142),
    "bhl": dict(nq=19, nv=18, nu=12, neq=0, nbody=14, njnt=13, mass=16.0567651),
    "cassie": dict(nq=35, nv=32, nu=10, neq=4, nbody=26, njnt=23, mass=33.312),
}
TOP_KEYS = {"name", "model", "scene", "root_body", "torso_body", "description", "joints", "groups",
            "nominal", "pd", "feet", "hands", "termination", "sim", "scale", "ik", "limits"}


@pytest.fixture(scope="module", params=NAMES)
def robot(request):
    name = request.param
    toml = tomllib.loads((ROBOTS / name / "robot.toml").read_text())
    scene = mujoco.MjModel.from_xml_path(str(ROBOTS / name / toml["scene"]))
    return name, toml, scene


def nominal_qpos(m: mujoco.MjModel, toml: dict, dz: float = 0.0) -> np.ndarray:
    q = m.qpos0.copy()
    q[:3] = (0.0, 0.0, toml["nominal"]["root_height"] + dz)
    q[3:7] = (1.0, 0.0, 0.0, 0.0)
    for name, v in toml["nominal"]["joints"].items():
        v = np.atleast_1d(np.asarray(v, dtype=float))  # ball joints take a quaternion
        adr = m.jnt_qposadr[m.joint(name).id]
        q[adr: adr + len(v)] = v
    return q


def gain(table: dict, joint: str) -> float:
    for pattern, value in table.items():
        if fnmatch.fnmatchcase(joint, pattern):
            return float(value)
    raise KeyError(joint)


def actuated(m: mujoco.MjModel) -> list[str]:
    return [m.joint(m.actuator_trnid[a, 0]).name for a in range(m.nu)]


def colliding(m: mujoco.MjModel, g: int) -> bool:
    return bool(m.geom_contype[g] or m.geom_conaffinity[g])


def geom_lowest_z(m: mujoco.MjModel, d: mujoco.MjData, g: int) -> float:
    """Exact lowest world z of a collision geom."""
    R = d.geom_xmat[g].reshape(3, 3)
    c, s, t = d.geom_xpos[g], m.geom_size[g], m.geom_type[g]
    if t == mujoco.mjtGeom.mjGEOM_SPHERE:
        return c[2] - s[0]
    if t == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return c[2] - abs(R[2, 2]) * s[1] - s[0]
    if t == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return c[2] - abs(R[2, 2]) * s[1] - s[0] * math.sqrt(max(0.0, 1.0 - R[2, 2] ** 2))
    if t == mujoco.mjtGeom.mjGEOM_BOX:
        return c[2] - float(np.abs(R[2, :]) @ s)
    if t == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        return c[2] - float(np.linalg.norm(R[2, :] * s))
    if t == mujoco.mjtGeom.mjGEOM_MESH:
        mid = m.geom_dataid[g]
        v = m.mesh_vert[m.mesh_vertadr[mid]: m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
        return float((c + v @ R.T)[:, 2].min())
    raise ValueError(f"geom type {t}")


def equality_residual(m: mujoco.MjModel, d: mujoco.MjData) -> float:
    """Largest violation (m) of the connect equality constraints."""
    worst = 0.0
    for e in range(m.neq):
        assert m.eq_type[e] == mujoco.mjtEq.mjEQ_CONNECT
        b1, b2 = m.eq_obj1id[e], m.eq_obj2id[e]
        p1 = d.xpos[b1] + d.xmat[b1].reshape(3, 3) @ m.eq_data[e, 0:3]
        p2 = d.xpos[b2] + d.xmat[b2].reshape(3, 3) @ m.eq_data[e, 3:6]
        worst = max(worst, float(np.abs(p1 - p2).max()))
    return worst


# --------------------------------------------------------------------------- structure


def test_compiles_with_original_structure(robot):
    name, toml, m = robot
    model_only = mujoco.MjModel.from_xml_path(str(ROBOTS / name / toml["model"]))
    want = ORIGINAL[name]
    for key in ("nq", "nv", "nu", "neq", "nbody", "njnt"):
        assert getattr(m, key) == want[key], key
        assert getattr(model_only, key) == want[key], key
    assert m.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    assert m.body(m.jnt_bodyid[0]).name == toml["root_body"]
    assert model_only.ngeom == m.ngeom - 1  # the scene adds the floor only


def test_total_mass_equals_original(robot):
    name, _, m = robot
    assert m.body_mass.sum() == pytest.approx(ORIGINAL[name]["mass"], abs=1e-6)


def test_toml_names_exist_in_model(robot):
    name, t, m = robot
    assert set(t) <= TOP_KEYS
    assert t["name"] == name
    for f in (t["model"], t["scene"]):
        assert (ROBOTS / name / f).is_file()
    bodies = {m.body(i).name for i in range(m.nbody)}
    joints = {m.joint(i).name for i in range(m.njnt)}
    for b in (t["root_body"], t["torso_body"], t["feet"]["left"]["body"], t["feet"]["right"]["body"],
              *t["hands"].values(), *t["termination"]["ground_contact_allowed"]):
        assert b in bodies, b
    act = actuated(m)
    passive = t["joints"]["passive"]
    assert set(passive) <= joints
    assert not set(passive) & set(act)
    # every joint that is neither the root nor actuated is declared passive
    others = {m.joint(i).name for i in range(m.njnt) if m.jnt_type[i] != mujoco.mjtJoint.mjJNT_FREE} - set(act)
    assert others == set(passive)
    for group, js in t["groups"].items():
        assert set(js) <= set(act), group
    grouped = [j for js in t["groups"].values() for j in js]
    assert sorted(grouped) == sorted(act)  # groups partition the actuated joints
    assert set(t["nominal"]["joints"]) <= joints
    assert set(t["feet"]) == {"left", "right"}


def test_nominal_joints_within_limits(robot):
    _, t, m = robot
    for j, v in t["nominal"]["joints"].items():
        jid = m.joint(j).id
        if m.jnt_type[jid] == mujoco.mjtJoint.mjJNT_BALL:
            assert np.linalg.norm(v) == pytest.approx(1.0, abs=1e-5)
        elif m.jnt_limited[jid]:
            lo, hi = m.jnt_range[jid]
            assert lo <= v <= hi, j


def test_pd_gains_match_model_actuators(robot):
    """robot.toml [pd] is implemented by the MJCF's position actuators: the numbers must agree."""
    _, t, m = robot
    for a, j in enumerate(actuated(m)):
        kp, kd = gain(t["pd"]["kp"], j), gain(t["pd"]["kd"], j)
        assert m.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_FIXED
        assert m.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_AFFINE
        assert m.actuator_gear[a, 0] == 1.0
        assert m.actuator_gainprm[a, 0] == pytest.approx(kp)
        assert m.actuator_biasprm[a, :3] == pytest.approx([0.0, -kp, -kd])
        jid = m.actuator_trnid[a, 0]
        assert m.actuator_ctrlrange[a] == pytest.approx(m.jnt_range[jid])  # ctrl = target joint angle


def test_control_step_is_30hz(robot):
    _, t, _ = robot
    assert t["sim"]["timestep"] * t["sim"]["substeps"] == pytest.approx(1.0 / 30.0, abs=1e-12)


def test_robots_folder_size():
    total = sum(p.stat().st_size for p in ROBOTS.rglob("*") if p.is_file())
    assert total < 25e6, f"robots/ is {total / 1e6:.1f} MB"


# --------------------------------------------------------------------------- nominal pose


def test_nominal_feet_on_floor(robot):
    """Root at root_height, upright: the lowest foot point is at z=0 (2 mm) and the feet points
    are the lowest points of each foot's collision geometry (1 mm)."""
    _, t, m = robot
    d = mujoco.MjData(m)
    d.qpos[:] = nominal_qpos(m, t)
    mujoco.mj_kinematics(m, d)
    lows = []
    for side in ("left", "right"):
        foot = t["feet"][side]
        b = m.body(foot["body"]).id
        pts = d.xpos[b] + np.asarray(foot["points"], dtype=float) @ d.xmat[b].reshape(3, 3).T
        geom_low = min(geom_lowest_z(m, d, g) for g in range(m.ngeom) if m.geom_bodyid[g] == b and colliding(m, g))
        assert pts[:, 2].min() == pytest.approx(geom_low, abs=1e-3), side
        lows.append(pts[:, 2].min())
    assert min(lows) == pytest.approx(0.0, abs=2e-3)
    # nothing else of the robot is below the feet
    robot_geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] > 0 and colliding(m, g)]
    assert min(geom_lowest_z(m, d, g) for g in robot_geoms) >= min(lows) - 1e-3


def test_nominal_closed_chains_consistent(robot):
    _, t, m = robot
    d = mujoco.MjData(m)
    d.qpos[:] = nominal_qpos(m, t)
    mujoco.mj_kinematics(m, d)
    assert equality_residual(m, d) < 1e-5


# --------------------------------------------------------------------------- standing


def test_stands_under_pd_hold(robot):
    """5 s of simulated time at the robot.toml timestep, ctrl = nominal joint targets."""
    _, t, m = robot
    m.opt.timestep = t["sim"]["timestep"]
    d = mujoco.MjData(m)
    d.qpos[:] = nominal_qpos(m, t)
    mujoco.mj_forward(m, d)
    d.ctrl[:] = [d.qpos[m.jnt_qposadr[m.actuator_trnid[a, 0]]] for a in range(m.nu)]
    h0 = t["nominal"]["root_height"]
    root = m.body(t["root_body"]).id
    min_h, max_tilt = np.inf, 0.0
    for _ in range(int(round(5.0 / m.opt.timestep))):
        mujoco.mj_step(m, d)
        assert np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()
        min_h = min(min_h, d.qpos[2])
        max_tilt = max(max_tilt, math.degrees(math.acos(min(1.0, d.xmat[root, 8]))))
    assert min_h > 0.9 * h0
    assert max_tilt < 10.0
    assert np.abs(d.qvel).max() < 0.05  # came to rest (no contact chatter)
    assert equality_residual(m, d) < 5e-3


def test_name_beats_a_folder_of_the_same_name(tmp_path, monkeypatch):
    """`--out .` leaves a ./g1/ folder of outputs; loading "g1" from there still finds the shipped robot,
    while a folder that holds a robot.toml is loaded as that robot."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "g1").mkdir()
    (tmp_path / "g1" / "walk.npz").write_bytes(b"")
    spec = RobotSpec.load("g1")
    assert spec.name == "g1" and spec.directory != tmp_path / "g1"
    own = tmp_path / "mybot"
    shutil.copytree(RobotSpec.load("bhl").directory, own)
    assert RobotSpec.load(own).directory == own  # a folder that holds a robot.toml is that robot
    assert RobotSpec.load("mybot").directory == own  # also by its relative path
