"""Held-out checks of the quality gate (issue 13), for want of unseen takes (../shared/mocap holds
only the shipped files): (a) the Bandai clips read through a second skeleton map written by
docs/skeletons.md (benchmarks/heldout/bandai_acme.toml: no toe or neck joints), (b) the second half
of every shipped clip (another start, heading and contact phase).

    .venv/bin/python -m benchmarks.heldout_check map|half
"""
import sys, collections
from pathlib import Path
from motionkit.robot import RobotSpec, available
from motionkit.retarget.pipeline import retarget_clip
from motionkit.quality import evaluate_clip
from motionkit.manifest import Manifest
from motionkit.paths import raw_mocap_dir
mode = sys.argv[1] if len(sys.argv) > 1 else 'map'
man = Manifest.load(None)
entries = [e for e in man.clips if (raw_mocap_dir() / e.file).is_file()]
passed = collections.Counter(); tot = collections.Counter(); fails = []
for robot in available():
    spec = RobotSpec.load(robot)
    for e in entries:
        f = raw_mocap_dir() / e.file
        if mode == 'map':
            if e.skeleton != 'bandai': continue
            clip, _ = retarget_clip(f, spec, skeleton=str(Path(__file__).parent / 'heldout' / 'bandai_acme.toml'), clip_name=e.name + '_acme', skill=e.skill)
        else:
            from motionkit.skeleton import load_motion
            n = load_motion(f, e.skeleton)[0].num_frames
            clip, _ = retarget_clip(f, spec, skeleton=e.skeleton, frames=(n // 2, n), clip_name=e.name + '_half', skill=e.skill)
        rep = evaluate_clip(clip, spec)
        tot[robot] += 1; passed[robot] += rep.passed
        if not rep.passed: fails.append(f"{robot}/{clip.clip}: " + '; '.join(rep.reasons))
print(mode, {r: f"{passed[r]}/{tot[r]}" for r in tot}, 'total', sum(passed.values()), '/', sum(tot.values()))
for x in fails: print('  ', x)
