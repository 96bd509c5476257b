"""Rollouts of a loaded policy: one loop (:func:`policy_steps`) shared by ``trainer eval``'s episodes
(:func:`run_episodes`), ``trainer schedule`` and ``trainer rollout`` (:func:`trainer.fit.rollout_stats`).

An evaluation episode runs from the nominal pose (no reference state initialisation) with the
configuration's random heading and a target velocity drawn from ``env.target_vx`` / ``env.target_vy``; it
ends when the environment terminates it (fall) or after the episode limit (a success). Recorded after every
control step while the episode runs (the terminating step, a fallen state, is not recorded): actuated
joint positions and velocities, motor torques (``actuator_force`` of the PD servos, N m), base xy velocity
in the heading frame, foot contacts and sole heights.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Iterator, NamedTuple, Sequence

import numpy as np
import torch

from motionkit.dataset import AmpDataset
from motionkit.errors import MotionkitError
from trainer.env import LocomotionEnv, PhysicsError
from trainer.evaluation.policy import LoadedPolicy, make_env


class PolicyStep(NamedTuple):
    """One control step of :func:`policy_steps`: its index, the actions taken and what ``env.step`` returned."""

    t: int
    actions: torch.Tensor
    obs: torch.Tensor
    value_obs: torch.Tensor
    dones: torch.Tensor
    timeouts: torch.Tensor
    info: dict[str, Any]


def policy_steps(env: LocomotionEnv, act: Callable[[torch.Tensor], torch.Tensor], steps: int, *,
                 command: Callable[[int], None] | None = None) -> Iterator[PolicyStep]:
    """Run ``act`` (observations -> actions) for up to ``steps`` control steps from the env's current state.

    ``command(t)``, if given, runs before step ``t`` chooses its action (to set the env's command, sample a
    recorder); the observation is then read again. The caller may stop iterating at any step. A
    :class:`trainer.backends.PhysicsError` propagates (each tool words its own message).
    """
    obs, _ = env.observations()
    for t in range(steps):
        if command is not None:
            command(t)
            obs, _ = env.observations()
        actions = act(obs)
        obs, vobs, _, dones, timeouts, info = env.step(actions)
        yield PolicyStep(t, actions, obs, vobs, dones, timeouts, info)


@dataclass
class Episode:
    """One evaluated episode; per-step arrays cover the recorded steps (the terminating step excluded)."""

    skill: int
    target_vel: np.ndarray  # (2,) m/s, heading frame
    length: int  # control steps until the end (termination or the limit)
    success: bool  # reached the limit
    q: np.ndarray  # (T, A) actuated joint positions, actuator order
    qvel: np.ndarray  # (T, A) rad/s
    torque: np.ndarray  # (T, A) N m (actuator force)
    base_vel: np.ndarray  # (T, 2) m/s, heading frame
    feet_contact: np.ndarray  # (T, 2) bool, left/right
    sole_height: np.ndarray | None = None  # (T, 2) m, lowest sole point of each foot (step hysteresis)
    step_clearance: float | None = None  # m, robot.toml [gait] step_clearance


@torch.no_grad()
def run_episodes(policy: LoadedPolicy, ds: AmpDataset, skills: Sequence[int], episodes: int, *,
                 dr: bool = False, seed: int = 0, steps: int | None = None) -> tuple[list[Episode], int]:
    """``episodes`` episodes of each skill in ``skills`` (one batch); see the module docstring.

    Returns the episodes (skill-major order) and the episode limit in steps (``steps`` or the config's).
    """
    skills = [int(s) for s in skills]
    bad = [policy.skill_names[s] for s in skills if s not in policy.trained_skills]
    if bad:
        raise MotionkitError(f"the policy was not trained on skills {bad} (trained: "
                             f"{[policy.skill_names[s] for s in policy.trained_skills]})", policy.path)
    N = len(skills) * episodes
    env = make_env(policy, ds, N, dr=dr, seed=seed, skills=skills)
    T = int(steps) if steps is not None else env.max_episode_steps
    env.set_episode_limit(T + 1)  # no time-out resets inside the evaluated window: success = T steps survived
    force = env.sim.bind("actuator_force")
    sl = env.layout.value_slices()
    q_nominal = env.q_nominal
    A = env.num_actions

    env.reset()
    skill_of = np.repeat(skills, episodes)
    env.set_command(slice(None), skill=skill_of)  # the reset drew skills at random: assign them in order
    if env.cfg.reference_tracking:  # MT: track a clip of the assigned skill, from its start
        env.restart_tracking(np.arange(N))
    _, target = env.command()
    rec = {k: np.zeros((T, N, w), dtype=np.float32) for k, w in (("q", A), ("qvel", A), ("torque", A),
                                                                    ("base_vel", 2))}
    contact = np.zeros((T, N, 2), dtype=bool)
    sole = np.zeros((T, N, 2))
    alive = np.ones(N, dtype=bool)
    length = np.full(N, T, dtype=np.int64)
    ac = policy.actor_critic

    def act(obs: torch.Tensor) -> torch.Tensor:
        action = ac.act_inference(obs)
        action[torch.from_numpy(~alive)] = 0.0  # finished episodes were reset: hold the nominal pose meanwhile
        return action

    try:
        for st in policy_steps(env, act, T):
            t = st.t
            ended = alive & st.dones.numpy()
            length[ended] = t + 1
            alive &= ~ended
            v = st.value_obs.numpy()
            rec["q"][t] = v[:, sl["q"]] + q_nominal
            rec["qvel"][t] = v[:, sl["qvel"]]
            rec["base_vel"][t] = st.info["base_velocity"][:, :2].numpy()
            rec["torque"][t] = force
            contact[t] = env.foot_contacts()
            sole[t] = env.sole_heights()
            if not alive.any():
                break
    except PhysicsError as e:
        raise MotionkitError(f"physics diverged during evaluation: {e}", policy.path) from None
    out = []
    for i in range(N):
        n = int(length[i]) if alive[i] else int(length[i]) - 1
        out.append(Episode(skill=int(skill_of[i]),
                           target_vel=target[i].copy(), length=int(length[i]), success=bool(alive[i]),
                           q=rec["q"][:n, i].astype(float), qvel=rec["qvel"][:n, i].astype(float),
                           torque=rec["torque"][:n, i].astype(float), base_vel=rec["base_vel"][:n, i].astype(float),
                           feet_contact=contact[:n, i].copy(), sole_height=sole[:n, i].copy(),
                           step_clearance=policy.robot.step_clearance))
    return out, T

