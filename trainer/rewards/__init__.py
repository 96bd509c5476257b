"""The reward, as data: kernels of the raw measurements (:mod:`.kernels`), the term tables of the
configuration's ``[reward]`` section (:mod:`.terms`) and the one object that turns an environment step's
measurements into the reward and its per-term breakdown (:mod:`.table`)."""

from trainer.rewards.kernels import (  # noqa: F401
    contact_force_error, exp_kernel, mechanical_power, style_reward, support_share, task_reward,
)
from trainer.rewards.table import RewardTable  # noqa: F401
from trainer.rewards.terms import (  # noqa: F401
    REGULARIZATION_TERMS, TRACKING_TERMS, RewardConfig,
)
