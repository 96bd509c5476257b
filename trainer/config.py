"""Training configuration: typed sections, TOML files with ``extends``, and ``--set key=value`` overrides.

A configuration is one :class:`TrainConfig` made of sections::

    [env]           EnvConfig         environment: control, observations, episodes, commands, RSI
    [domain_rand]   DomainRandConfig  domain randomization (SPEC 6), off by default
    [policy]        ActorCriticConfig trainer.algorithms.networks (actor/critic sizes, init std)
    [ppo]           PPOConfig         trainer.algorithms.ppo
    [amp]           AMPConfig         trainer.algorithms.amp (discriminator)
    [reward]        RewardConfig      trainer.rewards: one table per reward term (weight, kernel parameters)
    [train]         RunConfig         the loop: iterations, modes, logging, checkpoints

Resolution order (later wins): dataclass defaults, the ``--config`` file and the
files it ``extends`` (a name like ``"paper"`` means ``trainer/configs/paper.toml``),
``trainer/configs/<robot>.toml`` if it exists (robot-specific trainer settings
only, e.g. Cassie's contact-gated task reward), then ``--set`` overrides
(``ppo.learning_rate=3e-4``, ``policy.actor_hidden=[256,256]``, ``reward.task.weight=1``,
values parsed as TOML, bare words as strings). Unknown keys are an error. The resolved
configuration is stored in every checkpoint and in ``RUN/config.toml``.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from motionkit.errors import ConfigError
from motionkit.typed_config import apply_table, read_toml, to_dict, toml_table
from trainer.algorithms.amp import AMPConfig
from trainer.algorithms.networks import ActorCriticConfig
from trainer.config_legacy import reward_tables as legacy_reward_tables
from trainer.algorithms.ppo import PPOConfig
from trainer.rewards.terms import RewardConfig

CONFIG_DIR = Path(__file__).resolve().parent / "configs"


@dataclass
class EnvConfig:
    """The locomotion environment (trainer/env.py). Robot-specific numbers come from robot.toml."""

    num_envs: int = 4096  # parallel environments
    episode_length_s: float = 20.0  # 600 control steps at 30 Hz
    # actions: joint position offsets from the nominal pose
    action_scale: float = 0.25  # rad per unit action
    action_clip: float = 4.0  # raw actions are clipped to +-this before scaling (and in the obs)
    action_filter_alpha: float = 0.6  # first-order low-pass: target = a * new + (1 - a) * previous target
    # observations
    obs_history: int = 10  # control steps in the policy/value history, current included
    base_orientation: Literal["quat_heading", "quat_world", "gravity"] = "quat_heading"  # quat_heading (yaw removed) | quat_world | gravity
    # commands
    target_vx: tuple[float, float] = (0.5, 1.5)  # m/s, uniform, robot frame
    target_vy: tuple[float, float] = (0.0, 0.0)
    # "uniform": v*_x ~ U[target_vx] whatever the skill (the paper). "reference": v*_x ~ U[target_vx_factor] x
    # the skill's mean reference speed (from the dataset), so no skill is asked for a speed its clips never show
    target_vx_mode: Literal["uniform", "reference"] = "uniform"
    target_vx_factor: tuple[float, float] = (0.8, 1.2)
    # initial states
    rsi_prob: float = 0.1  # reference state initialisation probability
    random_heading: bool = True  # random yaw at every reset (RSI and nominal)
    # MT baseline: a phase-indexed reference clip per env (looped); the next step's reference joint positions
    # (minus nominal) are appended to policy and value observations; info["tracking"] has the MT reward terms
    reference_tracking: bool = False
    # stepping
    threads: int = 2  # physics threads (mujoco backend)
    backend: Literal["mujoco", "warp"] = "mujoco"  # physics: mujoco (MuJoCo C, host) | warp (MuJoCo Warp on train.device; the [warp] extra)
    physics_check: bool = True  # raise PhysicsError on MuJoCo warnings / non-finite state


@dataclass
class DomainRandConfig:
    """Domain randomization (Table I of the paper, G1 only there). Ranges are uniform [lo, hi]."""

    enabled: bool = False  # off: no randomization at all (no noise, pushes or delay either)
    floor_friction: tuple[float, float] = (0.4, 1.2)  # sliding friction of every geom (floor and robot)
    link_mass_scale: tuple[float, float] = (0.8, 1.2)  # every robot body's mass (and inertia) x U
    root_mass_add: tuple[float, float] = (-1.0, 1.0)  # kg added to the root body ("pelvis mass")
    frictionloss_scale: tuple[float, float] = (0.8, 1.2)  # joint friction loss x U
    armature_scale: tuple[float, float] = (0.8, 1.2)  # joint armature x U
    push_velocity: tuple[float, float] = (-0.5, 0.5)  # m/s added to the root's x and y velocity
    push_interval_s: tuple[float, float] = (5.0, 10.0)  # time between pushes
    action_delay_s: tuple[float, float] = (0.0, 0.05)  # per-episode delay of the PD target
    noise_joint_pos: float = 0.05  # rad, uniform +-, policy observation only
    noise_joint_vel: float = 0.5  # rad/s
    noise_orientation: float = 0.05  # added to quaternion / gravity components (then renormalised)


@dataclass
class RunConfig:
    """The PPO + AMP loop (trainer/fit.py)."""

    iterations: int = 30_000
    seed: int = 0
    device: str = "cpu"
    mode: Literal["multi", "nscd", "ss"] = "multi"  # multi (skill-conditioned policy and D) | nscd (D unconditioned) | ss (one skill)
    single_skill: str = ""  # skill name for mode = "ss" (default: the dataset's first skill)
    disc_batch_size: int = 4096  # reference and policy windows per discriminator update
    disc_updates: int = 0  # discriminator updates per iteration; 0 = ppo.num_learning_epochs * ppo.num_mini_batches
    disc_warmup_iterations: int = 0  # iterations with style reward 0 while D trains
    torch_threads: int = 1
    rollout_dtype: Literal["float32", "bfloat16"] = "float32"  # float32 | bfloat16: rollout inference with bf16 copies of actor and critic (CPU AMX)
    checkpoint_every: int = 100  # iterations; the last checkpoint is also kept as latest.pt
    keep_checkpoints: int = 3  # numbered checkpoints kept besides latest.pt
    log_every: int = 1  # console line every N iterations
    max_wall_s: float = 0.0  # stop (with a checkpoint) after this much wall time; 0 = no limit


@dataclass
class TrainConfig:
    env: EnvConfig = field(default_factory=EnvConfig)
    domain_rand: DomainRandConfig = field(default_factory=DomainRandConfig)
    policy: ActorCriticConfig = field(default_factory=ActorCriticConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    amp: AMPConfig = field(default_factory=AMPConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    train: RunConfig = field(default_factory=RunConfig)

    def to_dict(self) -> dict[str, Any]:
        return {s: to_dict(getattr(self, s)) for s in SECTIONS}

    def to_toml(self) -> str:
        lines: list[str] = []
        for s, values in self.to_dict().items():
            toml_table(s, values, lines)
        return "\n".join(lines)

    @classmethod
    def from_dict(cls, raw: dict[str, Any], where: str = "config") -> "TrainConfig":
        cfg = cls()
        apply_dict(cfg, raw, where)
        return cfg


SECTIONS = ("env", "domain_rand", "policy", "ppo", "amp", "reward", "train")


def apply_dict(cfg: TrainConfig, raw: dict[str, Any], where: str = "config") -> None:
    """Write ``{section: {key: value}}`` into ``cfg``, checking section and key names and types.

    A configuration written before the ``[reward]`` section (``train.w_style``, positional
    ``train.reg_weights`` / ``train.mt_weights``, ``env.task_reward_requires_contact``) is read as the
    equivalent reward table (:func:`trainer.config_legacy.reward_tables`)."""
    for section, values in legacy_reward_tables(raw).items():
        if section in ("extends", "robots"):
            continue
        if section not in SECTIONS:
            raise ConfigError(f"unknown section [{section}] (known: {', '.join(SECTIONS)})", where)
        if not isinstance(values, dict):
            raise ConfigError(f"[{section}] must be a table", where)
        apply_table(getattr(cfg, section), values, where, section)


def config_path(name_or_path: str | Path) -> Path:
    """A config file: a path, or a name of ``trainer/configs/<name>.toml``."""
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.is_file():
        return p
    cand = CONFIG_DIR / f"{name_or_path}.toml" if p.suffix != ".toml" else CONFIG_DIR / p.name
    if cand.is_file():
        return cand
    known = ", ".join(sorted(q.stem for q in CONFIG_DIR.glob("*.toml")))
    raise ConfigError(f"config '{name_or_path}' not found (a path, or one of: {known})")


def load_raw(name_or_path: str | Path, _seen: tuple[Path, ...] = ()) -> list[tuple[Path, dict[str, Any]]]:
    """The file and the chain it ``extends``, base first: ``[(path, dict), ...]``."""
    path = config_path(name_or_path).resolve()
    if path in _seen:
        raise ConfigError("circular 'extends'", path)
    raw = read_toml(path)
    chain: list[tuple[Path, dict[str, Any]]] = []
    base = raw.get("extends")
    if base is not None:
        if not isinstance(base, str):
            raise ConfigError("'extends' must be a config name or path", path)
        base_path = (path.parent / base) if base.endswith(".toml") else base
        chain = load_raw(base_path, _seen + (path,))
    chain.append((path, raw))
    return chain


def parse_override(text: str) -> tuple[str, str, Any]:
    """``section.key=value`` -> ``(section, key, value)``; the value is TOML, or a bare string."""
    if "=" not in text:
        raise ConfigError(f"--set expects section.key=value, got '{text}'")
    key, value_text = text.split("=", 1)
    key = key.strip()
    if key.count(".") < 1:
        raise ConfigError(f"--set key must be section.key (e.g. ppo.learning_rate), got '{key}'")
    section, name = key.split(".", 1)
    try:
        value = tomllib.loads(f"v = {value_text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = value_text.strip()
    return section, name, value


def override_dict(section: str, key: str, value: Any) -> dict[str, Any]:
    """``("reward", "task.weight", 1)`` -> ``{"reward": {"task": {"weight": 1}}}``."""
    *tables, last = key.split(".")
    inner: dict[str, Any] = {last: value}
    for t in reversed(tables):
        inner = {t: inner}
    return {section: inner}


def resolve(
    config: str | Path | None = "paper",
    robot: str | None = None,
    overrides: list[str] | tuple[str, ...] = (),
) -> TrainConfig:
    """Defaults <- config chain <- trainer/configs/<robot>.toml <- overrides."""
    cfg = TrainConfig()
    if config is not None:
        for path, raw in load_raw(config):
            apply_dict(cfg, raw, str(path))
            per_robot = raw.get("robots", {})  # [robots.<name>.<section>]: this file's settings for one robot
            if not isinstance(per_robot, dict) or not all(isinstance(v, dict) for v in per_robot.values()):
                raise ConfigError("[robots] must hold tables [robots.<robot>.<section>]", path)
            if robot is not None and robot in per_robot:
                apply_dict(cfg, per_robot[robot], f"{path} [robots.{robot}]")
    if robot is not None:
        rp = CONFIG_DIR / f"{robot}.toml"
        if rp.is_file():
            apply_dict(cfg, read_toml(rp), str(rp))
    for text in overrides:
        section, name, value = parse_override(text)
        apply_dict(cfg, override_dict(section, name, value), f"--set {text}")
    validate(cfg)
    return cfg


def validate(cfg: TrainConfig) -> None:
    """Cross-field checks; each problem is one ConfigError line."""
    e, t, d = cfg.env, cfg.train, cfg.domain_rand
    if not 0.0 < e.action_filter_alpha <= 1.0:
        raise ConfigError("env.action_filter_alpha must be in (0, 1]")
    if e.obs_history < 1 or e.num_envs < 1 or e.threads < 1:
        raise ConfigError("env.obs_history, env.num_envs and env.threads must be >= 1")
    if not 0.0 <= e.rsi_prob <= 1.0:
        raise ConfigError("env.rsi_prob must be in [0, 1]")
    for name in ("target_vx", "target_vy", "target_vx_factor"):
        lo_hi = getattr(e, name)
        if len(lo_hi) != 2 or lo_hi[0] > lo_hi[1]:
            raise ConfigError(f"env.{name} must be [lo, hi] with lo <= hi")
    for f in dataclasses.fields(d):
        v = getattr(d, f.name)
        if isinstance(v, tuple) and (len(v) != 2 or v[0] > v[1]):
            raise ConfigError(f"domain_rand.{f.name} must be [lo, hi] with lo <= hi")
    if cfg.reward.uses_tracking and not e.reference_tracking:
        raise ConfigError("reward.tracking terms (the MT baseline) need env.reference_tracking = true")
    if e.backend == "warp" and cfg.reward.tracking.contact_force.weight:
        raise ConfigError("reward.tracking.contact_force needs the feet's contact forces, which MuJoCo Warp's contact "
                          "sensors do not report (zeros in mujoco-warp 4.0.0): set its weight to 0 on the warp backend")
    for key, v in leaves("reward", to_dict(cfg.reward)):
        if isinstance(v, float) and not (math.isfinite(v) and v >= 0):
            raise ConfigError(f"{key} must be a finite number >= 0 (the energy weight is that of a penalty), "
                              f"not {v!r}")
    if cfg.amp.mismatched_negatives and t.mode != "multi":
        raise ConfigError("amp.mismatched_negatives needs train.mode = 'multi' (a skill-conditioned discriminator)")
    if min(cfg.amp.history, cfg.amp.restart_iteration, cfg.amp.restart_history) < 0:
        raise ConfigError("amp.history, amp.restart_iteration and amp.restart_history must be >= 0")
    if t.iterations < 0 or t.checkpoint_every < 1 or t.disc_batch_size < 1:
        raise ConfigError("train.iterations >= 0, train.checkpoint_every >= 1 and train.disc_batch_size >= 1 needed")
    if cfg.ppo.num_steps_per_env < 1:
        raise ConfigError("ppo.num_steps_per_env must be >= 1")
    if (cfg.ppo.num_steps_per_env * e.num_envs) < cfg.ppo.num_mini_batches:
        raise ConfigError("ppo.num_mini_batches exceeds the rollout size (num_envs * num_steps_per_env)")
    _validate_numbers(cfg)


def leaves(prefix: str, d: dict[str, Any]):
    """``(dotted key, value)`` of every non-table value of a nested dict."""
    for k, v in d.items():
        if isinstance(v, dict):
            yield from leaves(f"{prefix}.{k}", v)
        else:
            yield f"{prefix}.{k}", v


def _validate_numbers(cfg: TrainConfig) -> None:
    """Ranges of the optimisation settings, and no NaN anywhere; each problem one ConfigError line."""
    for s in SECTIONS:
        for key, v in leaves(s, to_dict(getattr(cfg, s))):
            vals = v if isinstance(v, list) else (v,)
            if any(isinstance(x, float) and math.isnan(x) for x in vals):
                raise ConfigError(f"{key} is nan")
    p, a, t = cfg.ppo, cfg.amp, cfg.train

    def need(ok: bool, text: str) -> None:
        if not ok:
            raise ConfigError(text)

    def positive(name: str, v: float) -> None:
        need(math.isfinite(v) and v > 0, f"{name} must be a finite number > 0, not {v!r}")

    need(p.num_mini_batches >= 1 and p.num_learning_epochs >= 1,
         f"ppo.num_mini_batches and ppo.num_learning_epochs must be >= 1 (got {p.num_mini_batches}, "
         f"{p.num_learning_epochs})")
    for name in ("learning_rate", "lr_min", "lr_max", "desired_kl", "clip_param"):
        positive(f"ppo.{name}", getattr(p, name))
    need(p.lr_min <= p.lr_max, f"ppo.lr_min ({p.lr_min:g}) must be <= ppo.lr_max ({p.lr_max:g})")
    need(0.0 < p.gamma <= 1.0, f"ppo.gamma (discount) must be in (0, 1], not {p.gamma!r}")
    need(0.0 <= p.lam <= 1.0, f"ppo.lam (GAE lambda) must be in [0, 1], not {p.lam!r}")
    for name in ("value_loss_coef", "entropy_coef"):
        v = getattr(p, name)
        need(math.isfinite(v) and v >= 0, f"ppo.{name} must be a finite number >= 0, not {v!r}")
    if p.max_grad_norm is not None:
        positive("ppo.max_grad_norm", p.max_grad_norm)
    positive("amp.learning_rate", a.learning_rate)
    need(all(0.0 <= b < 1.0 for b in a.betas) and len(a.betas) == 2, f"amp.betas must be two numbers in [0, 1), "
                                                                      f"not {list(a.betas)}")
    for name in ("grad_penalty_weight", "logit_reg_weight", "weight_decay", "mismatch_weight"):
        v = getattr(a, name)
        need(math.isfinite(v) and v >= 0, f"amp.{name} must be a finite number >= 0, not {v!r}")
    if a.max_grad_norm is not None:
        positive("amp.max_grad_norm", a.max_grad_norm)
    need(a.replay_capacity >= 1, "amp.replay_capacity must be >= 1")
    need(all(h >= 1 for h in (*cfg.policy.actor_hidden, *cfg.policy.critic_hidden, *a.hidden)),
         "hidden layer sizes (policy.actor_hidden, policy.critic_hidden, amp.hidden) must be >= 1")
    positive("policy.init_noise_std", cfg.policy.init_noise_std)
    need(math.isfinite(cfg.policy.max_noise_std) and cfg.policy.max_noise_std >= 0,
         f"policy.max_noise_std must be a finite number >= 0 (0: no bound), not {cfg.policy.max_noise_std!r}")
    need(t.disc_updates >= 0 and t.torch_threads >= 1 and t.keep_checkpoints >= 1 and t.log_every >= 1,
         "train.disc_updates >= 0, train.torch_threads, train.keep_checkpoints and train.log_every >= 1 needed")
    need(t.max_wall_s >= 0, "train.max_wall_s must be >= 0 (0 = no limit)")
    need(cfg.env.episode_length_s > 0 and math.isfinite(cfg.env.episode_length_s),
         "env.episode_length_s must be a finite number > 0")
    positive("env.action_scale", cfg.env.action_scale)
    need(cfg.reward.air_time.start_iteration >= 0, "reward.air_time.start_iteration must be >= 0")
