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
