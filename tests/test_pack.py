"""Dataset specs, packing, the dataset file and its loader (motionkit/pack.py, motionkit/dataset.py).

Clips come from the real retarget pipeline on short shipped clips, sliced into
several short clips, in a module-scoped fixture; a private manifest and clips
folder keep the tests independent of processed/.
"""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import h5py
import mujoco
import numpy as np
import pytest

from motionkit.fileio import reseal_h5
from motionkit import cli
from motionkit.clip import RobotClip, write_clip
from motionkit.dataset import AmpLoader, read_dataset
from motionkit.errors import ConfigError, MotionkitError, SchemaError
from motionkit.features import FEATURES, amp_observation, sequence_features, state_from_qpos
from motionkit.manifest import Manifest
from motionkit.pack import DatasetSpec, noise_velocities, pack, resolve_skills
from motionkit.paths import PROJECT_ROOT, raw_mocap_dir
from motionkit.retarget.pipeline import retarget_clip
from motionkit.robot import RobotSpec

ROBOTS = ["g1", "bhl", "cassie", "digit"]
MAIN = "g1"  # the paper's noise-substitution robot (waist and wrist groups)
SFU = raw_mocap_dir() / "sfu" / "0005_Walking001.bvh"  # 270 frames at 120 Hz -> 68 at 30 Hz
RUN = raw_mocap_dir() / "bandai" / "dataset-2_run_normal_001.bvh"  # 68 frames at 30 Hz

LENIENT = """
# everything generous except ground penetration (the defect the exclusion test plants)
[skating]
max_p95 = 100.0
[self_collision]
max_depth = 1.0
[joint_limits]
max_violations = 1000000
[smoothness]
max_joint_velocity = 1000.0
max_spikes = 1000000
[ik]
max_residual_mean = 10.0
max_constraint_residual = 10.0
[consistency]
max_error = 10.0
"""


def sliced(clip: RobotClip, start: int, stop: int, name: str) -> RobotClip:
    """Frames [start, stop) of a clip as a new clip (every array is time-first)."""
    arrays = {f.name: getattr(clip, f.name)[start:stop] for f in dataclasses.fields(clip)
              if isinstance(getattr(clip, f.name), np.ndarray)}
    return dataclasses.replace(clip, clip=name, **arrays)


def sunk(clip: RobotClip, depth: float, name: str) -> RobotClip:
    """The whole robot moved ``depth`` down: feet below the floor, everything else consistent."""
    qpos = clip.qpos.copy()
    qpos[:, 2] -= depth
    dz = np.array([0.0, 0.0, depth])
    return dataclasses.replace(
        clip, clip=name, qpos=qpos, root_pos=clip.root_pos - dz, feet_pos_world=clip.feet_pos_world - dz,
        hands_pos_world=clip.hands_pos_world - dz, foot_height=clip.foot_height - depth,
    )


