"""``trainer eval``: the paper's evaluation of trained checkpoints (Piseno et al., IV-C, V; SPEC 8).

For every checkpoint: the policy (mean action, ``act_inference``, with its
observation normaliser) runs in the environment built from the checkpoint's own
configuration, ``episodes`` episodes per skill in one batch (one simulation per
episode), each from the nominal pose (no reference state initialisation) with
the configuration's random heading and a target velocity drawn from
``env.target_vx`` / ``env.target_vy`` (U[0.5, 1.5] x {0} m/s). An episode ends
when the environment terminates it (fall) or after ``env.episode_length_s``
(600 steps): the latter is a success. Recorded after every control step while
the episode runs (the terminating step, a fallen state, is not recorded):
actuated joint positions and velocities, motor torques (``actuator_force`` of
the PD servos, N m), base xy velocity in the heading frame, foot contacts.

Per skill (metrics in :mod:`trainer.metrics`): pose error against the skill's
reference clips (actuated joint positions of the dataset's clips), energy,
target-velocity RMSE, success rate, mean episode length. Table II statistics
(pose error, energy, velocity RMSE) use the successful episodes (as the paper
states); the same numbers over all episodes are in ``all_episodes``. With
``dr`` the evaluation is repeated with the configuration's domain
randomization enabled (Sim-DR: Table III). The mode-collapse matrix compares
each skill's policy motion with every skill's reference (Fig. 5).

Several checkpoints (seeds) give mean and standard deviation (sample std,
ddof = 1; 0 for one run) of every number. Outputs, all written atomically:
``OUT/eval.json``, ``OUT/eval.md`` (Tables II and III, episode lengths, the
collapse matrix) and ``OUT/collapse.png`` (heatmap).
"""

from __future__ import annotations

import copy
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import mujoco
import numpy as np
import torch

from motionkit.dataset import AmpDataset
from motionkit.errors import MotionkitError
from motionkit.fileio import atomic_output
from motionkit.robot import RobotSpec
from trainer import checkpoint, metrics
from trainer.config import TrainConfig
from trainer.env import LocomotionEnv, PhysicsError
from trainer.networks import ActorCritic

EVAL_FORMAT = "trainer.eval"
EVAL_VERSION = 1
OUTPUT_FILES = ("eval.json", "eval.md", "collapse.png")


# --------------------------------------------------------------------------- loading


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
    from trainer.fit import load_dataset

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
    return ds


def reference_clips(ds: AmpDataset, joints: Sequence[str]) -> list[list[np.ndarray]]:
    """Per skill, the ``(R, J)`` joint positions of each of its clips (``joints`` by name, e.g. actuator order)."""
    qadr = {str(name): int(adr) for name, _, adr, _ in ds.model_joints}
    missing = [j for j in joints if j not in qadr]
    if missing:
        raise MotionkitError(f"dataset has no qpos columns for joints {missing}", ds.path)
    cols = np.array([qadr[j] for j in joints])
    out: list[list[np.ndarray]] = [[] for _ in ds.skill_names]
    for c in range(ds.num_clips):
        a, n = int(ds.clip_offsets[c]), int(ds.clip_frames[c])
        out[int(ds.clip_skill[c])].append(np.asarray(ds.qpos[a:a + n][:, cols], dtype=float))
    return out


# --------------------------------------------------------------------------- rollouts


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


def _value_frame_slices(env: LocomotionEnv) -> dict[str, slice]:
    lay = env.layout
    A, o = lay.num_actions, (lay.history - 1) * lay.value_frame
    q0 = o + lay.orientation
    return {"q": slice(q0, q0 + A), "qvel": slice(q0 + A, q0 + 2 * A),
            "base_vel": slice(o + lay.policy_frame, o + lay.policy_frame + 2)}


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
    env.max_episode_steps = T + 1  # no time-out resets inside the evaluated window: success = T steps survived
    force = env.sim.bind("actuator_force")
    sl = _value_frame_slices(env)
    q_nominal = env.q_nominal
    A = env.num_actions

    env.reset()
    skill_of = np.repeat(skills, episodes)
    env.skill[:] = skill_of  # the reset drew skills at random: assign them in order
    if env.cfg.reference_tracking:  # MT: track a clip of the assigned skill, from its start
        env.restart_tracking(np.arange(N))
    obs, _ = env.observations()
    target = env.target_vel.copy()
    rec = {k: np.zeros((T, N, w), dtype=np.float32) for k, w in (("q", A), ("qvel", A), ("torque", A),
                                                                    ("base_vel", 2))}
    contact = np.zeros((T, N, 2), dtype=bool)
    sole = np.zeros((T, N, 2))
    alive = np.ones(N, dtype=bool)
    length = np.full(N, T, dtype=np.int64)
    ac = policy.actor_critic
    for t in range(T):
        action = ac.act_inference(obs)
        action[torch.from_numpy(~alive)] = 0.0  # finished episodes were reset: hold the nominal pose meanwhile
        try:
            obs, vobs, _, dones, _, _ = env.step(action)
        except PhysicsError as e:
            raise MotionkitError(f"physics diverged during evaluation: {e}", policy.path) from None
        ended = alive & dones.numpy()
        length[ended] = t + 1
        alive &= ~ended
        v = vobs.numpy()
        rec["q"][t] = v[:, sl["q"]] + q_nominal
        rec["qvel"][t] = v[:, sl["qvel"]]
        rec["base_vel"][t] = v[:, sl["base_vel"]]
        rec["torque"][t] = force
        contact[t] = env.contact_flags()["feet"] > 0
        sole[t] = env.sole_heights()
        if not alive.any():
            break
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


