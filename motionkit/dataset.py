"""AMP discriminator datasets: the HDF5 schema (``motionkit.amp_dataset`` v1), reader, writer and loader.

A dataset is written by ``motionkit pack`` (:mod:`motionkit.pack`) and read by
the trainer: :func:`read_dataset` checks the schema and refuses truncated or
foreign files with a one-line :class:`~motionkit.errors.SchemaError` naming the
file; :class:`AmpLoader` draws random batches from memory:

* :meth:`AmpLoader.windows` -- AMP observation windows ``[f(t-H+1) .. f(t), one-hot]``,
  uniformly, per skill, balanced over skills, or with a mismatched skill
  one-hot (negatives for a skill-conditioned discriminator);
* :meth:`AmpLoader.states` -- reference states ``(qpos, qvel, skill)`` for
  reference state initialisation, with the feature history of that frame.

Schema and units: ``docs/dataset.md``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from motionkit import __version__
from motionkit.errors import SchemaError
from motionkit.features import FeatureLayout
from motionkit.fileio import corrupt_file_errors, h5_output, open_checked_h5

SCHEMA = "motionkit.amp_dataset"
# 2: velocity features are backward differences of consecutive 30 Hz states on both sides
# (motionkit.features.VELOCITY_OPERATOR); windows end at t >= history. Version-1 files must be re-packed.
SCHEMA_VERSION = 2

# Root attributes (JSON-encoded where marked in docs/dataset.md).
ATTRS = (
    "schema", "schema_version", "name", "description", "robot", "fps", "history", "feature_dim", "obs_dim",
    "num_skills", "one_hot", "skill_names", "skills", "feature_layout", "joints", "feet_bodies", "hand_bodies",
    "model_joints", "noise", "excluded", "spec_text", "spec_path", "quality", "motionkit_version",
)
# dataset -> (shape pattern, dtype kind, unit). N frames, C clips, W windows, D features, O = H*D + S.
DATASETS: dict[str, tuple[tuple[str, ...], str, str]] = {
    "features": (("N", "D"), "f", "see feature_layout (per column group)"),
    "qpos": (("N", "Q"), "f", "MuJoCo qpos of the robot model (free joint first: m, wxyz)"),
    "qvel": (("N", "V"), "f", "MuJoCo qvel (free joint: linear world m/s, angular body rad/s)"),
    "frame_clip": (("N",), "i", "clip index of each frame"),
    "frame_index": (("N",), "i", "frame index within its clip"),
    "clip_names": (("C",), "S", "manifest clip names"),
    "clip_offsets": (("C",), "i", "first frame of each clip in features/qpos/qvel"),
    "clip_frames": (("C",), "i", "frames of each clip"),
    "clip_skill": (("C",), "i", "skill id of each clip"),
    "clip_files": (("C",), "S", "clip file packed"),
    "clip_sha256": (("C",), "S", "sha256 of the clip file's bytes"),
    "clip_source_sha256": (("C",), "S", "sha256 of the clip's source BVH"),
    "windows": (("W", "O"), "f", "AMP observations [f(t-H+1) .. f(t), one-hot(skill)], float32"),
    "window_frame": (("W",), "i", "frame t (index into features) of each window's last step"),
    "window_clip": (("W",), "i", "clip index of each window"),
    "window_skill": (("W",), "i", "skill id of each window (sorted: windows are grouped by skill)"),
    "skill_window_start": (("S",), "i", "first window of each skill"),
    "skill_window_count": (("S",), "i", "windows of each skill"),
    "feature_mean": (("D",), "f", "mean of each feature column over all frames"),
    "feature_std": (("D",), "f", "standard deviation of each feature column over all frames (not floored)"),
    "noise_columns": (("D",), "b", "true for columns replaced by noise"),
}
# Optional (absent from files packed before they existed; readers get None / {}): name -> (shape, kind, unit)
OPTIONAL_DATASETS: dict[str, tuple[tuple[str, ...], str, str]] = {
    "foot_contact": (("N", "2"), "b", "left/right foot contact of the clip (robot clip foot_contact)"),
}
OPTIONAL_ATTRS = ("cycles",)  # JSON: the [cycles] cut of every clip (MT baseline), {} without


@dataclass
class AmpDataset:
    """A packed AMP dataset in memory. Arrays are frame-first; see :data:`DATASETS`."""

    name: str
    robot: str
    fps: float
    history: int
    skill_names: list[str]
    layout: FeatureLayout
    joints: list[str]
    feet_bodies: list[str]
    hand_bodies: list[str]
    features: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    frame_clip: np.ndarray
    frame_index: np.ndarray
    clip_names: list[str]
    clip_offsets: np.ndarray
    clip_frames: np.ndarray
    clip_skill: np.ndarray
    clip_files: list[str]
    clip_sha256: list[str]
    clip_source_sha256: list[str]
    windows: np.ndarray
    window_frame: np.ndarray
    window_clip: np.ndarray
    window_skill: np.ndarray
    skill_window_start: np.ndarray
    skill_window_count: np.ndarray
    feature_mean: np.ndarray
    feature_std: np.ndarray
    noise_columns: np.ndarray
    one_hot: bool = True
    description: str = ""
    skills: list[dict[str, Any]] = field(default_factory=list)  # [{name, source, clips}]
    model_joints: list[list[Any]] = field(default_factory=list)  # [[name, type, qposadr, dofadr]]
    noise: dict[str, Any] = field(default_factory=dict)
    excluded: list[dict[str, Any]] = field(default_factory=list)  # [{clip, file, reasons}]
    spec_text: str = ""
    spec_path: str = ""
    quality: dict[str, Any] = field(default_factory=dict)
    motionkit_version: str = __version__
    foot_contact: np.ndarray | None = None  # (N, 2) bool, left/right; None in files packed before it existed
    cycles: dict[str, Any] = field(default_factory=dict)  # {criterion, min_s, max_s, tolerance, clips: [...]}
    path: Path | None = None

    # ------------------------------------------------------------------ sizes
    @property
    def num_frames(self) -> int:
        return int(self.features.shape[0])

    @property
    def num_windows(self) -> int:
        return int(self.windows.shape[0])

    @property
    def num_clips(self) -> int:
        return len(self.clip_names)

    @property
    def num_skills(self) -> int:
        return len(self.skill_names)

    @property
    def one_hot_width(self) -> int:
        return self.num_skills if self.one_hot else 0

    @property
    def feature_dim(self) -> int:
        return self.layout.dim

    @property
    def obs_dim(self) -> int:
        return self.history * self.feature_dim + self.one_hot_width

    def skill_id(self, name: str) -> int:
        if name not in self.skill_names:
            raise KeyError(f"no skill '{name}' (have: {', '.join(self.skill_names)})")
        return self.skill_names.index(name)

    def obs_normalizer(self, std_floor: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
        """(mean, std) of an AMP observation: the feature stats tiled over the history; one-hot
        columns get mean 0, std 1. ``std`` is floored at ``std_floor``."""
        mean = np.concatenate([np.tile(self.feature_mean, self.history), np.zeros(self.one_hot_width)])
        std = np.concatenate([np.tile(np.maximum(self.feature_std, std_floor), self.history),
                              np.ones(self.one_hot_width)])
        return mean.astype(np.float32), std.astype(np.float32)

    @property
    def noise_column_names(self) -> list[str]:
        names = self.layout.column_names
        return [names[i] for i in np.flatnonzero(self.noise_columns)]

    def with_history(self, history: int) -> AmpDataset:
        """The same dataset with AMP windows of ``history`` steps, rebuilt from the stored feature rows by the
        packer's rule (one window per frame t >= ``history`` of each clip, oldest step first, the skill
        one-hot last): what ``motionkit pack`` writes from the same clips with that ``history``, without
        retargeting or re-reading them. ``path`` is cleared (the copy is not the file's content)."""
        import dataclasses

        from motionkit.features import amp_observation

        if history < 1:
            raise SchemaError(f"history must be >= 1, got {history}", self.path)
        short = [n for n, T in zip(self.clip_names, self.clip_frames) if T < history + 1]
        if short:
            raise SchemaError(f"clips shorter than history {history} + 1 frames: {', '.join(short)}", self.path)
        windows, wframe, wclip, wskill = [], [], [], []
        for c, (off, T) in enumerate(zip(np.asarray(self.clip_offsets), np.asarray(self.clip_frames))):
            t = np.arange(history, int(T))
            hist = self.features[off + t[:, None] + np.arange(-history + 1, 1)[None, :]]
            sid = int(self.clip_skill[c])
            windows.append(amp_observation(hist, sid, self.one_hot_width).astype(np.float32))
            wframe.append(off + t)
            wclip.append(np.full(len(t), c))
            wskill.append(np.full(len(t), sid))
        ws = np.concatenate(wskill)
        order = np.argsort(ws, kind="stable")  # grouped by skill, clips in dataset order within a skill
        count = np.bincount(ws, minlength=self.num_skills)
        ds = dataclasses.replace(
            self, history=int(history), windows=np.concatenate(windows)[order],
            window_frame=np.concatenate(wframe)[order], window_clip=np.concatenate(wclip)[order],
            window_skill=ws[order], skill_window_start=np.concatenate([[0], np.cumsum(count)[:-1]]),
            skill_window_count=count, path=None)
        ds.check()
        return ds

    # ------------------------------------------------------------------ checks
    def check(self, path: str | Path | None = None) -> None:
        """Raise :class:`SchemaError` if shapes, indices or values are inconsistent."""
        path = path if path is not None else self.path
        N, D, C, W, S = self.num_frames, self.feature_dim, self.num_clips, self.num_windows, self.num_skills
        dims = {"N": N, "D": D, "C": C, "W": W, "S": S, "O": self.obs_dim,
                "Q": self.qpos.shape[-1] if self.qpos.ndim == 2 else -1,
                "V": self.qvel.shape[-1] if self.qvel.ndim == 2 else -1}
        dims["2"] = 2
        for name, (pattern, _, _) in {**DATASETS, **OPTIONAL_DATASETS}.items():
            arr = getattr(self, name)
            if arr is None and name in OPTIONAL_DATASETS:
                continue
            shape = (len(arr),) if isinstance(arr, list) else np.shape(arr)
            want = tuple(dims[p] for p in pattern)
            if shape != want:
                raise SchemaError(f"dataset '{name}' has shape {shape}, expected {want} {pattern}", path)
        if self.history < 1:
            raise SchemaError(f"history must be >= 1, got {self.history}", path)
        if S < 1:
            raise SchemaError("dataset has no skills", path)
        if not self.fps > 0:
            raise SchemaError(f"fps must be positive, got {self.fps}", path)
        for name in ("features", "qpos", "qvel", "windows", "feature_mean", "feature_std"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise SchemaError(f"dataset '{name}' contains NaN or inf", path)
        frames = np.asarray(self.clip_frames)
        offsets = np.asarray(self.clip_offsets)
        if frames.sum() != N or np.any(offsets != np.concatenate([[0], np.cumsum(frames)[:-1]])):
            raise SchemaError("clip_offsets/clip_frames do not tile the frames", path)
        if np.any(np.asarray(self.clip_skill) < 0) or np.any(np.asarray(self.clip_skill) >= S):
            raise SchemaError("clip_skill out of range", path)
        if W == 0:
            raise SchemaError("dataset has no windows", path)
        wf = np.asarray(self.window_frame)
        wc = np.asarray(self.window_clip)
        if wf.min() < 0 or wf.max() >= N or wc.min() < 0 or wc.max() >= C:
            raise SchemaError("window_frame/window_clip out of range", path)
        if np.any(np.asarray(self.frame_clip)[wf] != wc) or np.any(np.asarray(self.frame_index)[wf] < self.history - 1):
            raise SchemaError("a window crosses a clip boundary", path)
        ws = np.asarray(self.window_skill)
        if np.any(np.diff(ws) < 0) or np.any(np.asarray(self.clip_skill)[wc] != ws):
            raise SchemaError("window_skill is not grouped by skill or disagrees with clip_skill", path)
        start = np.asarray(self.skill_window_start)
        count = np.asarray(self.skill_window_count)
        if np.any(count != np.bincount(ws, minlength=S)) or \
                np.any(start != np.concatenate([[0], np.cumsum(count)[:-1]])):
            raise SchemaError("skill_window_start/skill_window_count disagree with window_skill", path)


# --------------------------------------------------------------------------- writing


def _str_array(values: list[str]) -> np.ndarray:
    return np.array([v.encode() for v in values], dtype=h5py.string_dtype("utf-8"))


def write_dataset(ds: AmpDataset, path: str | Path, force: bool = False) -> Path:
    """Write ``ds`` atomically to ``path``. Refuses to overwrite without ``force``."""
    path = Path(path)
    ds.check(path)
    with h5_output(path, force=force) as f:
        a = f.attrs
        a["schema"] = SCHEMA
        a["schema_version"] = SCHEMA_VERSION
        a["name"] = ds.name
        a["description"] = ds.description
        a["robot"] = ds.robot
        a["fps"] = float(ds.fps)
        a["history"] = int(ds.history)
        a["feature_dim"] = int(ds.feature_dim)
        a["obs_dim"] = int(ds.obs_dim)
        a["num_skills"] = int(ds.num_skills)
        a["one_hot"] = bool(ds.one_hot)
        a["skill_names"] = json.dumps(list(ds.skill_names))
        a["skills"] = json.dumps(ds.skills)
        a["feature_layout"] = ds.layout.to_json()
        a["joints"] = json.dumps(list(ds.joints))
        a["feet_bodies"] = json.dumps(list(ds.feet_bodies))
        a["hand_bodies"] = json.dumps(list(ds.hand_bodies))
        a["model_joints"] = json.dumps(ds.model_joints)
        a["noise"] = json.dumps(ds.noise, sort_keys=True)
        a["excluded"] = json.dumps(ds.excluded)
        a["spec_text"] = ds.spec_text
        a["spec_path"] = ds.spec_path
        a["quality"] = json.dumps(ds.quality, sort_keys=True)
        a["motionkit_version"] = ds.motionkit_version
        if ds.cycles:
            a["cycles"] = json.dumps(ds.cycles, sort_keys=True)
        for name, (_, kind, unit) in {**DATASETS, **OPTIONAL_DATASETS}.items():
            arr = getattr(ds, name)
            if arr is None:
                continue
            if kind == "S":
                data = _str_array(list(arr))
            elif kind == "i":
                data = np.asarray(arr, dtype=np.int64)
            elif kind == "b":
                data = np.asarray(arr, dtype=bool)
            elif name == "windows":
                data = np.asarray(arr, dtype=np.float32)
            else:
                data = np.asarray(arr, dtype=np.float64)
            # fletcher32 (numeric data): HDF5 verifies every chunk's checksum on read; flipped bits are an error
            d = f.create_dataset(name, data=data, fletcher32=kind != "S" and data.size > 0)
            d.attrs["unit"] = unit
    return path


# --------------------------------------------------------------------------- reading


def _attr_str(f: h5py.File, key: str) -> str:
    v = f.attrs[key]
    return v.decode() if isinstance(v, bytes) else str(v)


def _json_attr(f: h5py.File, key: str, path: Path) -> Any:
    try:
        return json.loads(_attr_str(f, key))
    except (json.JSONDecodeError, TypeError):
        raise SchemaError(f"attribute '{key}' is not valid JSON", path) from None


def read_dataset(path: str | Path) -> AmpDataset:
    """Read and check a dataset file; every problem is one :class:`SchemaError` line naming the file."""
    path = Path(path)
    hint = {"motionkit.clip": " (a robot clip; pack clips into a dataset with `motionkit pack`)"}
    with open_checked_h5(path, SCHEMA, SCHEMA_VERSION, ATTRS, DATASETS, "AMP dataset", hint) as f, \
            corrupt_file_errors(path, "AMP dataset"):
        arrays: dict[str, Any] = {}
        try:
            for name, (_, kind, _) in DATASETS.items():
                raw = f[name][()]
                if kind == "S":
                    arrays[name] = [x.decode() if isinstance(x, bytes) else str(x) for x in raw]
                else:
                    arrays[name] = raw
            for name in OPTIONAL_DATASETS:
                arrays[name] = np.asarray(f[name][()], dtype=bool) if name in f else None
        except (OSError, KeyError, ValueError) as e:
            raise SchemaError(f"corrupt or truncated dataset '{name}' ({str(e).splitlines()[0]})", path) from None
        try:
            layout = FeatureLayout.from_json(_attr_str(f, "feature_layout"))
        except (json.JSONDecodeError, KeyError, TypeError):
            raise SchemaError("attribute 'feature_layout' is malformed", path) from None
        ds = AmpDataset(
            name=_attr_str(f, "name"),
            description=_attr_str(f, "description"),
            robot=_attr_str(f, "robot"),
            fps=float(f.attrs["fps"]),
            history=int(f.attrs["history"]),
            skill_names=_json_attr(f, "skill_names", path),
            one_hot=bool(f.attrs["one_hot"]),
            skills=_json_attr(f, "skills", path),
            layout=layout,
            joints=_json_attr(f, "joints", path),
            feet_bodies=_json_attr(f, "feet_bodies", path),
            hand_bodies=_json_attr(f, "hand_bodies", path),
            model_joints=_json_attr(f, "model_joints", path),
            noise=_json_attr(f, "noise", path),
            excluded=_json_attr(f, "excluded", path),
            spec_text=_attr_str(f, "spec_text"),
            spec_path=_attr_str(f, "spec_path"),
            quality=_json_attr(f, "quality", path),
            motionkit_version=_attr_str(f, "motionkit_version"),
            cycles=_json_attr(f, "cycles", path) if "cycles" in f.attrs else {},
            path=path,
            **arrays,
        )
        if int(f.attrs["feature_dim"]) != ds.feature_dim or int(f.attrs["obs_dim"]) != ds.obs_dim \
                or int(f.attrs["num_skills"]) != ds.num_skills:
            raise SchemaError("feature_dim/obs_dim/num_skills attributes disagree with the layout and skills", path)
    ds.windows = np.ascontiguousarray(ds.windows, dtype=np.float32)
    ds.check(path)
    return ds


def dataset_robot(path: str | Path) -> str:
    """The robot a dataset file records (its ``robot`` attribute), after the schema checks of
    :func:`read_dataset`'s header; one SchemaError line for a bad file."""
    path = Path(path)
    with open_checked_h5(path, SCHEMA, SCHEMA_VERSION, ("robot",), (), "AMP dataset") as f, \
            corrupt_file_errors(path, "AMP dataset"):
        return _attr_str(f, "robot")


def is_dataset_file(path: str | Path) -> bool:
    """True if ``path`` is readable HDF5 with schema ``motionkit.amp_dataset`` (no further checks)."""
    try:
        with h5py.File(path, "r") as f:
            s = f.attrs.get("schema")
    except OSError:
        return False
    return (s.decode() if isinstance(s, bytes) else s) == SCHEMA


# --------------------------------------------------------------------------- loader


@dataclass
class ReferenceStates:
    """A batch of reference states for reference state initialisation (RSI)."""

    qpos: Any  # (B, Q)
    qvel: Any  # (B, V)
    skill: Any  # (B,) skill ids
    frame: Any  # (B,) frame index into the dataset's frames
    feature_history: Any  # (B, H, D) features of frames t-H+1 .. t (to seed an env's discriminator history)


class AmpLoader:
    """Random batches of AMP windows and reference states, from memory.

    ``backend="numpy"`` returns float32 numpy arrays; ``backend="torch"``
    returns torch tensors on ``device`` (the tables are moved there once).
    Sampling is uniform with replacement. ``seed`` makes the draws repeatable.
    """

    def __init__(self, dataset: AmpDataset | str | Path, seed: int | None = None, backend: str = "numpy",
                 device: Any = "cpu"):
        ds = dataset if isinstance(dataset, AmpDataset) else read_dataset(dataset)
        if backend not in ("numpy", "torch"):
            raise ValueError(f"backend must be 'numpy' or 'torch', not {backend!r}")
        self.dataset = ds
        self.backend = backend
        self.rng = np.random.default_rng(seed)
        self._W = ds.num_windows
        self._S = ds.num_skills
        self._hd = ds.history * ds.feature_dim
        self._start = np.asarray(ds.skill_window_start, dtype=np.int64)
        self._count = np.asarray(ds.skill_window_count, dtype=np.int64)
        self._nonempty = np.flatnonzero(self._count > 0)
        self._windows = np.ascontiguousarray(ds.windows, dtype=np.float32)
        self._window_skill = np.asarray(ds.window_skill, dtype=np.int64)
        self._window_frame = np.asarray(ds.window_frame, dtype=np.int64)
        hist = np.arange(-ds.history + 1, 1, dtype=np.int64)
        self._hist = hist
        if backend == "torch":
            import torch

            self._torch = torch
            self.device = torch.device(device)
            self._t_windows = torch.as_tensor(self._windows, device=self.device)
            self._t_qpos = torch.as_tensor(np.asarray(ds.qpos, dtype=np.float32), device=self.device)
            self._t_qvel = torch.as_tensor(np.asarray(ds.qvel, dtype=np.float32), device=self.device)
            self._t_features = torch.as_tensor(np.asarray(ds.features, dtype=np.float32), device=self.device)
        else:
            self._qpos = np.asarray(ds.qpos, dtype=np.float64)
            self._qvel = np.asarray(ds.qvel, dtype=np.float64)
            self._features32 = np.asarray(ds.features, dtype=np.float32)

    # ------------------------------------------------------------------ indices
    def _skill_ids(self, batch: int, skill: int | str | np.ndarray | None, balanced: bool) -> np.ndarray | None:
        if skill is None:
            if not balanced:
                return None
            return self._nonempty[self.rng.integers(0, len(self._nonempty), batch)]
        if isinstance(skill, str):
            skill = self.dataset.skill_id(skill)
        ids = np.asarray(skill, dtype=np.int64)
        if ids.ndim == 0:
            ids = np.full(batch, int(ids))
        if ids.shape != (batch,):
            raise ValueError(f"skill must be one id or ({batch},) ids, got shape {ids.shape}")
        if ids.min() < 0 or ids.max() >= self._S:
            raise ValueError(f"skill ids must be in [0, {self._S})")
        if np.any(self._count[ids] == 0):
            raise ValueError("a requested skill has no windows")
        return ids

    def window_indices(self, batch: int, skill: int | str | np.ndarray | None = None,
                       balanced: bool = False) -> np.ndarray:
        """``(batch,)`` window indices: uniform over all windows; of one skill (id or name) or of a
        skill per row (``(batch,)`` ids); or, with ``balanced``, a uniform skill then a uniform window."""
        ids = self._skill_ids(batch, skill, balanced)
        if ids is None:
            return self.rng.integers(0, self._W, batch)
        return self._start[ids] + (self.rng.random(batch) * self._count[ids]).astype(np.int64)

    # ------------------------------------------------------------------ windows
    def windows(self, batch: int, skill: int | str | np.ndarray | None = None, *, mismatched: bool = False,
                balanced: bool = False, return_skill: bool = False) -> Any:
        """A batch of AMP observations ``(batch, obs_dim)`` float32.

        With ``mismatched`` every row's one-hot is replaced by a different,
        uniformly drawn skill: reference motion under a wrong label, a
        negative for a skill-conditioned discriminator (needs >= 2 skills).
        ``return_skill`` also returns the skill ids written in the one-hot.
        """
        idx = self.window_indices(batch, skill, balanced)
        skills = self._window_skill[idx]
        if self.backend == "torch":
            t = self._torch
            out = t.index_select(self._t_windows, 0, t.as_tensor(idx, device=self.device))
        else:
            out = self._windows[idx]
        if mismatched:
            if self._S < 2 or not self.dataset.one_hot:
                raise ValueError("mismatched skill labels need a dataset with >= 2 skills and a one-hot")
            skills = (skills + self.rng.integers(1, self._S, batch)) % self._S
            rows = np.arange(batch)
            if self.backend == "torch":
                t = self._torch
                out[:, self._hd:] = 0
                out[t.as_tensor(rows, device=self.device), t.as_tensor(self._hd + skills, device=self.device)] = 1
            else:
                out[:, self._hd:] = 0
                out[rows, self._hd + skills] = 1
        if return_skill:
            return out, (self._torch.as_tensor(skills, device=self.device) if self.backend == "torch" else skills)
        return out

    # ------------------------------------------------------------------ states
    def states(self, batch: int, skill: int | str | np.ndarray | None = None, *,
               balanced: bool = False) -> ReferenceStates:
        """Random reference states for RSI: ``qpos``, ``qvel`` (float64 numpy / float32 torch), the skill,
        the frame, and its feature history (frames t-H+1 .. t, never crossing a clip)."""
        idx = self.window_indices(batch, skill, balanced)
        frame = self._window_frame[idx]
        skills = self._window_skill[idx]
        hist_idx = frame[:, None] + self._hist[None, :]
        if self.backend == "torch":
            t = self._torch
            fi = t.as_tensor(frame, device=self.device)
            return ReferenceStates(
                qpos=t.index_select(self._t_qpos, 0, fi), qvel=t.index_select(self._t_qvel, 0, fi),
                skill=t.as_tensor(skills, device=self.device), frame=fi,
                feature_history=self._t_features[t.as_tensor(hist_idx, device=self.device)],
            )
        return ReferenceStates(qpos=self._qpos[frame], qvel=self._qvel[frame], skill=skills, frame=frame,
                               feature_history=self._features32[hist_idx])