class World:
    """Clips of every robot in ``root/clips/<robot>/``, a manifest that lists them, spec helpers."""

    def __init__(self, root: Path):
        self.root = root
        self.specs = {r: RobotSpec.load(r) for r in ROBOTS}
        self.clips: dict[str, dict[str, RobotClip]] = {}
        for r in ROBOTS:
            d = root / "clips" / r
            walk, _ = retarget_clip(SFU, self.specs[r], clip_name="walk", skill="walk")
            made = {"walk_a": sliced(walk, 0, 36, "walk_a"), "walk_b": sliced(walk, 32, 68, "walk_b")}
            if r == MAIN:
                run, _ = retarget_clip(RUN, self.specs[r], frames=(0, 40), clip_name="run_a", skill="run")
                made["run_a"] = run
                made["walk_sunk"] = sunk(made["walk_a"], 0.05, "walk_sunk")
            for name, c in made.items():
                write_clip(c, d / f"{name}.h5")
            self.clips[r] = made
        # a digit clip under a g1 clip name: "a clip of another robot"
        shutil.copy(root / "clips" / "digit" / "walk_a.h5", root / "clips" / MAIN / "alien.h5")
        self.manifest = root / "clips.toml"
        self.manifest.write_text(f"""
[standins]
paperwalk = "walk"

[[clip]]
name = "walk_a"
file = "{SFU}"
skeleton = "sfu"
skill = "walk"

[[clip]]
name = "walk_b"
file = "{SFU}"
skeleton = "sfu"
skill = "walk"

[[clip]]
name = "walk_sunk"
file = "{SFU}"
skeleton = "sfu"
skill = "walk-sunk"

[[clip]]
name = "run_a"
file = "{RUN}"
skeleton = "bandai"
skill = "run"

[[clip]]
name = "paper_walk"
file = "{root / 'absent' / 'Paper_Walk.bvh'}"
skeleton = "sfu"
skill = "paperwalk"
optional = true
""")
        self.lenient = root / "lenient.toml"
        self.lenient.write_text(LENIENT)
        self.out = root / "out"
        self.out.mkdir()

    def spec(self, robot: str = MAIN, *, name: str = "t", skills: str | None = None, features: list[str] | None = None,
             noise: str = "", extra: str = "exclude_failed = false") -> Path:
        if skills is None:
            skills = ('[[skill]]\nname = "walk"\nclips = ["walk_a", "walk_b"]\n\n'
                      '[[skill]]\nname = "run"\nclips = ["run_a"]\n')
        feats = "" if features is None else f"features = {features!r}".replace("'", '"')
        path = self.root / f"{name}.toml"
        path.write_text(f'name = "{name}"\nrobot = "{robot}"\n{feats}\nhistory = 3\n'
                        f'clips_dir = "{self.root / "clips" / robot}"\nmanifest = "{self.manifest}"\n{extra}\n'
                        f'{noise}\n{skills}')
        return path


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> World:
    return World(tmp_path_factory.mktemp("pack"))


@pytest.fixture(scope="module")
def plain(world):
    """The main robot's two-skill dataset without noise."""
    return pack(world.spec(name="plain"), world.out / "plain.h5").dataset


NOISE = "[noise]\ngroups = [\"waist\", \"wrists\"]\nsigma = 0.05\nseed = 7\n"


@pytest.fixture(scope="module")
def noisy(world):
    return pack(world.spec(name="noisy", noise=NOISE), world.out / "noisy.h5").dataset


# --------------------------------------------------------------------------- windows and one-hot


