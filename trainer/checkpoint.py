"""Checkpoint files: atomic writes, rotation, and reading back.

A checkpoint is one ``torch.save`` dict (see :meth:`trainer.fit.Trainer.checkpoint_payload`).
It is serialised in memory and written to a temporary file beside the target,
then renamed over it, so a crash mid-write never leaves a truncated file and a
full disk is one clean error (:class:`motionkit.errors.DiskFullError`).

A run directory holds

* ``RUN/resume.pt``: the whole training state of the newest checkpoint,
  including the discriminator's replay buffer (most of its size); ``--resume``
  reads it. Only this one file carries the buffer.
* ``RUN/checkpoints/ckpt_<iteration>.pt``: the ``keep`` most recent
  checkpoints without the replay buffer (policy, discriminator, optimisers,
  normalisers, environment state), and ``RUN/latest.pt``, a hard link to the
  newest of them; ``eval``, ``export`` and ``rollout`` read these.

Temporary files of writers that died (kill -9) are removed by the next write
in the same directory (:func:`motionkit.fileio.clean_stale_temps`).
"""

from __future__ import annotations

import contextlib
import io
import os
from pathlib import Path
from typing import Any

import torch

from motionkit.errors import MotionkitError
from motionkit.fileio import clean_stale_temps, write_bytes_atomic

LATEST = "latest.pt"
RESUME = "resume.pt"
REPLAY_KEY = "replay"  # the payload entry only resume.pt keeps


def atomic_torch_save(obj: Any, path: str | Path) -> Path:
    """``torch.save(obj)`` to ``path``: serialised in memory, then one atomic write (a full disk is a
    DiskFullError naming ``path``, never a half-written file)."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    return write_bytes_atomic(path, buf.getbuffer(), force=True)


def policy_payload(payload: dict[str, Any]) -> dict[str, Any]:
    """The payload without the replay buffer (``replay`` is None): what eval, export and rollout need."""
    return {**payload, REPLAY_KEY: None}


def save(run_dir: str | Path, iteration: int, payload: dict[str, Any], keep: int = 3) -> Path:
    """Write ``resume.pt`` (everything), ``checkpoints/ckpt_<iteration>.pt`` and ``latest.pt`` (without the
    replay buffer); drop numbered copies beyond ``keep``. Returns the numbered file."""
    run_dir = Path(run_dir)
    atomic_torch_save(payload, run_dir / RESUME)
    numbered = run_dir / "checkpoints" / f"ckpt_{iteration:07d}.pt"
    atomic_torch_save(policy_payload(payload), numbered)
    clean_stale_temps(run_dir)
    tmp_latest = run_dir / f".{LATEST}.link"
    with contextlib.suppress(FileNotFoundError):
        tmp_latest.unlink()
    try:
        os.link(numbered, tmp_latest)  # same bytes, no second write
        os.replace(tmp_latest, run_dir / LATEST)
    except OSError:
        with contextlib.suppress(FileNotFoundError):
            tmp_latest.unlink()
        atomic_torch_save(policy_payload(payload), run_dir / LATEST)
    old = sorted((run_dir / "checkpoints").glob("ckpt_*.pt"))
    for p in old[: max(0, len(old) - max(keep, 1))]:
        with contextlib.suppress(FileNotFoundError):
            p.unlink()
    return numbered


def load(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint (a run directory means its ``latest.pt``)."""
    path = Path(path)
    if path.is_dir():
        path = path / LATEST
    if not path.is_file():
        raise MotionkitError("no checkpoint to resume from", path)
    try:
        ck = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # truncated or foreign file
        raise MotionkitError(f"unreadable checkpoint ({e.__class__.__name__}: {str(e).splitlines()[0] if str(e) else ''})",
                             path) from None
    if not isinstance(ck, dict) or ck.get("format") != "trainer.checkpoint":
        raise MotionkitError("not a trainer checkpoint", path)
    return ck


def load_resume(run_dir: str | Path) -> dict[str, Any]:
    """The full training state of a run for ``--resume``: ``resume.pt``, or (runs written before it
    existed) ``latest.pt`` when that still carries the replay buffer."""
    run_dir = Path(run_dir)
    if (run_dir / RESUME).is_file():
        return load(run_dir / RESUME)
    ck = load(run_dir)
    if ck.get(REPLAY_KEY) is None:
        raise MotionkitError(f"{RESUME} is missing (latest.pt has no replay buffer to resume from)", run_dir)
    return ck


def latest(run_dir: str | Path) -> Path | None:
    p = Path(run_dir) / LATEST
    return p if p.is_file() else None


def run_files(run_dir: str | Path) -> list[Path]:
    """The checkpoint files of a run (for starting over with ``--force``)."""
    run_dir = Path(run_dir)
    return [run_dir / LATEST, run_dir / RESUME, *(run_dir / "checkpoints").glob("ckpt_*.pt")]
