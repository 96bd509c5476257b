"""The paper's evaluation metrics (Piseno et al., IV-C and V; SPEC section 8), pure numpy.

Notation: a policy trajectory has ``T`` control steps at ``fps`` (the robot's control rate,
:attr:`motionkit.robot.RobotSpec.control_rate`: 30 Hz for every shipped robot), joint
positions ``q_t`` (actuated joints, radians), motor torques ``u_t`` (N m) and
joint velocities ``qdot_t`` (rad/s); a reference clip has ``R`` frames ``q*_k``
at ``fps_ref``. Windows are ``n = round(window_s * rate)`` samples long (30
samples = 1 s at 30 Hz) and *centred* at their index ``c``: they cover
``c - n//2 .. c - n//2 + n - 1`` (for ``n = 30``: ``c - 15 .. c + 14``).

Pose error (Eq. 9)::

    e_pose = 1/T sum_t min_{k in W(c_t)} || q*_k - q_t ||_2,     c_t = round(t * fps_ref / fps)

    The reference window follows the policy's clock. When the trajectory is
    longer than the clip (``c_t`` beyond ``R - 1``) or a window runs past
    either end, ``mode`` decides how reference indices map into the clip:

    * ``"wrap"`` (default): index ``k mod R``; the clip is treated as periodic
      (right for cyclic clips; for an arbitrary clip it still only ever compares
      with poses of the clip). A policy that replays the clip in a loop has
      pose error 0 for any length.
    * ``"clamp"``: index clipped to ``[0, R - 1]``; beyond the end the window
      piles up on the clip's last frames.

    Several clips for one skill: the per-step minimum is taken over the
    windows of all clips (each clip with its own clock), then averaged over t.
    A phase shift of the policy against the reference is free as long as the
    reference pose it matches lies inside the window (|shift| <= n/2 frames);
    for gaits with a cycle of at most 1 s every phase is inside the window.

Energy (Eq. 10, 11)::

    P_t = |u_t|^T |qdot_t|                                   (W)
    E   = 1/T sum_t ( 1/fps sum_{t' in W_t} P_t' )           (J per window; W/s-scale: mean power x window_s)

    ``W_t`` is the window of ``n = round(window_s * fps)`` control steps centred
    at t. ``edges="truncate"`` (default, the formula as printed) cuts windows
    at the ends of the trajectory, so the first and last n/2 steps sum fewer
    samples: for a constant power P and T >= n,
    ``E = P / fps * (n - (h (h + 1) + k (k + 1)) / (2 T))`` with ``h = n // 2``,
    ``k = n - 1 - h`` (0.9875 P for n = 30, T = 600). ``edges="valid"`` averages
    only the steps whose window lies inside the trajectory (``E = P n / fps``
    for a constant power; NaN when T < n).

Target-velocity RMSE: ``sqrt( sum_e sum_t ||v*_t - v_t||^2 / sum_e T_e )``
over the steps of the selected (successful) episodes, ``v`` the base xy velocity
in the heading frame. Success: the episode reached the time limit (20 s = 600
steps) without terminating. Mean episode length in control steps (max 600).

Mode-collapse check (Fig. 5): ``M[i, j]`` = pose error of the policy's motion
under skill i against the reference motion of skill j (mean over the
episodes); the policy has not collapsed when every row's entry in its own
skill's column (the diagonal for square matrices) is the row's minimum.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

WINDOW_MODES = ("wrap", "clamp")


def window_length(window_s: float, rate: float) -> int:
    """Samples in a window of ``window_s`` seconds at ``rate`` Hz (at least 1)."""
    return max(1, int(round(window_s * rate)))


def window_indices(centers: np.ndarray, n: int, length: int, mode: str = "wrap") -> np.ndarray:
    """``(len(centers), n)`` indices of windows centred at ``centers`` into a sequence of ``length``.

    ``mode``: ``"wrap"`` (modulo ``length``), ``"clamp"`` (clipped to ``[0, length-1]``).
    """
    if mode not in WINDOW_MODES:
        raise ValueError(f"mode must be one of {WINDOW_MODES}, not {mode!r}")
    if length < 1:
        raise ValueError("empty reference")
    idx = np.asarray(centers, dtype=np.int64)[:, None] + (np.arange(n) - n // 2)[None, :]
    return idx % length if mode == "wrap" else np.clip(idx, 0, length - 1)


def _as_clips(q_ref: np.ndarray | Sequence[np.ndarray]) -> list[np.ndarray]:
    clips = [np.asarray(q_ref, dtype=float)] if isinstance(q_ref, np.ndarray) and np.ndim(q_ref) == 2 else \
        [np.asarray(c, dtype=float) for c in q_ref]
    if not clips or any(c.ndim != 2 or len(c) == 0 for c in clips):
        raise ValueError("reference clips must be non-empty (R, J) arrays")
    return clips


def pose_error_per_step(
    q_policy: np.ndarray,
    q_ref: np.ndarray | Sequence[np.ndarray],
    fps_ref: float,
    window_s: float = 1.0,
    *,
    fps: float,
    mode: str = "wrap",
) -> np.ndarray:
    """``(T,)`` min over the reference window of ``||q*_k - q_t||_2`` (see the module docstring).

    ``q_ref``: one clip ``(R, J)`` or a list of clips (min over all their windows).
    """
    q = np.asarray(q_policy, dtype=float)
    if q.ndim != 2:
        raise ValueError("q_policy must be (T, J)")
    clips = _as_clips(q_ref)
    if any(c.shape[1] != q.shape[1] for c in clips):
        raise ValueError("policy and reference have different numbers of joints")
    T = q.shape[0]
    if T == 0:
        return np.zeros(0)
    n = window_length(window_s, fps_ref)
    centers = np.rint(np.arange(T) * (fps_ref / fps)).astype(np.int64)
    best = np.full(T, np.inf)
    for ref in clips:
        idx = window_indices(centers, n, len(ref), mode)  # (T, n)
        d = np.linalg.norm(ref[idx] - q[:, None, :], axis=-1)  # (T, n)
        best = np.minimum(best, d.min(axis=1))
    return best


def pose_error(
    q_policy: np.ndarray,
    q_ref: np.ndarray | Sequence[np.ndarray],
    fps_ref: float,
    window_s: float = 1.0,
    *,
    fps: float,
    mode: str = "wrap",
) -> float:
    """Eq. 9: mean over t of the windowed minimum joint-space distance (radians). NaN for T = 0."""
    e = pose_error_per_step(q_policy, q_ref, fps_ref, window_s, fps=fps, mode=mode)
    return float(e.mean()) if len(e) else float("nan")


def power(torque: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """Eq. 10: ``P_t = |u_t|^T |qdot_t|``, ``(T,)`` watts."""
    u, v = np.asarray(torque, dtype=float), np.asarray(qvel, dtype=float)
    if u.shape != v.shape or u.ndim != 2:
        raise ValueError(f"torque and qvel must be (T, J) of the same shape, got {u.shape} and {v.shape}")
    return np.einsum("tj,tj->t", np.abs(u), np.abs(v))


def energy(torque: np.ndarray, qvel: np.ndarray, fps: float, window_s: float = 1.0,
           edges: str = "truncate") -> float:
    """Eq. 11: mean over t of the energy ``1/fps sum_{t' in W_t} P_t'`` in the window centred at t (J).

    ``edges``: ``"truncate"`` (windows cut at the ends, the printed formula) or
    ``"valid"`` (only steps whose whole window is inside the trajectory).
    NaN for an empty trajectory (or, with ``"valid"``, one shorter than a window).
    """
    if edges not in ("truncate", "valid"):
        raise ValueError(f"edges must be 'truncate' or 'valid', not {edges!r}")
    p = power(torque, qvel)
    T = len(p)
    if T == 0:
        return float("nan")
    n = window_length(window_s, fps)
    h = n // 2
    c = np.concatenate([[0.0], np.cumsum(p)])
    t = np.arange(T)
    lo, hi = t - h, t - h + n  # half-open [lo, hi)
    if edges == "valid":
        ok = (lo >= 0) & (hi <= T)
        if not ok.any():
            return float("nan")
        lo, hi = lo[ok], hi[ok]
    window_energy = (c[np.clip(hi, 0, T)] - c[np.clip(lo, 0, T)]) / fps
    return float(window_energy.mean())


def _episodes(x: np.ndarray | Sequence[np.ndarray]) -> list[np.ndarray]:
    if isinstance(x, np.ndarray) and x.ndim == 2:
        return [x]
    return [np.asarray(e, dtype=float) for e in x]


def velocity_rmse(
    v_target: np.ndarray | Sequence[np.ndarray],
    v: np.ndarray | Sequence[np.ndarray],
    success: Sequence[bool] | np.ndarray | None = None,
) -> float:
    """Pooled RMSE of ``||v* - v||_2`` over all steps of the selected episodes (m/s).

    ``v_target``, ``v``: one episode ``(T, 2)`` or a list of episodes ``(T_e, 2)``;
    ``success``: per-episode mask (default all). NaN when nothing is selected.
    """
    vt, vv = _episodes(v_target), _episodes(v)
    if len(vt) != len(vv):
        raise ValueError("v_target and v have different numbers of episodes")
    mask = np.ones(len(vt), dtype=bool) if success is None else np.asarray(success, dtype=bool)
    if mask.shape != (len(vt),):
        raise ValueError("success needs one flag per episode")
    sq, n = 0.0, 0
    for a, b, ok in zip(vt, vv, mask):
        if a.shape != b.shape:
            raise ValueError("v_target and v episodes differ in shape")
        if ok:
            sq += float(np.sum((a - b) ** 2))
            n += len(a)
    return float(np.sqrt(sq / n)) if n else float("nan")


def success_rate(success: Sequence[bool] | np.ndarray) -> float:
    """Share of episodes that reached the time limit. NaN for no episodes."""
    s = np.asarray(success, dtype=bool)
    return float(s.mean()) if s.size else float("nan")


def mean_episode_length(lengths: Sequence[int] | np.ndarray, max_length: int = 600) -> float:
    """Mean episode length in control steps; lengths must lie in ``[0, max_length]``."""
    x = np.asarray(lengths, dtype=float)
    if x.size == 0:
        return float("nan")
    if x.min() < 0 or x.max() > max_length:
        raise ValueError(f"episode lengths must be in [0, {max_length}]")
    return float(x.mean())


@dataclass
class CollapseResult:
    """``matrix[i, j]``: pose error of policy skill ``row_skills[i]`` against reference skill j."""

    matrix: np.ndarray
    row_skills: list[int]
    row_ok: np.ndarray  # (rows,) bool: the own-skill column is the row minimum
    ok: bool  # every row ok: no mode collapse


def collapse_verdict(matrix: np.ndarray, row_skills: Sequence[int] | None = None) -> CollapseResult:
    """Check that in every row the entry of the row's own skill (default: the diagonal) is the row minimum.

    Ties count as the minimum; a row with a NaN entry fails.
    """
    m = np.asarray(matrix, dtype=float)
    if m.ndim != 2:
        raise ValueError("matrix must be 2-D")
    rows = list(range(m.shape[0])) if row_skills is None else [int(s) for s in row_skills]
    if len(rows) != m.shape[0] or any(not 0 <= s < m.shape[1] for s in rows):
        raise ValueError("row_skills must give one column index per row")
    row_ok = np.array([bool(np.all(np.isfinite(m[i])) and m[i, s] <= m[i].min()) for i, s in enumerate(rows)],
                      dtype=bool)
    return CollapseResult(matrix=m, row_skills=rows, row_ok=row_ok, ok=bool(row_ok.all()) if len(rows) else False)


def collapse_matrix(
    policy: Sequence[Sequence[np.ndarray]],
    references: Sequence[np.ndarray | Sequence[np.ndarray]],
    row_skills: Sequence[int] | None = None,
    *,
    fps_ref: float,
    window_s: float = 1.0,
    fps: float,
    mode: str = "wrap",
) -> CollapseResult:
    """Pose errors of every policy skill's motion against every skill's reference, and the verdict.

    ``policy[i]``: the episodes ``(T_e, J)`` of the policy commanded skill
    ``row_skills[i]`` (default i); ``references[j]``: the clip(s) of skill j.
    ``M[i, j]`` is the mean over the row's episodes of :func:`pose_error`
    (NaN for a row without steps).
    """
    S = len(references)
    rows = list(range(len(policy))) if row_skills is None else list(row_skills)
    m = np.full((len(policy), S), np.nan)
    for i, episodes in enumerate(policy):
        eps = [np.asarray(e, dtype=float) for e in episodes if len(e)]
        if not eps:
            continue
        for j, ref in enumerate(references):
            m[i, j] = float(np.mean([pose_error(e, ref, fps_ref, window_s, fps=fps, mode=mode) for e in eps]))
    return collapse_verdict(m, rows)
