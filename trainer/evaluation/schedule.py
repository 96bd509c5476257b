"""Skill and velocity schedules in one episode (paper Fig. 4: transitions between motions and speeds).

A schedule file (TOML) lists segments; each holds from its ``time`` until the next one::

    duration_s = 21.0          # optional; default: the config's episode length
    [[segment]]
    time = 0.0                 # s
    skill = "cat-walk"
    vx = 0.4                   # m/s, heading frame
    [[segment]]
    time = 7.0
    skill = "walk"
    vx = 0.7
    vy = 0.0                   # optional, default 0

The checkpoint's policy (mean action) runs one episode from the nominal pose;
a segment starts at control step ``round(time / dt)``; before every control
step the commanded skill and target velocity of that step's segment are
written into the environment's command, so the observation
the policy sees carries them. An MT (motion tracking) policy also observes its
reference clip's next joints: it needs the dataset (``dataset``, default the
checkpoint's), and at every skill change it starts tracking a clip of the new
skill from the clip's first frame, anchored at the robot's current pose. Recorded per step: time, skill, target, base xy
velocity (heading frame), left/right foot contact, sum of |torques|. A fall
ends the recording (reported as ``fell_at_s``).

Outputs: ``OUT/schedule.json`` (the series) and ``OUT/schedule.png``: gait
pattern (foot contacts), base velocity against the target, and the sum of
absolute motor torques, with the skill segments shaded.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch

from motionkit.errors import ConfigError, MotionkitError
from motionkit.fileio import atomic_output
from motionkit.typed_config import build, read_toml
from trainer.env import PhysicsError
from trainer.evaluation.policy import LoadedPolicy, load_eval_dataset, load_policy, make_env
from trainer.evaluation.rollout import policy_steps
from trainer.evaluation.report import _json_safe
OUTPUT_FILES = ("schedule.json", "schedule.png")


@dataclass(frozen=True)
class Segment:
    time_s: float
    skill: str
    vx: float
    vy: float = 0.0


@dataclass(frozen=True)
class _SegmentRow:
    """One ``[[segment]]`` as written."""

    time: float  # s
    skill: str
    vx: float  # m/s, heading frame
    vy: float = 0.0


@dataclass(frozen=True)
class _ScheduleFile:
    segment: tuple[_SegmentRow, ...] = ()
    duration_s: float | None = None  # default: the config's episode length


def load_schedule(path: str | Path, skill_names: Sequence[str]) -> tuple[list[Segment], float | None]:
    """Segments (sorted by time, the first at 0) and the optional ``duration_s``; one-line ConfigErrors."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError("schedule file not found", p)
    f: _ScheduleFile = build(_ScheduleFile, read_toml(p), p)
    if not f.segment:
        raise ConfigError("a schedule needs [[segment]] tables with time, skill and vx", p)
    for k, r in enumerate(f.segment):
        if r.skill not in skill_names:
            raise ConfigError(f"segment[{k}].skill: unknown skill '{r.skill}' (known: {', '.join(skill_names)})", p)
    segs = [Segment(r.time, r.skill, r.vx, r.vy) for r in f.segment]
    segs.sort(key=lambda s: s.time_s)
    if segs[0].time_s != 0.0 or any(b.time_s == a.time_s for a, b in zip(segs, segs[1:])):
        raise ConfigError("segments must start at time 0 and have distinct times", p)
    if f.duration_s is not None and f.duration_s <= segs[-1].time_s:
        raise ConfigError("duration_s must be after the last segment's time", p)
    return segs, f.duration_s


