"""PNG pictures: rendered rollout frames (trainer.evaluation.render, `trainer rollout --png`) and learning curves (`trainer plot`)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_record import run  # noqa: E402,F401  (module fixture: a 1-iteration BHL run on a synthetic dataset)

from motionkit.errors import MotionkitError  # noqa: E402
from motionkit.robot import RobotSpec  # noqa: E402
from trainer.cli import main  # noqa: E402
from trainer.env import build_model  # noqa: E402
from trainer.evaluation.plots import plot_runs, read_log  # noqa: E402
from trainer.evaluation.render import CameraSettings, render_frames  # noqa: E402


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG file"
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


@pytest.fixture(scope="module")
def bhl_model():
    spec = RobotSpec.load("bhl")
    model, _ = build_model(spec)
    return spec, model


def _renders(model, qpos, body, **kw):
    try:
        return render_frames(model, qpos, body, CameraSettings(width=160, height=120), **kw)
    except MotionkitError as e:  # no OpenGL context on this machine (no EGL/OSMesa library)
        pytest.skip(str(e))


def _yawed(q: np.ndarray, yaw: float) -> np.ndarray:
    from motionkit import rotations as R

    out = q.copy()
    out[3:7] = R.quat_mul(R.yaw_quat(np.array([yaw])), q[None, 3:7])[0]
    return out


def test_render_frames_follow_the_robot_in_profile(bhl_model):
    spec, model = bhl_model
    body = model.body(spec.root_body).id
    q0 = model.qpos0.copy()
    q0[2] = 0.8  # the root a little above its nominal height: stands in the air, fully in view
    moved = q0.copy()
    moved[0] += 3.0
    states = np.stack([q0, moved, _yawed(q0, np.pi / 2), _yawed(q0, 2.0)])
    imgs = _renders(model, states, body)
    assert [im.shape for im in imgs] == [(120, 160, 3)] * 4
    assert all(im.dtype == np.uint8 and im.std() > 10 for im in imgs)  # not a blank frame
    # silhouettes from the geom-id rendering: the camera tracks the root and looks at its side whatever the
    # heading, so moving 3 m or turning leaves the robot's silhouette where and what it was
    robot = model.geom_bodyid != 0
    masks = [(s >= 0) & robot[np.clip(s, 0, None)] for s in _renders(model, states, body, segmentation=True)]
    assert masks[0].sum() > 0.01 * masks[0].size
    ys, xs = np.nonzero(masks[0])
    assert abs(xs.mean() - 80) < 16 and abs(ys.mean() - 60) < 30  # centred horizontally, in the frame
    for m in masks[1:]:
        assert (m & masks[0]).sum() / (m | masks[0]).sum() > 0.98
    # a different pose is a different silhouette
    bent = q0.copy()
    bent[model.jnt_qposadr[1:5]] += 0.6
    (bent_seg,) = _renders(model, bent[None], body, segmentation=True)
    bent_mask = (bent_seg >= 0) & robot[np.clip(bent_seg, 0, None)]
    assert (bent_mask & masks[0]).sum() / (bent_mask | masks[0]).sum() < 0.98


def test_rollout_png_contact_sheet(run, tmp_path, capsys):  # noqa: F811
    out = tmp_path / "sheet.png"
    code = main(["rollout", str(run / "run"), str(run / "bhl.h5"), "--envs", "2", "--steps", "20",
                 "--png", str(out), "--png-every", "5"])
    if code != 0 and "cannot render" in capsys.readouterr().err:
        pytest.skip("no OpenGL context")
    assert code == 0
    assert "contact sheet" in capsys.readouterr().out
    w, h = _png_size(out)
    assert w > 400 and h > 200
    # an existing file is refused, nothing else written
    assert main(["rollout", str(run / "run"), str(run / "bhl.h5"), "--envs", "2", "--steps", "2",
                 "--png", str(out)]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sheet.png"]


def _write_log(path: Path, n: int) -> None:
    rows = [{"iteration": i, "wall_s": 2.0 * i, "samples_per_s": 3000.0, "episode_length": 10.0 + i,
             "task_reward": 0.1 + 0.01 * i, "style_reward": 0.7 - 0.01 * i, "d_reference": 0.1 * i / n,
             "d_policy": -0.1 * i / n, "disc_acc_reference": 0.9, "disc_acc_policy": None} for i in range(n)]
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))


def test_plot_runs_writes_png_and_refuses_overwrite(tmp_path):
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
        _write_log(tmp_path / name / "log.jsonl", 40)
    out = tmp_path / "curves.png"
    assert main(["plot", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(out), "--label", "A",
                 "--label", "B"]) == 0
    w, h = _png_size(out)
    assert w > 800 and h > 400
    before = out.read_bytes()
    assert main(["plot", str(tmp_path / "a"), "--out", str(out)]) == 2
    assert out.read_bytes() == before
    assert plot_runs([tmp_path / "a"], out, force=True) == out


def test_plot_bad_logs(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["plot", str(tmp_path / "empty"), "--out", str(tmp_path / "x.png")]) == 2
    assert "no training log" in capsys.readouterr().err
    bad = tmp_path / "bad"
    bad.mkdir()
    _write_log(bad / "log.jsonl", 3)
    with open(bad / "log.jsonl", "a") as f:
        f.write('{"iteration": 3, "wall_s"\n')  # truncated line
    with pytest.raises(MotionkitError, match="line 4: not JSON"):
        read_log(bad)
    assert not (tmp_path / "x.png").exists()


def test_curve_smoothing_is_a_trailing_nan_skipping_mean():
    from trainer.evaluation.plots import _smooth

    y = np.array([1.0, np.nan, 3.0, 4.0, np.nan, np.nan, np.nan, 8.0])
    np.testing.assert_allclose(_smooth(y, 3), [1.0, 1.0, 2.0, 3.5, 3.5, 4.0, np.nan, 8.0], equal_nan=True)
    np.testing.assert_array_equal(_smooth(y, 1), y)
