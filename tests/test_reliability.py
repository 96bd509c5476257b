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