# --------------------------------------------------------------------------- metrics


@dataclass
class MetricSettings:
    window_s: float = 1.0  # pose-error and energy windows
    pose_mode: str = "wrap"  # reference index beyond the clip: wrap | clamp
    pose_exclude_noise: bool = False  # leave the dataset's noise-substituted joints (G1 waist, wrists) out of pose errors
    pose_columns: list[int] | None = None  # actuator-order columns in the pose error (set by evaluate_checkpoint)
    energy_edges: str = "truncate"  # truncate | valid
    fps: float = 30.0  # control rate (set from the robot)


def _weighted_nan_mean(values: Sequence[float], weights: Sequence[float]) -> float:
    v, w = np.asarray(values, dtype=float), np.asarray(weights, dtype=float)
    ok = np.isfinite(v)
    return float((v[ok] * w[ok]).sum() / w[ok].sum()) if ok.any() else float("nan")


def _nan_mean(values: Sequence[float]) -> float:
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    return float(x.mean()) if x.size else float("nan")


def _pose_q(ep: Episode, st: MetricSettings) -> np.ndarray:
    return ep.q if st.pose_columns is None else ep.q[:, st.pose_columns]


def episode_metrics(ep: Episode, references: list[np.ndarray], st: MetricSettings, fps_ref: float) -> dict[str, Any]:
    """Pose error (own skill), energy, velocity RMSE of one episode (NaN when nothing was recorded)."""
    has = len(ep.q) > 0
    vt = np.tile(ep.target_vel, (len(ep.base_vel), 1))
    return {
        "skill": ep.skill, "success": ep.success, "length": ep.length,
        "target_vx": float(ep.target_vel[0]), "target_vy": float(ep.target_vel[1]),
        "pose_error": metrics.pose_error(_pose_q(ep, st), references, fps_ref, st.window_s, fps=st.fps, mode=st.pose_mode)
        if has else float("nan"),
        "energy": metrics.energy(ep.torque, ep.qvel, st.fps, st.window_s, st.energy_edges) if has else float("nan"),
        "velocity_rmse": metrics.velocity_rmse(vt, ep.base_vel) if has else float("nan"),
        "mean_vx": float(ep.base_vel[:, 0].mean()) if has else float("nan"),
        "feet_contact_share": float(ep.feet_contact.any(axis=1).mean()) if has else float("nan"),
        **episode_gait(ep.feet_contact, st.fps, sole_height=ep.sole_height, clearance=ep.step_clearance),
    }


GAIT_METRICS = ("cadence", "stance_s", "swing_s", "double_support", "flight")


def episode_gait(contact: np.ndarray, fps: float, skip_s: float = 1.0, *, sole_height: np.ndarray | None = None,
                 clearance: float | None = None) -> dict[str, float]:
    """:data:`GAIT_METRICS` of a contact trajectory ``(T, 2)`` after its first ``skip_s`` (the start from
    the nominal pose); NaN where undefined (too short, no complete phase, no steps). With ``sole_height``
    ``(T, 2)`` and ``clearance`` a step counts only after the sole lifted clear of the floor
    (:func:`motionkit.quality.gait_statistics`)."""
    from motionkit.quality import gait_statistics

    k = int(round(skip_s * fps))
    c = np.asarray(contact, dtype=bool)[k:]
    if len(c) < 2:
        return {m: float("nan") for m in GAIT_METRICS}
    h = None if sole_height is None else np.asarray(sole_height, dtype=float)[k:]
    g = gait_statistics(c, fps, h, clearance if h is not None else None)
    return {m: float("nan") if getattr(g, m) is None else float(getattr(g, m)) for m in GAIT_METRICS}


