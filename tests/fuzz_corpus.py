"""The fuzz corpus of the reliability tests (tests/test_reliability.py, docs/reliability.md).

:func:`bvh_mutants` turns a valid BVH into named mutants, each of which the
reader must refuse with one ``FILE[:LINE]: problem`` line; :func:`flip_bits`
damages file bytes reproducibly. Run as a script it writes the corpus:

    .venv/bin/python tests/fuzz_corpus.py OUT_DIR [SOURCE.bvh]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

# mutant name -> the problem its error names (a lower-case fragment of the message)
EXPECTED: dict[str, str] = {
    "empty": "empty",
    "no_motion": "frames",
    "frames_zero": "positive",
    "frames_text": "frame count",
    "frame_time_zero": "frame time",
    "frame_time_negative": "frame time",
    "frame_time_nan": "frame time",
    "frame_time_1e-9": "implausible frame time",
    "frame_time_100": "implausible frame time",
    "long_duration": "implausible duration",
    "truncated": "truncated",
    "extra_frame": "more frame lines",
    "short_line": "expected",
    "long_line": "expected",
    "non_numeric": "non-numeric",
    "nan_value": "non-finite",
    "inf_value": "non-finite",
    "rotation_1e30": "implausible rotation",
    "root_position_1e30": "implausible position",
    "root_position_1e6": "implausible position",
    "offset_1e9": "implausible offset",
    "root_teleport": "implausible jump",
    "joint_spin": "implausible jump",
    "unbalanced_braces": "",
    "missing_channels": "",
    "bad_channel": "",
}


def _split(text: str) -> tuple[list[str], int]:
    lines = text.splitlines()
    motion = next(i for i, ln in enumerate(lines) if ln.strip() == "MOTION")
    return lines, motion


def bvh_mutants(text: str) -> dict[str, str]:
    """``{name: mutated BVH text}`` for every name in :data:`EXPECTED` (frames start 3 lines after MOTION)."""
    lines, m = _split(text)
    head, frames = lines[: m + 3], [ln for ln in lines[m + 3:] if ln.strip()]
    first = frames[0].split()

    def with_frames(fr: list[str], count: int | None = None, ft: str | None = None) -> str:
        h = list(head)
        h[m + 1] = f"Frames: {len(fr) if count is None else count}"
        if ft is not None:
            h[m + 2] = f"Frame Time: {ft}"
        return "\n".join(h + fr) + "\n"

    def edit(k: int, col: int, value: str) -> list[str]:
        fr = list(frames)
        toks = fr[k].split()
        toks[col] = value
        fr[k] = " ".join(toks)
        return fr

    rot_col = next(i for i, ln in enumerate(lines) if "CHANNELS" in ln)  # root channels line
    root_ch = lines[rot_col].split()[2:]
    rcol = next(i for i, c in enumerate(root_ch) if c.lower().endswith("rotation"))
    pcol = next(i for i, c in enumerate(root_ch) if c.lower().endswith("position"))
    mid = len(frames) // 2
    teleport = edit(mid, pcol, str(float(first[pcol]) + 2000.0))  # 2000 units in one frame
    # the root's rotation flicks 170 degrees for one frame and back: the head moves metres in 1/120 s
    spin = edit(mid, rcol, str(float(frames[mid].split()[rcol]) + 170.0))
    offset_line = next(i for i, ln in enumerate(lines) if ln.strip().startswith("OFFSET"))
    out = {
        "empty": "",
        "no_motion": "\n".join(lines[: m + 1]) + "\n",
        "frames_zero": with_frames(frames, count=0),
        "frames_text": with_frames(frames).replace(f"Frames: {len(frames)}", "Frames: many"),
        "frame_time_zero": with_frames(frames, ft="0"),
        "frame_time_negative": with_frames(frames, ft="-0.01"),
        "frame_time_nan": with_frames(frames, ft="nan"),
        "frame_time_1e-9": with_frames(frames, ft="1e-9"),
        "frame_time_100": with_frames(frames, ft="100"),
        "long_duration": with_frames(frames, ft="0.9"),
        "truncated": with_frames(frames[: len(frames) // 2], count=len(frames)),
        "extra_frame": with_frames(frames + [frames[-1]], count=len(frames)),
        "short_line": with_frames(frames[:mid] + [" ".join(frames[mid].split()[:-1])] + frames[mid + 1:]),
        "long_line": with_frames(frames[:mid] + [frames[mid] + " 0"] + frames[mid + 1:]),
        "non_numeric": with_frames(edit(mid, 4, "abc")),
        "nan_value": with_frames(edit(mid, 4, "nan")),
        "inf_value": with_frames(edit(mid, 4, "inf")),
        "rotation_1e30": with_frames(edit(mid, rcol, "1e30")),
        "root_position_1e30": with_frames(edit(mid, pcol, "1e30")),
        "root_position_1e6": with_frames(edit(mid, pcol, "1e6")),
        "offset_1e9": "\n".join(lines[:offset_line] + [lines[offset_line].split("OFFSET")[0] + "OFFSET 1e9 0 0"]
                                + lines[offset_line + 1:]) + "\n",
        "root_teleport": with_frames(teleport),
        "joint_spin": with_frames(spin),
        "unbalanced_braces": "\n".join(ln for ln in lines if ln.strip() != "}" or lines.index(ln) != m - 1) + "\n",
        "missing_channels": "\n".join(ln for k, ln in enumerate(lines) if k != rot_col) + "\n",
        "bad_channel": "\n".join(lines[:rot_col] + [lines[rot_col].replace("rotation", "spin", 1)]
                                 + lines[rot_col + 1:]) + "\n",
    }
    # long_duration: 0.9 s frames of a clip long enough to exceed an hour
    reps = int(3600 / 0.9 / len(frames)) + 2
    out["long_duration"] = with_frames(frames * reps, ft="0.9")
    assert set(out) == set(EXPECTED)
    return out


def flip_bits(data: bytes, n: int, seed: int, start: int = 0, stop: int | None = None) -> bytes:
    """``data`` with ``n`` distinct bits in ``[start, stop)`` (bytes) inverted, reproducibly from ``seed``."""
    stop = len(data) if stop is None else stop
    rng = np.random.default_rng(seed)
    buf = bytearray(data)
    bits = rng.choice((stop - start) * 8, size=min(n, (stop - start) * 8), replace=False)
    for b in bits:
        buf[start + int(b) // 8] ^= 1 << (int(b) % 8)
    return bytes(buf)


def main(argv: list[str]) -> int:
    out = Path(argv[0])
    src = Path(argv[1]) if len(argv) > 1 else Path(__file__).resolve().parent.parent / "raw_mocap" / "sfu" / \
        "0005_Walking001.bvh"
    out.mkdir(parents=True, exist_ok=True)
    for name, text in bvh_mutants(src.read_text()).items():
        (out / f"{name}.bvh").write_text(text)
    print(f"wrote {len(EXPECTED)} mutants of {src} to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
