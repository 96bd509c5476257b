"""What tells the policy apart from its references: a per-feature comparison of discriminator inputs.

A discriminator that wins early (accuracy 1.00) can do so on a single posture offset while the gait is
still far off; its style reward then says little about stepping. This module answers *which* features
separate, without the discriminator itself: for every feature column of the newest window frame, the
reference statistics (the packed dataset's windows) against the policy's (the newest windows of the run's
replay buffer, ``RUN/resume.pt``), per skill.

* ``smd``: standardised mean difference ``|mean_pol - mean_ref| / std_ref`` (a posture offset);
* ``std_ratio``: ``std_pol / std_ref`` (vibration above 1, a frozen feature below 1).

``trainer diagnose RUN`` prints the table, largest ``smd`` first.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from motionkit.errors import MotionkitError

# std_ref below this is treated as this (a constant reference column, e.g. a noise-substituted joint)
STD_FLOOR = 1e-3


@dataclass(frozen=True)
class FeatureGap:
    """One feature column, reference against policy (units of the feature; see the dataset's layout)."""

    name: str
    ref_mean: float
    ref_std: float
    pol_mean: float
    pol_std: float

    @property
    def smd(self) -> float:
        return abs(self.pol_mean - self.ref_mean) / max(self.ref_std, STD_FLOOR)

    @property
    def std_ratio(self) -> float:
        return self.pol_std / max(self.ref_std, STD_FLOOR)


def feature_gaps(reference: np.ndarray, policy: np.ndarray, names: Sequence[str]) -> list[FeatureGap]:
    """Per-column gaps of ``(N, D)`` reference and ``(M, D)`` policy samples, largest ``smd`` first."""
    reference, policy = np.asarray(reference, dtype=np.float64), np.asarray(policy, dtype=np.float64)
    if reference.ndim != 2 or policy.ndim != 2 or reference.shape[1] != policy.shape[1] != len(names):
        raise ValueError(f"need (N, D) and (M, D) samples with D = {len(names)} names, got "
                         f"{reference.shape} and {policy.shape}")
    if len(reference) < 2 or len(policy) < 2:
        raise ValueError("need at least two samples on each side")
    gaps = [FeatureGap(str(n), float(rm), float(rs), float(pm), float(ps))
            for n, rm, rs, pm, ps in zip(names, reference.mean(0), reference.std(0), policy.mean(0), policy.std(0))]
    return sorted(gaps, key=lambda g: -g.smd)


@dataclass
class RunDiagnosis:
    """``gaps[skill name]``: the feature gaps of that skill; ``samples``: (reference, policy) counts."""

    iteration: int
    gaps: dict[str, list[FeatureGap]]
    samples: dict[str, tuple[int, int]]


def diagnose_run(run: str | Path, dataset: str | Path | None = None, newest: int = 60_000) -> RunDiagnosis:
    """Feature gaps of a run: its replay buffer's ``newest`` policy windows against the dataset's.

    ``dataset`` defaults to the one the run trained on. Only the newest frame of each window is compared
    (the older frames are the same columns, earlier).
    """
    import torch

    from motionkit.dataset import read_dataset

    run = Path(run)
    path = run / "resume.pt" if run.is_dir() else run
    if not path.is_file():
        raise MotionkitError("no resume.pt: diagnose needs a run directory with its full training state "
                             "(a shipped, policy-only checkpoint has no replay buffer)", run)
    state = torch.load(path, map_location="cpu", weights_only=False)
    if "replay" not in state:
        raise MotionkitError("the checkpoint has no replay buffer", path)
    if dataset is None:
        dataset = state.get("dataset")
        if dataset and not Path(dataset).is_absolute():
            dataset = path.parent / dataset
        if not dataset or not Path(dataset).is_file():
            raise MotionkitError(f"the run's dataset {dataset!s} is not available; pass --dataset DATASET.h5", path)
    ds = read_dataset(dataset)
    D, H = ds.feature_dim, ds.history
    rb = state["replay"]
    size, ptr = int(rb["size"]), int(rb["ptr"])
    feats, cond = rb["features"][:size].numpy(), rb["condition"][:size].numpy()
    if feats.shape[1] != H * D:
        raise MotionkitError(f"the replay buffer holds {feats.shape[1]}-wide windows, the dataset "
                             f"{H} x {D}: not the run's dataset", dataset)
    take = np.arange(ptr - min(newest, size), ptr) % max(size, 1)
    pol, pol_skill = feats[take, -D:], (cond[take].argmax(1) if cond.shape[1] else np.zeros(len(take), int))
    ref = np.asarray(ds.windows)[:, (H - 1) * D: H * D]
    ref_skill = np.asarray(ds.window_skill)
    names = ds.layout.column_names
    gaps, samples = {}, {}
    for k, skill in enumerate(ds.skill_names):
        r, p = ref[ref_skill == k], pol[pol_skill == k]
        samples[skill] = (len(r), len(p))
        if len(r) >= 2 and len(p) >= 2:
            gaps[skill] = feature_gaps(r, p, names)
    return RunDiagnosis(iteration=int(state.get("iteration", -1)), gaps=gaps, samples=samples)