def reference_gait(ds: AmpDataset) -> dict[str, dict[str, float]]:
    """Per skill name: :data:`GAIT_METRICS` of its reference clips (frame-weighted mean over clips), from the
    reference states' sole heights (a foot is down within robot.toml ``[gait] contact_height``, steps with the
    ``step_clearance`` hysteresis); empty when the dataset has no ``foot_contact`` (packed before it existed)."""
    if ds.foot_contact is None:
        return {}
    from motionkit.retarget.pipeline import sole_heights
    from motionkit.robot import RobotSpec

    spec = RobotSpec.load(ds.robot)
    m = spec.model
    d = mujoco.MjData(m)
    sole = np.empty((ds.num_frames, 2))
    for t in range(ds.num_frames):  # the reference states' soles, as validate measures them
        d.qpos[:] = ds.qpos[t]
        mujoco.mj_kinematics(m, d)
        sole[t] = sole_heights(spec, m, d)
    out: dict[str, dict[str, float]] = {}
    for k, name in enumerate(ds.skill_names):
        # physical contact (sole within [gait] contact_height), what the policy's contact sensors measure
        rows = [(episode_gait(sole[o:o + n] <= spec.contact_height, ds.fps, skip_s=0.0, sole_height=sole[o:o + n],
                              clearance=spec.step_clearance), n)
                for o, n, sk in zip(ds.clip_offsets, ds.clip_frames, ds.clip_skill) if sk == k]
        out[name] = {m: _weighted_nan_mean([r[m] for r, _ in rows], [w for _, w in rows]) for m in GAIT_METRICS}
    return out


def skill_summary(eps: list[Episode], per_ep: list[dict[str, Any]], max_steps: int) -> dict[str, Any]:
    """Per-skill numbers: Table II metrics on successful episodes, the same on all episodes, Table III."""
    success = [e.success for e in eps]
    ok_eps = [e for e in eps if e.success]

    def table2(sel_eps: list[Episode], sel: list[dict[str, Any]]) -> dict[str, float]:
        vt = [np.tile(e.target_vel, (len(e.base_vel), 1)) for e in sel_eps]
        return {"pose_error": _nan_mean([m["pose_error"] for m in sel]),
                "energy": _nan_mean([m["energy"] for m in sel]),
                "velocity_rmse": metrics.velocity_rmse(vt, [e.base_vel for e in sel_eps]) if sel_eps else float("nan")}

    ok_metrics = [m for m in per_ep if m["success"]]
    return {
        "episodes": len(eps),
        "successes": int(sum(success)),
        "success_rate": metrics.success_rate(success),
        "mean_episode_length": metrics.mean_episode_length([e.length for e in eps], max_steps),
        **table2(ok_eps, ok_metrics),
        "all_episodes": table2(eps, per_ep),
        "gait": {m: _nan_mean([e[m] for e in per_ep]) for m in GAIT_METRICS},
        "episode_list": per_ep,
    }


def evaluate_setting(policy: LoadedPolicy, ds: AmpDataset, refs: list[list[np.ndarray]], skills: Sequence[int],
                     episodes: int, *, dr: bool, seed: int, steps: int | None,
                     st: MetricSettings) -> tuple[dict[str, Any], dict[int, list[Episode]]]:
    eps, max_steps = run_episodes(policy, ds, skills, episodes, dr=dr, seed=seed, steps=steps)
    by_skill: dict[int, list[Episode]] = {s: [e for e in eps if e.skill == s] for s in skills}
    out = {}
    for s in skills:
        per_ep = [episode_metrics(e, refs[s], st, ds.fps) for e in by_skill[s]]
        out[policy.skill_names[s]] = skill_summary(by_skill[s], per_ep, max_steps)
    n_all = sum(len(v) for v in by_skill.values())
    out_all = {"episodes": n_all,
               "successes": int(sum(e.success for e in eps)),
               "success_rate": metrics.success_rate([e.success for e in eps]),
               "mean_episode_length": metrics.mean_episode_length([e.length for e in eps], max_steps)}
    return {"skills": out, "all": out_all, "max_episode_steps": max_steps}, by_skill


