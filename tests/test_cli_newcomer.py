"""What a new user meets first on the command line (issue 13 item 6)."""

from __future__ import annotations

import subprocess
import sys

from motionkit.paths import raw_mocap_dir


def _motionkit(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "motionkit.cli", *args], capture_output=True, text=True, cwd=cwd)


def test_bad_input_prints_one_error_line_only(tmp_path):
    bad = tmp_path / "broken.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n")
    out = tmp_path / "out"
    p = _motionkit("retarget", str(bad), "--robot", "all", "--out", str(out))
    assert p.returncode != 0
    assert p.stdout == ""  # no summary table
    lines = p.stderr.splitlines()
    assert len(lines) == 1, p.stderr  # no progress bar, one line for the four robots
    assert lines[0].startswith("motionkit: error: ") and "broken.bvh" in lines[0]
    assert not out.exists()


def test_summary_table_states_units(tmp_path):
    p = _motionkit("retarget", str(raw_mocap_dir() / "sfu" / "0005_Walking001.bvh"), "--robot", "bhl",
                   "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr
    assert "worst IK res. [m]" in p.stdout and "worst penetr. [m]" in p.stdout


def test_retarget_help_lists_robots_skeletons_and_out_default():
    p = _motionkit("retarget", "--help")
    text = " ".join(p.stdout.split())
    for name in ("g1", "bhl", "cassie", "digit", "sfu", "bandai"):
        assert name in text
    assert "default: ./processed" in text


def test_parallel_workers_report_each_clip_once(tmp_path):
    """--workers 2: every clip appears once in the summary, as written (the pool's results carry copies of the
    jobs; matching them by identity listed every clip a second time as "not tried")."""
    bvh = str(raw_mocap_dir() / "sfu" / "0005_Walking001.bvh")
    p = _motionkit("retarget", bvh, "--robot", "bhl,cassie", "--workers", "2", "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr
    rows = [ln for ln in p.stdout.splitlines() if "sfu_0005_walking001" in ln]
    assert len(rows) == 2 and all(" ok " in r for r in rows), p.stdout
    assert "not tried" not in p.stdout
    assert sorted(f.parent.name for f in tmp_path.rglob("*.h5")) == ["bhl", "cassie"]
