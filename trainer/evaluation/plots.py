"""Learning curves of training runs over wall time (``trainer plot RUN [RUN ...] --out FILE.png``).

Reads each run's ``log.jsonl`` (one JSON object an iteration, written by
:class:`trainer.fit.Trainer`) and draws, against wall-clock minutes, the
figures that tell whether AMP is working: mean episode length (max 600 = the
full 20 s), task and style reward per step, the discriminator's mean output on
reference and policy windows (both near +-1 = it separates them perfectly and the
style reward carries no gradient) and its accuracy. Several runs share the axes,
one colour a run. A moving average over ``smooth`` iterations is drawn over the
raw values (faint).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import numpy as np

from motionkit.errors import MotionkitError
from motionkit.fileio import atomic_output

PANELS: tuple[tuple[str, tuple[str, ...], str], ...] = (
    ("episode length [steps]", ("episode_length",), ""),
    ("task reward / step", ("task_reward",), ""),
    ("style reward / step", ("style_reward",), ""),
    ("discriminator output", ("d_reference", "d_policy"), "solid: reference, dashed: policy"),
    ("discriminator accuracy", ("disc_acc_reference", "disc_acc_policy"), "solid: reference, dashed: policy"),
    ("samples / s", ("samples_per_s",), ""),
)


def read_log(run: str | Path) -> list[dict]:
    """The iterations of ``RUN/log.jsonl`` (or a log file given directly); one-line error if unreadable."""
    p = Path(run)
    log = p / "log.jsonl" if p.is_dir() else p
    if not log.is_file():
        raise MotionkitError("no training log (log.jsonl) here", p)
    rows = []
    for n, line in enumerate(log.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError as e:
            raise MotionkitError(f"line {n}: not JSON ({e.msg})", log) from None
    if not rows:
        raise MotionkitError("the training log is empty", log)
    return rows


def _series(rows: list[dict], key: str) -> np.ndarray:
    return np.array([np.nan if r.get(key) is None else float(r[key]) for r in rows], dtype=float)


def _smooth(y: np.ndarray, n: int) -> np.ndarray:
    """Trailing mean over ``n`` values, NaNs skipped (NaN where a window has no finite value)."""
    if n <= 1 or len(y) < 2:
        return y
    ok = np.isfinite(y)
    csum = np.concatenate([[0.0], np.cumsum(np.where(ok, y, 0.0))])
    ccount = np.concatenate([[0], np.cumsum(ok)])
    lo = np.maximum(np.arange(1, len(y) + 1) - n, 0)
    total, count = csum[1:] - csum[lo], ccount[1:] - ccount[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def plot_runs(runs: Sequence[str | Path], out: str | Path, *, labels: Sequence[str] | None = None,
              smooth: int = 20, force: bool = False) -> Path:
    """Write the learning-curve PNG of ``runs`` to ``out`` (atomic; an existing file needs ``force``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    if out.exists() and not force:
        raise MotionkitError("output exists; use --force to overwrite", out)
    logs = [read_log(r) for r in runs]
    names = list(labels) if labels else [Path(r).name for r in runs]
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5), sharex=True)
    for k, (rows, name) in enumerate(zip(logs, names)):
        color = f"C{k % 10}"
        t = _series(rows, "wall_s") / 60.0
        for ax, (title, keys, note) in zip(axes.flat, PANELS):
            for j, key in enumerate(keys):
                y = _series(rows, key)
                if not np.isfinite(y).any():
                    continue
                style = "-" if j == 0 else "--"
                ax.plot(t, y, style, color=color, alpha=0.15, lw=0.8)
                ax.plot(t, _smooth(y, smooth), style, color=color, lw=1.5,
                        label=name if j == 0 else None)
            ax.set_title(title + (f"\n({note})" if note else ""), fontsize=9)
            ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("wall time [min]")
    axes.flat[0].axhline(600, color="k", lw=0.6, ls=":")
    axes.flat[0].legend(fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(out, force=force) as tmp:
        fig.savefig(tmp, format="png", dpi=90)
    plt.close(fig)
    return out
