"""AMP dataset loader speed: windows (and reference states) per second on one core.

    .venv/bin/python -m benchmarks.bench_loader [--dataset processed/g1/g1_paper.h5] [--batch 4096] [--seconds 2]

Without ``--dataset`` a synthetic in-memory dataset with G1-paper dimensions
(29 actuated joints: 70 features x 3 steps + 3 skills = 213 columns, 3000
frames) is built through the same :class:`~motionkit.dataset.AmpDataset`
class the packer writes. Each mode draws batches for ``--seconds`` (after a
warm-up) on one thread; the result is windows per second. Results go to stdout
as a markdown table and to benchmarks/results/loader.md.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from motionkit.dataset import AmpDataset, AmpLoader, read_dataset  # noqa: E402
from motionkit.features import FeatureGroup, FeatureLayout, amp_observation  # noqa: E402


def synthetic_dataset(frames: int = 3000, joints: int = 29, hands: int = 2, skills: int = 3, clips: int = 9,
                      history: int = 3, nq: int = 36, nv: int = 35, seed: int = 0) -> AmpDataset:
    """A valid AmpDataset with the given sizes and random content."""
    rng = np.random.default_rng(seed)
    widths = [("joint_pos", joints), ("joint_vel", joints), ("feet_pos_local", 6), ("hands_pos_local", 3 * hands)]
    groups, start = [], 0
    for name, w in widths:
        groups.append(FeatureGroup(name, start, start + w, "-", "-", tuple(f"c{i}" for i in range(w))))
        start += w
    layout = FeatureLayout(tuple(groups))
    D = layout.dim
    clip_frames = np.full(clips, frames // clips)
    clip_frames[-1] += frames - clip_frames.sum()
    offsets = np.concatenate([[0], np.cumsum(clip_frames)[:-1]])
    clip_skill = np.sort(np.arange(clips) % skills)
    feats = rng.standard_normal((frames, D))
    fclip = np.repeat(np.arange(clips), clip_frames)
    findex = np.concatenate([np.arange(n) for n in clip_frames])
    wf, wc, ws, win = [], [], [], []
    for c in range(clips):
        t = np.arange(history - 1, clip_frames[c])
        g = offsets[c] + t
        win.append(amp_observation(feats[g[:, None] + np.arange(-history + 1, 1)], clip_skill[c], skills))
        wf.append(g)
        wc.append(np.full(len(t), c))
        ws.append(np.full(len(t), clip_skill[c]))
    ws_all = np.concatenate(ws)
    count = np.bincount(ws_all, minlength=skills)
    return AmpDataset(
        # a robot-less loader benchmark: 30 Hz is only a label here (no rate-dependent arithmetic reads it)
        name="synthetic", robot="synthetic", fps=30.0, history=history, skill_names=[f"s{i}" for i in range(skills)],
        layout=layout, joints=[f"j{i}" for i in range(joints)], feet_bodies=["l", "r"], hand_bodies=["l", "r"],
        features=feats, qpos=rng.standard_normal((frames, nq)), qvel=rng.standard_normal((frames, nv)),
        frame_clip=fclip, frame_index=findex, clip_names=[f"c{i}" for i in range(clips)], clip_offsets=offsets,
        clip_frames=clip_frames, clip_skill=clip_skill, clip_files=[""] * clips, clip_sha256=[""] * clips,
        clip_source_sha256=[""] * clips, windows=np.concatenate(win).astype(np.float32),
        window_frame=np.concatenate(wf), window_clip=np.concatenate(wc), window_skill=ws_all,
        skill_window_start=np.concatenate([[0], np.cumsum(count)[:-1]]), skill_window_count=count,
        feature_mean=feats.mean(0), feature_std=feats.std(0), noise_columns=np.zeros(D, dtype=bool),
    )


def _rate(fn, batch: int, seconds: float) -> float:
    for _ in range(20):
        fn()
    n = 0
    t0 = time.perf_counter()
    while True:
        fn()
        n += 1
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return n * batch / dt


def main(argv: list[str] | None = None) -> list[tuple[str, float]]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", default=None, help="a packed dataset (default: synthetic, G1-paper sized)")
    p.add_argument("--batch", type=int, default=4096)
    p.add_argument("--seconds", type=float, default=2.0)
    args = p.parse_args(argv)
    ds = read_dataset(args.dataset) if args.dataset else synthetic_dataset()
    B = args.batch
    modes: list[tuple[str, AmpLoader, object]] = []
    npl = AmpLoader(ds, seed=0)
    skill_rows = np.arange(B) % ds.num_skills
    modes += [
        ("numpy, uniform", npl, lambda: npl.windows(B)),
        ("numpy, one skill", npl, lambda: npl.windows(B, skill=0)),
        ("numpy, skill per row", npl, lambda: npl.windows(B, skill=skill_rows)),
        ("numpy, balanced over skills", npl, lambda: npl.windows(B, balanced=True)),
        ("numpy, mismatched skill (negatives)", npl, lambda: npl.windows(B, mismatched=True)),
        ("numpy, RSI states", npl, lambda: npl.states(B)),
    ]
    try:
        import torch

        torch.set_num_threads(1)
        tl = AmpLoader(ds, seed=0, backend="torch")
        modes += [("torch cpu, uniform", tl, lambda: tl.windows(B)),
                  ("torch cpu, mismatched skill", tl, lambda: tl.windows(B, mismatched=True))]
    except ImportError:
        pass
    rows = []
    for name, _, fn in modes:
        rows.append((name, _rate(fn, B, args.seconds)))
    src = args.dataset or "synthetic G1-paper-sized"
    lines = [f"AMP loader, {src}: {ds.num_windows} windows x {ds.obs_dim} float32, batch {B}, one thread", "",
             "| mode | windows/s |", "|---|---:|"]
    lines += [f"| {n} | {r / 1e6:.2f} M |" for n, r in rows]
    text = "\n".join(lines)
    print(text)
    out = Path(__file__).resolve().parent / "results" / "loader.md"
    out.parent.mkdir(exist_ok=True)
    out.write_text(text + "\n")
    return rows


if __name__ == "__main__":
    main()
