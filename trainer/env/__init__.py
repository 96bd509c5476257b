"""Vectorised MuJoCo locomotion environment for PPO + AMP (Piseno et al., III-A, IV-C).

One code path for every robot: everything robot-specific comes from the
robot's ``robot.toml`` (:class:`motionkit.robot.RobotSpec`) and, for trainer
settings, from ``trainer/configs/<robot>.toml``.

Simulation
    N simulations of ``robots/<name>/scene.xml`` in one persistent
    :class:`mujoco.batch.Batch` (one MjData per simulation, stepped on
    ``threads`` C threads; the Python side never loops over environments). A
    control step (30 Hz) is ``substeps`` physics steps of ``timestep`` (both
    from robot.toml ``[sim]``), run in one C call that also leaves positions,
    velocities and sensors current at the new state (``mjSTAGE_VEL``).

PD control in C
    Every actuator is made a position servo with the robot.toml gains (:mod:`trainer.env.model`), so
    ``ctrl`` is the joint target and ``tau = kp (ctrl - q) - kd qdot`` is evaluated by MuJoCo in every
    substep.

Actions
    ``a`` (N, A), actuator order. ``target_raw = q_nominal + action_scale *
    clip(a, +-action_clip)``; the PD target is low-pass filtered once per
    control step, ``target = alpha * target_raw + (1 - alpha) * target`` and
    clamped to the actuator's ctrlrange by MuJoCo. With domain randomization the
    target reaches the servos ``action_delay`` later (per-episode delay in whole
    physics steps; the control step is then stepped substep by substep).

Observations (all frames oldest first, the current step last)
    policy frame  ``[orientation, q - q_nominal, qdot, a_prev]``: orientation is
                  the root quaternion wxyz with the heading (yaw) removed
                  (``quat_heading``, w >= 0; 4 values), the world quaternion
                  (``quat_world``) or the gravity direction in the root frame
                  (``gravity``, 3 values); q, qdot of the actuated joints in
                  actuator order; ``a_prev`` the clipped raw action of the
                  previous step (0 after a reset). Sensor noise (DR) is added
                  here.
    value frame   the policy frame without noise, plus the root linear
                  velocity in the heading frame (3) and the root angular velocity
                  in the root body frame (3).
    policy obs    ``[frame(t-H+1), ..., frame(t), v*_x, v*_y, one_hot(skill)]``
    value obs     ``[vframe(t-H+1), ..., vframe(t), v*_x, v*_y, one_hot(skill)]``
                  (H = ``obs_history`` = 10; the one-hot is absent when the policy is
                  not skill-conditioned, ``skill_obs=False``). After a reset the
                  history is the first frame repeated.
    AMP obs       ``amp_observation(f(t-2..t), skill, num_skills)`` from
                  :mod:`motionkit.features` (the packed dataset's window layout,
                  features named by the dataset). After an RSI reset the history
                  is the reference frames' features, else the first frame repeated.

Episodes
    ``episode_length_s`` (20 s = 600 steps); terminated when the root is below
    ``[termination] min_root_height``, tilted more than ``max_tilt_deg``, or a
    body not in ``ground_contact_allowed`` touches a world geom (contact sensors
    added to the model). Resets draw a skill uniformly, a target velocity
    ``v*`` uniformly, and start from a reference state of that skill with
    probability ``rsi_prob`` (root moved to the origin, heading random) or from
    the nominal pose.

Measurements (the reward is :mod:`trainer.rewards`'): the third value of :meth:`step` is Eq. 6's
    ``r_task = max(1 - ||v* - v||, 0)`` (``v`` the root xy velocity in the heading frame; PPO's interface);
    ``info`` has the raw measurements the reward tables weigh: ``velocity_error`` ``||v* - v||`` (in the
    backend's precision), ``base_velocity`` (heading frame, 3), ``feet_contact`` (any foot down),
    ``power`` (``sum |tau qdot|``, W: the PD servos' force in the last substep times the joint velocity
    reached), ``regularization`` (squared errors of :data:`REGULARIZATION_TERMS`),
    ``air_time_at_touchdown`` ``(N, 2)`` (s, 0 without a touchdown), ``skill``, and with
    ``env.reference_tracking`` ``tracking`` (squared errors of :data:`TRACKING_TERMS`).

Interface (see ``trainer/algorithms/ppo.py``): :meth:`reset` -> ``(obs, value_obs)``;
:meth:`step` -> ``(obs, value_obs, task_reward, dones, timeouts, info)``; ``info`` also has ``amp_obs``
(the window ending at the state the step reached, before resets), ``terminated``, ``task_reward``,
``episode_length`` / ``episode_return`` / ``episode_skill`` / ``episode_timeout`` of the episodes that
ended, and ``terminal_value_obs`` (value observation of the reached state, before resets) when some
environment timed out (the only case PPO uses it). Tools command envs and read them through accessors
(:meth:`command`, :meth:`set_command`, :meth:`restrict_skills`, :meth:`set_episode_limit`,
:meth:`base_velocity`, :meth:`foot_contacts`, ``layout.value_slices()``), never by setting fields.

Parts (one concept a module): ``model`` (MJCF to PD servos, contact sensors), ``locomotion`` (the
environment: stepping, observations, terminations, resets, checkpoint state), ``frames`` (the heading
frame), ``tracking`` (the MT component), ``domain_rand`` (domain randomization). The reward is not the
environment's: it returns raw measurements and :mod:`trainer.rewards` turns them into the reward.
"""

from trainer.backends import PhysicsError  # noqa: F401
from trainer.env.locomotion import LocomotionEnv, ObsLayout, default_features  # noqa: F401
from trainer.env.model import build_model  # noqa: F401
from trainer.rewards.terms import REGULARIZATION_TERMS, TRACKING_TERMS  # noqa: F401  (the measurements' names)
