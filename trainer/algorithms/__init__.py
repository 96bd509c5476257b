"""The learning algorithms, written against tensors only (no environment): ``ppo`` (rollout storage, GAE,
clipped PPO with a KL-adaptive learning rate), ``amp`` (skill-conditioned least-squares discriminator,
gradient penalty, replay buffer), ``networks`` (MLPs and the asymmetric Gaussian actor-critic),
``normalizer`` (running observation statistics) and ``distributed`` (data-parallel ranks)."""
