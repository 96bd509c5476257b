"""Loading a trained policy for evaluation: the checkpoint's actor-critic, configuration, skills and dataset,
and the evaluation environment built from that configuration."""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

from motionkit.dataset import AmpDataset
from motionkit.errors import MotionkitError
from motionkit.robot import RobotSpec
from trainer import checkpoint
from trainer.config import TrainConfig
from trainer.data import amp_window, load_dataset
from trainer.env import LocomotionEnv
from trainer.algorithms.networks import ActorCritic


@dataclass
class LoadedPolicy:
    """A checkpoint's deterministic policy and what is needed to run it."""

    path: Path
    iteration: int
    robot: RobotSpec
    cfg: TrainConfig
    actor_critic: ActorCritic
    skill_names: list[str]
    trained_skills: list[int]  # skill ids the policy was trained on
    skill_obs: bool  # the policy observation ends with the skill one-hot
    obs_dim: int
    dataset_path: str | None


def checkpoint_file(path: str | Path) -> Path:
    """A checkpoint file, or a run directory's ``latest.pt``."""
    p = Path(path)
    return p / checkpoint.LATEST if p.is_dir() else p


def load_policy(path: str | Path) -> LoadedPolicy:
    """Read a ``trainer fit`` checkpoint (file or run directory) into a CPU policy; one-line errors."""
    if not checkpoint_file(path).is_file():
        raise MotionkitError("no checkpoint (a checkpoint file, or a run directory with latest.pt)", path)
    ck = checkpoint.load(path)
    if ck.get("format") != "trainer.checkpoint":
        raise MotionkitError("not a trainer checkpoint", checkpoint_file(path))
    cfg = TrainConfig.from_dict(ck["config"], "checkpoint")
    robot = RobotSpec.load(ck["robot"])
    ac = ActorCritic(int(ck["obs_dim"]), int(ck["value_obs_dim"]), int(ck["action_dim"]), cfg.policy)
    ac.load_state_dict(ck["ppo"]["actor_critic"])
    ac.eval()
    names = list(ck["skill_names"])
    if cfg.train.mode == "ss":
        name = cfg.train.single_skill or names[0]
        trained = [names.index(name)]
    else:
        trained = list(range(len(names)))
    ds_path = ck.get("dataset")
    if ds_path and not Path(ds_path).is_absolute():  # a packaged run (trainer ship): next to the checkpoint
        ds_path = str(checkpoint_file(path).parent / ds_path)
    return LoadedPolicy(path=checkpoint_file(path), iteration=int(ck["iteration"]), robot=robot, cfg=cfg,
                        actor_critic=ac, skill_names=names, trained_skills=trained,
                        skill_obs=cfg.train.mode != "ss", obs_dim=int(ck["obs_dim"]), dataset_path=ds_path)


def load_eval_dataset(policy: LoadedPolicy, dataset: str | Path | AmpDataset | None) -> AmpDataset:
    """The packed dataset for the reference motions: ``dataset`` or the one the checkpoint was trained on."""
    if isinstance(dataset, AmpDataset):
        ds = dataset
    else:
        path = dataset if dataset is not None else policy.dataset_path
        if path is None or not Path(path).is_file():
            raise MotionkitError(f"the checkpoint's dataset {path!r} is not available; pass --dataset DATASET.h5",
                                 policy.path)
        ds = load_dataset(path, policy.robot)
    if list(ds.skill_names) != policy.skill_names:
        raise MotionkitError(f"dataset skills {list(ds.skill_names)} differ from the checkpoint's "
                             f"{policy.skill_names}", ds.path)
    return amp_window(ds, policy.cfg.amp.history)  # the discriminator's window (amp.history) in the env


def make_env(policy: LoadedPolicy, ds: AmpDataset | None, num_envs: int, *, dr: bool, seed: int,
             skills: Sequence[int]) -> LocomotionEnv:
    """The checkpoint's environment for evaluation: no RSI, domain randomization only with ``dr``.

    ``ds`` gives the discriminator feature layout (irrelevant to the policy; default features without it).
    """
    cfg = copy.deepcopy(policy.cfg)
    cfg.env.rsi_prob = 0.0
    cfg.env.num_envs = num_envs
    cfg.domain_rand.enabled = bool(dr)
    env = LocomotionEnv(policy.robot, cfg.env, features=None if ds is None else ds.layout.names,
                        amp_history=3 if ds is None else ds.history, num_skills=len(policy.skill_names),
                        skills=list(skills), skill_obs=policy.skill_obs,
                        reference=_tracking_reference(cfg, ds, seed, policy), domain_rand=cfg.domain_rand,
                        seed=seed, device="cpu")
    if env.obs_dim != policy.obs_dim:
        raise MotionkitError(f"the environment's observation ({env.obs_dim}) differs from the checkpoint's "
                             f"({policy.obs_dim})", policy.path)
    return env


def _tracking_reference(cfg: TrainConfig, ds: AmpDataset | None, seed: int, policy: LoadedPolicy):
    """The dataset loader an env needs: MT's tracked clips (``env.reference_tracking``) or the skills'
    reference speeds (``env.target_vx_mode = "reference"``); else None."""
    if not (cfg.env.reference_tracking or cfg.env.target_vx_mode == "reference"):
        return None
    if ds is None:
        why = "tracks reference clips (MT)" if cfg.env.reference_tracking else "takes its target speeds from the references"
        raise MotionkitError(f"this policy {why}: it needs the dataset", policy.path)
    from motionkit.dataset import AmpLoader

    return AmpLoader(ds, seed=seed)


def method_label(policy: LoadedPolicy) -> str:
    """The paper's name of the method a checkpoint was trained with (rows of Table II / III).

    ``Ours`` (AMP, skill-conditioned policy and discriminator), ``NSCD``, ``SS-<skill>``, ``EC``, ``MT``.
    """
    t, method = policy.cfg.train, policy.cfg.reward.method
    if method in ("mt", "ec"):
        return method.upper()
    if t.mode == "nscd":
        return "NSCD"
    if t.mode == "ss":
        return "SS-" + (t.single_skill or policy.skill_names[policy.trained_skills[0]])
    return "Ours"

