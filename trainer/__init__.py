"""trainer: PPO with Adversarial Motion Priors for stylized multi-skill bipedal walking.

The package's parts, one a folder: ``env`` (vectorised MuJoCo locomotion environments: model, stepping,
observations, terminations, resets; motion tracking and domain randomization as components; everything
robot-specific from robot.toml), ``backends`` (physics: MuJoCo C or MuJoCo Warp, and the one array
adaptor), ``rewards`` (the reward as data: kernels, the ``[reward]`` term tables, the reward table and its
breakdown), ``algorithms`` (``ppo``, ``amp``, ``networks``, ``normalizer``, ``distributed``),
``evaluation`` (policy loading, the one rollout loop, the paper's metrics, summaries, reports, schedules,
recordings) and ``export`` (ONNX / TorchScript with a sidecar; ``ship``). Beside them: ``config`` (typed
configuration, TOML with ``extends``), ``fit`` (the training loop, checkpoints, resume), ``data``
(dataset checks), ``checkpoint`` and ``cli`` (the ``trainer`` command). Tensors are batched torch tensors;
every component takes its device explicitly and keeps no global state.
"""

import motionkit as _motionkit  # noqa: F401,E402  (sets the headless OpenGL default before MuJoCo loads)