def collapse_from_episodes(by_skill: dict[int, list[Episode]], refs: list[list[np.ndarray]], fps_ref: float,
                           st: MetricSettings) -> dict[str, Any]:
    """Mode-collapse matrix: rows the evaluated skills (successful episodes, or all when none succeeded)."""
    rows, policy, used = [], [], []
    for s, eps in by_skill.items():
        ok = [_pose_q(e, st) for e in eps if e.success and len(e.q)]
        rows.append(s)
        used.append("successful" if ok else "all")
        policy.append(ok if ok else [_pose_q(e, st) for e in eps if len(e.q)])
    res = metrics.collapse_matrix(policy, refs, rows, fps_ref=fps_ref, window_s=st.window_s, fps=st.fps,
                                  mode=st.pose_mode)
    return {"matrix": res.matrix.tolist(), "row_skills": res.row_skills, "row_ok": res.row_ok.tolist(),
            "ok": res.ok, "episodes": used}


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


def evaluate_checkpoint(path: str | Path, dataset: str | Path | AmpDataset | None = None, *, episodes: int = 10,
                        skills: Sequence[str] | None = None, dr: bool = False, seed: int = 0,
                        steps: int | None = None, settings: MetricSettings | None = None) -> dict[str, Any]:
    """Evaluate one checkpoint: ``{"checkpoint", "iteration", "sim", "sim_dr", "collapse", ...}``."""
    policy = load_policy(path)
    torch.set_num_threads(max(1, policy.cfg.train.torch_threads))
    ds = load_eval_dataset(policy, dataset)
    st = copy.copy(settings) if settings is not None else MetricSettings()
    st.fps = 1.0 / (policy.robot.timestep * policy.robot.substeps)
    if skills:
        unknown = [s for s in skills if s not in policy.skill_names]
        if unknown:
            raise MotionkitError(f"unknown skills {unknown} (dataset skills: {', '.join(policy.skill_names)})")
        ids = [policy.skill_names.index(s) for s in skills]
    else:
        ids = list(policy.trained_skills)
    if episodes < 1:
        raise MotionkitError("--episodes must be >= 1")
    joints = list(policy.robot.actuated_joints)
    noise = set(ds.noise.get("joints", [])) if st.pose_exclude_noise else set()
    pose_joints = [j for j in joints if j not in noise]
    if not pose_joints:
        raise MotionkitError("no joints left for the pose error", ds.path)
    st.pose_columns = None if len(pose_joints) == len(joints) else [joints.index(j) for j in pose_joints]
    refs = reference_clips(ds, pose_joints)
    sim, by_skill = evaluate_setting(policy, ds, refs, ids, episodes, dr=False, seed=seed, steps=steps, st=st)
    sim_dr = None
    if dr:
        sim_dr, _ = evaluate_setting(policy, ds, refs, ids, episodes, dr=True, seed=seed, steps=steps, st=st)
    return {
        "checkpoint": str(policy.path), "iteration": policy.iteration, "robot": policy.robot.name,
        "mode": policy.cfg.train.mode, "method": method_label(policy), "seed": policy.cfg.train.seed,
        "skill_names": policy.skill_names,
        "evaluated_skills": [policy.skill_names[i] for i in ids], "dataset": str(ds.path) if ds.path else ds.name,
        "episodes_per_skill": episodes, "eval_seed": seed,
        "settings": {"window_s": st.window_s, "pose_mode": st.pose_mode, "energy_edges": st.energy_edges,
                     "fps": st.fps, "pose_joints": pose_joints},
        "sim": sim, "sim_dr": sim_dr,
        "reference_gait": reference_gait(ds),
        "collapse": collapse_from_episodes(by_skill, refs, ds.fps, st),
    }


# --------------------------------------------------------------------------- several runs


def _stat(values: Sequence[float]) -> dict[str, Any]:
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    return {"mean": float(x.mean()) if x.size else float("nan"),
            "std": float(x.std(ddof=1)) if x.size > 1 else (0.0 if x.size else float("nan")), "n": int(x.size)}


TABLE2_METRICS = ("pose_error", "energy", "velocity_rmse")
SKILL_METRICS = TABLE2_METRICS + ("success_rate", "mean_episode_length")