@torch.no_grad()
def run_schedule(policy: LoadedPolicy, segments: Sequence[Segment], duration_s: float | None = None, *,
                 dr: bool = False, seed: int = 0, recorder_out: list | None = None,
                 dataset: str | Path | None = None,
                 act: Callable[[torch.Tensor], torch.Tensor] | None = None) -> dict[str, Any]:
    """One episode following ``segments``; the recorded series (see the module docstring).

    ``recorder_out``: a list that receives a :class:`trainer.evaluation.record.RolloutRecorder` of the episode.
    ``dataset``: the packed dataset of an MT policy's reference clips (default: the checkpoint's).
    ``act``: what maps observations to actions (default the checkpoint's mean action; :func:`onnx_actor` runs
    an exported model instead)."""
    bad = [s.skill for s in segments if policy.skill_names.index(s.skill) not in policy.trained_skills]
    if bad:
        raise MotionkitError(f"the policy was not trained on skills {sorted(set(bad))}", policy.path)
    tracking = policy.cfg.env.reference_tracking
    # MT observes its clips; "reference" target speeds are taken from the clips when the env is built
    needs_ds = tracking or policy.cfg.env.target_vx_mode == "reference"
    ds = load_eval_dataset(policy, dataset) if needs_ds else None
    env = make_env(policy, ds, 1, dr=dr, seed=seed, skills=policy.trained_skills)
    dt = env.control_dt
    duration = duration_s if duration_s is not None else policy.cfg.env.episode_length_s
    T = int(round(duration / dt))
    env.set_episode_limit(T + 1)
    force = env.sim.bind("actuator_force")
    starts = np.array([int(round(s.time_s / dt)) for s in segments])  # first control step of each segment
    env.reset()
    recorder = None
    if recorder_out is not None:
        from trainer.evaluation.record import RolloutRecorder

        recorder = RolloutRecorder(env, 0)
        recorder_out.append(recorder)
    rec: dict[str, list] = {k: [] for k in ("t", "skill", "target_vx", "target_vy", "vx", "vy", "contact_left",
                                            "contact_right", "sole_left", "sole_right", "torque_abs_sum")}
    fell = None
    tracked = [-1]  # MT: the skill whose clip env 0 tracks

    def segment(k: int) -> Segment:
        return segments[int(np.searchsorted(starts, k, side="right")) - 1]

    def command(k: int) -> None:
        seg = segment(k)
        sid = policy.skill_names.index(seg.skill)
        env.set_command([0], skill=[sid], velocity=[(seg.vx, seg.vy)])
        if tracking and sid != tracked[0]:
            env.restart_tracking([0])
            tracked[0] = sid
        if recorder is not None:
            recorder.sample()  # the state the step starts from, with this step's command

    try:
        for st in policy_steps(env, act or policy.actor_critic.act_inference, T, command=command):
            k, seg = st.t, segment(st.t)
            if bool(st.dones[0]):
                fell = (k + 1) * dt
                break
            feet = env.foot_contacts()[0]
            sole = env.sole_heights()[0]
            v = st.info["base_velocity"][0].numpy()
            for key, val in (("t", (k + 1) * dt), ("skill", policy.skill_names.index(seg.skill)),
                             ("target_vx", seg.vx), ("target_vy", seg.vy), ("vx", float(v[0])), ("vy", float(v[1])),
                             ("contact_left", bool(feet[0])), ("contact_right", bool(feet[1])),
                             ("sole_left", float(sole[0])), ("sole_right", float(sole[1])),
                             ("torque_abs_sum", float(np.abs(force[0]).sum()))):
                rec[key].append(val)
    except PhysicsError as e:
        raise MotionkitError(f"physics diverged during the schedule: {e}", policy.path) from None
    return {"format": "trainer.schedule", "version": 2, "checkpoint": str(policy.path), "robot": policy.robot.name,
            "segment_summary": segment_summary(rec, segments, dt, clearance=policy.robot.step_clearance),
            "step_clearance_m": policy.robot.step_clearance,
            "iteration": policy.iteration, "skill_names": policy.skill_names, "dr": bool(dr), "seed": seed,
            "dt_s": dt, "duration_s": duration, "fell_at_s": fell,
            "segments": [{"time": s.time_s, "skill": s.skill, "vx": s.vx, "vy": s.vy} for s in segments],
            "series": rec}


