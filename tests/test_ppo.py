"""PPO: GAE against a hand-computed rollout, the KL-adaptive learning rate, and a MuJoCo task solved end to end."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
import torch

from trainer.algorithms.networks import ActorCritic, ActorCriticConfig
from trainer.algorithms.ppo import PPO, PPOConfig, PolicyStep, adapt_learning_rate, compute_gae, gaussian_kl

torch.set_num_threads(1)


# --------------------------------------------------------------------------- GAE

GAMMA, LAM = 0.9, 0.5
REWARDS = [1.0, 2.0, 3.0]
VALUES = [0.5, 1.0, 1.5]
LAST_VALUE = 7.0  # V(s_3), from a critic whose output is the constant 7


def _constant_critic_ppo(num_envs: int, constant: float) -> PPO:
    """PPO whose critic outputs ``constant`` for any input (output layer: zero weights, bias = constant)."""
    ac = ActorCritic(2, 3, 1, ActorCriticConfig(actor_hidden=(4,), critic_hidden=(4,), normalize_obs=False))
    out = ac.critic[-1]
    with torch.no_grad():
        out.weight.zero_()
        out.bias.fill_(constant)
    cfg = PPOConfig(num_steps_per_env=3, gamma=GAMMA, lam=LAM, normalize_advantages=False)
    return PPO(ac, num_envs, cfg)


def _run_three_steps(use_terminal_value_obs: bool) -> PPO:
    """Three envs, three steps, rewards 1, 2, 3 and values 0.5, 1.0, 1.5 everywhere.

    env 0 fails at t=1 (done, no time-out); env 1 hits its time limit at t=1
    (done and time-out); env 2 runs on.
    """
    ppo = _constant_critic_ppo(3, LAST_VALUE)
    dones = torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
    timeouts = torch.tensor([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
    for t in range(3):
        step = PolicyStep(
            obs=torch.zeros(3, 2), value_obs=torch.zeros(3, 3), actions=torch.zeros(3, 1),
            log_prob=torch.zeros(3), values=torch.full((3,), VALUES[t]),
            mean=torch.zeros(3, 1), std=torch.ones(3, 1),
        )
        terminal = torch.zeros(3, 3) if use_terminal_value_obs else None
        ppo.process_env_step(step, torch.full((3,), REWARDS[t]), dones[t], timeouts[t], terminal)
    ppo.compute_returns(torch.zeros(3, 3))
    return ppo


# Hand computation, gamma = 0.9, lambda = 0.5 (gamma * lambda = 0.45):
#   running on: delta_2 = 3 + 0.9*7 - 1.5 = 7.8, delta_1 = 2 + 0.9*1.5 - 1 = 2.35, delta_0 = 1 + 0.9*1 - 0.5 = 1.4
#               A_2 = 7.8, A_1 = 2.35 + 0.45*7.8 = 5.86, A_0 = 1.4 + 0.45*5.86 = 4.037
#   failed at 1: delta_1 = 2 - 1 = 1 (no bootstrap, no carry), A = [1.4 + 0.45*1, 1, 7.8] = [1.85, 1, 7.8]
#   time-out at 1, bootstrap with V(s_1) = 1 (no terminal obs): r_1 = 2 + 0.9*1 = 2.9,
#               A_1 = 2.9 - 1 = 1.9, A_0 = 1.4 + 0.45*1.9 = 2.255
#   time-out at 1, bootstrap with V(terminal) = 7: r_1 = 2 + 0.9*7 = 8.3, A_1 = 8.3 - 1 = 7.3,
#               A_0 = 1.4 + 0.45*7.3 = 4.685
EXPECTED_ADV_FAILED = [1.85, 1.0, 7.8]
EXPECTED_ADV_RUNNING = [4.037, 5.86, 7.8]
EXPECTED_ADV_TIMEOUT_APPROX = [2.255, 1.9, 7.8]
EXPECTED_ADV_TIMEOUT_TERMINAL = [4.685, 7.3, 7.8]


@pytest.mark.parametrize(
    ("use_terminal", "expected_timeout"),
    [(False, EXPECTED_ADV_TIMEOUT_APPROX), (True, EXPECTED_ADV_TIMEOUT_TERMINAL)],
)
def test_gae_three_steps_with_done_and_timeout(use_terminal: bool, expected_timeout: list[float]) -> None:
    storage = _run_three_steps(use_terminal).storage
    expected = torch.tensor([EXPECTED_ADV_FAILED, expected_timeout, EXPECTED_ADV_RUNNING]).T  # (T, N)
    values = torch.tensor(VALUES)[:, None]
    torch.testing.assert_close(storage.advantages, expected, rtol=0, atol=1e-5)
    torch.testing.assert_close(storage.returns, expected + values, rtol=0, atol=1e-5)


def test_compute_gae_lambda_one_is_discounted_return() -> None:
    """With lambda = 1 and no dones, the GAE return is the discounted reward sum plus gamma^(T-t) V_T."""
    torch.manual_seed(0)
    rewards, values = torch.rand(5, 2), torch.rand(5, 2)
    last = torch.rand(2)
    returns, adv = compute_gae(rewards, values, torch.zeros(5, 2), last, gamma=0.8, lam=1.0)
    for t in range(5):
        expected = sum(0.8**k * rewards[t + k] for k in range(5 - t)) + 0.8 ** (5 - t) * last
        torch.testing.assert_close(returns[t], expected)
    torch.testing.assert_close(adv, returns - values)


# --------------------------------------------------------------------------- KL and learning rate


def test_gaussian_kl_matches_torch() -> None:
    torch.manual_seed(0)
    m0, m1 = torch.randn(6, 3), torch.randn(6, 3)
    s0, s1 = torch.rand(6, 3) + 0.1, torch.rand(6, 3) + 0.1
    reference = torch.distributions.kl_divergence(torch.distributions.Normal(m0, s0), torch.distributions.Normal(m1, s1))
    torch.testing.assert_close(gaussian_kl(m0, s0, m1, s1), reference.sum(-1))


def test_adaptive_learning_rate_rule() -> None:
    d = 0.01
    assert adapt_learning_rate(1e-3, 0.021, d) == pytest.approx(1e-3 / 1.5)  # kl > 2 d
    assert adapt_learning_rate(1e-3, 0.004, d) == pytest.approx(1.5e-3)  # kl < d / 2
    for kl in (0.005, 0.01, 0.02):  # d/2 <= kl <= 2 d: unchanged (both comparisons strict)
        assert adapt_learning_rate(1e-3, kl, d) == 1e-3
    assert adapt_learning_rate(1e-5, 1.0, d) == 1e-5  # clamped below
    assert adapt_learning_rate(1e-2, 0.0, d) == 1e-2  # clamped above
    assert adapt_learning_rate(1e-3, 1.0, d, lr_min=9e-4) == 9e-4


def _filled_ppo(cfg: PPOConfig, num_envs: int = 16) -> PPO:
    torch.manual_seed(0)
    ac = ActorCritic(3, 4, 2, ActorCriticConfig(actor_hidden=(16,), critic_hidden=(16,)))
    ppo = PPO(ac, num_envs, cfg)
    for _ in range(cfg.num_steps_per_env):
        step = ppo.act(torch.randn(num_envs, 3), torch.randn(num_envs, 4))
        ppo.process_env_step(step, torch.randn(num_envs), torch.zeros(num_envs), torch.zeros(num_envs))
    ppo.compute_returns(torch.randn(num_envs, 4))
    return ppo


def test_adaptive_learning_rate_in_update() -> None:
    # The first mini-batch sees the rollout policy itself (KL exactly 0): lr *= 1.5. At lr ~1e-5 the
    # following KLs stay far below desired_kl / 2 = 5e-3, so every one of the 4 mini-batches raises it.
    ppo = _filled_ppo(PPOConfig(num_steps_per_env=8, num_learning_epochs=1, num_mini_batches=4, learning_rate=1e-5))
    stats = ppo.update()
    assert stats["lr"] == pytest.approx(1e-5 * 1.5**4)
    assert all(g["lr"] == pytest.approx(1e-5 * 1.5**4) for g in ppo.optimizer.param_groups)
    assert stats["kl"] < 5e-3

    # With a vanishing desired KL every step after the first (KL > 2e-12) divides by 1.5.
    ppo = _filled_ppo(
        PPOConfig(num_steps_per_env=8, num_learning_epochs=1, num_mini_batches=4, learning_rate=1e-3,
                  desired_kl=1e-12, lr_min=1e-6)
    )
    assert ppo.update()["lr"] == pytest.approx(1e-3 * 1.5 / 1.5**3)

    ppo = _filled_ppo(PPOConfig(num_steps_per_env=8, schedule="fixed", learning_rate=3e-4))
    stats = ppo.update()
    assert stats["lr"] == 3e-4 and ppo.optimizer.param_groups[0]["lr"] == 3e-4
    assert {"policy_loss", "value_loss", "entropy", "kl", "clip_fraction", "lr"} <= stats.keys()
    assert 0.0 <= stats["clip_fraction"] <= 1.0


def test_update_merges_rollout_into_normalizer_and_checkpoint_roundtrip() -> None:
    ppo = _filled_ppo(PPOConfig(num_steps_per_env=8, num_learning_epochs=1, num_mini_batches=2))
    rollout_obs = ppo.storage.obs.reshape(-1, 3).double().clone()
    ac = ppo.actor_critic
    assert ac.obs_normalizer.count.item() == 0  # constant during the rollout and the update
    ppo.update()
    assert ac.obs_normalizer.count.item() == 8 * 16 and ac.value_obs_normalizer.count.item() == 8 * 16
    torch.testing.assert_close(ac.obs_normalizer.mean, rollout_obs.mean(0))

    clone = _filled_ppo(PPOConfig(num_steps_per_env=8, learning_rate=5e-4))
    clone.load_state_dict(ppo.state_dict())
    obs = torch.randn(5, 3)
    torch.testing.assert_close(clone.actor_critic.act_inference(obs), ac.act_inference(obs))
    assert clone.learning_rate == ppo.learning_rate == clone.optimizer.param_groups[0]["lr"]


def test_initial_policy_std_and_interfaces() -> None:
    torch.manual_seed(0)
    ac = ActorCritic(5, 7, 3)  # paper-sized default networks
    torch.testing.assert_close(ac.std, torch.full((3,), 0.5))
    assert [m.out_features for m in ac.actor if isinstance(m, torch.nn.Linear)] == [1024, 1024, 512, 3]
    obs, value_obs = torch.randn(4, 5), torch.randn(4, 7)
    actions, logp = ac.act(obs)
    logp2, entropy, value = ac.evaluate(obs, value_obs, actions)
    torch.testing.assert_close(logp, logp2)
    assert value.shape == (4,) and entropy.shape == (4,)
    # Entropy of N(mu, 0.5^2) per dimension: 0.5 log(2 pi e 0.25), summed over 3 dimensions.
    torch.testing.assert_close(entropy, torch.full((4,), 3 * 0.5 * math.log(2 * math.pi * math.e * 0.25)))
    torch.testing.assert_close(ac.act_inference(obs), ac.distribution(obs).mean)


# --------------------------------------------------------------------------- a MuJoCo task solved by PPO

GEAR, MASS, WIDTH = 10.0, 1.0, 0.3  # max force (N), point mass (kg), reward width (m)
CONTROL_DT, FRAME_SKIP, HORIZON = 0.05, 5, 100  # 20 Hz control, 5 s episodes
TRACK = 1.5  # leaving |x| > TRACK ends the episode (a failure)


def _reach_mjcf(num_envs: int) -> str:
    bodies = "".join(
        f'<body pos="0 {i} 0"><joint name="slide{i}" type="slide" axis="1 0 0"/>'
        f'<geom type="sphere" size="0.05" mass="{MASS}"/></body>'
        for i in range(num_envs)
    )
    motors = "".join(
        f'<motor joint="slide{i}" gear="{GEAR}" ctrllimited="true" ctrlrange="-1 1"/>' for i in range(num_envs)
    )
    return (
        f'<mujoco><option timestep="{CONTROL_DT / FRAME_SKIP}"><flag contact="disable"/></option>'
        f"<worldbody>{bodies}</worldbody><actuator>{motors}</actuator></mujoco>"
    )


class ReachEnv:
    """``num_envs`` point masses on rails, each in one MuJoCo model (independent bodies, no contacts).

    Each episode draws a start x0 and a target x* uniformly in [-1, 1] (at rest);
    the motor force is ``GEAR * clip(a, -1, 1)``. Reward per step
    ``max(0, 1 - |x - x*| / WIDTH)``; the episode fails when |x| > TRACK and times
    out after HORIZON steps. Policy observation ``[x, x*, xdot]``, value
    observation adds ``x - x*``. Implements the trainer's env interface.
    """

    def __init__(self, num_envs: int, seed: int) -> None:
        self.num_envs = num_envs
        self.model = mujoco.MjModel.from_xml_string(_reach_mjcf(num_envs))
        self.data = mujoco.MjData(self.model)
        self.rng = np.random.default_rng(seed)
        self.target = np.zeros(num_envs)
        self.steps = np.zeros(num_envs, dtype=np.int64)

    def _reset_where(self, mask: np.ndarray) -> None:
        k = int(mask.sum())
        self.data.qpos[mask] = self.rng.uniform(-1.0, 1.0, k)
        self.data.qvel[mask] = 0.0
        self.target[mask] = self.rng.uniform(-1.0, 1.0, k)
        self.steps[mask] = 0

    def _observe(self) -> tuple[torch.Tensor, torch.Tensor]:
        x, v = self.data.qpos.copy(), self.data.qvel.copy()
        obs = np.stack([x, self.target, v], axis=1)
        value_obs = np.concatenate([obs, (x - self.target)[:, None]], axis=1)
        return torch.as_tensor(obs, dtype=torch.float32), torch.as_tensor(value_obs, dtype=torch.float32)

    def reset(self) -> tuple[torch.Tensor, torch.Tensor]:
        self._reset_where(np.ones(self.num_envs, dtype=bool))
        return self._observe()

    def step(self, actions: torch.Tensor):
        self.data.ctrl[:] = np.clip(np.asarray(actions, dtype=np.float64)[:, 0], -1.0, 1.0)
        for _ in range(FRAME_SKIP):
            mujoco.mj_step(self.model, self.data)
        self.steps += 1
        x = self.data.qpos
        rewards = np.clip(1.0 - np.abs(x - self.target) / WIDTH, 0.0, None)
        failed = np.abs(x) > TRACK
        timeouts = (self.steps >= HORIZON) & ~failed
        dones = failed | timeouts
        _, terminal_value_obs = self._observe()
        self._reset_where(dones)
        obs, value_obs = self._observe()
        info = {"terminal_value_obs": terminal_value_obs}
        return (obs, value_obs, torch.as_tensor(rewards, dtype=torch.float32),
                torch.as_tensor(dones), torch.as_tensor(timeouts), info)


def _episode_returns(policy, num_envs: int = 256, seed: int = 1234) -> tuple[float, float]:
    """Mean return of one episode per env, and the mean upper bound on the return for the same starts.

    Upper bound: from rest with |acceleration| <= GEAR / MASS the distance to the target
    after time t is at least max(0, D - GEAR t^2 / (2 MASS)), so the reward of step k
    (at t = k * CONTROL_DT) is at most max(0, 1 - that / WIDTH).
    """
    env = ReachEnv(num_envs, seed)
    obs, _ = env.reset()
    distance = np.abs(env.data.qpos - env.target)
    t = CONTROL_DT * np.arange(1, HORIZON + 1)
    remaining = np.clip(distance[:, None] - 0.5 * GEAR / MASS * t[None] ** 2, 0.0, None)
    upper_bound = np.clip(1.0 - remaining / WIDTH, 0.0, 1.0).sum(axis=1).mean()
    total, alive = np.zeros(num_envs), np.ones(num_envs, dtype=bool)
    for _ in range(HORIZON):
        obs, _, rewards, dones, _, _ = env.step(policy(obs))
        total += rewards.numpy() * alive
        alive &= ~dones.numpy()
    return float(total.mean()), float(upper_bound)


def test_ppo_solves_point_mass_reach_and_hold() -> None:
    torch.manual_seed(0)
    num_envs = 64
    env = ReachEnv(num_envs, seed=0)
    # The model's body mass is what the upper bound assumes.
    assert env.model.body_mass[1] == pytest.approx(MASS)

    rng = np.random.default_rng(0)
    random_return, upper_bound = _episode_returns(lambda o: rng.uniform(-1.0, 1.0, (o.shape[0], 1)))
    still_return, _ = _episode_returns(lambda o: np.zeros((o.shape[0], 1)))
    assert 0.9 * HORIZON < upper_bound <= HORIZON
    # Doing nothing keeps x = x0: with D = |x0 - x*| of density (2 - D) / 4 on [0, 2] the per-step reward
    # is E[max(0, 1 - D / W)] = 1/2 int_0^W (1 - D/W)(2 - D) dD = W/2 - W^2/12 = 0.1425 (W = 0.3),
    # i.e. 14.25 per episode (standard error over 256 envs ~2). Random forcing drifts off the track.
    assert still_return == pytest.approx(HORIZON * (WIDTH / 2 - WIDTH**2 / 12), abs=5.0)
    assert still_return < 0.2 * upper_bound
    assert random_return < 0.2 * upper_bound

    ac = ActorCritic(3, 4, 1, ActorCriticConfig(actor_hidden=(64, 64), critic_hidden=(64, 64)))
    ppo = PPO(ac, num_envs, PPOConfig(num_steps_per_env=32))  # adaptive lr from the paper's 1e-5
    obs, value_obs = env.reset()
    for _ in range(120):
        for _ in range(ppo.cfg.num_steps_per_env):
            step = ppo.act(obs, value_obs)
            obs, value_obs, rewards, dones, timeouts, info = env.step(step.actions)
            ppo.process_env_step(step, rewards, dones, timeouts, info["terminal_value_obs"])
        ppo.compute_returns(value_obs)
        stats = ppo.update()
    assert all(math.isfinite(v) for v in stats.values())

    with torch.no_grad():
        trained_return, _ = _episode_returns(lambda o: ac.act_inference(o))
    assert trained_return > 0.8 * upper_bound, (trained_return, upper_bound, random_return, still_return)


def test_update_without_gradient_clipping() -> None:
    """ppo.max_grad_norm = "none" (the config reads it as None) means no clipping; the update crashed on it."""
    ppo = _filled_ppo(PPOConfig(num_steps_per_env=8, num_learning_epochs=1, num_mini_batches=2, max_grad_norm=None))
    stats = ppo.update()
    assert math.isfinite(stats["grad_norm"]) and stats["grad_norm"] > 0


def test_max_noise_std_bounds_the_exploration_noise():
    """policy.max_noise_std: the std used is min(exp(log_std), bound); no gradient reaches log_std above it."""
    import math

    from trainer.algorithms.networks import ActorCritic, ActorCriticConfig

    obs = torch.randn(5, 3)
    free = ActorCritic(3, 4, 2, ActorCriticConfig(actor_hidden=(8,), critic_hidden=(8,), init_noise_std=0.3))
    capped = ActorCritic(3, 4, 2, ActorCriticConfig(actor_hidden=(8,), critic_hidden=(8,), init_noise_std=0.3,
                                                    max_noise_std=0.1))
    assert torch.allclose(free.std, torch.full((2,), 0.3))
    assert torch.allclose(capped.std, torch.full((2,), 0.1))
    assert torch.allclose(capped.distribution(obs).stddev, torch.full((5, 2), 0.1))
    capped.distribution(obs).log_prob(torch.zeros(5, 2)).sum().backward()
    assert capped.log_std.grad is not None and torch.all(capped.log_std.grad == 0)
    # below the bound the parameter is used as it is, and learns
    low = ActorCritic(3, 4, 2, ActorCriticConfig(actor_hidden=(8,), critic_hidden=(8,), init_noise_std=0.05,
                                                 max_noise_std=0.1))
    assert torch.allclose(low.std, torch.full((2,), 0.05))
    low.distribution(obs).log_prob(torch.ones(5, 2)).sum().backward()
    assert torch.all(low.log_std.grad != 0) and math.isclose(float(low.log_std[0].detach().exp()), 0.05, rel_tol=1e-6)