def summarize(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean and std over runs of every per-skill metric, the overall success rates and the collapse matrix."""
    first = runs[0]
    for r in runs[1:]:
        if r["robot"] != first["robot"] or r["skill_names"] != first["skill_names"] or \
                r["evaluated_skills"] != first["evaluated_skills"]:
            raise MotionkitError("runs to summarise must share robot, skills and evaluated skills "
                                 f"({first['checkpoint']} vs {r['checkpoint']})")
    out: dict[str, Any] = {"runs": len(runs)}
    for setting in ("sim", "sim_dr"):
        if any(r[setting] is None for r in runs):
            out[setting] = None
            continue
        sk = {name: {m: _stat([r[setting]["skills"][name][m] for r in runs]) for m in SKILL_METRICS}
              for name in first["evaluated_skills"]}
        for name in first["evaluated_skills"]:
            sk[name]["all_episodes"] = {m: _stat([r[setting]["skills"][name]["all_episodes"][m] for r in runs])
                                        for m in TABLE2_METRICS}
        for name in first["evaluated_skills"]:
            sk[name]["gait"] = {m: _stat([r[setting]["skills"][name].get("gait", {}).get(m, float("nan"))
                                          for r in runs]) for m in GAIT_METRICS}
        out[setting] = {"skills": sk, "all": {m: _stat([r[setting]["all"][m] for r in runs])
                                              for m in ("success_rate", "mean_episode_length")}}
    mats = np.array([r["collapse"]["matrix"] for r in runs], dtype=float)
    with np.errstate(all="ignore"):
        mean = np.nanmean(mats, axis=0) if np.isfinite(mats).any() else mats[0]
    verdict = metrics.collapse_verdict(mean, first["collapse"]["row_skills"])
    out["reference_gait"] = first.get("reference_gait", {})
    out["collapse"] = {"matrix": mean.tolist(), "std": (mats.std(axis=0, ddof=1) if len(runs) > 1
                                                        else np.zeros_like(mean)).tolist(),
                       "row_skills": verdict.row_skills, "row_ok": verdict.row_ok.tolist(), "ok": verdict.ok,
                       "runs_ok": int(sum(r["collapse"]["ok"] for r in runs))}
    return out


def evaluate(paths: Sequence[str | Path], dataset: str | Path | None = None, **kw: Any) -> dict[str, Any]:
    """Evaluate every checkpoint (e.g. one per seed) and summarise: the ``eval.json`` content."""
    if not paths:
        raise MotionkitError("no checkpoint to evaluate")
    runs = [evaluate_checkpoint(p, dataset, **kw) for p in paths]
    return group_results(runs)


def group_results(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The ``eval.json`` content of evaluated checkpoints: runs of one method (e.g. seeds) are summarised
    together (mean, std); several methods (``Ours``, ``MT``, ``EC``, ...) of the same robot and dataset
    skills are compared side by side (``methods``; ``summary`` is then the first method's)."""
    first = runs[0]
    for r in runs[1:]:
        if r["robot"] != first["robot"] or r["skill_names"] != first["skill_names"]:
            raise MotionkitError("runs compared in one table must share the robot and the dataset's skills "
                                 f"({first['checkpoint']} vs {r['checkpoint']})")
    labels = list(dict.fromkeys(r["method"] for r in runs))
    methods = []
    for label in labels:
        idx = [i for i, r in enumerate(runs) if r["method"] == label]
        group = [runs[i] for i in idx]
        methods.append({"method": label, "runs": idx, "evaluated_skills": group[0]["evaluated_skills"],
                        "summary": summarize(group)})
    return {"format": EVAL_FORMAT, "version": EVAL_VERSION, "robot": first["robot"],
            "skill_names": first["skill_names"], "evaluated_skills": methods[0]["evaluated_skills"],
            "runs": runs, "summary": methods[0]["summary"], "methods": methods}


def method_result(res: dict[str, Any], k: int) -> dict[str, Any]:
    """The single-method view of ``res`` for its ``k``-th method (what :func:`render_markdown` draws)."""
    m = res["methods"][k]
    runs = [res["runs"][i] for i in m["runs"]]
    return {**res, "runs": runs, "summary": m["summary"], "evaluated_skills": m["evaluated_skills"],
            "methods": [{**m, "runs": list(range(len(runs)))}]}


# --------------------------------------------------------------------------- output


def _json_safe(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.ndarray):
        return _json_safe(x.tolist())
    return x


ABBREV = {"cat-walk": "CW", "catwalk": "CW", "walk": "W", "jog": "J", "run": "R"}


def _abbrev(name: str) -> str:
    return ABBREV.get(name.lower(), name)


def _num(v: float, digits: int | None) -> str:
    """``digits`` decimals, or (None) three significant figures without exponent for 1e-3 <= |v| < 1e6."""
    if digits is not None:
        return f"{v:.{digits}f}"
    a = abs(v)
    if a >= 100 or a == 0:
        return f"{v:.0f}"
    return f"{v:.{max(0, 2 - int(math.floor(math.log10(a))))}f}" if a >= 1e-3 else f"{v:.2e}"


def _fmt(stat: dict[str, Any] | float | None, digits: int | None) -> str:
    if isinstance(stat, dict):
        m, s, n = stat["mean"], stat["std"], stat["n"]
        if m is None or not math.isfinite(m):
            return "–"
        return f"{_num(m, digits)} ± {_num(s, digits)}" if n > 1 else _num(m, digits)
    if stat is None or not math.isfinite(stat):
        return "–"
    return _num(stat, digits)


# decimals per metric (None: three significant figures; energies span 0.01 J standing to 600 J)
DIGITS = {"pose_error": 3, "energy": None, "velocity_rmse": 3, "success_rate": 2, "mean_episode_length": 1}


def render_markdown(res: dict[str, Any]) -> str:
    """Tables II and III of the paper, episode statistics, gait and the collapse matrix, as markdown.

    With several methods: Table II and III with a row per method first, then each method's own sections."""
    methods = res.get("methods") or [{"method": res["runs"][0].get("method", "Ours"), "runs": list(range(len(res["runs"]))),
                                      "evaluated_skills": res["evaluated_skills"], "summary": res["summary"]}]
    if len(methods) == 1:
        return _render_method(res)
    return _render_comparison(res, methods)


def _render_comparison(res: dict[str, Any], methods: list[dict[str, Any]]) -> str:
    skills = [s for s in res["skill_names"] if any(s in m["evaluated_skills"] for m in methods)]
    lines = [f"# Evaluation: {res['robot']}, {len(methods)} methods compared", ""]
    lines.append("Methods: " + "; ".join(
        f"{m['method']} ({len(m['runs'])} run{'s' if len(m['runs']) > 1 else ''}: "
        + ", ".join(f"`{res['runs'][i]['checkpoint']}`" for i in m["runs"]) + ")" for m in methods))
    lines.append("Mean ± std over each method's runs; Table II on successful episodes (– : none, or a skill "
                 "the method was not trained on); pose error in rad, energy in J, velocity RMSE in m/s.")
    lines.append("")
    lines.append("## Table II: pose error, energy, target-velocity RMSE (Sim)")
    lines.append("")
    head = ["method"] + [f"{lab} {_abbrev(s)}" for lab in ("pose error", "energy", "velocity RMSE") for s in skills]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "---|" * len(head))
    for m in methods:
        src = m["summary"]["sim"]["skills"]
        row = [f"{m['method']} ({res['robot']})"]
        for metric in TABLE2_METRICS:
            row += [_fmt(src[s][metric], DIGITS[metric]) if s in src else "–" for s in skills]
        lines.append("| " + " | ".join(row) + " |")
    lines.append("")
    dr = all(m["summary"]["sim_dr"] is not None for m in methods)
    lines.append("## Table III: success rate (episode survives the time limit)")
    lines.append("")
    lines.append("| method | Sim |" + (" Sim-DR |" if dr else "") + " collapse check |")
    lines.append("|---|---|" + ("---|" if dr else "") + "---|")
    for m in methods:
        summ = m["summary"]
        cells = [m["method"], _fmt(summ["sim"]["all"]["success_rate"], 2)]
        if dr:
            cells.append(_fmt(summ["sim_dr"]["all"]["success_rate"], 2))
        cells.append("passes" if summ["collapse"]["ok"] else "fails")
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    for k, m in enumerate(methods):
        sub = _render_method(method_result(res, k))
        lines.append(f"# {m['method']}")
        lines.append("")
        body = sub.splitlines()[1:]
        while body and not body[0].strip():
            body.pop(0)
        lines += ["#" + ln if ln.startswith("#") else ln for ln in body]
        lines.append("")
    return "\n".join(lines)


