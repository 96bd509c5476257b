"""The compiled-model cache (motionkit.robot.cached_model): same model, faster, and never stale."""

from __future__ import annotations

import shutil

import numpy as np

from motionkit.paths import robots_dir
from motionkit.robot import RobotSpec


def _copy_robot(tmp_path, name="bhl"):
    root = tmp_path / "robots"
    shutil.copytree(robots_dir() / name, root / name)
    return root


def testcached_model_equals_compiled_and_follows_edits(tmp_path, monkeypatch):
    root = _copy_robot(tmp_path)
    monkeypatch.setenv("MOTIONKIT_ROBOTS", str(root))
    monkeypatch.setenv("MOTIONKIT_CACHE", str(tmp_path / "cache"))
    first = RobotSpec.load("bhl").ik_model
    files = sorted((tmp_path / "cache" / "models").glob("*.mjb"))
    assert len(files) == 2  # the plain model and the IK model
    again = RobotSpec.load("bhl").ik_model  # read back from the cache
    monkeypatch.setenv("MOTIONKIT_CACHE", "off")
    fresh = RobotSpec.load("bhl").ik_model
    for a, b in ((first, again), (fresh, again)):
        for attr in ("body_pos", "body_quat", "site_pos", "geom_size", "jnt_range", "body_mass"):
            np.testing.assert_array_equal(getattr(a, attr), getattr(b, attr))
    # An edited MJCF compiles afresh: a heavier torso shows in the cached path at once.
    monkeypatch.setenv("MOTIONKIT_CACHE", str(tmp_path / "cache"))
    xml = root / "bhl" / "bhl.xml"
    text = xml.read_text()
    assert 'mass="' in text
    m0 = RobotSpec.load("bhl").model
    xml.write_text(text.replace('mass="', 'mass="1', 1))
    m1 = RobotSpec.load("bhl").model
    assert not np.array_equal(m0.body_mass, m1.body_mass)


def test_unwritable_cache_still_loads(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    monkeypatch.setenv("MOTIONKIT_CACHE", str(blocker))  # models/ cannot be created under a file
    assert RobotSpec.load("bhl").ik_model.nq > 0


def test_copies_share_an_entry_and_edits_are_pruned(tmp_path, monkeypatch):
    """The key is the robot folder's content: a copy elsewhere (a fresh clone, a worktree) reads the same
    entry; each edit makes a new one and only the 3 most recently used of a robot and kind stay."""
    monkeypatch.setenv("MOTIONKIT_CACHE", str(tmp_path / "cache"))
    cache = tmp_path / "cache" / "models"
    for i in range(2):
        monkeypatch.setenv("MOTIONKIT_ROBOTS", str(_copy_robot(tmp_path / f"copy{i}")))
        RobotSpec.load("bhl").model
    assert len(list(cache.glob("bhl-model-*.mjb"))) == 1
    xml = tmp_path / "copy1" / "robots" / "bhl" / "bhl.xml"
    text = xml.read_text()
    masses = []
    for i in range(5):
        xml.write_text(text.replace('mass="', f'mass="{i + 1}', 1))
        masses.append(RobotSpec.load("bhl").model.body_mass.copy())
    assert len(list(cache.glob("bhl-model-*.mjb"))) == 3
    assert len({m.tobytes() for m in masses}) == 5  # each edit compiled afresh
