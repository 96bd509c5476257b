"""The PD servos of every robot are integrated stably (robot.toml [sim] integrator).

The servo-joint dynamics alone (``build_model(fixed_base=True)``: the root welded where the MJCF puts
it, contacts off, gravity on) started from a reference state and held under constant PD targets form a
passive system: springs (the servos' kp, the joints' own stiffness), dampers (kd, joint damping,
friction loss) and gravity. Its total energy

    E(t) = kinetic + gravitational + joint-spring potential + sum_j V_j(q_j - q*_j)

(V_j the potential of servo j's spring, saturated at its force range) cannot grow, so at every instant
the kinetic energy is at most ``E(0) - PE(t)``. For one joint j the largest velocity that kinetic energy
allows is ``qdot_j^2 <= 2 KE (M^-1)_jj`` (the maximum of ``qdot_j^2`` subject to ``qdot^T M qdot / 2 =
KE``), so

    rms_t qdot_j  <=  sqrt(mean_t 2 (E(0) - PE(t)) (M(t)^-1)_jj)      (the bound)

A stable integrator respects it; explicit Euler on the servo damping does not wherever kd dt / M > ~2
(BHL's ankle roll: 15.5 at 1/180 s), and the last test shows the bound catching that. Standing on the
floor from the same states the effect is what the trainer saw: BHL's ankle-roll velocity rms 11-14 rad/s
under Euler against 0.6-1.1 under implicitfast (docs/trainer.md, "Physics").
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from motionkit.robot import RobotSpec
from trainer.env import build_model

ROBOTS = ["bhl", "g1", "cassie", "digit"]
FRAMES = (4, 14, 24)  # reference states of the first second of the SFU walk (30 frames at 30 Hz)


@pytest.fixture(scope="module")
def clips(sfu_short_clips):
    """(RobotSpec, 30-frame clip) per robot: the first second of the SFU walk (tests/conftest.py)."""
    return sfu_short_clips


def servo_potential(kp: np.ndarray, fmax: np.ndarray, e: np.ndarray) -> float:
    """Potential energy of springs kp with their force saturated at fmax, stretched by e."""
    a = np.abs(e)
    knee = fmax / kp
    sat = a > knee  # only where fmax is finite
    lin = np.where(sat, fmax, 0.0) * a - 0.5 * np.where(sat, fmax * knee, 0.0)
    return float(np.sum(np.where(sat, lin, 0.5 * kp * a**2)))


def hold(spec: RobotSpec, qpos: np.ndarray, qvel: np.ndarray, seconds: float = 1.0,
         integrator: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per actuated joint: (rms velocity over ``seconds``, the energy bound on it) of the fixed-base
    model started at the clip state ``qpos``/``qvel`` (with root) and held at its joint positions."""
    m, _ = build_model(spec, fixed_base=True)
    if integrator is not None:
        m.opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{integrator.upper()}")
    m.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    qpos, qvel = qpos[7:], qvel[6:]  # the clip's state without the root's free joint (first in every model)
    jids = m.actuator_trnid[:, 0]
    qa, da = m.jnt_qposadr[jids], m.jnt_dofadr[jids]
    kp = m.actuator_gainprm[:, 0]
    fmax = np.where(m.actuator_forcelimited.astype(bool), np.abs(m.actuator_forcerange).max(axis=1), np.inf)
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = qpos, qvel
    d.ctrl[:] = qpos[qa]
    mujoco.mj_forward(m, d)

    def potential() -> float:
        return float(d.energy[0]) + servo_potential(kp, fmax, d.qpos[qa] - d.ctrl)

    e0 = potential() + float(d.energy[1])
    M = np.zeros((m.nv, m.nv))
    v2, cap = [], []
    for _ in range(int(round(seconds / m.opt.timestep))):
        mujoco.mj_step(m, d)
        mujoco.mj_forward(m, d)  # energy, inertia and positions of the reached state
        mujoco.mj_fullM(m, d, M)
        minv = np.diag(np.linalg.inv(M))[da]
        v2.append(d.qvel[da] ** 2)
        cap.append(2.0 * max(e0 - potential(), 0.0) * minv)
    return np.sqrt(np.mean(v2, axis=0)), np.sqrt(np.mean(cap, axis=0))


@pytest.mark.parametrize("robot", ROBOTS)
def test_reference_state_hold_is_passive(clips, robot):
    spec, clip = clips[robot]
    assert spec.integrator == "implicitfast"
    worst = 0.0
    for f in FRAMES:
        rms, bound = hold(spec, clip.qpos[f], clip.qvel[f])
        assert np.all(np.isfinite(rms)) and np.all(np.isfinite(bound))
        worst = max(worst, float(np.max(rms / bound)))
    assert worst <= 1.0, f"{robot}: a joint moves faster than the energy of the held state allows ({worst:.2f}x)"


def test_explicit_euler_breaks_the_bound_at_bhl_ankles(clips):
    """The bound is not vacuous: BHL under explicit Euler exceeds it (the defect implicitfast removes)."""
    spec, clip = clips["bhl"]
    broken, rms_euler, rms_implicit = [], [], []
    for f in (4, 9, 14, 19, 24, 29):
        with np.errstate(all="ignore"):
            rms, bound = hold(spec, clip.qpos[f], clip.qvel[f], integrator="euler")
        broken.append(not np.all(rms <= bound))  # NaN (diverged) counts as broken
        rms_euler.append(np.nan_to_num(rms, nan=np.inf).max())
        rms_implicit.append(hold(spec, clip.qpos[f], clip.qvel[f])[0].max())
    # the bound catches the instability on most held states (measured 6 of 6, 1.04-4.7x over) ...
    assert sum(broken) >= 4, broken
    # ... and the fastest joint moves many times faster than under implicitfast (measured 14-15 rad/s on every
    # state against a median of 0.3 rad/s)
    assert min(rms_euler) > 5.0 * float(np.median(rms_implicit))