def _render_method(res: dict[str, Any]) -> str:
    summ, runs = res["summary"], res["runs"]
    skills = res["evaluated_skills"]
    n = summ["runs"]
    label = f"mean ± std over {n} runs" if n > 1 else "1 run"
    lines = [f"# Evaluation: {res['robot']} ({label})", ""]
    lines += [f"Checkpoints: " + ", ".join(f"`{r['checkpoint']}` (iteration {r['iteration']}, mode {r['mode']}, "
                                          f"seed {r['seed']})" for r in runs),
              f"{runs[0]['episodes_per_skill']} episodes per skill, max {runs[0]['sim']['max_episode_steps']} steps "
              f"(eval seed {runs[0]['eval_seed']}); pose error in rad (window {runs[0]['settings']['window_s']:g} s, "
              f"{runs[0]['settings']['pose_mode']}), energy in J (Eq. 11), velocity RMSE in m/s.", ""]

    def table2(title: str, key: str | None) -> None:
        lines.append(f"## {title}")
        lines.append("")
        head = ["robot"] + [f"{lab} {_abbrev(s)}" for lab in ("pose error", "energy", "velocity RMSE") for s in skills]
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "---|" * len(head))
        src = summ["sim"]["skills"]
        row = [res["robot"]]
        for m in TABLE2_METRICS:
            for s in skills:
                stat = src[s][m] if key is None else src[s][key][m]
                txt = _fmt(stat, DIGITS[m])
                if 0 < stat["n"] < n:  # defined in some runs only (no successful episode in the others)
                    txt += f" (n={stat['n']})"
                row.append(txt)
        lines.append("| " + " | ".join(row) + " |")
        if key is None:  # the paper's row for this robot (Table II, 5 seeds), where it has one
            from trainer.paper_results import table2_row

            ref = [table2_row(res["robot"], m, s) for m in TABLE2_METRICS for s in skills]
            if any(v is not None for v in ref):
                lines.append("| " + " | ".join([f"paper ({res['robot']}, 5 seeds)"] + [
                    "–" if v is None else (f"{v:.0f}" if m == "energy" else f"{v:.2f}")
                    for v, m in zip(ref, [m for m in TABLE2_METRICS for _ in skills])]) + " |")
        lines.append("")

    table2("Table II: pose error, energy, target-velocity RMSE (Sim, successful episodes)", None)
    table2("Same metrics over all episodes (Sim)", "all_episodes")

    lines.append("## Table III: success rate (episode survives the time limit)")
    lines.append("")
    head = ["policy", "Sim"] + (["Sim-DR"] if summ["sim_dr"] is not None else [])
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "---|" * len(head))
    row = [f"{res['robot']} ({runs[0]['mode']})", _fmt(summ["sim"]["all"]["success_rate"], 2)]
    if summ["sim_dr"] is not None:
        row.append(_fmt(summ["sim_dr"]["all"]["success_rate"], 2))
    lines.append("| " + " | ".join(row) + " |")
    from trainer.paper_results import TABLE3

    if runs[0]["mode"] in TABLE3:
        sim, sim_dr = TABLE3[runs[0]["mode"]]
        lines.append("| " + " | ".join([f"paper ({runs[0]['mode']})", f"{sim:.2f}"]
                                       + ([f"{sim_dr:.2f}"] if summ["sim_dr"] is not None else [])) + " |")
    lines.append("")

    lines.append("## Per skill: success rate and mean episode length (steps)")
    lines.append("")
    head = ["skill", "success Sim", "length Sim"] + (["success Sim-DR", "length Sim-DR"]
                                                     if summ["sim_dr"] is not None else [])
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "---|" * len(head))
    for s in skills:
        row = [s]
        for setting in ("sim", "sim_dr"):
            if summ[setting] is None:
                continue
            row += [_fmt(summ[setting]["skills"][s]["success_rate"], 2),
                    _fmt(summ[setting]["skills"][s]["mean_episode_length"], 1)]
        lines.append("| " + " | ".join(row) + " |")
    lines.append("")

    ref_gait = summ.get("reference_gait") or {}
    lines.append("## Gait (Sim, all episodes after their first second): policy vs the skill's reference clips")
    lines.append("")
    lines.append("Cadence in touchdowns a minute, stance and swing in s (complete phases), double support and "
                 "flight as shares of the time; reference: the reference states, a foot down within [gait] contact_height of the floor (physical contact, as the policy's sensors), steps counted once a sole rose [gait] step_clearance.")
    lines.append("")
    head = ["skill"] + [f"{m} {who}" for m in GAIT_METRICS for who in ("policy", "ref")]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "---|" * len(head))
    for s_name in skills:
        g = summ["sim"]["skills"][s_name].get("gait", {})
        row = [s_name]
        for m in GAIT_METRICS:
            digits = 0 if m == "cadence" else 2
            row.append(_fmt(g[m], digits) if m in g else "-")
            rv = ref_gait.get(s_name, {}).get(m)
            row.append(_fmt(rv, digits))
        lines.append("| " + " | ".join(row) + " |")
    lines.append("")

    col = summ["collapse"]
    names = res["skill_names"]
    lines.append("## Mode collapse (Fig. 5): pose error of each skill's policy motion vs each reference")
    lines.append("")
    lines.append("| policy \\ reference | " + " | ".join(names) + " |")
    lines.append("|" + "---|" * (len(names) + 1))
    for i, s in enumerate(col["row_skills"]):
        vals = col["matrix"][i]
        finite = [v for v in vals if v is not None and math.isfinite(v)]
        lo = min(finite) if finite else None
        cells = []
        for j, v in enumerate(vals):
            txt = _fmt(v, 3)
            if lo is not None and v is not None and math.isfinite(v) and v <= lo:
                txt = f"**{txt}**"
            cells.append(txt)
        lines.append(f"| {names[s]} | " + " | ".join(cells) + " |")
    lines.append("")
    verdict = "no mode collapse: every skill's own reference is its row minimum" if col["ok"] else \
        "MODE COLLAPSE: the motion commanded as " + ", ".join(
            names[s] for s, ok in zip(col["row_skills"], col["row_ok"]) if not ok) + \
        " is closer to another skill's reference than to its own"
    lines.append(f"Verdict ({'mean matrix' if n > 1 else 'this run'}): {verdict}."
                 + (f" Runs without collapse: {col['runs_ok']} of {n}." if n > 1 else ""))
    lines.append("")
    return "\n".join(lines)


