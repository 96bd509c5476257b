"""Per-episode and per-skill numbers of an evaluation (the paper's Tables II and III, Fig. 5), and their mean
and standard deviation over several runs (seeds) and methods. The formulas are :mod:`trainer.evaluation.metrics`.

Table II statistics (pose error, energy, velocity RMSE) use the successful episodes (as the paper states);
the same numbers over all episodes are in ``all_episodes``. The mode-collapse matrix compares each skill's
policy motion with every skill's reference (Fig. 5). Several checkpoints give mean and sample standard
deviation (ddof = 1; 0 for one run) of every number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from motionkit.dataset import AmpDataset
from motionkit.errors import MotionkitError
from trainer.evaluation import metrics
from trainer.evaluation.gait import GAIT_METRICS, episode_gait
from trainer.evaluation.policy import LoadedPolicy
from trainer.evaluation.rollout import Episode, run_episodes

EVAL_FORMAT = "trainer.eval"
EVAL_VERSION = 1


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


@dataclass
class MetricSettings:
    window_s: float = 1.0  # pose-error and energy windows
    pose_mode: str = "wrap"  # reference index beyond the clip: wrap | clamp
    pose_exclude_noise: bool = False  # leave the dataset's noise-substituted joints (G1 waist, wrists) out of pose errors
    pose_columns: list[int] | None = None  # actuator-order columns in the pose error (set by evaluate_checkpoint)
    energy_edges: str = "truncate"  # truncate | valid
    fps: float | None = None  # control rate (Hz): the robot's, set by evaluate_checkpoint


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