def test_windows_are_three_frames_of_one_clip(world, plain):
    ds = read_dataset(world.out / "plain.h5")
    H, D = ds.history, ds.feature_dim
    assert H == 3
    assert ds.num_windows == sum(int(n) - 3 for n in ds.clip_frames)  # windows end at t >= 3 (t-3 differenced)
    for w in range(ds.num_windows):
        t = int(ds.window_frame[w])
        frames = [t - 2, t - 1, t]
        assert len({int(ds.frame_clip[f]) for f in frames}) == 1, f"window {w} crosses a clip boundary"
        assert int(ds.frame_clip[t]) == int(ds.window_clip[w])
        expect = np.concatenate([ds.features[f] for f in frames]).astype(np.float32)
        np.testing.assert_array_equal(ds.windows[w, : H * D], expect)
    # the first window of every clip starts at the clip's second frame (the first has no predecessor)
    first = ds.window_frame[np.r_[0, np.flatnonzero(np.diff(ds.window_clip)) + 1]]
    np.testing.assert_array_equal(first, ds.clip_offsets + 3)
    # the features of a frame are those of the clip it came from
    c = world.clips[MAIN]["walk_b"]
    k = ds.clip_names.index("walk_b")
    rows = ds.features[ds.clip_offsets[k] : ds.clip_offsets[k] + ds.clip_frames[k]]
    np.testing.assert_allclose(rows[:, ds.layout.group("feet_pos_local").slice],
                               c.feet_pos_local.reshape(len(c.qpos), -1), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(ds.qpos[ds.clip_offsets[k] : ds.clip_offsets[k] + ds.clip_frames[k]], c.qpos)


def test_with_history_is_what_pack_writes_with_that_history(world, plain):
    """AmpDataset.with_history(H) rebuilds the windows from the stored rows exactly as pack does with history H."""
    spec = world.spec(name="h5")
    spec.write_text(spec.read_text().replace("history = 3", "history = 5"))
    packed = pack(spec, world.out / "h5.h5").dataset
    rebuilt = plain.with_history(5)
    assert rebuilt.history == 5 and rebuilt.obs_dim == 5 * plain.feature_dim + plain.num_skills
    for key in ("windows", "window_frame", "window_clip", "window_skill", "skill_window_start", "skill_window_count"):
        np.testing.assert_array_equal(getattr(rebuilt, key), getattr(packed, key), err_msg=key)
    assert rebuilt.num_windows == plain.num_windows - 2 * plain.num_clips  # two frames fewer a clip
    same = plain.with_history(3)  # the identity
    np.testing.assert_array_equal(same.windows, plain.windows)
    with pytest.raises(SchemaError, match="shorter than history"):
        plain.with_history(int(plain.clip_frames.min()))


def test_one_hot_matches_the_spec(plain):
    ds = plain
    assert ds.skill_names == ["walk", "run"]
    assert ds.clip_names == ["walk_a", "walk_b", "run_a"]
    assert list(ds.clip_skill) == [0, 0, 1]
    hd = ds.history * ds.feature_dim
    assert ds.obs_dim == hd + 2 and ds.windows.shape[1] == ds.obs_dim
    np.testing.assert_array_equal(ds.windows[:, hd:], np.eye(2, dtype=np.float32)[ds.window_skill])
    np.testing.assert_array_equal(ds.window_skill, ds.clip_skill[ds.window_clip])
    assert list(ds.skill_window_count) == [33 + 33, ds.clip_frames[2] - 3]


def test_skills_by_label_and_without_one_hot(world, plain):
    skills = '[[skill]]\nname = "run"\nlabel = "run"\n\n[[skill]]\nname = "walk"\n'  # label defaults to the name
    ds = pack(world.spec(name="labels", skills=skills, extra="exclude_failed = false\ncondition_on_skill = false"),
              world.out / "labels.h5").dataset
    assert ds.skill_names == ["run", "walk"] and ds.clip_names == ["run_a", "walk_a", "walk_b"]
    assert ds.one_hot_width == 0 and ds.obs_dim == 3 * ds.feature_dim
    assert read_dataset(world.out / "labels.h5").obs_dim == ds.obs_dim
    with pytest.raises(ValueError, match="mismatched"):
        AmpLoader(ds).windows(4, mismatched=True)


# --------------------------------------------------------------------------- noise substitution


def test_noise_columns_are_gaussian_and_nothing_else_changes(world, plain, noisy):
    spec = world.specs[MAIN]
    joints = [j for g in ("waist", "wrists") for j in spec.groups[g]]
    assert joints, "the main robot needs waist and wrist joints"
    cols = noisy.layout.joint_columns(joints)
    pos, vel = cols["joint_pos"], cols["joint_vel"]
    mask = np.zeros(noisy.feature_dim, dtype=bool)
    mask[pos] = mask[vel] = True
    np.testing.assert_array_equal(noisy.noise_columns, mask)
    # the feet do not depend on the waist and wrists: bit for bit as without noise; the hands follow the
    # substituted joints by forward kinematics (they differ, and equal FK of the stored reference states)
    feet = noisy.layout.group("feet_pos_local").slice
    np.testing.assert_array_equal(noisy.features[:, feet], plain.features[:, feet])
    hands = noisy.layout.group("hands_pos_local").slice
    assert np.abs(noisy.features[:, hands] - plain.features[:, hands]).max() > 1e-3
    model = spec.model
    fs = _fspec(spec, noisy)
    for k in range(noisy.num_clips):
        sl = slice(noisy.clip_offsets[k], noisy.clip_offsets[k] + noisy.clip_frames[k])
        rows = sequence_features(state_from_qpos(model, fs, noisy.qpos[sl]), fs, 1.0 / 30.0)
        np.testing.assert_allclose(noisy.features[sl], rows, rtol=0, atol=1e-12)
    # the reference states carry the noise too (RSI starts where the discriminator's data is), nothing else
    qn, dn = spec.qpos_indices(joints), spec.dof_indices(joints)
    other_q = np.setdiff1d(np.arange(noisy.qpos.shape[1]), qn)
    other_d = np.setdiff1d(np.arange(noisy.qvel.shape[1]), dn)
    np.testing.assert_array_equal(noisy.qpos[:, other_q], plain.qpos[:, other_q])
    np.testing.assert_array_equal(noisy.qvel[:, other_d], plain.qvel[:, other_d])
    np.testing.assert_array_equal(noisy.qpos[:, qn], noisy.features[:, pos])
    hd = noisy.history * noisy.feature_dim
    np.testing.assert_array_equal(noisy.windows[:, hd:], plain.windows[:, hd:])
    # positions ~ N(0, 0.05^2)
    x = noisy.features[:, pos]
    n = x.size
    assert abs(x.mean()) < 4 * 0.05 / np.sqrt(n)
    assert abs(x.std() / 0.05 - 1) < 0.08
    assert not np.allclose(x, plain.features[:, pos])
    # velocities: backward differences of the noise positions at 30 Hz, clip by clip (the features' operator),
    # in the features and in the reference states' qvel
    for k in range(noisy.num_clips):
        sl = slice(noisy.clip_offsets[k], noisy.clip_offsets[k] + noisy.clip_frames[k])
        np.testing.assert_allclose(noisy.features[sl][:, vel], noise_velocities(noisy.features[sl][:, pos], 30.0),
                                   rtol=0, atol=1e-12)
        np.testing.assert_allclose(noisy.features[sl][1:, vel], np.diff(noisy.qpos[sl][:, qn], axis=0) * 30.0,
                                   rtol=0, atol=1e-9)
        np.testing.assert_allclose(noisy.qvel[sl][:, dn], noisy.features[sl][:, vel], rtol=0, atol=1e-12)
    v = noisy.features[:, vel]
    assert 0.7 * 0.05 * 30 * np.sqrt(2) < v.std() < 1.3 * 0.05 * 30 * np.sqrt(2)  # i.i.d. draws: sqrt(2) sigma fps
    assert noisy.noise["sigma"] == 0.05 and noisy.noise["joints"] == joints
    # the same seed gives the same dataset
    again = pack(world.spec(name="noisy2", noise=NOISE), world.out / "noisy2.h5").dataset
    np.testing.assert_array_equal(again.features, noisy.features)


# --------------------------------------------------------------------------- quality exclusion


def test_failed_clips_are_excluded(world):
    skills = ('[[skill]]\nname = "walk"\nclips = ["walk_a", "walk_b", "walk_sunk"]\n\n'
              '[[skill]]\nname = "run"\nclips = ["run_a"]\n')
    extra = f'exclude_failed = true\nquality_thresholds = "{world.lenient}"'
    ds = pack(world.spec(name="qc", skills=skills, extra=extra), world.out / "qc.h5").dataset
    assert ds.clip_names == ["walk_a", "walk_b", "run_a"]
    assert [e["clip"] for e in ds.excluded] == ["walk_sunk"]
    assert "penetration" in " ".join(ds.excluded[0]["reasons"])
    assert read_dataset(world.out / "qc.h5").excluded == ds.excluded
    # --include-failed keeps it
    kept = pack(world.spec(name="qc2", skills=skills, extra=extra), world.out / "qc2.h5", include_failed=True).dataset
    assert "walk_sunk" in kept.clip_names and not kept.excluded
    assert [e["clip"] for e in kept.quality["failed_included"]] == ["walk_sunk"]
    # a skill whose every clip fails is an error, and nothing is written
    only = '[[skill]]\nname = "sunk"\nclips = ["walk_sunk"]\n'
    with pytest.raises(ConfigError, match="no usable clip"):
        pack(world.spec(name="qc3", skills=only, extra=extra), world.out / "qc3.h5")
    assert not (world.out / "qc3.h5").exists()


# --------------------------------------------------------------------------- bad specs


def _bad_cases(world: World) -> dict[str, tuple[Path, str]]:
    return {
        "missing clip": (world.spec(name="b1", skills='[[skill]]\nname = "walk"\nclips = ["walk_a", "nope"]\n'),
                         "clip 'nope' is not in the manifest"),
        "clip of another robot": (world.spec(name="b2", skills='[[skill]]\nname = "walk"\nclips = ["alien"]\n'),
                                  "is of robot digit"),
        "unknown feature": (world.spec(name="b3", features=["joint_pos", "elbow_flair"]), "unknown feature"),
        "unknown joint group": (world.spec(name="b4", noise='[noise]\ngroups = ["tail"]\nsigma = 0.05\n'),
                                "'tail' is not a joint group"),
        "hands of a robot without hands": (world.spec("bhl", name="b5", features=["joint_pos", "hands_pos_local"],
                                                      skills='[[skill]]\nname = "walk"\nclips = ["walk_a"]\n'),
                                           "has no hands"),
        "unknown key": (world.spec(name="b6", extra="exclude_failed = false\nhistroy = 3"), "unknown key histroy"),
        "unknown skill label": (world.spec(name="b7", skills='[[skill]]\nname = "moonwalk"\n'),
                                "no manifest clip has skill label 'moonwalk'"),
    }


@pytest.mark.parametrize("case", ["missing clip", "clip of another robot", "unknown feature", "unknown joint group",
                                  "hands of a robot without hands", "unknown key", "unknown skill label"])
def test_bad_specs_fail_clearly_and_write_nothing(world, case, capsys):
    spec, message = _bad_cases(world)[case]
    out = world.root / "bad" / f"{spec.stem}.h5"
    with pytest.raises(ConfigError, match=message) as e:
        pack(spec, out)
    assert str(spec) in str(e.value) and "\n" not in str(e.value)
    assert not out.exists() and not (out.parent.exists() and any(out.parent.iterdir()))
    # the CLI: one line on stderr, exit 2, nothing written
    assert cli.main(["pack", str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("motionkit: error:") and "\n" not in err and message.split("'")[0] in err
    assert not out.exists()


def test_existing_output_is_kept_without_force(world, plain):
    path = world.out / "plain.h5"
    before = path.read_bytes()
    with pytest.raises(MotionkitError, match="--force"):
        pack(world.spec(name="plain"), path)
    assert path.read_bytes() == before


# --------------------------------------------------------------------------- reading


def test_truncated_and_foreign_files_are_refused(world, plain, tmp_path):
    good = world.out / "plain.h5"
    data = good.read_bytes()
    cases = {}
    cases["truncated"] = tmp_path / "truncated.h5"
    cases["truncated"].write_bytes(data[: len(data) // 2])
    cases["clip"] = world.root / "clips" / MAIN / "walk_a.h5"
    cases["text"] = tmp_path / "text.h5"
    cases["text"].write_text("hello\n")
    cases["foreign"] = tmp_path / "foreign.h5"
    with h5py.File(cases["foreign"], "w") as f:
        f["x"] = np.zeros(3)
    cases["no windows"] = tmp_path / "nowin.h5"
    shutil.copy(good, cases["no windows"])
    with h5py.File(cases["no windows"], "a") as f:
        del f["windows"]
    reseal_h5(cases["no windows"])  # a deliberate edit: record its checksum
    cases["inconsistent"] = tmp_path / "inconsistent.h5"
    shutil.copy(good, cases["inconsistent"])
    with h5py.File(cases["inconsistent"], "a") as f:
        wf = f["window_frame"][()]
        wf[0] = 0  # a window ending at a clip's first frame would cross into nothing
        f["window_frame"][...] = wf
    reseal_h5(cases["inconsistent"])  # a deliberate edit: record its checksum
    cases["missing"] = tmp_path / "missing.h5"
    for name, path in cases.items():
        with pytest.raises(SchemaError) as e:
            read_dataset(path)
        msg = str(e.value)
        assert msg.startswith(str(path)) and "\n" not in msg, (name, msg)
    with pytest.raises(SchemaError, match="not a motionkit AMP dataset"):
        read_dataset(cases["clip"])
    assert read_dataset(good).num_windows == plain.num_windows


# --------------------------------------------------------------------------- env parity


def _all_features(spec: RobotSpec) -> list[str]:
    return [f for f in FEATURES if f != "hands_pos_local" or spec.hands]


@pytest.mark.parametrize("robot", ROBOTS)
def test_kinematic_replay_through_the_env_reproduces_the_packed_windows(world, robot):
    """The parity test: a packed clip replayed kinematically through the environment's own feature path
    (LocomotionEnv.set_state, one frame a control step) gives every packed window of the clip to 1e-6."""
    from trainer.config import EnvConfig
    from trainer.env import LocomotionEnv

    spec = world.specs[robot]
    ds = pack(world.spec(robot, name=f"parity_{robot}", features=_all_features(spec),
                         skills='[[skill]]\nname = "walk"\nclips = ["walk_a", "walk_b"]\n'),
              world.out / f"parity_{robot}.h5").dataset
    assert ds.joints == list(spec.actuated_joints)
    assert not set(spec.passive_joints) & set(ds.layout.group("joint_pos").columns)
    env = LocomotionEnv(spec, EnvConfig(num_envs=1, rsi_prob=0.0, threads=1), features=ds.layout.names,
                        amp_history=ds.history, num_skills=ds.num_skills, reference=AmpLoader(ds, seed=0))
    assert env.control_dt == pytest.approx(1.0 / ds.fps)
    for k in range(ds.num_clips):
        sl = slice(int(ds.clip_offsets[k]), int(ds.clip_offsets[k] + ds.clip_frames[k]))
        qpos, qvel = env._dataset_qpos(ds.qpos[sl], ds.qvel[sl])
        env.skill[0] = int(ds.clip_skill[k])
        compared = 0
        for t in range(qpos.shape[0]):
            env.set_state([0], qpos[t:t + 1], qvel[t:t + 1], continue_history=t > 0)
            w = np.flatnonzero(ds.window_frame == sl.start + t)
            if len(w):
                np.testing.assert_allclose(env.amp_observation()[0], ds.windows[int(w[0])], rtol=0, atol=1e-6)
                compared += 1
        assert compared == ds.clip_frames[k] - ds.history


def _fspec(spec: RobotSpec, ds):
    from motionkit.features import FeatureSpec

    fs = FeatureSpec.build(spec, ds.layout.names)
    assert fs.layout == ds.layout  # the layout a reader rebuilds matches the stored one
    return fs


# --------------------------------------------------------------------------- loader


def test_loader_batches(world, plain):
    ds = plain
    hd = ds.history * ds.feature_dim
    L = AmpLoader(world.out / "plain.h5", seed=0)
    b = L.windows(512)
    assert b.shape == (512, ds.obs_dim) and b.dtype == np.float32
    rows = {ds.windows[w, :hd].tobytes(): int(ds.window_skill[w]) for w in range(ds.num_windows)}
    assert all(r[:hd].tobytes() in rows for r in b)
    one = L.windows(256, skill="run")
    assert np.all(one[:, hd + 1] == 1) and all(rows[r[:hd].tobytes()] == 1 for r in one)
    per_row = np.arange(300) % 2
    mixed = L.windows(300, skill=per_row)
    np.testing.assert_array_equal(np.argmax(mixed[:, hd:], axis=1), per_row)
    bal = L.windows(4000, balanced=True)
    assert 0.4 < bal[:, hd].mean() < 0.6  # skills drawn equally often although walk has more windows
    neg, label = L.windows(400, mismatched=True, return_skill=True)
    np.testing.assert_array_equal(np.argmax(neg[:, hd:], axis=1), label)
    assert np.all(neg[:, hd:].sum(axis=1) == 1)
    assert all(rows[r[:hd].tobytes()] != lab for r, lab in zip(neg, label)), "a mismatched label matched"
    st = L.states(64, skill=0)
    np.testing.assert_array_equal(st.qpos, ds.qpos[st.frame])
    np.testing.assert_array_equal(st.qvel, ds.qvel[st.frame])
    assert np.all(st.skill == 0)
    for k in range(64):
        t = st.frame[k]
        np.testing.assert_array_equal(st.feature_history[k], ds.features[t - 2 : t + 1].astype(np.float32))
    # repeatable with a seed
    np.testing.assert_array_equal(AmpLoader(ds, seed=3).windows(10), AmpLoader(ds, seed=3).windows(10))


def test_loader_torch(plain):
    import torch

    L = AmpLoader(plain, seed=0, backend="torch")
    b = L.windows(128, mismatched=True)
    assert isinstance(b, torch.Tensor) and b.shape == (128, plain.obs_dim) and b.dtype == torch.float32
    st = L.states(8)
    assert st.qpos.shape == (8, plain.qpos.shape[1]) and st.feature_history.shape == (8, 3, plain.feature_dim)
    mean, std = plain.obs_normalizer()
    assert mean.shape == std.shape == (plain.obs_dim,) and np.all(std > 0)


# --------------------------------------------------------------------------- CLI


def test_cli_pack_and_inspect(world, capsys):
    spec = world.spec(name="cli", noise=NOISE)
    out = world.out / "cli.h5"
    assert cli.main(["pack", str(spec), "--out", str(out)]) == 0
    assert read_dataset(out).skill_names == ["walk", "run"]
    capsys.readouterr()
    assert cli.main(["inspect", str(out), "--columns"]) == 0
    text = capsys.readouterr().out
    for needle in (f"robot {MAIN}", "walk", "run", "joint_pos", "hands_pos_local", "noise substitution",
                   "waist", "motionkit 0.1.0"):
        assert needle in text, needle
    assert cli.main(["inspect", str(world.root / "clips" / MAIN / "walk_a.h5")]) == 2
    assert "not a motionkit AMP dataset" in capsys.readouterr().err
    # --clips-root ROOT reads ROOT/<robot>/ and writes there by default; an existing output needs --force
    other = world.root / "elsewhere"
    shutil.copytree(world.root / "clips" / MAIN, other / MAIN)
    assert cli.main(["pack", str(spec), "--clips-root", str(other), "--quiet"]) == 0
    assert read_dataset(other / MAIN / "cli.h5").clip_files[0].startswith(str(other))
    assert cli.main(["pack", str(spec), "--clips-root", str(other)]) == 2
    assert "--force" in capsys.readouterr().err
    assert cli.main(["pack", str(spec), "--clips-root", str(other), "--force", "--quiet"]) == 0


# --------------------------------------------------------------------------- skill resolution and shipped specs


def test_standins_replace_absent_paper_clips(world, tmp_path):
    m = Manifest.load(world.manifest)
    cdir = world.root / "clips" / MAIN
    spec = DatasetSpec.load(world.spec(name="s1", skills='[[skill]]\nname = "paperwalk"\nclips = ["paper_walk"]\n'))
    (r,) = resolve_skills(spec, m, cdir)
    assert r.clips == ["walk_a", "walk_b"] and "stand-in 'walk'" in r.source
    spec = DatasetSpec.load(world.spec(name="s2", skills='[[skill]]\nname = "paperwalk"\n'))
    (r,) = resolve_skills(spec, m, cdir)
    assert r.clips == ["walk_a", "walk_b"]
    spec = DatasetSpec.load(world.spec(name="s3", skills='[[skill]]\nname = "paperwalk"\nstandin = false\n'))
    with pytest.raises(ConfigError, match="absent"):
        resolve_skills(spec, m, cdir)
    # once the paper's file is dropped in, it is used
    (world.root / "absent").mkdir(exist_ok=True)
    shutil.copy(SFU, world.root / "absent" / "Paper_Walk.bvh")
    try:
        spec = DatasetSpec.load(world.spec(name="s4", skills='[[skill]]\nname = "paperwalk"\nclips = ["paper_walk"]\n'))
        (r,) = resolve_skills(spec, Manifest.load(world.manifest), cdir)
        assert r.clips == ["paper_walk"] and r.source == "clips"
    finally:
        (world.root / "absent" / "Paper_Walk.bvh").unlink()


SHIPPED = sorted((PROJECT_ROOT / "datasets").glob("*.toml"))


def test_shipped_specs_parse_and_resolve():
    names = {p.stem for p in SHIPPED}
    assert {f"{r}_paper" for r in ROBOTS} <= names and "g1_bandai_styles" in names
    manifest = Manifest.load()
    paper = {"cat-walk": "sfu_0018_catwalk001", "walk": "sfu_0007_walking001", "jog": "sfu_0005_jogging001"}
    from motionkit.features import FeatureSpec

    for path in SHIPPED:
        spec = DatasetSpec.load(path)
        robot = RobotSpec.load(spec.robot)
        fs = FeatureSpec.build(robot, spec.features)
        if spec.noise is not None:
            for g in spec.noise.groups:
                assert robot.groups[g] and set(robot.groups[g]) <= set(fs.joints), (path.name, g)
        assert spec.history == 3 and spec.fps == 30.0 and spec.exclude_failed
        for r in resolve_skills(spec, manifest, spec.default_clips_dir):
            assert r.clips, (path.name, r.name)
            if path.stem.endswith("_paper"):
                entry = manifest.by_name(paper[r.name])
                want = [entry.name] if entry.present else \
                    [c.name for c in manifest.skill_clips(manifest.standins[r.name])]
                assert r.clips == want, (path.name, r.name)
    bhl = DatasetSpec.load(PROJECT_ROOT / "datasets" / "bhl_paper.toml")
    assert "feet_vel_local" in bhl.features
    g1 = DatasetSpec.load(PROJECT_ROOT / "datasets" / "g1_bandai_styles.toml")
    assert len(g1.skills) == len({c.skill for c in manifest.clips if c.file.parent.name == "bandai"})


def test_pack_takes_the_robots_control_rate_only(world):
    """One control rate (robot.toml [sim] timestep x substeps): a spec's fps other than it, or a clip at another
    rate (retargeted with --fps), is one error line; without fps the dataset is at the robot's rate."""
    rate = world.specs[MAIN].control_rate
    spec = world.spec(name="r1", extra="exclude_failed = false\nfps = 60.0")
    with pytest.raises(ConfigError, match=rf"fps = 60, but robot {MAIN}'s control rate is {rate:g} Hz") as e:
        pack(spec, world.out / "r1.h5")
    assert "\n" not in str(e.value) and str(spec) in str(e.value)
    write_clip(dataclasses.replace(world.clips[MAIN]["walk_a"], clip="walk_60", fps=60.0),
               world.root / "clips" / MAIN / "walk_60.h5")
    spec = world.spec(name="r2", skills='[[skill]]\nname = "walk"\nclips = ["walk_60"]\n')
    with pytest.raises(ConfigError, match=rf"walk_60.h5 is at 60 Hz, robot {MAIN}'s control rate is {rate:g} Hz") as e:
        pack(spec, world.out / "r2.h5")
    assert "\n" not in str(e.value) and not (world.out / "r2.h5").exists()
    assert DatasetSpec.load(world.spec(name="r3")).fps is None
