"""PNG pictures of policy rollouts: a contact sheet of rendered frames over the gait diagram.

:func:`render_frames` draws states of a MuJoCo model offscreen with MuJoCo's own
renderer (EGL on a headless Linux machine; ``motionkit`` sets ``MUJOCO_GL=egl``
when there is no display and the user chose nothing). The camera follows the
root body from the side of its current heading (a profile view even when the
robot turns), so forward progress shows as the floor's checker pattern moving
under the robot.

:func:`write_contact_sheet` lays frames out in a grid, each titled with its
time, above a gait diagram (stance phases of every foot as bars) and the base
forward velocity against the target: the three things to look at to tell a walk
(alternating stance bars, velocity near the target) from a shuffle or a hop.
``trainer rollout --png FILE`` writes one for the first environment.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import mujoco
import numpy as np

from motionkit.errors import MotionkitError
from motionkit.fileio import atomic_output


@dataclass(frozen=True)
class CameraSettings:
    """Side camera tracking a body: ``distance`` in multiples of ``scale`` (the tracked body's height)."""

    width: int = 320
    height: int = 240
    azimuth: float = 90.0        # degrees from the tracked body's heading: 90 = side view
    elevation: float = -12.0     # degrees, negative = from above
    distance: float = 3.2        # x the root body's initial height above the floor


def _check_gl_backend() -> None:
    """Refuse (one line) instead of letting GLFW abort the process on a machine without a display."""
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return
    from mujoco.rendering.classic import gl_context

    ctx = getattr(gl_context, "GLContext", None)
    if ctx is None or ctx.__module__.startswith("mujoco.glfw"):
        raise MotionkitError("cannot render frames: no display, and MuJoCo was loaded without an offscreen "
                             "OpenGL backend (set MUJOCO_GL=egl or osmesa, or import motionkit before mujoco)")


def render_frames(model: mujoco.MjModel, qpos: np.ndarray, body: int,
                  cam: CameraSettings = CameraSettings(), *, segmentation: bool = False) -> list[np.ndarray]:
    """Render every row of ``qpos`` ``(T, nq)`` as an ``(height, width, 3)`` uint8 image tracking ``body``.

    ``segmentation``: instead, ``(height, width)`` int arrays of the geom id seen at each pixel (-1: none),
    e.g. to take a robot's silhouette.
    """
    qpos = np.asarray(qpos, dtype=float)
    if qpos.ndim != 2 or qpos.shape[1] != model.nq:
        raise ValueError(f"qpos must be (T, {model.nq}), got {qpos.shape}")
    width = min(cam.width, int(model.vis.global_.offwidth))
    height = min(cam.height, int(model.vis.global_.offheight))
    data = mujoco.MjData(model)
    _check_gl_backend()
    try:
        renderer = mujoco.Renderer(model, height, width)
    except Exception as e:  # no OpenGL context: one line, the backend named
        raise MotionkitError(f"cannot render frames with MuJoCo (MUJOCO_GL="
                             f"{os.environ.get('MUJOCO_GL', '')!r}; try egl or osmesa): {e}") from None
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.elevation = cam.elevation
    images: list[np.ndarray] = []
    if segmentation:
        renderer.enable_segmentation_rendering()
    try:
        scale = None
        for q in qpos:
            data.qpos[:] = q
            mujoco.mj_kinematics(model, data)
            mujoco.mj_camlight(model, data)
            p = data.xpos[body]
            if scale is None:
                scale = max(0.3, float(p[2]))
                camera.distance = cam.distance * scale
            x_axis = data.xmat[body].reshape(3, 3)[:, 0]  # the body's heading: a side view even as it turns
            camera.azimuth = float(np.degrees(np.arctan2(x_axis[1], x_axis[0]))) + cam.azimuth
            camera.lookat[:] = (p[0], p[1], 0.55 * scale)
            renderer.update_scene(data, camera)
            frame = renderer.render()
            if segmentation:  # (H, W, 2): object id and type
                frame = np.where(frame[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), frame[..., 0], -1)
            images.append(frame.copy())
    finally:
        renderer.close()
    return images


def write_contact_sheet(
    path: str | Path,
    model: mujoco.MjModel,
    qpos: np.ndarray,
    body: int,
    dt: float,
    *,
    contacts: np.ndarray | None = None,
    foot_names: Sequence[str] = ("left", "right"),
    velocity: np.ndarray | None = None,
    target_velocity: np.ndarray | None = None,
    every: int = 10,
    cols: int = 6,
    title: str = "",
    cam: CameraSettings = CameraSettings(),
    force: bool = False,
) -> Path:
    """Write a PNG of frames ``0, every, 2 every, ...`` of ``qpos`` with the gait diagram below.

    ``contacts`` ``(T, F)`` booleans, ``velocity``/``target_velocity`` ``(T,)`` forward
    velocities (m/s), all sampled at ``dt`` seconds like ``qpos``. Atomic; an
    existing file needs ``force``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    if path.exists() and not force:
        raise MotionkitError("output exists; use --force to overwrite", path)
    if every < 1 or cols < 1:
        raise ValueError("every and cols must be >= 1")
    T = len(qpos)
    idx = np.arange(0, T, every)
    images = render_frames(model, np.asarray(qpos)[idx], body, cam)
    rows = int(np.ceil(len(images) / cols))
    extra = int(contacts is not None) + int(velocity is not None)
    aspect = images[0].shape[0] / images[0].shape[1]
    fig_w = 2.2 * cols
    heights = [2.2 * aspect] * rows + [1.3] * extra
    fig = plt.figure(figsize=(fig_w, sum(heights) + 0.6))
    grid = fig.add_gridspec(rows + extra, cols, height_ratios=heights, hspace=0.35, wspace=0.04)
    for k, (img, t) in enumerate(zip(images, idx)):
        ax = fig.add_subplot(grid[k // cols, k % cols])
        ax.imshow(img)
        ax.set_title(f"t = {t * dt:.1f} s", fontsize=8)
        ax.axis("off")
    row = rows
    if contacts is not None:
        _stance_panel(fig.add_subplot(grid[row, :]), contacts, foot_names, T, dt)
        row += 1
    if velocity is not None:
        _velocity_panel(fig.add_subplot(grid[row, :]), velocity, target_velocity, T, dt)
    if title:
        fig.suptitle(title, fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(path, force=force) as tmp:
        fig.savefig(tmp, format="png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    return path


def _stance_panel(ax: Any, contacts: np.ndarray, foot_names: Sequence[str], T: int, dt: float) -> None:
    """The gait diagram: a bar per foot while it is in contact."""
    c = np.asarray(contacts, dtype=bool).reshape(T, -1)
    for f in range(c.shape[1]):
        on = np.flatnonzero(np.diff(np.concatenate([[0], c[:, f].astype(int), [0]])) == 1)
        off = np.flatnonzero(np.diff(np.concatenate([[0], c[:, f].astype(int), [0]])) == -1)
        ax.broken_barh([(a * dt, (b - a) * dt) for a, b in zip(on, off)], (f - 0.4, 0.8),
                       color=("tab:blue", "tab:orange", "tab:green", "tab:red")[f % 4])
    ax.set_yticks(range(c.shape[1]), [foot_names[f] if f < len(foot_names) else str(f) for f in range(c.shape[1])])
    ax.set_xlim(0, T * dt)
    ax.set_ylabel("stance", fontsize=8)
    ax.tick_params(labelsize=8)
    ax.grid(axis="x", alpha=0.3)


def _velocity_panel(ax: Any, velocity: np.ndarray, target_velocity: np.ndarray | None, T: int, dt: float) -> None:
    """Forward base velocity (and its target) over time."""
    time = np.arange(T) * dt
    ax.plot(time, velocity, label="base vx", lw=1.2)
    if target_velocity is not None:
        ax.plot(time, target_velocity, "k--", label="target", lw=1.0)
    ax.set_xlim(0, T * dt)
    ax.set_xlabel("time [s]", fontsize=8)
    ax.set_ylabel("m/s", fontsize=8)
    ax.tick_params(labelsize=8)
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3)
