"""Figures of a quality report: the feet (contacts, sole heights and speeds, penetration, IK residuals)
and the joints (positions within their limits), flagged frames shaded."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from motionkit.clip import RobotClip
from motionkit.errors import MotionkitError
from motionkit.quality.context import SIDES
from motionkit.quality.gait import runs
from motionkit.quality.report import QualityReport
from motionkit.quality.thresholds import Thresholds
from motionkit.robot import RobotSpec

def plot_report(
    report: QualityReport,
    clip: RobotClip,
    spec: RobotSpec,
    out_dir: str | Path,
    thresholds: Thresholds | None = None,
    force: bool = False,
) -> list[Path]:
    """Write ``OUT/<robot>/<clip>_feet.png`` and ``OUT/<robot>/<clip>_joints.png`` (matplotlib Agg).

    Feet: contact pattern, lowest sole height, horizontal speed of the sole points on the floor (and, faint, of the sole centre),
    penetration and self-collision depth, with flagged frames shaded red.
    Joints: one panel per joint group, each joint's position normalised to its
    range (0 = lower limit, 1 = upper limit), so violations leave the band.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from motionkit.fileio import atomic_output

    if report.series is None:
        raise MotionkitError("report has no per-frame series (evaluate it with evaluate_clip)")
    thr = thresholds or Thresholds.default()
    out_dir = Path(out_dir) / report.robot
    written = []

    def save(fig: Any, name: str) -> None:
        path = out_dir / name
        FigureCanvasAgg(fig)
        with atomic_output(path, force=force) as tmp:
            fig.savefig(tmp, format="png", dpi=100)
        written.append(path)

    save(_feet_figure(report, clip, thr), f"{report.clip}_feet.png")
    save(_joints_figure(report, clip, spec), f"{report.clip}_joints.png")
    return written


def _shade_failed(ax: Any, report: QualityReport) -> None:
    for a, b in runs(np.isin(np.arange(report.frames), report.failed_frames)):
        ax.axvspan(a / report.fps, b / report.fps, color="tab:red", alpha=0.15, lw=0)


def _feet_figure(report: QualityReport, clip: RobotClip, thr: Thresholds) -> Any:
    """Contact pattern, lowest sole height, sole-centre speed, penetration and self-collision, IK residuals."""
    from matplotlib.figure import Figure

    s = report.series
    t = np.arange(report.frames) / report.fps
    verdict = "PASS" if report.passed else "FAIL"
    fig = Figure(figsize=(11, 10), layout="constrained")
    axs = fig.subplots(5, 1, sharex=True, height_ratios=[0.6, 1, 1, 1, 0.8])
    fig.suptitle(f"{report.robot} / {report.clip}: {verdict} (red: flagged frames)")
    colors = {"left": "tab:blue", "right": "tab:orange"}
    for i, side in enumerate(SIDES):
        segs = [(a / report.fps, (b - a) / report.fps) for a, b in runs(s.contact[:, i])]
        axs[0].broken_barh(segs, (1 - i - 0.4, 0.8), color=colors[side])
    axs[0].set_yticks([1, 0], ["left", "right"])
    axs[0].set_title(f"contact (duty {report.duty_factor['left']:.2f} / {report.duty_factor['right']:.2f}, "
                     f"cadence {report.cadence or 0:.0f} steps/min)", fontsize=9)
    for i, side in enumerate(SIDES):
        axs[1].plot(t, s.sole_z[:, i] * 1e3, color=colors[side], label=side)
        speed = np.where(s.intended[:, i], s.floor_speed[:, i], np.nan)
        axs[2].plot(t, s.foot_speed[:, i], color=colors[side], alpha=0.3, lw=0.8)
        axs[2].plot(t, speed, color=colors[side], label=f"{side} floor points (source contact)")
    axs[1].axhline(0, color="k", lw=0.8)
    axs[1].axhline(-thr.penetration_max_depth * 1e3, color="tab:red", ls="--", lw=0.8)
    axs[1].set_ylabel("lowest sole [mm]")
    axs[1].legend(fontsize=8, loc="upper right")
    axs[2].axhline(thr.skating_max_p95, color="tab:red", ls="--", lw=0.8)
    axs[2].set_ylabel("sole speed [m/s]")
    axs[2].legend(fontsize=8, loc="upper right")
    axs[3].plot(t, s.penetration * 1e3, color="tab:brown", label="floor penetration")
    axs[3].plot(t, s.self_collision * 1e3, color="tab:purple", label="self-collision")
    axs[3].set_ylabel("depth [mm]")
    axs[3].legend(fontsize=8, loc="upper right")
    res = np.asarray(clip.ik_residual)
    for k, n in enumerate(clip.target_names):
        axs[4].plot(t, res[:, k] * 1e2, lw=0.8, label=n)
    axs[4].set_ylabel("IK residual [cm]")
    if clip.target_names:
        axs[4].legend(fontsize=6, ncol=4, loc="upper right")
    axs[4].set_xlabel("time [s]")
    for ax in axs:
        _shade_failed(ax, report)
    return fig


def _joints_figure(report: QualityReport, clip: RobotClip, spec: RobotSpec) -> Any:
    """One panel per joint group, each joint's position normalised to its range (violations leave the band)."""
    from matplotlib.figure import Figure

    t = np.arange(report.frames) / report.fps
    names = list(clip.joint_names)
    groups = {g: [j for j in js if j in names] for g, js in spec.groups.items()}
    groups = {g: js for g, js in groups.items() if js}
    rest = [j for j in names if not any(j in js for js in groups.values())]
    if rest:
        groups["other"] = rest
    lim = spec.joint_limits(names)
    q = np.asarray(clip.joint_pos)
    fig = Figure(figsize=(13, 2.4 * len(groups) + 0.8), layout="constrained")
    axs = np.atleast_1d(fig.subplots(len(groups), 1, sharex=True, squeeze=False)[:, 0])
    fig.suptitle(f"{report.robot} / {report.clip}: joint positions within their limits (0 = lower, 1 = upper)")
    for ax, (g, js) in zip(axs, groups.items()):
        for j in js:
            k = names.index(j)
            lo, hi = lim[k]
            if np.isfinite(lo) and np.isfinite(hi) and hi > lo:
                ax.plot(t, (q[:, k] - lo) / (hi - lo), lw=0.9, label=j)
            else:
                ax.plot(t, q[:, k], lw=0.9, ls=":", label=f"{j} (unlimited, rad)")
        ax.axhline(0, color="k", lw=0.8)
        ax.axhline(1, color="k", lw=0.8)
        ax.set_ylabel(g)
        ax.set_ylim(min(-0.05, ax.get_ylim()[0]), max(1.05, ax.get_ylim()[1]))
        ax.legend(fontsize=6, ncol=1 + len(js) // 12, loc="center left", bbox_to_anchor=(1.0, 0.5))
        _shade_failed(ax, report)
    axs[-1].set_xlabel("time [s]")
    return fig
