"""Fault injection and first-run checks (issue 15): full disks, absurd input, corrupt and stale files,
concurrent writers, bad trainer settings, and what a newcomer trips on.

Each test recreates one hole and checks the behaviour that fixes it. The full-disk tests need a
small tmpfs, so they run as root (where ``mount -t tmpfs`` works) and are skipped with a reason
elsewhere. ``tests/fuzz_corpus.py`` generates the BVH mutants; ``docs/reliability.md`` has the table.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import mujoco
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


# --------------------------------------------------------------------------- 9, 10, 11, 14: first run


def test_printed_rerun_hint_runs_in_a_fresh_shell(tmp_path: Path) -> None:
    """9: `view`/the demo print how to open the recording; in a shell without the venv on PATH the
    printed command must still exist (the venv's script by path)."""
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    code = "from motionkit.paths import tool_command; print(tool_command('rerun'))"
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out != "rerun"  # not reachable by name here
    assert Path(out).is_absolute() and os.access(out, os.X_OK), out
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == ".venv/bin/rerun" or Path(out).is_absolute()
    env["PATH"] = f"{Path(sys.executable).parent}:/usr/bin:/bin"  # an activated venv
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "rerun"
    readme = (ROOT / "README.md").read_text()
    assert "source .venv/bin/activate" in readme and ".venv/bin/motionkit" in readme


def test_pyproject_license_is_spdx_and_tensorboard_is_an_extra() -> None:
    """10: the SPDX license string (no setuptools deprecation warning) with a setuptools that reads it;
    11: TensorBoard installable as the `tensorboard` extra."""
    doc = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert doc["project"]["license"] == "BSD-3-Clause"
    req = [r for r in doc["build-system"]["requires"] if r.startswith("setuptools")]
    assert len(req) == 1 and ">=" in req[0] and int(req[0].split(">=")[1].split(".")[0]) >= 77, req
    extra = doc["project"]["optional-dependencies"]["tensorboard"]
    assert any(r.startswith("tensorboard==") for r in extra)
    assert "tensorboard --logdir" in (ROOT / "README.md").read_text()


def test_mujoco_warnings_do_not_write_log_into_working_directory(tmp_path: Path, monkeypatch) -> None:
    """14: a diverging simulation makes MuJoCo warn; its default handler appends MUJOCO_LOG.TXT to the
    working directory (the checkout under `make test`). The warning counter must still count."""
    monkeypatch.chdir(tmp_path)
    m = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body><freejoint/><geom size='.1'/></body></worldbody></mujoco>")
    d = mujoco.MjData(m)
    d.qvel[:] = np.nan
    mujoco.mj_step(m, d)
    assert d.warning[mujoco.mjtWarning.mjWARN_BADQVEL].number == 1
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    assert not (ROOT / "MUJOCO_LOG.TXT").exists()


# --------------------------------------------------------------------------- shared data

SFU = ROOT / "raw_mocap" / "sfu" / "0005_Walking001.bvh"
TINY = [
    "--config", "small_cpu", "--envs", "8",
    "--set", "ppo.num_steps_per_env=8", "--set", "policy.actor_hidden=[32]", "--set", "policy.critic_hidden=[32]",
    "--set", "amp.hidden=[32]", "--set", "train.disc_batch_size=64", "--set", "train.disc_updates=2",
    "--set", "env.threads=1", "--set", "amp.replay_capacity=1000",
]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """A retargeted BHL clip, a synthetic BHL dataset and a 2-iteration tiny training run."""
    import torch

    from motionkit.clip import write_clip
    from motionkit.retarget.pipeline import retarget_clip
    from motionkit.robot import RobotSpec
    from trainer.cli import main as trainer_main
    from trainer.synthetic import synthetic_dataset

    torch.set_num_threads(1)
    d = tmp_path_factory.mktemp("reliability")
    clip, _ = retarget_clip(SFU, RobotSpec.load("bhl"), clip_name="walk", skill="walk")
    write_clip(clip, d / "clips" / "walk.h5")
    synthetic_dataset("bhl", d / "bhl.h5", features=("joint_pos", "joint_vel", "feet_pos_local", "feet_vel_local"))
    assert trainer_main(["fit", str(d / "bhl.h5"), "--robot", "bhl", *TINY, "--iterations", "2",
                         "--out", str(d / "run")]) == 0
    return d


# --------------------------------------------------------------------------- 1: full disk


class SmallDisk:
    """A tmpfs of ``size_kb`` at ``path``; :meth:`fill` leaves only ``free`` bytes."""

    def __init__(self, path: Path, size_kb: int):
        self.path = path
        self.size_kb = size_kb

    def fill(self, free: int) -> None:
        st = os.statvfs(self.path)
        avail = st.f_bavail * st.f_frsize
        with open(self.path / "filler", "ab") as f:
            f.write(b"\0" * max(0, avail - free))

    def leftovers(self) -> list[Path]:
        """Temporary files left anywhere on the disk (there must be none)."""
        return [p for p in self.path.rglob("*") if p.name.endswith(".tmp") or ".tmp" in p.name]


@pytest.fixture
def small_disk(tmp_path):
    """A 4 MiB tmpfs (root only: tests that need it skip with the reason elsewhere)."""
    if os.geteuid() != 0:
        pytest.skip("full-disk tests mount a small tmpfs, which needs root (os.geteuid() != 0)")
    mnt = tmp_path / "disk"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mnt)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield SmallDisk(mnt, 4096)
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def _last_error(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert lines, "no error output"
    return lines[-1]


def _assert_disk_full(rc: int, err: str, under: Path) -> None:
    assert rc != 0
    last = _last_error(err)
    assert "no space left" in last and str(under) in last, last
    assert "Traceback" not in err, err[-2000:]


def test_full_disk_retarget_stops_with_one_line_and_keeps_finished_clips(small_disk, tmp_path, capsys):
    from motionkit import cli
    from motionkit.clip import read_clip

    second = tmp_path / "walk_copy.bvh"
    second.write_text(SFU.read_text())
    assert cli.main(["retarget", str(SFU), "--robot", "g1", "--out", str(tmp_path / "probe")]) == 0
    size = next((tmp_path / "probe").rglob("*.h5")).stat().st_size
    capsys.readouterr()
    small_disk.fill(int(size * 1.5))  # room for one clip, not two
    out = small_disk.path / "out"
    rc = cli.main(["retarget", str(SFU), str(second), "--robot", "g1", "--skeleton", "sfu", "--out", str(out)])
    cap = capsys.readouterr()
    _assert_disk_full(rc, cap.err, out)
    assert "1 clips written, 1 not written" in _last_error(cap.err)
    clips = sorted(out.rglob("*.h5"))
    assert len(clips) == 1 and read_clip(clips[0]).num_frames > 0
    assert small_disk.leftovers() == []
    # freeing space and rerunning resumes: the finished clip is skipped, the other written
    (small_disk.path / "filler").unlink()
    assert cli.main(["retarget", str(SFU), str(second), "--robot", "g1", "--skeleton", "sfu", "--out", str(out)]) == 0
    assert len(sorted(out.rglob("*.h5"))) == 2 and "1 outputs exist" in capsys.readouterr().out


def test_full_disk_validate_view_pack(data, small_disk, capsys):
    from motionkit import cli

    small_disk.fill(0)
    d = small_disk.path
    cases = {
        "validate --report": (["validate", str(data / "clips"), "--report", str(d / "q.json")], d / "q.json"),
        "validate --plots": (["validate", str(data / "clips"), "--plots", str(d / "plots")], d / "plots"),
        "view --save": (["view", str(data / "clips" / "walk.h5"), "--save", str(d / "v.rrd")], d / "v.rrd"),
    }
    spec = data / "spec.toml"
    spec.write_text(f'name = "w"\nrobot = "bhl"\nhistory = 3\nclips_dir = "{data / "clips"}"\n'
                    'features = ["joint_pos", "joint_vel", "feet_pos_local", "feet_vel_local"]\n'
                    f'exclude_failed = false\n[[skill]]\nname = "walk"\nclips = ["walk"]\n')
    cases["pack"] = (["pack", str(spec), "--out", str(d / "w.h5")], d / "w.h5")
    for name, (argv, target) in cases.items():
        rc = cli.main(argv)
        cap = capsys.readouterr()
        _assert_disk_full(rc, cap.err, target)
        assert not target.exists() or (target.is_dir() and not any(target.rglob("*.png"))), name
        assert small_disk.leftovers() == [], name


def test_full_disk_fit_eval_export(data, small_disk, capsys):
    from trainer import checkpoint
    from trainer.cli import main as trainer_main

    ds = str(data / "bhl.h5")
    resume_size = (data / "run" / checkpoint.RESUME).stat().st_size
    for free in (0, resume_size // 2, int(resume_size * 1.5)):  # at config.toml, at resume.pt, at the checkpoint
        (small_disk.path / "filler").unlink(missing_ok=True)
        for p in sorted(small_disk.path.rglob("*"), reverse=True):
            p.unlink() if p.is_file() else p.rmdir()
        small_disk.fill(free)
        out = small_disk.path / "run"
        rc = trainer_main(["fit", ds, "--robot", "bhl", *TINY, "--iterations", "3", "--out", str(out)])
        cap = capsys.readouterr()
        _assert_disk_full(rc, cap.err, out)
        assert small_disk.leftovers() == [], free
        for pt in out.rglob("*.pt"):  # whatever checkpoint exists is whole
            assert checkpoint.load(pt)["iteration"] >= 1
    small_disk.fill(0)
    rc = trainer_main(["eval", str(data / "run"), "--dataset", ds, "--episodes", "1", "--steps", "10",
                       "--out", str(small_disk.path / "eval")])
    _assert_disk_full(rc, capsys.readouterr().err, small_disk.path / "eval")
    assert not any((small_disk.path / "eval").glob("eval.*")) if (small_disk.path / "eval").exists() else True
    rc = trainer_main(["export", str(data / "run"), "--format", "onnx", "--out", str(small_disk.path / "p.onnx")])
    _assert_disk_full(rc, capsys.readouterr().err, small_disk.path / "p.onnx")
    assert not (small_disk.path / "p.onnx").exists() and small_disk.leftovers() == []


# --------------------------------------------------------------------------- 2, 8: absurd BVH input (fuzz corpus)


def test_bvh_fuzz_corpus_gives_one_line_errors_and_no_output(tmp_path, capsys):
    """Every mutant of the fuzz corpus is refused by `motionkit retarget` with exactly one error line that
    names the file (and line where the problem has one) and says what is wrong; nothing is written."""
    from fuzz_corpus import EXPECTED, bvh_mutants

    from motionkit import cli

    corpus = tmp_path / "corpus"
    corpus.mkdir()
    for name, text in bvh_mutants(SFU.read_text()).items():
        (corpus / f"{name}.bvh").write_text(text)
    out = tmp_path / "out"
    tally = {"clear": 0, "other": []}
    for name, fragment in EXPECTED.items():
        p = corpus / f"{name}.bvh"
        rc = cli.main(["retarget", str(p), "--robot", "bhl", "--skeleton", "sfu", "--out", str(out)])
        err = capsys.readouterr().err
        errors = [ln for ln in err.splitlines() if ln.startswith("motionkit: error:")]
        ok = rc != 0 and len(errors) == 1 and str(p) in errors[0] and fragment in errors[0].lower() \
            and "internal error" not in err and "Traceback" not in err
        if ok:
            tally["clear"] += 1
        else:
            tally["other"].append((name, rc, err[-300:]))
    assert tally["other"] == [] and tally["clear"] == len(EXPECTED)
    assert not out.exists() or not list(out.rglob("*.h5"))


def test_bvh_bounds_name_the_line(tmp_path):
    """2: the frame-time and value bounds point at the offending line of the file."""
    from fuzz_corpus import bvh_mutants

    from motionkit.bvh import read_bvh
    from motionkit.errors import BVHError

    lines = SFU.read_text().splitlines()
    motion = lines.index("MOTION")
    muts = bvh_mutants(SFU.read_text())
    for name, line in (("frame_time_100", motion + 3), ("frame_time_1e-9", motion + 3)):
        (tmp_path / f"{name}.bvh").write_text(muts[name])
        with pytest.raises(BVHError) as e:
            read_bvh(tmp_path / f"{name}.bvh", scale=0.0254)
        assert e.value.line == line, (name, str(e.value))
    (tmp_path / "r.bvh").write_text(muts["rotation_1e30"])
    with pytest.raises(BVHError) as e:
        read_bvh(tmp_path / "r.bvh", scale=0.0254)
    mid = (len([ln for ln in lines[motion + 3:] if ln.strip()])) // 2
    assert e.value.line == motion + 4 + mid and "1e+30" in str(e.value)
    (tmp_path / "t.bvh").write_text(muts["root_teleport"])
    with pytest.raises(BVHError, match=r"joint Hips between frames \d+ and \d+: [0-9.e+]+ m/s") as e:
        read_bvh(tmp_path / "t.bvh", scale=0.0254)
    # the shipped clips pass the same bounds
    for f in sorted((ROOT / "raw_mocap").rglob("*.bvh")):
        read_bvh(f, scale=0.0254 if "sfu" in f.parts else 0.01)


# --------------------------------------------------------------------------- 3 (pack part), 4: integrity


def _chunk_range(path: Path, dataset: str) -> tuple[int, int]:
    import h5py

    with h5py.File(path, "r") as f:
        info = f[dataset].id.get_chunk_info(0)
    return info.byte_offset, info.byte_offset + info.size


def _pack_spec(data: Path, clips: Path, names: list[str]) -> Path:
    spec = data / f"spec_{'_'.join(names)}.toml"
    spec.write_text(f'name = "w"\nrobot = "bhl"\nhistory = 3\nclips_dir = "{clips}"\n'
                    'features = ["joint_pos", "joint_vel", "feet_pos_local", "feet_vel_local"]\n'
                    f'[[skill]]\nname = "walk"\nclips = {names!r}\n'.replace("'", '"'))
    return spec


def test_flipped_bits_in_clip_data_are_refused_everywhere(data, tmp_path, capsys):
    """4: a bit flip in a clip's array data fails read_clip, validate, view and pack --include-failed."""
    from fuzz_corpus import flip_bits

    from motionkit import cli
    from motionkit.clip import read_clip
    from motionkit.errors import SchemaError

    clips = tmp_path / "clips"
    clips.mkdir()
    good = (data / "clips" / "walk.h5").read_bytes()
    lo, hi = _chunk_range(data / "clips" / "walk.h5", "joint_pos")
    (clips / "walk.h5").write_bytes(flip_bits(good, 1, seed=3, start=lo, stop=hi))
    with pytest.raises(SchemaError, match="checksum"):
        read_clip(clips / "walk.h5")
    spec = _pack_spec(tmp_path, clips, ["walk"])
    for argv in (["validate", str(clips)], ["view", str(clips / "walk.h5"), "--save", str(tmp_path / "v.rrd")],
                 ["pack", str(spec), "--include-failed", "--out", str(tmp_path / "w.h5")]):
        rc = cli.main(argv)
        err = capsys.readouterr().err
        assert rc == 2 and err.count("\n") == 1 and "walk.h5" in err and "checksum" in err, (argv, err)
    assert not (tmp_path / "v.rrd").exists() and not (tmp_path / "w.h5").exists()


def test_200_bit_flips_never_give_a_traceback(data, tmp_path):
    """4: 200 random bit flips anywhere in a clip or a dataset file: reading either refuses the file with
    one SchemaError line or (flips in unused bytes) returns the original arrays; nothing else."""
    from fuzz_corpus import flip_bits

    from motionkit.clip import read_clip
    from motionkit.dataset import read_dataset
    from motionkit.errors import SchemaError

    outcomes = {"refused": 0, "intact": 0}
    for src, reader, key in ((data / "clips" / "walk.h5", read_clip, "joint_pos"),
                             (data / "bhl.h5", read_dataset, "windows")):
        ref = getattr(reader(src), key)
        raw = src.read_bytes()
        for seed in range(12):
            p = tmp_path / f"{seed}_{src.name}"
            p.write_bytes(flip_bits(raw, 200, seed))
            try:
                back = reader(p)
            except SchemaError as e:
                assert "\n" not in str(e) and p.name in str(e)
                outcomes["refused"] += 1
                continue
            assert np.array_equal(getattr(back, key), ref)
            outcomes["intact"] += 1
    assert outcomes["refused"] >= 20, outcomes


def test_pack_refuses_inconsistent_and_misnamed_clips_even_with_include_failed(data, tmp_path, capsys):
    """4: a 1e30 in joint_pos (a consistent HDF5 file, checksums rewritten) is an inconsistent clip, not a
    quality failure; 3: a clip file copied over another clip's name is refused by pack."""
    import dataclasses
    import shutil

    from motionkit import cli
    from motionkit.clip import read_clip, write_clip

    clips = tmp_path / "clips"
    clips.mkdir()
    walk = read_clip(data / "clips" / "walk.h5")
    bad = walk.joint_pos.copy()
    bad[5, 2] = 1e30  # finite, so the schema check passes; qpos says otherwise
    write_clip(dataclasses.replace(walk, joint_pos=bad), clips / "walk.h5")
    rc = cli.main(["pack", str(_pack_spec(tmp_path, clips, ["walk"])), "--include-failed",
                   "--out", str(tmp_path / "a.h5")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "inconsistent clip file" in err and "walk.h5" in err
    assert not (tmp_path / "a.h5").exists()
    # a statue (the first frame held) written under its own name, then copied over the walk's file
    statue = dataclasses.replace(walk, clip="statue", **{
        f.name: np.repeat(getattr(walk, f.name)[:1], walk.num_frames, axis=0) for f in dataclasses.fields(walk)
        if isinstance(getattr(walk, f.name), np.ndarray)})
    write_clip(statue, tmp_path / "statue.h5")
    shutil.copy(tmp_path / "statue.h5", clips / "walk.h5")
    rc = cli.main(["pack", str(_pack_spec(tmp_path, clips, ["walk"])), "--include-failed",
                   "--out", str(tmp_path / "b.h5")])
    err = capsys.readouterr().err
    assert rc == 2 and "holds clip 'statue', not 'walk'" in err and not (tmp_path / "b.h5").exists()


def test_retarget_redoes_a_truncated_output(tmp_path, capsys):
    """4: an existing output cut short is redone, not skipped; a good one is still skipped."""
    from motionkit import cli
    from motionkit.clip import read_clip

    out = tmp_path / "out"
    assert cli.main(["retarget", str(SFU), "--robot", "bhl", "--out", str(out)]) == 0
    clip = next(out.rglob("*.h5"))
    full = clip.read_bytes()
    clip.write_bytes(full[: len(full) // 3])
    capsys.readouterr()
    assert cli.main(["retarget", str(SFU), "--robot", "bhl", "--out", str(out)]) == 0
    assert "redone: the existing output was unreadable" in capsys.readouterr().out
    assert read_clip(clip).num_frames == 68
    mtime = clip.stat().st_mtime_ns
    assert cli.main(["retarget", str(SFU), "--robot", "bhl", "--out", str(out)]) == 0
    assert "1 outputs exist" in capsys.readouterr().out and clip.stat().st_mtime_ns == mtime


# --------------------------------------------------------------------------- 5: stale temporary files, dead runs' logs


def test_stale_temp_files_of_dead_writers_are_removed(data, tmp_path):
    """5: a dead writer's .tmp (kill -9 mid checkpoint) goes at the next write there; a live writer's stays."""
    import shutil

    from motionkit.fileio import _writer_tag, atomic_output
    from trainer.cli import main as trainer_main

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True)
    host = _writer_tag().rsplit("-", 1)[0]
    run = tmp_path / "run"
    shutil.copytree(data / "run", run)
    stale = run / "checkpoints" / f".ckpt_0000004.pt.{host}-{int(dead.stdout)}.x1y2.tmp"
    stale.write_bytes(b"\0" * 10000)
    live = run / "checkpoints" / f".ckpt_0000004.pt.{host}-{os.getpid()}.x1y3.tmp"
    live.write_bytes(b"\0" * 10)
    other_host = run / "checkpoints" / f".ckpt_0000004.pt.elsewhere-{int(dead.stdout)}.x1y4.tmp"
    other_host.write_bytes(b"\0")
    assert trainer_main(["fit", str(data / "bhl.h5"), "--resume", "--iterations", "3", "--out", str(run)]) == 0
    assert not stale.exists() and live.exists() and other_host.exists()
    with atomic_output(tmp_path / "x.txt") as tmp:  # the write itself leaves nothing behind
        tmp.write_text("x")
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []


def test_fresh_start_does_not_inherit_a_dead_runs_log(data, tmp_path, capsys):
    """5: a run killed before its first checkpoint left log lines 0-9; starting again must not append."""
    import json

    from trainer.cli import main as trainer_main

    run = tmp_path / "run"
    run.mkdir()
    (run / "log.jsonl").write_text("".join(json.dumps({"iteration": i, "task_reward": 9.0}) + "\n" for i in range(10)))
    assert trainer_main(["fit", str(data / "bhl.h5"), *TINY, "--iterations", "2", "--out", str(run)]) == 0
    log = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in log] == [0, 1] and all(r["task_reward"] != 9.0 for r in log)
    assert "removing log.jsonl and events of an earlier run" in capsys.readouterr().out


# --------------------------------------------------------------------------- 6: concurrent retargets


def test_output_appearing_meanwhile_is_not_overwritten(tmp_path):
    """6: the final rename never replaces a file another process created after the existence check."""
    from motionkit.errors import OutputExistsError
    from motionkit.fileio import atomic_output

    target = tmp_path / "c.h5"
    with pytest.raises(OutputExistsError):
        with atomic_output(target) as tmp:
            tmp.write_text("mine")
            target.write_text("theirs")  # the other process finished first
    assert target.read_text() == "theirs" and [p.name for p in tmp_path.iterdir()] == ["c.h5"]


def test_two_concurrent_retargets_into_one_out_both_succeed(tmp_path):
    """6: two `motionkit retarget` processes on the same clips into one --out: both exit 0, each output is
    written once and readable, the slower reports skips, not failures."""
    from motionkit.clip import read_clip

    second = tmp_path / "walk_copy.bvh"
    second.write_text(SFU.read_text())
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "motionkit.cli", "retarget", str(SFU), str(second), "--robot", "bhl",
           "--skeleton", "sfu", "--out", str(out)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    procs = [subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    res = [p.communicate(timeout=300) + (p.returncode,) for p in procs]
    for stdout, stderr, rc in res:
        assert rc == 0, stderr[-2000:]
        assert "failed" not in stdout and "motionkit: error" not in stderr
    clips = sorted(out.rglob("*.h5"))
    assert len(clips) == 2 and all(read_clip(c).num_frames == 68 for c in clips)
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]


# --------------------------------------------------------------------------- 7: trainer settings, divergence


@pytest.mark.parametrize("setting, says", [
    ("ppo.num_mini_batches=0", "ppo.num_mini_batches"),
    ("ppo.learning_rate=-1", "ppo.learning_rate"),
    ("ppo.learning_rate=nan", "ppo.learning_rate is nan"),
    ('ppo.schedule="cosine"', "ppo.schedule: expected one of adaptive, fixed"),  # motionkit.typed_config
    ("ppo.gamma=2", "ppo.gamma"),
    ("amp.learning_rate=0", "amp.learning_rate"),
])
def test_bad_trainer_settings_are_one_line_errors(data, tmp_path, capsys, setting, says):
    from trainer.cli import main as trainer_main

    rc = trainer_main(["fit", str(data / "bhl.h5"), *TINY, "--set", setting, "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and err.startswith("trainer: error:") and says in err, err
    assert not (tmp_path / "r").exists()


def test_divergence_short_of_nan_stops_and_keeps_the_last_good_checkpoint(data, tmp_path):
    """7: a fixed learning rate of 0.5 sends the KL to ~1e9 with finite numbers; the run stops at that
    iteration like on a NaN, and the checkpoint written before stays the latest."""
    import torch

    from trainer import checkpoint
    from trainer.config import resolve
    from trainer.fit import TrainingError, Trainer

    over = [TINY[i + 1] for i in range(len(TINY)) if TINY[i] == "--set"] + ["env.num_envs=8",
                                                                           "train.checkpoint_every=1",
                                                                           "train.iterations=2"]
    tr = Trainer(resolve("small_cpu", "bhl", over), data / "bhl.h5", "bhl", tmp_path / "run")
    tr.run()
    good = checkpoint.latest(tmp_path / "run")
    before = good.read_bytes()
    tr.ppo.cfg.schedule = "fixed"
    tr.ppo._set_learning_rate(0.5)
    tr.cfg.train.iterations = 6
    with pytest.raises(TrainingError) as e:
        tr.run()
    msg = str(e.value)
    assert "iteration 2" in msg and "training diverged (kl" in msg and "last good checkpoint" in msg, msg
    assert checkpoint.latest(tmp_path / "run").read_bytes() == before
    assert all(torch.isfinite(p).all() for p in tr.actor_critic.parameters())  # finite, yet absurd


# --------------------------------------------------------------------------- 15: checkpoint sizes


def test_only_resume_file_carries_the_replay_buffer(data):
    from trainer import checkpoint

    run = data / "run"
    full = checkpoint.load(run / checkpoint.RESUME)
    assert full["replay"] is not None and full["replay"]["size"] > 0
    small = [run / checkpoint.LATEST, *sorted((run / "checkpoints").glob("ckpt_*.pt"))]
    assert len(small) >= 2
    replay_bytes = full["replay"]["features"].numel() * full["replay"]["features"].element_size()
    for p in small:
        assert checkpoint.load(p)["replay"] is None
        # the buffer is the difference (paper/small_cpu runs: 100-200k windows x 110 floats = 44-88 MB)
        assert (run / checkpoint.RESUME).stat().st_size - p.stat().st_size >= 0.95 * replay_bytes, p
    assert os.path.samefile(run / checkpoint.LATEST, sorted((run / "checkpoints").glob("ckpt_*.pt"))[-1])


# --------------------------------------------------------------------------- 16: trainer fit DATASET alone


def test_fit_with_dataset_alone_picks_robot_and_a_cpu_sized_config(data, tmp_path, capsys):
    import torch

    from trainer.cli import default_config
    from trainer.cli import main as trainer_main

    name, extra, why = default_config([])
    if torch.cuda.is_available():
        assert name == "paper"
        return
    assert name == "small_cpu" and extra == ["train.max_wall_s=300"] and "no CUDA device" in why
    assert default_config(["train.iterations=5"])[1] == []  # the user's own length wins
    rc = trainer_main(["fit", str(data / "bhl.h5"), "--iterations", "1", "--envs", "4", "--out", str(tmp_path / "r")])
    out = capsys.readouterr().out
    assert rc == 0
    assert "robot bhl (recorded in the dataset" in out and "no --config given" in out and "small_cpu" in out
    cfg = tomllib.loads((tmp_path / "r" / "config.toml").read_text())
    assert cfg["policy"]["actor_hidden"] == [256, 256] and cfg["env"]["num_envs"] == 4


# --------------------------------------------------------------------------- 12, 13: the demo's export and rollout table


def test_exported_onnx_policy_matches_torch(data, tmp_path, capsys):
    """12: the demo's export stage: ONNX written, onnxruntime reproduces torch's actions."""
    from trainer.cli import main as trainer_main
    from trainer.export import check_onnx

    model = tmp_path / "policy.onnx"
    assert trainer_main(["export", str(data / "run"), "--format", "onnx", "--out", str(model)]) == 0
    chk = check_onnx(data / "run", model, steps=10)
    assert chk["samples"] == 40 and chk["max_abs_diff"] <= 1e-5 and chk["max_abs_action"] > 0
    assert "check_onnx" in (ROOT / "trainer" / "demo.py").read_text()


def test_rollout_table_has_no_nan_row_and_counts_running_episodes(data, capsys):
    """13: with fewer envs than skills a skill has no env: '-' and a note, not a row of nan; episodes still
    running at the end count in the fall rate (only falls end before a time-out in a short rollout)."""
    from trainer.cli import main as trainer_main
    from trainer.fit import rollout_stats

    st = rollout_stats(data / "run", data / "bhl.h5", num_envs=1, steps=30)
    used = [s for s in st["skills"].values() if s["running"] + s["episodes"]]
    unused = [s for s in st["skills"].values() if not s["running"] + s["episodes"]]
    assert len(used) == 1 and len(unused) == 1
    s = used[0]
    assert s["running"] == 1 and 0.0 <= s["fall_rate"] < 1.0  # the env still running at the end is not a fall
    assert trainer_main(["rollout", str(data / "run"), str(data / "bhl.h5"), "--envs", "1", "--steps", "30"]) == 0
    out = capsys.readouterr().out
    assert "nan" not in out and "no env drew skill(s)" in out and "counted as not fallen" in out


def test_ik_solver_failure_names_the_clip_and_frame(tmp_path, capsys, monkeypatch):
    """A QP failure inside mink is one line naming the BVH file and the frame, not "internal error"."""
    import mink

    from motionkit import cli
    from motionkit.paths import raw_mocap_dir
    import motionkit.retarget.mink_solver as ms

    real = mink.solve_ik
    calls = {"n": 0}

    def failing(*a, **k):
        calls["n"] += 1
        if calls["n"] > 60:  # past the first frame's 40 iterations: a frame in the middle of the clip
            raise mink.NoSolutionFound("daqp")
        return real(*a, **k)

    monkeypatch.setattr(ms.mink, "solve_ik", failing)
    bvh = raw_mocap_dir() / "sfu" / "0005_Walking001.bvh"
    rc = cli.main(["retarget", str(bvh), "--robot", "bhl", "--out", str(tmp_path / "out"), "--workers", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1
    assert "0005_Walking001.bvh" in err[0] and "frame " in err[0] and "found no solution" in err[0]
    assert "internal error" not in err[0]
    assert not list((tmp_path / "out").rglob("*.h5"))