def segment_summary(rec: dict[str, list], segments: Sequence[Segment], dt: float,
                    settle_s: float = 1.0, clearance: float | None = None) -> list[dict[str, Any]]:
    """Per segment: the commanded skill and speed, the mean forward velocity and the gait
    (:data:`trainer.evaluation.gait.GAIT_METRICS`) over its recorded steps after ``settle_s`` (the transition).
    With ``clearance`` and the recorded sole heights a step counts only after the sole lifted clear."""
    from trainer.evaluation.gait import episode_gait
    t = np.asarray(rec["t"], dtype=float)
    contact = np.stack([np.asarray(rec["contact_left"], dtype=bool), np.asarray(rec["contact_right"], dtype=bool)],
                       axis=1) if len(t) else np.zeros((0, 2), dtype=bool)
    sole = np.stack([np.asarray(rec.get("sole_left", []), dtype=float),
                     np.asarray(rec.get("sole_right", []), dtype=float)], axis=1) if len(t) and "sole_left" in rec \
        else np.zeros((len(t), 2))
    out = []
    for i, seg in enumerate(segments):
        end = segments[i + 1].time_s if i + 1 < len(segments) else np.inf
        sel = (t > seg.time_s) & (t <= end)
        vx = np.asarray(rec["vx"], dtype=float)[sel]
        gait_kw = {}
        if clearance is not None and "sole_left" in rec:
            gait_kw = {"sole_height": sole[sel], "clearance": clearance}
        out.append({"skill": seg.skill, "target_vx": seg.vx, "steps": int(sel.sum()),
                    "mean_vx": float(vx[int(round(settle_s / dt)):].mean()) if len(vx) > round(settle_s / dt)
                    else float("nan"),
                    **episode_gait(contact[sel], 1.0 / dt, skip_s=settle_s, **gait_kw)})
    return out


def plot_schedule(res: dict[str, Any], path: str | Path, force: bool = False) -> Path:
    """Gait pattern, base velocity vs target and sum of |torques| over time (matplotlib Agg)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    s = {k: np.asarray(v) for k, v in res["series"].items()}
    t, dt = s["t"], res["dt_s"]
    end = res["fell_at_s"] if res["fell_at_s"] is not None else res["duration_s"]
    fig = Figure(figsize=(11, 7), layout="constrained")
    FigureCanvasAgg(fig)
    axs = fig.subplots(3, 1, sharex=True, height_ratios=[0.6, 1, 1])
    title = f"{res['robot']}: skill and velocity schedule (iteration {res['iteration']}{', DR' if res['dr'] else ''})"
    if res["fell_at_s"] is not None:
        title += f": fell at {res['fell_at_s']:.2f} s"
    fig.suptitle(title)
    segs = res["segments"]
    colors = ["tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink"]
    skills = list(res["skill_names"])
    for i, seg in enumerate(segs):
        a, b = seg["time"], segs[i + 1]["time"] if i + 1 < len(segs) else res["duration_s"]
        for ax in axs:
            ax.axvspan(a, b, color=colors[skills.index(seg["skill"]) % len(colors)], alpha=0.08, lw=0)
        axs[0].text((a + b) / 2, 2.05, seg["skill"], ha="center", va="bottom", fontsize=9)
    for row, key in ((1, "contact_left"), (0, "contact_right")):
        on = s[key].astype(bool) if len(t) else np.zeros(0, dtype=bool)
        bars = [(float(t[i] - dt), dt) for i in np.flatnonzero(on)]
        axs[0].broken_barh(bars, (row + 0.1, 0.8), color="k")
    axs[0].set_yticks([0.5, 1.5], ["right", "left"])
    axs[0].set_ylim(0, 2.5)
    axs[0].set_ylabel("foot contact")
    axs[1].plot(t, s["target_vx"], "k--", lw=1.2, label="target vx")
    axs[1].plot(t, s["vx"], lw=1.2, label="base vx")
    axs[1].plot(t, s["vy"], lw=0.8, alpha=0.7, label="base vy")
    if len(t) and np.any(s["target_vy"] != 0):
        axs[1].plot(t, s["target_vy"], ":", color="gray", lw=1.2, label="target vy")
    axs[1].set_ylabel("velocity [m/s]")
    axs[1].legend(loc="upper left", fontsize=8)
    axs[2].plot(t, s["torque_abs_sum"], lw=1.0, color="tab:red")
    axs[2].set_ylabel("Σ |torque| [N m]")
    axs[2].set_xlabel("time [s]")
    axs[2].set_xlim(0, max(end, dt))
    path = Path(path)
    with atomic_output(path, force=force) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    return path


def onnx_actor(policy: LoadedPolicy, model_path: str | Path) -> Callable[[torch.Tensor], torch.Tensor]:
    """Observations -> actions by onnxruntime on an exported model (``trainer export --format onnx``) of
    ``policy``; its input width must be the policy's observation width (one-line error otherwise)."""
    import onnxruntime as ort

    try:
        sess = ort.InferenceSession(str(model_path), providers=["CPUExecutionProvider"])
    except Exception as e:  # not a model file, truncated, ...
        raise MotionkitError(f"not a readable ONNX model ({type(e).__name__})", model_path) from None
    inp = sess.get_inputs()[0]
    if inp.shape[-1] != policy.obs_dim:
        raise MotionkitError(f"the model takes {inp.shape[-1]} observations, the policy {policy.obs_dim}: "
                             "not an export of this checkpoint", model_path)

    def act(obs: torch.Tensor) -> torch.Tensor:
        return torch.from_numpy(sess.run(None, {inp.name: obs.float().numpy()})[0])

    return act


