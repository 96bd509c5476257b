"""trainer: PPO with Adversarial Motion Priors for stylized multi-skill bipedal walking.

Modules, one concept each: ``env`` (vectorised MuJoCo locomotion environments,
everything robot-specific from robot.toml), ``config`` (dataclass configs and
TOML loading), ``fit`` (the PPO + AMP training loop, checkpoints, resume),
``networks`` (MLPs and the asymmetric Gaussian actor-critic), ``ppo`` (rollout
storage, GAE, clipped PPO with a KL-adaptive learning rate), ``amp``
(skill-conditioned least-squares discriminator, gradient penalty, replay
buffer), ``rewards`` (style, task and total reward of Piseno et al.),
``normalizer`` (running observation statistics), ``checkpoint`` (atomic
checkpoint files), ``metrics``/``evaluate``/``export`` (the paper's metrics,
evaluation and policy export) and ``cli`` (the ``trainer`` command). Tensors are
batched torch tensors; every component takes its device explicitly and keeps
no global state.
"""

import motionkit as _motionkit  # noqa: F401,E402  (sets the headless OpenGL default before MuJoCo loads)