def plot_collapse(res: dict[str, Any], path: str | Path, force: bool = False) -> Path:
    """Heatmap of the (mean) collapse matrix with the verdict in the title (matplotlib Agg)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    col = res["summary"]["collapse"]
    names = res["skill_names"]
    m = np.array([[np.nan if v is None else v for v in row] for row in col["matrix"]], dtype=float)
    rows = col["row_skills"]
    fig = Figure(figsize=(1.6 + 1.3 * len(names), 1.4 + 1.1 * len(rows)), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    im = ax.imshow(m, cmap="viridis_r", aspect="auto")
    fig.colorbar(im, ax=ax, label="pose error [rad]")
    ax.set_xticks(range(len(names)), [_abbrev(s) for s in names])
    ax.set_yticks(range(len(rows)), [_abbrev(names[s]) for s in rows])
    ax.set_xlabel("reference motion")
    ax.set_ylabel("policy skill")
    finite = m[np.isfinite(m)]
    mid = float(finite.mean()) if finite.size else 0.0
    for i in range(m.shape[0]):
        for j in range(m.shape[1]):
            if np.isfinite(m[i, j]):
                ax.text(j, i, f"{m[i, j]:.2f}", ha="center", va="center",
                        color="white" if m[i, j] > mid else "black", fontweight="bold" if j == rows[i] else None)
        if np.isfinite(m[i]).any():  # frame the row minimum: green on the own skill, red elsewhere
            j = int(np.nanargmin(m[i]))
            ok = m[i, rows[i]] <= m[i, j]
            ax.add_patch(Rectangle((j - 0.48, i - 0.48), 0.96, 0.96, fill=False, lw=2.5,
                                   edgecolor="tab:green" if ok else "tab:red"))
    verdict = "no mode collapse" if col["ok"] else "MODE COLLAPSE (" + ", ".join(
        _abbrev(names[s]) for s, ok in zip(rows, col["row_ok"]) if not ok) + ")"
    ax.set_title(f"{res['robot']}: {verdict}\n(boxes: row minimum)", fontsize=10)
    path = Path(path)
    with atomic_output(path, force=force) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    return path


def default_out_dir(path: str | Path) -> Path:
    """``RUN/eval`` for a run directory, ``RUN/checkpoints/x.pt`` or ``RUN/x.pt``."""
    p = Path(path)
    run = p if p.is_dir() else (p.parent.parent if p.parent.name == "checkpoints" else p.parent)
    return run / "eval"


def write_outputs(res: dict[str, Any], out_dir: str | Path, force: bool = False) -> list[Path]:
    """``eval.json``, ``eval.md`` and ``collapse.png`` in ``out_dir`` (atomic; existing files need ``force``)."""
    out_dir = Path(out_dir)
    check_outputs(out_dir, force)
    paths = []
    with atomic_output(out_dir / "eval.json", force=force) as tmp:
        tmp.write_text(json.dumps(_json_safe(res), indent=1, allow_nan=False) + "\n")
    paths.append(out_dir / "eval.json")
    with atomic_output(out_dir / "eval.md", force=force) as tmp:
        tmp.write_text(render_markdown(res))
    paths.append(out_dir / "eval.md")
    methods = res.get("methods") or []
    if len(methods) <= 1:
        paths.append(plot_collapse(res, out_dir / "collapse.png", force=force))
    else:
        for k, m in enumerate(methods):
            name = "".join(c if c.isalnum() or c in "-_" else "_" for c in m["method"])
            paths.append(plot_collapse(method_result(res, k), out_dir / f"collapse_{name}.png", force=force))
    return paths


def check_outputs(out_dir: str | Path, force: bool) -> None:
    """Refuse (one line) before any work when an output exists and ``force`` is not given."""
    if force:
        return
    for p in [Path(out_dir) / name for name in OUTPUT_FILES] + sorted(Path(out_dir).glob("collapse_*.png")):
        if p.exists():
            raise MotionkitError("output exists; use --force to overwrite", p)