def schedule_outputs(checkpoint_path: str | Path, schedule_path: str | Path, out_dir: str | Path, *,
                     dr: bool = False, seed: int = 0, force: bool = False,
                     rrd: str | Path | None = None, dataset: str | Path | None = None,
                     onnx: str | Path | None = None) -> tuple[dict[str, Any], list[Path]]:
    """Run a schedule file with a checkpoint and write ``schedule.json`` and ``schedule.png`` in ``out_dir``
    (and, with ``rrd``, a rerun recording of the episode there: one frame per control step run, the state it
    starts from). With ``onnx`` (an export of the checkpoint) the actions come from that model by onnxruntime;
    ``schedule.json`` names the actor (``"actor": "torch"`` or ``"onnx"``)."""
    out_dir = Path(out_dir)
    if not force:
        for name in OUTPUT_FILES:
            if (out_dir / name).exists():
                raise MotionkitError("output exists; use --force to overwrite", out_dir / name)
        if rrd is not None and Path(rrd).exists():
            raise MotionkitError("output exists; use --force to overwrite", rrd)
    policy = load_policy(checkpoint_path)
    torch.set_num_threads(max(1, policy.cfg.train.torch_threads))
    segments, duration = load_schedule(schedule_path, policy.skill_names)
    recorders: list = []
    act = onnx_actor(policy, onnx) if onnx is not None else None
    res = run_schedule(policy, segments, duration, dr=dr, seed=seed, recorder_out=recorders if rrd else None,
                       dataset=dataset, act=act)
    with atomic_output(out_dir / "schedule.json", force=force) as tmp:
        saved = {**res, "actor": "onnx" if onnx is not None else "torch"}
        tmp.write_text(json.dumps(_json_safe(saved), allow_nan=False) + "\n")
    paths = [out_dir / "schedule.json", plot_schedule(res, out_dir / "schedule.png", force=force)]
    if rrd is not None:
        paths.append(recorders[0].write(rrd, label=f"{policy.robot.name}_schedule", force=force))
    return res, paths
