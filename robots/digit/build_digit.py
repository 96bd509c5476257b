"""Generator of the motionkit Digit-like model (robots/digit/digit.xml, robot.toml).

This is an original, approximate model authored for motionkit from publicly
stated figures (see PROVENANCE.md); no Agility Robotics file was used. Every
dimension, mass, inertia, limit and gain below is our own choice.

Run from the repository root:  .venv/bin/python robots/digit/build_digit.py

It writes digit.xml, then loads it with MuJoCo to compute the nominal standing
pose (centre of mass over the feet, feet flat, lowest sole point at z=0) and
writes robot.toml. Sections of an existing robot.toml from the first [scale] or
[ik] table onward are kept as they are (they are maintained by hand).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent

# --------------------------------------------------------------------------
# Dimensions (m). Zero configuration: legs straight down, arms straight down,
# every body frame x-forward, y-left, z-up.
# --------------------------------------------------------------------------
HIP_ROLL_POS = (-0.01, 0.09, -0.04)  # in base (y mirrored for right)
HIP_YAW_POS = (0.0, 0.0, -0.05)  # in hip_roll_link
HIP_PITCH_POS = (0.0, 0.01, -0.04)  # in hip_yaw_link (y mirrored)
L_THIGH = 0.16  # hip pitch axis -> knee axis
L_SHIN = 0.40  # knee/shin axis -> tarsus axis
L_TARSUS = 0.40  # tarsus axis -> toe axis
# Virtual achilles rod: pivot on the thigh (hip_pitch_link frame, x/z) and on
# the tarsus heel (tarsus_link frame). Rod length follows from the straight leg.
ROD_THIGH = (-0.06, -0.08)
ROD_HEEL = (-0.11, 0.07)
FOOT_HALF = (0.10, 0.04, 0.01)  # foot plate half sizes
FOOT_CENTER = (0.02, 0.0, -0.035)  # plate centre in the foot (toe roll) frame

SHOULDER_ROLL_POS = (0.0, 0.16, 0.42)  # in base
SHOULDER_PITCH_POS = (0.0, 0.06, 0.0)
SHOULDER_YAW_POS = (0.0, 0.0, -0.04)
L_UPPER_ARM = 0.24  # shoulder yaw frame -> elbow axis
L_FOREARM = 0.26  # elbow axis -> hand centre

# Base geoms (pos, half sizes) in the base frame.
PELVIS_BOX = ((0.0, 0.0, 0.0), (0.10, 0.13, 0.06))
TORSO_BOX = ((-0.01, 0.0, 0.26), (0.12, 0.14, 0.22))
HEAD_BOX = ((0.02, 0.0, 0.53), (0.07, 0.09, 0.05))

# Shin leaf spring (passive), N m / rad.
SHIN_STIFFNESS = 1500.0

# Nominal (free) choices; hip pitch is solved for balance, tarsus from the rod,
# toe pitch for a flat foot.
NOMINAL_KNEE = 1.41
NOMINAL_ARMS = {"shoulder_roll": 0.10, "shoulder_pitch": -0.10, "shoulder_yaw": 0.0, "elbow": -0.90}

TIMESTEP_DEN = 480  # timestep = 1/480 s
SUBSTEPS = 16  # 16 x 1/480 = 1/30 s (exact in float64)
EQ_TIMECONST = 0.0042  # equality solref time constant, just above MuJoCo's 2 x timestep floor

# --------------------------------------------------------------------------
# Masses (kg) and inertial data.
# --------------------------------------------------------------------------
MASS = {
    "base": 18.1,
    "hip_roll": 1.4,
    "hip_yaw": 1.4,
    "hip_pitch": 5.0,
    "knee": 0.3,
    "shin": 0.9,
    "tarsus": 1.6,
    "toe_pitch": 0.1,
    "toe_roll": 0.55,
    "shoulder_roll": 0.8,
    "shoulder_pitch": 0.8,
    "shoulder_yaw": 1.2,
    "elbow": 0.7,
    "hand": 0.2,
}


def box_inertia(m, hx, hy, hz):
    return (m / 3 * (hy**2 + hz**2), m / 3 * (hx**2 + hz**2), m / 3 * (hx**2 + hy**2))


def rod_inertia(m, length, r):
    """Solid cylinder along z."""
    t = m * (length**2 / 12 + r**2 / 4)
    return (t, t, m * r**2 / 2)


def sphere_inertia(m, r):
    i = 0.4 * m * r**2
    return (i, i, i)


# Actuated joint table: suffix -> (axis, range_left, force limit, kp, kv, armature, damping, frictionloss)
LEG_JOINTS = {
    "hip_roll": ("1 0 0", (-0.35, 0.65), 120.0),
    "hip_yaw": ("0 0 1", (-0.60, 0.60), 100.0),
    "hip_pitch": ("0 1 0", (-1.60, 0.90), 200.0),
    "knee": ("0 1 0", (-0.15, 1.95), 200.0),
    "toe_pitch": ("0 1 0", (-0.70, 1.10), 50.0),
    "toe_roll": ("1 0 0", (-0.50, 0.50), 50.0),
}
ARM_JOINTS = {
    "shoulder_roll": ("1 0 0", (-0.50, 1.40), 80.0),
    "shoulder_pitch": ("0 1 0", (-2.40, 1.20), 80.0),
    "shoulder_yaw": ("0 0 1", (-1.40, 1.40), 60.0),
    "elbow": ("0 1 0", (-2.30, 0.30), 60.0),
}
SHIN_RANGE = (-0.20, 0.20)
# Gains (also written to robot.toml [pd]); first glob match wins.
KP = {"*hip_pitch*": 500.0, "*knee*": 800.0, "*hip*": 300.0, "*toe_pitch*": 500.0, "*toe_roll*": 200.0, "*elbow*": 80.0, "*": 100.0}
KD = {"*hip*": 8.0, "*knee*": 12.0, "*toe*": 4.0, "*": 3.0}
ARMATURE = {"hip_roll": 0.08, "hip_yaw": 0.08, "hip_pitch": 0.12, "knee": 0.12, "toe_pitch": 0.02,
            "toe_roll": 0.02, "shoulder_roll": 0.05, "shoulder_pitch": 0.05, "shoulder_yaw": 0.03,
            "elbow": 0.03}
DAMPING = {"hip_roll": 1.0, "hip_yaw": 1.0, "hip_pitch": 1.0, "knee": 1.0, "toe_pitch": 0.3,
           "toe_roll": 0.3, "shoulder_roll": 0.5, "shoulder_pitch": 0.5, "shoulder_yaw": 0.5,
           "elbow": 0.5}
FRICTIONLOSS = 0.2


def glob_first(table, name):
    import fnmatch

    for pat, v in table.items():
        if fnmatch.fnmatchcase(name, pat):
            return v
    raise KeyError(name)


# --------------------------------------------------------------------------
# Achilles-rod kinematics: tarsus angle as a function of the knee angle s.
# --------------------------------------------------------------------------
def _rot(v, th):
    x, z = v
    c, s = math.cos(th), math.sin(th)
    return np.array([x * c + z * s, -x * s + z * c])


def rod_residual(s, t):
    """|heel pivot - thigh pivot| - rod length, planar, thigh frame."""
    knee = np.array([0.0, -L_THIGH])
    tars = knee + _rot((0.0, -L_SHIN), s)
    heel = tars + _rot(ROD_HEEL, s + t)
    return float(np.linalg.norm(heel - np.array(ROD_THIGH)) - ROD_LENGTH)


def _rod_length():
    heel0 = np.array([0.0, -L_THIGH - L_SHIN]) + np.array(ROD_HEEL)
    return float(np.linalg.norm(heel0 - np.array(ROD_THIGH)))


ROD_LENGTH = _rod_length()


def rod_tarsus(s_values):
    """Exact tarsus angle for each s (continuation from the straight leg)."""
    out = {}
    for direction in (1, -1):
        t = 0.0
        for s in sorted([v for v in s_values if direction * v >= 0], key=abs):
            for _ in range(60):
                h = 1e-7
                g = (rod_residual(s, t + h) - rod_residual(s, t - h)) / (2 * h)
                dt = -rod_residual(s, t) / g
                t += dt
                if abs(dt) < 1e-14:
                    break
            out[s] = t
    return np.array([out[s] for s in s_values])


def fit_coupling():
    lo, hi = LEG_JOINTS["knee"][1]
    s = np.linspace(lo, hi, 241)
    t = rod_tarsus(list(s))
    basis = np.stack([s, s**2, s**3, s**4], axis=1)  # P(0) = 0: straight leg is consistent
    c = np.linalg.lstsq(basis, t, rcond=None)[0]
    err = float(np.abs(basis @ c - t).max())
    return c, err, (float(t.min()), float(t.max()))


def poly(c, s):
    return float(sum(ci * s ** (i + 1) for i, ci in enumerate(c)))


# --------------------------------------------------------------------------
# MJCF writer
# --------------------------------------------------------------------------
def f(*v):
    return " ".join(f"{x:.6g}" for x in v)


def inertial(pos, mass, diag):
    return f'<inertial pos="{f(*pos)}" mass="{mass:g}" diaginertia="{f(*diag)}"/>'


def mirror(p, side):
    return (p[0], p[1] * side, p[2])


def build_xml(coupling, tarsus_range):
    out = []
    w = out.append
    w('<mujoco model="digit">')
    w("  <!-- Original approximate Digit-like humanoid authored for motionkit (BSD-3-Clause).")
    w("       Generated by build_digit.py; see PROVENANCE.md. Not an Agility Robotics model. -->")
    w('  <compiler angle="radian" autolimits="true"/>')
    w(f'  <option timestep="{1.0 / TIMESTEP_DEN!r}" integrator="implicitfast"/>')
    w("")
    w("  <default>")
    w('    <default class="digit">')
    w(f'      <joint armature="0.01" damping="0.5" frictionloss="{FRICTIONLOSS}"/>')
    w('      <site size="0.01" rgba="1 0 0 1" group="5"/>')
    w(f'      <equality solref="{EQ_TIMECONST:g} 1" solimp="0.999 0.9999 0.001"/>')
    w('      <default class="passive">')
    w('        <joint frictionloss="0" armature="0.01"/>')
    w("      </default>")
    w('      <default class="visual">')
    w('        <geom group="2" contype="0" conaffinity="0" density="0" material="body"/>')
    w("      </default>")
    w('      <default class="collision">')
    w('        <geom group="3" contype="1" conaffinity="0" density="0" condim="3" rgba="0.8 0.3 0.3 0.4"/>')
    w('        <default class="collision_left">')
    w('          <geom contype="2" conaffinity="4"/>')
    w("        </default>")
    w('        <default class="collision_right">')
    w('          <geom contype="4" conaffinity="2"/>')
    w("        </default>")
    w('        <default class="foot_left">')
    w('          <geom contype="2" conaffinity="4" friction="1.0 0.02 0.01" priority="1"/>')
    w("        </default>")
    w('        <default class="foot_right">')
    w('          <geom contype="4" conaffinity="2" friction="1.0 0.02 0.01" priority="1"/>')
    w("        </default>")
    w("      </default>")
    w("    </default>")
    w("  </default>")
    w("")
    w("  <asset>")
    w('    <material name="body" rgba="0.75 0.75 0.72 1"/>')
    w('    <material name="dark" rgba="0.22 0.22 0.25 1"/>')
    w('    <material name="accent" rgba="0.95 0.55 0.15 1"/>')
    w("  </asset>")
    w("")
    w("  <worldbody>")
    # qpos0 (straight legs) stands with the soles on z = 0.
    z0 = -(HIP_ROLL_POS[2] + HIP_YAW_POS[2] + HIP_PITCH_POS[2]) + L_THIGH + L_SHIN + L_TARSUS - (FOOT_CENTER[2] - FOOT_HALF[2])
    w(f'    <body name="base" pos="0 0 {z0:.6g}" childclass="digit">')
    w('      <freejoint name="root"/>')
    w("      " + inertial((0.0, 0.0, 0.18), MASS["base"], (0.40, 0.36, 0.20)))
    w('      <site name="imu" pos="0 0 0.05"/>')
    for name, (pos, hs), mat in (("pelvis", PELVIS_BOX, "dark"), ("torso", TORSO_BOX, "body"),
                                 ("head", HEAD_BOX, "dark")):
        w(f'      <geom name="{name}_visual" class="visual" type="box" pos="{f(*pos)}" size="{f(*hs)}" material="{mat}"/>')
        w(f'      <geom name="{name}_collision" class="collision" type="box" pos="{f(*pos)}" size="{f(*hs)}"/>')
    for side_name, side in (("left", 1), ("right", -1)):
        out.extend(leg_xml(side_name, side, coupling, tarsus_range))
    for side_name, side in (("left", 1), ("right", -1)):
        out.extend(arm_xml(side_name, side))
    w("    </body>")
    w("  </worldbody>")
    w("")
    w("  <tendon>")
    for s in ("left", "right"):
        # Drawn only (no stiffness, no limit): the rod the coupling stands for. Its length
        # minus ROD_LENGTH is the kinematic error of the polynomial coupling.
        w(f'    <spatial name="{s}_achilles_rod_line" width="0.008" rgba="0.95 0.55 0.15 1">'
          f'<site site="{s}_rod_thigh_pivot"/><site site="{s}_rod_heel_pivot"/></spatial>')
    w("  </tendon>")
    w("")
    # Virtual achilles rods: tarsus = P(knee), a quartic fit of the rod four-bar
    # (thigh pivot, knee, tarsus joint, heel pivot), exact at the straight leg.
    w("  <equality>")
    for s in ("left", "right"):
        w(f'    <joint name="{s}_achilles_rod" class="digit" joint1="{s}_tarsus_joint" joint2="{s}_knee_joint" '
          f'polycoef="0 {" ".join(f"{c:.12g}" for c in coupling)}"/>')
    w("  </equality>")
    w("")
    w("  <actuator>")
    for s in ("left", "right"):
        for j in LEG_JOINTS:
            out.append(actuator_xml(s, j, LEG_JOINTS[j]))
    for s in ("left", "right"):
        for j in ARM_JOINTS:
            out.append(actuator_xml(s, j, ARM_JOINTS[j]))
    w("  </actuator>")
    w("")
    w('  <sensor>')
    w('    <framequat name="imu_quat" objtype="site" objname="imu"/>')
    w('    <gyro name="imu_gyro" site="imu"/>')
    w('    <accelerometer name="imu_acc" site="imu"/>')
    w('  </sensor>')
    w("__KEYFRAME__")
    w("</mujoco>")
    return "\n".join(out) + "\n"


def joint_range(j, side, table):
    lo, hi = table[j][1]
    if side < 0 and j in ("hip_roll", "hip_yaw", "toe_roll", "shoulder_roll", "shoulder_yaw"):
        lo, hi = -hi, -lo
    return lo, hi


def joint_xml(s, side, j, table, indent):
    axis = table[j][0]
    lo, hi = joint_range(j, side, table)
    return (f'{indent}<joint name="{s}_{j}_joint" axis="{axis}" range="{f(lo, hi)}" '
            f'armature="{ARMATURE[j]:g}" damping="{DAMPING[j]:g}"/>')


def actuator_xml(s, j, spec):
    side = 1 if s == "left" else -1
    lo, hi = joint_range(j, side, LEG_JOINTS if j in LEG_JOINTS else ARM_JOINTS)
    name = f"{s}_{j}_joint"
    kp, kd, fmax = glob_first(KP, name), glob_first(KD, name), spec[2]
    return (f'    <position name="{s}_{j}" class="digit" joint="{name}" kp="{kp:g}" kv="{kd:g}" '
            f'ctrlrange="{f(lo, hi)}" forcerange="{f(-fmax, fmax)}"/>')


def leg_xml(s, side, coupling, tarsus_range):
    cl = f"collision_{s}"
    o = []
    i = "      "
    o.append(f'{i}<body name="{s}_hip_roll_link" pos="{f(*mirror(HIP_ROLL_POS, side))}">')
    o.append(f"{i}  " + inertial((0.0, 0.0, -0.02), MASS["hip_roll"], box_inertia(MASS["hip_roll"], 0.05, 0.04, 0.04)))
    o.append(joint_xml(s, side, "hip_roll", LEG_JOINTS, i + "  "))
    o.append(f'{i}  <geom class="visual" type="cylinder" size="0.045 0.05" pos="0 0 0" euler="0 1.5708 0" material="dark"/>')
    i2 = i + "  "
    o.append(f'{i2}<body name="{s}_hip_yaw_link" pos="{f(*HIP_YAW_POS)}">')
    o.append(f"{i2}  " + inertial((0.0, 0.0, -0.02), MASS["hip_yaw"], box_inertia(MASS["hip_yaw"], 0.04, 0.04, 0.04)))
    o.append(joint_xml(s, side, "hip_yaw", LEG_JOINTS, i2 + "  "))
    o.append(f'{i2}  <geom class="visual" type="cylinder" size="0.04 0.03" pos="0 0 -0.01" material="body"/>')
    i3 = i2 + "  "
    o.append(f'{i3}<body name="{s}_hip_pitch_link" pos="{f(*mirror(HIP_PITCH_POS, side))}">')
    o.append(f"{i3}  " + inertial((0.0, 0.0, -0.06), MASS["hip_pitch"], rod_inertia(MASS["hip_pitch"], 0.22, 0.07)))
    o.append(joint_xml(s, side, "hip_pitch", LEG_JOINTS, i3 + "  "))
    o.append(f'{i3}  <geom class="visual" type="cylinder" size="0.06 0.05" euler="1.5708 0 0" material="dark"/>')
    o.append(f'{i3}  <geom class="visual" type="capsule" size="0.055" fromto="0 0 0 0 0 {-L_THIGH:g}"/>')
    o.append(f'{i3}  <geom name="{s}_thigh_collision" class="{cl}" type="capsule" size="0.055" fromto="0 0 0 0 0 {-L_THIGH:g}"/>')
    o.append(f'{i3}  <site name="{s}_rod_thigh_pivot" pos="{ROD_THIGH[0]:g} 0 {ROD_THIGH[1]:g}"/>')
    i4 = i3 + "  "
    o.append(f'{i4}<body name="{s}_knee_link" pos="0 0 {-L_THIGH:g}">')
    o.append(f"{i4}  " + inertial((0.0, 0.0, -0.02), MASS["knee"], sphere_inertia(MASS["knee"], 0.04)))
    o.append(joint_xml(s, side, "knee", LEG_JOINTS, i4 + "  "))
    o.append(f'{i4}  <geom class="visual" type="cylinder" size="0.045 0.035" euler="1.5708 0 0" material="dark"/>')
    i5 = i4 + "  "
    o.append(f'{i5}<body name="{s}_shin_link">')
    o.append(f"{i5}  " + inertial((0.0, 0.0, -0.18), MASS["shin"], rod_inertia(MASS["shin"], L_SHIN, 0.03)))
    o.append(f'{i5}  <joint name="{s}_shin_joint" class="passive" axis="0 1 0" range="{f(*SHIN_RANGE)}" '
             f'stiffness="{SHIN_STIFFNESS:g}" springref="0" damping="2"/>')
    o.append(f'{i5}  <geom class="visual" type="capsule" size="0.03" fromto="0 0 -0.02 0 0 {-L_SHIN + 0.02:g}"/>')
    o.append(f'{i5}  <geom class="visual" type="box" size="0.012 0.025 0.12" pos="-0.04 0 -0.17" material="accent"/>')
    o.append(f'{i5}  <geom name="{s}_shin_collision" class="{cl}" type="capsule" size="0.035" fromto="0 0 -0.04 0 0 {-L_SHIN + 0.03:g}"/>')
    i6 = i5 + "  "
    o.append(f'{i6}<body name="{s}_tarsus_link" pos="0 0 {-L_SHIN:g}">')
    o.append(f"{i6}  " + inertial((0.0, 0.0, -0.14), MASS["tarsus"], rod_inertia(MASS["tarsus"], L_TARSUS, 0.035)))
    o.append(f'{i6}  <joint name="{s}_tarsus_joint" class="passive" axis="0 1 0" '
             f'range="{f(tarsus_range[0] - 0.05, tarsus_range[1] + 0.05)}" damping="0.2"/>')
    o.append(f'{i6}  <geom class="visual" type="cylinder" size="0.035 0.03" euler="1.5708 0 0" material="dark"/>')
    o.append(f'{i6}  <geom class="visual" type="capsule" size="0.028" fromto="0 0 -0.02 0 0 {-L_TARSUS + 0.02:g}"/>')
    o.append(f'{i6}  <geom class="visual" type="capsule" size="0.015" fromto="0 0 0 {ROD_HEEL[0]:g} 0 {ROD_HEEL[1]:g}" material="accent"/>')
    o.append(f'{i6}  <geom name="{s}_tarsus_collision" class="{cl}" type="capsule" size="0.03" fromto="0 0 -0.04 0 0 {-L_TARSUS + 0.04:g}"/>')
    o.append(f'{i6}  <site name="{s}_rod_heel_pivot" pos="{ROD_HEEL[0]:g} 0 {ROD_HEEL[1]:g}"/>')
    i7 = i6 + "  "
    o.append(f'{i7}<body name="{s}_toe_pitch_link" pos="0 0 {-L_TARSUS:g}">')
    o.append(f"{i7}  " + inertial((0.0, 0.0, 0.0), MASS["toe_pitch"], sphere_inertia(MASS["toe_pitch"], 0.025)))
    o.append(joint_xml(s, side, "toe_pitch", LEG_JOINTS, i7 + "  "))
    o.append(f'{i7}  <geom class="visual" type="cylinder" size="0.025 0.025" euler="1.5708 0 0" material="dark"/>')
    i8 = i7 + "  "
    o.append(f'{i8}<body name="{s}_toe_roll_link">')
    o.append(f"{i8}  " + inertial((0.02, 0.0, -0.03), MASS["toe_roll"], box_inertia(MASS["toe_roll"], *FOOT_HALF[:2], 0.02)))
    o.append(joint_xml(s, side, "toe_roll", LEG_JOINTS, i8 + "  "))
    o.append(f'{i8}  <geom class="visual" type="box" size="{f(*FOOT_HALF)}" pos="{f(*FOOT_CENTER)}" material="dark"/>')
    o.append(f'{i8}  <geom class="visual" type="capsule" size="0.02" fromto="0 0 0 0.02 0 {FOOT_CENTER[2] + FOOT_HALF[2]:g}"/>')
    o.append(f'{i8}  <geom name="{s}_foot_collision" class="foot_{s}" type="box" size="{f(*FOOT_HALF)}" pos="{f(*FOOT_CENTER)}"/>')
    o.append(f'{i8}  <site name="{s}_foot" pos="{FOOT_CENTER[0]:g} 0 {FOOT_CENTER[2] - FOOT_HALF[2]:g}"/>')
    o.append(f"{i8}</body>")
    o.append(f"{i7}</body>")
    o.append(f"{i6}</body>")
    o.append(f"{i5}</body>")
    o.append(f"{i4}</body>")
    o.append(f"{i3}</body>")
    o.append(f"{i2}</body>")
    o.append(f"{i}</body>")
    return o


def arm_xml(s, side):
    o = []
    i = "      "
    o.append(f'{i}<body name="{s}_shoulder_roll_link" pos="{f(*mirror(SHOULDER_ROLL_POS, side))}">')
    o.append(f"{i}  " + inertial((0.0, 0.03 * side, 0.0), MASS["shoulder_roll"], sphere_inertia(MASS["shoulder_roll"], 0.05)))
    o.append(joint_xml(s, side, "shoulder_roll", ARM_JOINTS, i + "  "))
    o.append(f'{i}  <geom class="visual" type="cylinder" size="0.045 0.04" pos="0 {0.02 * side:g} 0" euler="0 1.5708 0" material="dark"/>')
    i2 = i + "  "
    o.append(f'{i2}<body name="{s}_shoulder_pitch_link" pos="{f(*mirror(SHOULDER_PITCH_POS, side))}">')
    o.append(f"{i2}  " + inertial((0.0, 0.0, -0.03), MASS["shoulder_pitch"], sphere_inertia(MASS["shoulder_pitch"], 0.05)))
    o.append(joint_xml(s, side, "shoulder_pitch", ARM_JOINTS, i2 + "  "))
    o.append(f'{i2}  <geom class="visual" type="cylinder" size="0.045 0.035" euler="1.5708 0 0" material="body"/>')
    i3 = i2 + "  "
    o.append(f'{i3}<body name="{s}_shoulder_yaw_link" pos="{f(*SHOULDER_YAW_POS)}">')
    o.append(f"{i3}  " + inertial((0.0, 0.0, -0.10), MASS["shoulder_yaw"], rod_inertia(MASS["shoulder_yaw"], 0.22, 0.04)))
    o.append(joint_xml(s, side, "shoulder_yaw", ARM_JOINTS, i3 + "  "))
    o.append(f'{i3}  <geom class="visual" type="capsule" size="0.04" fromto="0 0 0 0 0 {-L_UPPER_ARM:g}"/>')
    o.append(f'{i3}  <geom name="{s}_upper_arm_collision" class="collision" type="capsule" size="0.04" fromto="0 0 -0.02 0 0 {-L_UPPER_ARM:g}"/>')
    i4 = i3 + "  "
    o.append(f'{i4}<body name="{s}_elbow_link" pos="0 0 {-L_UPPER_ARM:g}">')
    o.append(f"{i4}  " + inertial((0.0, 0.0, -0.11), MASS["elbow"], rod_inertia(MASS["elbow"], L_FOREARM, 0.035)))
    o.append(joint_xml(s, side, "elbow", ARM_JOINTS, i4 + "  "))
    o.append(f'{i4}  <geom class="visual" type="cylinder" size="0.04 0.035" euler="1.5708 0 0" material="dark"/>')
    o.append(f'{i4}  <geom class="visual" type="capsule" size="0.032" fromto="0 0 0 0 0 {-L_FOREARM:g}"/>')
    o.append(f'{i4}  <geom name="{s}_forearm_collision" class="collision" type="capsule" size="0.032" fromto="0 0 -0.03 0 0 {-L_FOREARM:g}"/>')
    i5 = i4 + "  "
    o.append(f'{i5}<body name="{s}_hand" pos="0 0 {-L_FOREARM:g}">')
    o.append(f"{i5}  " + inertial((0.0, 0.0, 0.0), MASS["hand"], sphere_inertia(MASS["hand"], 0.04)))
    o.append(f'{i5}  <geom class="visual" type="sphere" size="0.04" material="accent"/>')
    o.append(f'{i5}  <geom name="{s}_hand_collision" class="collision" type="sphere" size="0.04"/>')
    o.append(f'{i5}  <site name="{s}_hand"/>')
    o.append(f"{i5}</body>")
    o.append(f"{i4}</body>")
    o.append(f"{i3}</body>")
    o.append(f"{i2}</body>")
    o.append(f"{i}</body>")
    return o


# --------------------------------------------------------------------------
# Nominal pose
# --------------------------------------------------------------------------
def foot_points():
    cx, cy, cz = FOOT_CENTER
    hx, hy, hz = FOOT_HALF
    z = cz - hz
    return [[cx + hx, cy + hy, z], [cx + hx, cy - hy, z], [cx - hx, cy + hy, z], [cx - hx, cy - hy, z]]


def nominal_pose(coupling):
    import mujoco

    model = mujoco.MjModel.from_xml_path(str(HERE / "digit.xml"))
    data = mujoco.MjData(model)

    def joints_for(hip_pitch):
        q = {}
        tars = poly(coupling, NOMINAL_KNEE)
        for s, side in (("left", 1), ("right", -1)):
            q[f"{s}_hip_pitch_joint"] = hip_pitch
            q[f"{s}_knee_joint"] = NOMINAL_KNEE
            q[f"{s}_shin_joint"] = 0.0
            q[f"{s}_tarsus_joint"] = tars
            q[f"{s}_toe_pitch_joint"] = -(hip_pitch + NOMINAL_KNEE + tars)
            for j, v in NOMINAL_ARMS.items():
                sign = side if j in ("shoulder_roll", "shoulder_yaw") else 1
                q[f"{s}_{j}_joint"] = sign * v + 0.0
        return q

    def evaluate(q):
        data.qpos[:] = model.qpos0
        data.qpos[:3] = 0.0
        data.qpos[3:7] = (1, 0, 0, 0)
        for n, v in q.items():
            data.qpos[model.jnt_qposadr[model.joint(n).id]] = v
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        pts = []
        for s in ("left", "right"):
            b = model.body(f"{s}_toe_roll_link").id
            for p in foot_points():
                pts.append(data.xpos[b] + data.xmat[b].reshape(3, 3) @ np.array(p))
        pts = np.array(pts)
        com = data.subtree_com[model.body("base").id]
        return com, pts

    # Secant on hip pitch: whole-body COM x over the centre of the sole rectangle.
    def gap(hp):
        com, pts = evaluate(joints_for(hp))
        return com[0] - pts[:, 0].mean()

    a, b = -0.6, -0.9
    ga, gb = gap(a), gap(b)
    for _ in range(30):
        c = b - gb * (b - a) / (gb - ga)
        a, ga, b, gb = b, gb, c, gap(c)
        if abs(gb) < 1e-7:
            break
    hip_pitch = float(round(b, 4))
    q = {k: float(round(v, 6)) for k, v in joints_for(hip_pitch).items()}
    q[f"left_tarsus_joint"] = q["right_tarsus_joint"] = float(round(poly(coupling, NOMINAL_KNEE), 8))
    com, pts = evaluate(q)
    root_height = float(round(-pts[:, 2].min(), 6))
    return q, root_height, com, pts, model


def toml_value(v):
    return repr(float(v))


def write_toml(q, root_height):
    path = HERE / "robot.toml"
    keep = ""
    if path.exists():
        lines = path.read_text().splitlines(keepends=True)
        for k, line in enumerate(lines):
            if line.startswith("[scale]") or line.startswith("[ik") or line.startswith("[[ik"):
                keep = "".join(lines[k:])
                break
    legs = [f"{s}_{j}_joint" for s in ("left", "right") for j in LEG_JOINTS]
    arms = [f"{s}_{j}_joint" for s in ("left", "right") for j in ARM_JOINTS]

    def lst(names):
        return "[\n" + "".join(f'  "{n}",\n' for n in names) + "]"

    def tbl(t):
        return "{ " + ", ".join(f'"{k}" = {v!r}' for k, v in t.items()) + " }"

    order = legs[:4] + ["left_shin_joint", "left_tarsus_joint"] + legs[4:6] + legs[6:10] + [
        "right_shin_joint", "right_tarsus_joint"] + legs[10:12] + arms
    joints = "".join(f"{n} = {q[n]!r}\n" for n in order if q.get(n, 0.0) != 0.0 or n.endswith(("_shin_joint", "_tarsus_joint")))
    pts = foot_points()
    ptxt = "[" + ", ".join("[" + ", ".join(f"{x:g}" for x in p) + "]" for p in pts) + "]"
    text = f'''# motionkit robot description: approximate Digit-like humanoid (original model, see PROVENANCE.md).
# [joints] .. [sim] are written by build_digit.py; [scale] and [ik] are maintained by hand.
name = "digit"
model = "digit.xml"
scene = "scene.xml"
root_body = "base"
torso_body = "base"

[joints]
# Shin: leaf spring in series with the knee. Tarsus: driven through the
# (virtual) achilles rod, equality "<side>_achilles_rod" couples it to the knee.
passive = ["left_shin_joint", "left_tarsus_joint", "right_shin_joint", "right_tarsus_joint"]

[groups]
legs = {lst(legs)}
waist = []
arms = {lst(arms)}
wrists = []

[nominal]
root_height = {root_height!r}
[nominal.joints]
{joints}
[pd]
kp = {tbl(KP)}
kd = {tbl(KD)}

[feet.left]
body = "left_toe_roll_link"
points = {ptxt}
[feet.right]
body = "right_toe_roll_link"
points = {ptxt}

[hands]
left = "left_hand"
right = "right_hand"

[termination]
min_root_height = 0.55
max_tilt_deg = 60.0
ground_contact_allowed = ["left_toe_roll_link", "right_toe_roll_link"]

[sim]
timestep = {1.0 / TIMESTEP_DEN!r}
substeps = {SUBSTEPS}
integrator = "implicitfast"       # PD damping integrated implicitly (explicit Euler is unstable at light joints)
'''
    if keep:
        text += "\n" + keep
    path.write_text(text)


def keyframe_xml(model, q, root_height):
    qpos = np.array(model.qpos0, dtype=float)
    qpos[2] = root_height
    qpos[3:7] = (1, 0, 0, 0)
    for n, v in q.items():
        qpos[model.jnt_qposadr[model.joint(n).id]] = v
    ctrl = [qpos[model.jnt_qposadr[model.actuator_trnid[a, 0]]] for a in range(model.nu)]
    return (f'  <keyframe>\n    <key name="stand"\n      qpos="{" ".join(f"{x:.10g}" for x in qpos)}"\n'
            f'      ctrl="{" ".join(f"{x:.10g}" for x in ctrl)}"/>\n  </keyframe>')


def main():
    coupling, err, trange = fit_coupling()
    coupling = np.array([float(f"{c:.12g}") for c in coupling])
    xml = build_xml(coupling, trange)
    (HERE / "digit.xml").write_text(xml.replace("__KEYFRAME__\n", ""))
    q, root_height, com, pts, model = nominal_pose(coupling)
    (HERE / "digit.xml").write_text(xml.replace("__KEYFRAME__", keyframe_xml(model, q, root_height)))
    write_toml(q, root_height)
    print(f"rod length {ROD_LENGTH:.5f} m; coupling polycoef 0 {f(*coupling)}; fit max error {err:.2e} rad")
    print(f"tarsus range over the knee range: {trange}")
    print(f"total mass {sum(model.body_mass):.3f} kg; root height {root_height}")
    print(f"com {com}; sole x range {pts[:, 0].min():.3f}..{pts[:, 0].max():.3f}")
    for k, v in q.items():
        print(f"  {k} = {v}")


if __name__ == "__main__":
    main()
