"""AMP: rewards, discriminator loss terms, training on known distributions, replay buffer, normaliser."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from trainer.algorithms.amp import AMPConfig, AMPTrainer, Discriminator, ReplayBuffer, mismatched_conditions
from trainer.algorithms.normalizer import RunningMeanStd
from trainer.rewards import RewardConfig, RewardTable, style_reward, task_reward

torch.set_num_threads(1)

SMALL = (64, 64)


# --------------------------------------------------------------------------- rewards


def test_style_reward_exact_values() -> None:
    d = torch.tensor([1.0, -1.0, 3.0, 0.0, 2.0, -3.0, 5.0, 0.5])
    # 1 - 0.25 (d - 1)^2: 1, 1 - 1, 1 - 1, 1 - 0.25, 1 - 0.25, 1 - 4 -> 0, 1 - 4 -> 0, 1 - 0.0625
    expected = torch.tensor([1.0, 0.0, 0.0, 0.75, 0.75, 0.0, 0.0, 0.9375])
    torch.testing.assert_close(style_reward(d), expected, rtol=0, atol=0)


def test_task_and_total_reward_exact_values() -> None:
    target = torch.tensor([[1.0, 0.0]] * 5)
    v = torch.tensor([[1.0, 0.0], [0.7, 0.4], [0.4, 0.8], [-1.0, 0.0], [1.0, 0.6]])
    # ||v* - v||: 0, 0.5 (3-4-5), 1.0, 2.0, 0.6
    expected = torch.tensor([1.0, 0.5, 0.0, 0.0, 0.4])
    err = torch.linalg.vector_norm(target - v, dim=-1)
    torch.testing.assert_close(task_reward(err), expected)
    style = torch.tensor([1.0, 0.75, 0.0, 0.5, 0.25])
    # the paper's table (Eq. 8): 2 r_style + r_task
    info = {"velocity_error": err, "feet_contact": torch.tensor([True, False, True, False, True]),
            "power": torch.zeros(5), "regularization": {}, "skill": torch.zeros(5, dtype=torch.long)}
    table = RewardTable(RewardConfig(), robot_weight=1.0)
    r, parts = table.step(info)
    table.add_style(r, style)
    torch.testing.assert_close(r, torch.tensor([3.0, 2.0, 0.0, 1.0, 0.9]))
    torch.testing.assert_close(parts["task"], expected)
    cfg = RewardConfig()
    cfg.style.weight, cfg.task.weight = 1.0, 0.0
    r, _ = RewardTable(cfg, 1.0).step(info)
    RewardTable(cfg, 1.0).add_style(r, style)
    torch.testing.assert_close(r, style)
    cfg = RewardConfig()
    cfg.task.requires_contact = True  # Cassie, Eq. 7
    torch.testing.assert_close(RewardTable(cfg, 1.0).step(info)[1]["task"], torch.tensor([1.0, 0.0, 0.0, 0.0, 0.4]))



def test_air_time_term_and_its_start_iteration():
    """+w sum_feet (t_air - target) at touchdowns, per skill target; 0 before reward.air_time.start_iteration."""
    info = {"velocity_error": torch.zeros(3), "feet_contact": torch.ones(3, dtype=torch.bool),
            "power": torch.zeros(3), "regularization": {}, "skill": torch.tensor([0, 1, 1]),
            "air_time_at_touchdown": torch.tensor([[0.2, 0.0], [0.0, 0.0], [0.6, 0.3]])}
    cfg = RewardConfig()
    cfg.air_time.weight, cfg.air_time.start_iteration = 2.0, 100
    table = RewardTable(cfg, 1.0, air_time_target=torch.tensor([0.5, 0.4]))
    expected = torch.tensor([2 * (0.2 - 0.5), 0.0, 2 * ((0.6 - 0.4) + (0.3 - 0.4))])
    table.iteration = 99
    r_off, parts_off = table.step(info)
    torch.testing.assert_close(parts_off["air_time"], torch.zeros(3))
    table.iteration = 100
    r_on, parts_on = table.step(info)
    torch.testing.assert_close(parts_on["air_time"], expected)
    torch.testing.assert_close(r_on - r_off, expected)

# --------------------------------------------------------------------------- gradient penalty and regularisers


def test_gradient_penalty_of_linear_discriminator_is_weight_norm() -> None:
    """D(x, c) = w . [x, c] + b  =>  dD/dx = w_x for every sample, so mean ||grad||^2 = ||w_x||^2."""
    torch.manual_seed(0)
    disc = Discriminator(8, condition_dim=2, hidden=())
    w_x = disc.head.weight.detach()[0, :8].clone()
    x = torch.randn(32, 8) * 3.0
    c = torch.nn.functional.one_hot(torch.randint(0, 2, (32,)), 2).float()
    penalty, d = disc.gradient_penalty(x, c)
    torch.testing.assert_close(penalty, w_x.square().sum())
    torch.testing.assert_close(d, x @ w_x + c @ disc.head.weight.detach()[0, 8:] + disc.head.bias.detach())
    # The penalty is differentiable: d||w_x||^2 / dw_x = 2 w_x, and the one-hot weights get no gradient.
    penalty.backward()
    torch.testing.assert_close(disc.head.weight.grad[0, :8], 2.0 * w_x)
    torch.testing.assert_close(disc.head.weight.grad[0, 8:], torch.zeros(2))


def test_gradient_penalty_of_hand_built_elu_network() -> None:
    """D(x) = v . elu(W x + b) + c, so grad D = W^T (v * elu'(W x + b)) with elu'(z) = 1 (z > 0), e^z (z <= 0)."""
    W = np.array([[1.0, -2.0], [0.5, 1.5], [-1.0, 0.25]])
    b = np.array([0.1, -0.3, 0.2])
    v = np.array([2.0, -1.0, 0.5])
    x = np.array([[0.3, 0.4], [-1.0, 0.5], [2.0, -1.0], [-0.5, -0.5]])

    def elu_grad(z: np.ndarray) -> np.ndarray:
        return np.where(z > 0, 1.0, np.exp(z))

    z = x @ W.T + b
    assert (z > 0).any() and (z < 0).any()  # both branches of ELU are exercised
    grads = (v * elu_grad(z)) @ W
    expected = np.mean(np.sum(grads**2, axis=1))

    disc = Discriminator(2, hidden=(3,), activation="elu").double()
    with torch.no_grad():
        disc.trunk[0].weight.copy_(torch.from_numpy(W))
        disc.trunk[0].bias.copy_(torch.from_numpy(b))
        disc.head.weight.copy_(torch.from_numpy(v)[None])
        disc.head.bias.fill_(-0.7)
    penalty, d = disc.gradient_penalty(torch.from_numpy(x))
    assert penalty.item() == pytest.approx(expected, rel=1e-12)
    elu = np.where(z > 0, z, np.expm1(z))
    np.testing.assert_allclose(d.detach().numpy(), elu @ v - 0.7, rtol=1e-12)


def test_update_reports_loss_terms_of_a_known_discriminator() -> None:
    """On a linear D the reported gp is w_gp ||w_x||^2 and logit_reg is w_logit ||w||^2 (weights before the step)."""
    torch.manual_seed(0)
    cfg = AMPConfig(hidden=(), grad_penalty_weight=7.0, logit_reg_weight=0.01)
    trainer = AMPTrainer(6, num_skills=3, cfg=cfg)
    w = trainer.discriminator.head.weight.detach().clone()[0]
    ref, pol = torch.randn(50, 6) + 1.0, torch.randn(70, 6)
    ref_c = torch.nn.functional.one_hot(torch.randint(0, 3, (50,)), 3).float()
    pol_c = torch.nn.functional.one_hot(torch.randint(0, 3, (70,)), 3).float()
    stats = trainer.update(ref, pol, ref_c, pol_c)
    assert stats["grad_norm_sq"] == pytest.approx(w[:6].square().sum().item(), rel=1e-5)
    assert stats["gp"] == pytest.approx(7.0 * w[:6].square().sum().item(), rel=1e-5)
    assert stats["logit_reg"] == pytest.approx(0.01 * w.square().sum().item(), rel=1e-5)
    assert stats["loss"] == pytest.approx(stats["lsgan_loss"] + stats["gp"] + stats["logit_reg"], rel=1e-5)
    # The shared normaliser saw both batches.
    both = torch.cat([ref, pol]).double()
    assert trainer.normalizer.count.item() == 120
    torch.testing.assert_close(trainer.normalizer.mean, both.mean(0))


def test_weight_decay_on_trunk_only() -> None:
    trainer = AMPTrainer(4, cfg=AMPConfig(hidden=SMALL, weight_decay=5e-4))
    trunk_group, head_group = trainer.optimizer.param_groups
    disc = trainer.discriminator
    assert trunk_group["weight_decay"] == 5e-4 and head_group["weight_decay"] == 0.0
    assert {id(p) for p in trunk_group["params"]} == {id(p) for p in disc.trunk.parameters()}
    assert {id(p) for p in head_group["params"]} == {id(p) for p in disc.head.parameters()}
    assert all(g["lr"] == 1e-3 for g in trainer.optimizer.param_groups)
    # Paper-sized default.
    default = Discriminator(10)
    assert [m.out_features for m in default.trunk if isinstance(m, torch.nn.Linear)] == [1024, 1024, 512]


def test_checkpoint_roundtrip_keeps_normalizer_and_scores() -> None:
    torch.manual_seed(0)
    trainer = AMPTrainer(5, num_skills=2, cfg=AMPConfig(hidden=(16,)))
    c = torch.nn.functional.one_hot(torch.randint(0, 2, (40,)), 2).float()
    trainer.update(torch.randn(40, 5) * 3 + 1, torch.randn(40, 5), c, c)
    other = AMPTrainer(5, num_skills=2, cfg=AMPConfig(hidden=(16,)))
    other.load_state_dict(trainer.state_dict())
    x = torch.randn(7, 5)
    torch.testing.assert_close(other.discriminate(x, c[:7]), trainer.discriminate(x, c[:7]))
    with pytest.raises(ValueError):  # a conditioned discriminator needs its one-hot
        trainer.discriminate(x)


# --------------------------------------------------------------------------- learning known distributions


def _bayes_lsgan_mean(delta_mean: torch.Tensor, n: int = 200_000) -> float:
    """E_ref[D*] of the least-squares optimum D* = (p - q) / (p + q) = tanh(LLR / 2) for N(mu_p, I) vs N(mu_q, I)."""
    g = torch.Generator().manual_seed(7)
    dist2 = delta_mean.square().sum()
    llr = dist2 / 2 + dist2.sqrt() * torch.randn(n, generator=g, dtype=torch.float64)
    return torch.tanh(llr / 2).mean().item()


def test_discriminator_separates_two_gaussians() -> None:
    torch.manual_seed(0)
    dim, batch = 8, 256
    shift = torch.full((dim,), 2.0)
    trainer = AMPTrainer(dim, cfg=AMPConfig(hidden=SMALL))
    for _ in range(400):
        stats = trainer.update(torch.randn(batch, dim), torch.randn(batch, dim) + shift)
    assert all(math.isfinite(v) for v in stats.values())

    ref, pol = torch.randn(4000, dim), torch.randn(4000, dim) + shift
    d_ref, d_pol = trainer.discriminate(ref), trainer.discriminate(pol)
    # Bayes accuracy Phi(||mu||/2) = Phi(sqrt(8)) = 0.9977; the optimal D has mean +-0.99.
    assert (d_ref > 0).float().mean() > 0.9 and (d_pol < 0).float().mean() > 0.9
    optimum = _bayes_lsgan_mean(shift.double())
    assert optimum > 0.98
    # Regularisers (gradient penalty, logit and weight decay) shrink D towards 0: allow 0.25 off the optimum.
    assert d_ref.mean() > optimum - 0.25 and d_pol.mean() < -(optimum - 0.25)
    torch.testing.assert_close(trainer.style_reward(ref), style_reward(d_ref))
    # Reference samples earn more style reward than policy samples.
    assert trainer.style_reward(ref).mean() > 0.8 > 0.2 > trainer.style_reward(pol).mean()


def _train_conditional(mismatch: bool, steps: int = 1000) -> AMPTrainer:
    """Skill A reference ~ N(0, I), skill B reference ~ N(2, I); policy samples ~ N(-2, I) under both skills."""
    torch.manual_seed(1)
    dim, n = 8, 128
    cfg = AMPConfig(hidden=SMALL, mismatched_negatives=mismatch)
    trainer = AMPTrainer(dim, num_skills=2, cfg=cfg)
    e_a, e_b = torch.tensor([1.0, 0.0]), torch.tensor([0.0, 1.0])
    ref_c = torch.cat([e_a.expand(n, 2), e_b.expand(n, 2)])
    for _ in range(steps):
        ref = torch.cat([torch.randn(n, dim), torch.randn(n, dim) + 2.0])
        pol = torch.randn(2 * n, dim) - 2.0
        trainer.update(ref, pol, ref_c, ref_c)
    return trainer


def test_mismatched_skill_negatives_make_the_discriminator_skill_specific() -> None:
    dim, n = 8, 2000
    e_a, e_b = torch.tensor([[1.0, 0.0]]).expand(n, 2), torch.tensor([[0.0, 1.0]]).expand(n, 2)
    x_a, x_b, x_pol = torch.randn(n, dim), torch.randn(n, dim) + 2.0, torch.randn(n, dim) - 2.0

    with_mismatch = _train_conditional(mismatch=True)
    d = with_mismatch.discriminate
    assert d(x_a, e_a).mean() > 0.5 and d(x_b, e_b).mean() > 0.5  # matching skill: reference-like
    assert d(x_pol, e_a).mean() < -0.5 and d(x_pol, e_b).mean() < -0.5
    # Skill A's motion under skill B's one-hot: optimal D = (p_B - q_B) / (p_B + q_B) with q_B containing the
    # mismatched A windows, whose density dominates at x ~ N(0, I): D* ~ -1. Likewise B under A.
    # (The Bayes error of A vs B windows is ~0.3%; the regularisers smooth D, so ask for 85% below 0.)
    assert d(x_a, e_b).mean() < -0.5 and (d(x_a, e_b) < 0).float().mean() > 0.85
    assert d(x_b, e_a).mean() < -0.5 and (d(x_b, e_a) < 0).float().mean() > 0.85

    # Without them, for skill B the optimum at x ~ N(0, I) is tanh(LLR/2) of N(2, I) vs N(-2, I): the LLR
    # 4 sum(x) is symmetric around 0, so E[D*] = 0, and nothing in the data asks the network to score A
    # windows low under B: its score for them is well above the mismatch-trained one.
    without = _train_conditional(mismatch=False)
    assert without.discriminate(x_a, e_b).mean() > d(x_a, e_b).mean() + 0.5


def test_mismatched_conditions_are_other_skills_uniformly() -> None:
    torch.manual_seed(0)
    skills = torch.randint(0, 3, (30_000,))
    cond = torch.nn.functional.one_hot(skills, 3).float()
    wrong = mismatched_conditions(cond)
    assert torch.all(wrong.sum(-1) == 1) and torch.all((wrong * cond).sum(-1) == 0)
    # Given skill 0, skills 1 and 2 each with probability 1/2.
    share = wrong[skills == 0, 1].mean().item()
    assert share == pytest.approx(0.5, abs=0.02)
    with pytest.raises(ValueError):
        AMPTrainer(4, num_skills=1, cfg=AMPConfig(hidden=SMALL, mismatched_negatives=True))


# --------------------------------------------------------------------------- replay buffer


def test_replay_buffer_wraps_around() -> None:
    buf = ReplayBuffer(capacity=5, feature_dim=2, condition_dim=1)

    def rows(*ids: int) -> tuple[torch.Tensor, torch.Tensor]:
        ids_t = torch.tensor(ids, dtype=torch.float32)
        return torch.stack([ids_t, -ids_t], 1), ids_t[:, None] * 10

    buf.insert(*rows(0, 1, 2))
    assert len(buf) == 3 and buf.ptr == 3
    buf.insert(*rows(3, 4, 5, 6))  # 5 and 6 overwrite rows 0 and 1
    assert len(buf) == 5 and buf.ptr == 2
    assert buf.features[:, 0].tolist() == [5, 6, 2, 3, 4]
    assert buf.condition[:, 0].tolist() == [50, 60, 20, 30, 40]
    buf.insert(*rows(10, 11, 12, 13, 14, 15, 16))  # larger than capacity: the last 5 stay, in ring order
    assert buf.ptr == (2 + 7) % 5 and len(buf) == 5
    assert buf.features[:, 0].tolist() == [13, 14, 15, 16, 12]

    feats, cond = buf.sample(5000, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(feats[:, 1], -feats[:, 0])  # rows stay intact
    torch.testing.assert_close(cond[:, 0], feats[:, 0] * 10)  # conditions stay with their features
    counts = torch.bincount(feats[:, 0].long() - 12, minlength=5)
    assert counts.sum() == 5000 and torch.all((counts - 1000).abs() < 150)  # uniform: sd 28 per count


def test_replay_buffer_samples_only_filled_rows() -> None:
    buf = ReplayBuffer(capacity=100, feature_dim=1)
    with pytest.raises(RuntimeError):
        buf.sample(1)
    buf.insert(torch.tensor([[1.0], [2.0], [3.0]]))
    feats, cond = buf.sample(1000)
    assert cond is None and set(feats[:, 0].tolist()) == {1.0, 2.0, 3.0}
    with pytest.raises(ValueError):
        buf.insert(torch.zeros(1, 1), torch.zeros(1, 1))


# --------------------------------------------------------------------------- normaliser


def test_normalizer_matches_numpy_over_a_stream() -> None:
    rng = np.random.default_rng(0)
    rms = RunningMeanStd((3, 2), eps=1e-8, clip=None)
    chunks = []
    for size in [1, 7, 1, 300, 2, 64, 1000, 5]:
        x = rng.normal(loc=[[1000.0, -3.0]] * 3, scale=[[0.01, 5.0]] * 3, size=(size, 3, 2))
        chunks.append(x)
        rms.update(torch.from_numpy(x).float())
    all_x = np.concatenate(chunks).astype(np.float32).astype(np.float64)
    np.testing.assert_allclose(rms.mean.numpy(), all_x.mean(0), rtol=1e-12)
    np.testing.assert_allclose(rms.var.numpy(), all_x.var(0), rtol=1e-9)
    assert rms.count.item() == len(all_x)

    x = torch.from_numpy(all_x[:10])
    expected = (all_x[:10] - all_x.mean(0)) / np.sqrt(all_x.var(0) + 1e-8)
    np.testing.assert_allclose(rms.normalize(x).numpy(), expected, rtol=1e-8, atol=1e-10)
    assert rms.normalize(x.float()).dtype == torch.float32


def test_normalizer_clip_and_constant_features() -> None:
    rms = RunningMeanStd(2, clip=5.0)
    rms.update(torch.tensor([[0.0, 3.0], [2.0, 3.0]]))  # mean (1, 3), var (1, 0)
    out = rms.normalize(torch.tensor([[1.5, 3.0], [100.0, 3.0], [-100.0, 4.0]]))
    torch.testing.assert_close(out[0], torch.tensor([0.5, 0.0]), atol=1e-6, rtol=0)
    torch.testing.assert_close(out[1:], torch.tensor([[5.0, 0.0], [-5.0, 5.0]]))
