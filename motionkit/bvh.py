"""BVH reader: hierarchy + motion -> global joint positions and rotations, metres, Z up.

Conventions handled here (the rest of motionkit never sees file units or Y up):

* ``scale`` is metres per file unit (inch 0.0254, cm 0.01, m 1); the skeleton
  map states it.
* Euler channels are intrinsic in the listed order, degrees:
  ``R_local = R_a1(a1) @ R_a2(a2) @ R_a3(a3)``. Each joint may list any subset
  of the six channels in any order.
* Position channels replace the joint's OFFSET for that frame (root and
  non-root alike, e.g. the Bandai files have them on every joint).
* Global: ``R_j = R_parent @ R_local``; ``p_j = p_parent + R_parent @ t_j``.
* Y-up files are turned Z-up by ``world = C @ file`` with
  ``C = [[0,0,1],[1,0,0],[0,1,0]]`` (file x, y, z -> world y, z, x); global
  rotations become ``C @ R @ C.T`` and offsets ``C @ offset``.
* End Sites become joints named ``"<parent>_end"`` with ``is_end`` set; they
  have no channels and take their parent's rotation.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from motionkit.errors import BVHError
from motionkit.rotations import euler_to_matrix, matrix_to_quat

#: File (x, y, z) -> world (z, x, y) for Y-up files: ``world = Y_UP_TO_Z_UP @ file``.
Y_UP_TO_Z_UP = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

#: Plausible standing body height range (m) used by :func:`check_body_height`.
BODY_HEIGHT_RANGE = (1.0, 2.5)
# Physical plausibility of the MOTION section (BVHError naming file:line beyond these):
FRAME_TIME_RANGE = (1e-4, 1.0)  # s: 10 kHz .. 1 Hz capture rates
MAX_DURATION_S = 3600.0  # one clip is at most an hour of motion
MAX_POSITION_M = 1000.0  # |position channel| x unit: a capture volume, not a planet
MAX_ROTATION_DEG = 36000.0  # |rotation channel|: 100 turns (unwrapped angles grow, 1e30 has lost all precision)
MAX_JOINT_SPEED = 50.0  # m/s of any joint between frames (a pitcher's hand ~40 m/s; glitches teleport)

_CHANNELS = {f"{a}{k}".lower(): f"{a}{k}" for a in "XYZ" for k in ("position", "rotation")}
_FRAMES_RE = re.compile(r"^\s*frames\s*:\s*(.*?)\s*$", re.IGNORECASE)
_FRAME_TIME_RE = re.compile(r"^\s*frame\s+time\s*:\s*(.*?)\s*$", re.IGNORECASE)


@dataclass
class Motion:
    """A BVH clip after forward kinematics, in metres with world Z up.

    Joints are in file order (parents before children), End Sites included.
    """

    path: Path
    names: list[str]
    is_end: np.ndarray  # (J,) bool
    parents: np.ndarray  # (J,) int, -1 for the root
    offsets: np.ndarray  # (J, 3) rest offsets, metres, world axes
    fps: float
    frame_time: float
    positions: np.ndarray  # (T, J, 3) global positions, metres, Z up
    rotations: np.ndarray  # (T, J, 3, 3) global rotations, world axes
    channels: list[tuple[str, ...]] = field(default_factory=list)  # per joint, canonical names
    scale: float = 1.0  # metres per file unit the file was read with
    up: str = "z"  # the file's up axis ("y" files were converted)

    @property
    def num_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def num_joints(self) -> int:
        return len(self.names)

    @property
    def quats(self) -> np.ndarray:
        """Global joint orientations ``(T, J, 4)`` wxyz."""
        return matrix_to_quat(self.rotations)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no joint {name!r} in {self.path}") from None

    def slice(self, start: int, end: int) -> Motion:
        """Frames ``[start, end)`` as a new Motion (arrays copied)."""
        if not (0 <= start < end <= self.num_frames):
            raise ValueError(f"frame range [{start}, {end}) is not within [0, {self.num_frames})")
        return replace(
            self,
            positions=self.positions[start:end].copy(),
            rotations=self.rotations[start:end].copy(),
        )

    def rest_positions(self) -> np.ndarray:
        """Joint positions ``(J, 3)`` of the rest pose (all rotations identity, root at its offset)."""
        return rest_positions(self.parents, self.offsets)


# --------------------------------------------------------------------------- hierarchy


@dataclass
class _Hierarchy:
    names: list[str]
    parents: list[int]
    offsets: list[tuple[float, float, float]]  # file units, file axes
    channels: list[tuple[str, ...]]
    is_end: list[bool]
    motion_index: int  # 0-based index of the line after MOTION


class _Lexer:
    """Whitespace tokens of the header, one line at a time, with 1-based line numbers."""

    def __init__(self, lines: list[str], path: Path):
        self.lines = lines
        self.path = path
        self.next_line = 0  # index of the next line to tokenise
        self.toks: list[str] = []
        self.k = 0
        self.lineno = 0

    def _fill(self) -> bool:
        while self.k >= len(self.toks):
            if self.next_line >= len(self.lines):
                return False
            self.toks = self.lines[self.next_line].split()
            self.k = 0
            self.next_line += 1
            self.lineno = self.next_line
        return True

    def peek(self) -> str | None:
        return self.toks[self.k] if self._fill() else None

    def take(self) -> str | None:
        if not self._fill():
            return None
        tok = self.toks[self.k]
        self.k += 1
        return tok

    def rest_of_line(self) -> list[str]:
        """Remaining tokens on the current token's line (consumed)."""
        out = self.toks[self.k :]
        self.k = len(self.toks)
        return out

    def line(self) -> int:
        """Line of the next token, or the last line at end of file."""
        return self.lineno if self._fill() else max(len(self.lines), 1)

    def error(self, message: str, line: int | None = None) -> BVHError:
        return BVHError(message, self.path, self.line() if line is None else line)


def _parse_hierarchy(lines: list[str], path: Path) -> _Hierarchy:
    lex = _Lexer(lines, path)
    tok = lex.peek()
    if tok is None:
        raise BVHError("empty file", path, 1)
    if tok.upper() != "HIERARCHY":
        raise lex.error(f"expected HIERARCHY, found {tok!r}")
    lex.take()
    h = _Hierarchy([], [], [], [], [], 0)

    tok = lex.peek()
    if tok is None:
        raise lex.error("no ROOT joint after HIERARCHY")
    if tok.upper() != "ROOT":
        raise lex.error(f"expected ROOT, found {tok!r}")
    _parse_joint(lex, h, parent=-1)

    tok = lex.peek()
    if tok is None:
        raise lex.error("missing MOTION section")
    if tok == "}":
        raise lex.error("unbalanced braces: '}' after the ROOT joint was closed")
    if tok.upper() == "ROOT":
        raise lex.error("several ROOT joints are not supported")
    if tok.upper() != "MOTION":
        raise lex.error(f"expected MOTION, found {tok!r}")
    lex.take()
    extra = lex.rest_of_line()
    if extra:
        raise lex.error(f"unexpected {' '.join(extra)!r} after MOTION", lex.lineno)
    h.motion_index = lex.next_line
    return h


def _parse_floats(lex: _Lexer, what: str, n: int, line: int) -> tuple[float, ...]:
    vals = lex.rest_of_line()
    if len(vals) != n:
        raise lex.error(f"{what}: expected {n} numbers, found {len(vals)}", line)
    try:
        out = tuple(float(v) for v in vals)
    except ValueError:
        raise lex.error(f"{what}: non-numeric value in {' '.join(vals)!r}", line) from None
    if not all(np.isfinite(out)):
        raise lex.error(f"{what}: non-finite value in {' '.join(vals)!r}", line)
    return out


def _parse_offset(lex: _Lexer, owner: str) -> tuple[float, float, float]:
    tok = lex.peek()
    if tok is None or tok.upper() != "OFFSET":
        found = "end of file" if tok is None else repr(tok)
        raise lex.error(f"{owner}: expected OFFSET, found {found}")
    lex.take()
    return _parse_floats(lex, f"{owner} OFFSET", 3, lex.lineno)  # type: ignore[return-value]


def _parse_joint(lex: _Lexer, h: _Hierarchy, parent: int) -> None:
    keyword = lex.take()
    assert keyword is not None
    line = lex.lineno
    words = lex.rest_of_line()
    brace_on_line = bool(words) and words[-1] == "{"
    if brace_on_line:
        words = words[:-1]
    if not words:
        raise lex.error(f"{keyword} without a name", line)
    name = " ".join(words)
    owner = f"{keyword.upper()} {name}"
    if name in h.names:
        raise lex.error(f"duplicate joint name {name!r}", line)
    if not brace_on_line:
        tok = lex.take()
        if tok != "{":
            found = "end of file" if tok is None else repr(tok)
            raise lex.error(f"{owner}: expected '{{', found {found}", lex.line() if tok is None else lex.lineno)

    index = len(h.names)
    h.names.append(name)
    h.parents.append(parent)
    h.is_end.append(False)
    h.offsets.append(_parse_offset(lex, owner))
    h.channels.append(_parse_channels(lex, owner))

    while True:
        tok = lex.peek()
        if tok is None:
            raise lex.error(f"unbalanced braces: end of file inside {owner} (missing '}}')")
        up = tok.upper()
        if tok == "}":
            lex.take()
            return
        if up == "JOINT":
            _parse_joint(lex, h, index)
        elif up == "END":
            _parse_end_site(lex, h, index)
        elif up == "MOTION":
            raise lex.error(f"unbalanced braces: MOTION inside {owner} (missing '}}')")
        elif up in ("OFFSET", "CHANNELS"):
            raise lex.error(f"{owner}: unexpected second {up}")
        else:
            raise lex.error(f"{owner}: expected JOINT, End Site or '}}', found {tok!r}")


def _parse_channels(lex: _Lexer, owner: str) -> tuple[str, ...]:
    tok = lex.peek()
    if tok is None or tok.upper() != "CHANNELS":
        found = "end of file" if tok is None else repr(tok)
        raise lex.error(f"{owner}: expected CHANNELS, found {found}")
    lex.take()
    line = lex.lineno
    words = lex.rest_of_line()
    if not words:
        raise lex.error(f"{owner}: CHANNELS without a count", line)
    try:
        n = int(words[0])
    except ValueError:
        raise lex.error(f"{owner}: CHANNELS count {words[0]!r} is not an integer", line) from None
    names = words[1:]
    if n < 0 or len(names) != n:
        raise lex.error(f"{owner}: CHANNELS says {n} channels but lists {len(names)}", line)
    out = []
    for c in names:
        canon = _CHANNELS.get(c.lower())
        if canon is None:
            raise lex.error(
                f"{owner}: unknown channel {c!r} (expected X/Y/Z followed by position or rotation)", line
            )
        if canon in out:
            raise lex.error(f"{owner}: channel {canon} listed twice", line)
        out.append(canon)
    return tuple(out)


def _parse_end_site(lex: _Lexer, h: _Hierarchy, parent: int) -> None:
    lex.take()  # End
    line = lex.lineno
    words = lex.rest_of_line()
    brace_on_line = bool(words) and words[-1] == "{"
    if brace_on_line:
        words = words[:-1]
    if [w.upper() for w in words] != ["SITE"]:
        raise lex.error(f"expected 'End Site', found {' '.join(['End', *words])!r}", line)
    if not brace_on_line:
        tok = lex.take()
        if tok != "{":
            found = "end of file" if tok is None else repr(tok)
            raise lex.error(f"End Site: expected '{{', found {found}", lex.line() if tok is None else lex.lineno)
    base = f"{h.names[parent]}_end"
    name, k = base, 2
    while name in h.names:
        name, k = f"{base}{k}", k + 1
    owner = f"End Site of {h.names[parent]}"
    offset = _parse_offset(lex, owner)
    tok = lex.take()
    if tok != "}":
        found = "end of file" if tok is None else repr(tok)
        raise lex.error(f"unbalanced braces: {owner}: expected '}}', found {found}", lex.line() if tok is None else lex.lineno)
    h.names.append(name)
    h.parents.append(parent)
    h.is_end.append(True)
    h.offsets.append(offset)
    h.channels.append(())


# --------------------------------------------------------------------------- motion section


def _next_nonblank(lines: list[str], j: int) -> int:
    """Index of the first non-blank line at or after ``j`` (``len(lines)`` when none)."""
    while j < len(lines) and not lines[j].strip():
        j += 1
    return j


def _header_field(lines: list[str], i: int, pattern: re.Pattern[str], label: str, placeholder: str, after: str,
                  what: str, convert: Callable[[str], Any], path: Path) -> tuple[Any, str]:
    """The value of the MOTION header line ``<label>: <placeholder>`` at index ``i``, converted, and as written;
    the errors name the line it follows (``after``) and ``what`` the value is."""
    if i >= len(lines):
        raise BVHError(f"missing '{label}:' after {after}", path, max(len(lines), 1))
    m = pattern.match(lines[i])
    if m is None:
        raise BVHError(f"expected '{label}: {placeholder}', found {lines[i].strip()!r}", path, i + 1)
    try:
        return convert(m.group(1)), m.group(1)
    except ValueError:
        raise BVHError(f"invalid {what} {m.group(1)!r} after '{label}:'", path, i + 1) from None


def _parse_frame_count(lines: list[str], i: int, path: Path) -> int:
    """The ``Frames: N`` line at index ``i``: N, positive."""
    num_frames, _ = _header_field(lines, i, _FRAMES_RE, "Frames", "N", "MOTION", "frame count", int, path)
    if num_frames <= 0:
        raise BVHError(f"frame count must be positive, found {num_frames}", path, i + 1)
    return num_frames


def _parse_frame_time(lines: list[str], i: int, num_frames: int, path: Path) -> float:
    """The ``Frame Time: SECONDS`` line at index ``i``: seconds, within :data:`FRAME_TIME_RANGE`, and
    ``num_frames`` of them within :data:`MAX_DURATION_S`."""
    frame_time, text = _header_field(lines, i, _FRAME_TIME_RE, "Frame Time", "SECONDS", "'Frames:'", "frame time",
                                     float, path)
    if not np.isfinite(frame_time) or frame_time <= 0:
        raise BVHError(f"frame time must be positive and finite, found {text}", path, i + 1)
    lo, hi = FRAME_TIME_RANGE
    if not lo <= frame_time <= hi:
        raise BVHError(f"implausible frame time {text} s ({1 / frame_time:.3g} Hz); expected {lo:g} to {hi:g} s "
                       f"({1 / hi:g} Hz to {1 / lo:g} Hz)", path, i + 1)
    if num_frames * frame_time > MAX_DURATION_S:
        raise BVHError(f"implausible duration {num_frames} frames x {frame_time:g} s = {num_frames * frame_time:.0f} s "
                       f"(more than {MAX_DURATION_S:g} s)", path, i + 1)
    return frame_time


def _frame_linenos(lines: list[str], data_start: int, num_frames: int, frames_line: int, path: Path) -> list[int]:
    """1-based line numbers of the non-blank lines from index ``data_start`` on: exactly ``num_frames`` of them."""
    n = len(lines)
    linenos = [j + 1 for j in range(data_start, n) if lines[j].strip()]
    if len(linenos) < num_frames:
        raise BVHError(
            f"truncated MOTION section: 'Frames:' says {num_frames} frames but only "
            f"{len(linenos)} frame lines follow (file ends at line {n})",
            path,
            frames_line,
        )
    if len(linenos) > num_frames:
        raise BVHError(
            f"more frame lines than 'Frames: {num_frames}' ({len(linenos)} frame lines)",
            path,
            linenos[num_frames],
        )
    return linenos


def _load_frame_values(texts: list[str], linenos: list[int], num_frames: int, num_channels: int,
                       path: Path) -> np.ndarray:
    """The frame lines ``texts`` as a (num_frames, num_channels) array (fast parse; the precise error otherwise)."""
    try:
        values = np.loadtxt(texts, dtype=np.float64, comments=None, ndmin=2)
    except ValueError:
        values = None
    if values is None or values.shape != (num_frames, num_channels):
        _diagnose_frames(texts, linenos, num_channels, path)
        raise BVHError("could not parse the MOTION section", path, linenos[0])  # pragma: no cover
    return values


def _check_frame_values(h: _Hierarchy, values: np.ndarray, linenos: list[int], path: Path) -> None:
    """Every channel value finite, every rotation within :data:`MAX_ROTATION_DEG`."""
    finite = np.isfinite(values)
    if not finite.all():
        r, c = np.argwhere(~finite)[0]
        joint, chan = _column_name(h, int(c))
        raise BVHError(
            f"non-finite value {values[r, c]} in frame {r + 1} ({joint} {chan})", path, linenos[r]
        )
    rot_cols = np.array([ch.lower().endswith("rotation") for chans in h.channels for ch in chans])
    if rot_cols.any():
        big = np.abs(values[:, rot_cols]) > MAX_ROTATION_DEG
        if big.any():
            r, k = np.argwhere(big)[0]
            c = int(np.flatnonzero(rot_cols)[k])
            joint, chan = _column_name(h, c)
            raise BVHError(f"implausible rotation {values[r, c]:g} degrees in frame {r + 1} ({joint} {chan}; "
                           f"more than {MAX_ROTATION_DEG:g})", path, linenos[r])


def _parse_motion(lines: list[str], start: int, h: _Hierarchy, path: Path) -> tuple[np.ndarray, float, int, list[int]]:
    """The MOTION section from line index ``start`` on: ``(frames (T, C), frame_time, frames_line, linenos)``,
    ``frames_line`` the 1-based line of ``Frames:`` and ``linenos`` those of the frame lines."""
    i = _next_nonblank(lines, start)
    num_frames = _parse_frame_count(lines, i, path)
    frames_line = i + 1
    i = _next_nonblank(lines, i + 1)
    frame_time = _parse_frame_time(lines, i, num_frames, path)
    num_channels = sum(len(c) for c in h.channels)
    if num_channels == 0:
        raise BVHError("the hierarchy has no channels", path, frames_line)
    linenos = _frame_linenos(lines, i + 1, num_frames, frames_line, path)
    texts = [lines[j - 1] for j in linenos]
    values = _load_frame_values(texts, linenos, num_frames, num_channels, path)
    _check_frame_values(h, values, linenos, path)
    return values, frame_time, frames_line, linenos


def _diagnose_frames(texts: list[str], linenos: list[int], num_channels: int, path: Path) -> None:
    """Slow path, only after the fast parse failed: raise the precise error."""
    for k, (text, lineno) in enumerate(zip(texts, linenos, strict=True)):
        toks = text.split()
        if len(toks) != num_channels:
            raise BVHError(
                f"frame {k + 1}: expected {num_channels} values, found {len(toks)}", path, lineno
            )
        for c, t in enumerate(toks):
            try:
                float(t)
            except ValueError:
                raise BVHError(
                    f"frame {k + 1}: non-numeric value {t!r} (column {c + 1})", path, lineno
                ) from None


def _column_name(h: _Hierarchy, col: int) -> tuple[str, str]:
    for name, chans in zip(h.names, h.channels, strict=True):
        if col < len(chans):
            return name, chans[col]
        col -= len(chans)
    return "?", "?"  # pragma: no cover


# --------------------------------------------------------------------------- kinematics


def forward_kinematics(
    parents: Sequence[int] | np.ndarray,
    offsets: np.ndarray,
    channels: Sequence[Sequence[str]],
    frames: np.ndarray,
    up: str = "z",
) -> tuple[np.ndarray, np.ndarray]:
    """Global positions ``(T, J, 3)`` and rotations ``(T, J, 3, 3)`` from BVH channel values.

    Works in the file's units (no scaling). ``parents[j] < j`` (file order), -1
    for a root; ``offsets (J, 3)``. ``channels[j]`` lists joint j's channel names
    (``"Xposition"`` ... ``"Zrotation"``, any subset, any order; empty for End
    Sites); ``frames (T, C)`` holds the values column by column in joint order,
    rotations in degrees. ``up="z"`` keeps the file's axes; ``up="y"`` returns
    the result in Z-up world axes (``world = Y_UP_TO_Z_UP @ file``), computed
    directly by relabelling the axes (file X, Y, Z are world y, z, x).
    Vectorised over frames, one loop over joints.
    """
    if up not in ("y", "z"):
        raise ValueError(f"up must be 'y' or 'z', got {up!r}")
    parents = np.asarray(parents, dtype=int)
    offsets = np.asarray(offsets, dtype=float)
    frames = np.asarray(frames, dtype=float)
    if frames.ndim == 1:
        frames = frames[None, :]
    num_joints = len(parents)
    total = sum(len(c) for c in channels)
    if len(channels) != num_joints or offsets.shape != (num_joints, 3):
        raise ValueError("parents, offsets and channels must describe the same joints")
    if frames.ndim != 2 or frames.shape[1] != total:
        raise ValueError(f"frames must be (T, {total}) for these channels, got {frames.shape}")
    # File axis letter -> world axis letter / index.
    axis = {"X": "Y", "Y": "Z", "Z": "X"} if up == "y" else {"X": "X", "Y": "Y", "Z": "Z"}
    if up == "y":
        offsets = offsets @ Y_UP_TO_Z_UP.T
    T = frames.shape[0]
    eye = np.broadcast_to(np.eye(3), (T, 3, 3))
    pos: list[np.ndarray] = []
    rot: list[np.ndarray] = []
    col = 0
    for j in range(num_joints):
        chans = [_CHANNELS[c.lower()] for c in channels[j]]
        block = frames[:, col : col + len(chans)]
        col += len(chans)
        rot_cols = [k for k, c in enumerate(chans) if c.endswith("rotation")]
        pos_cols = [k for k, c in enumerate(chans) if c.endswith("position")]
        if pos_cols:
            trans = np.repeat(offsets[j][None, :], T, axis=0)
            for k in pos_cols:
                trans[:, "XYZ".index(axis[chans[k][0]])] = block[:, k]
        else:
            trans = None  # constant offset
        if rot_cols:
            order = "".join(axis[chans[k][0]] for k in rot_cols)
            local = euler_to_matrix(np.deg2rad(block[:, rot_cols]), order)
        else:
            local = None
        p = int(parents[j])
        if p < 0:
            pos.append(np.repeat(offsets[j][None, :], T, axis=0) if trans is None else trans)
            rot.append(eye.copy() if local is None else local)
            continue
        if p >= j:
            raise ValueError("parents must come before their children")
        Rp = rot[p]
        if trans is None:
            pos.append(pos[p] + Rp @ offsets[j])
        else:
            pos.append(pos[p] + np.einsum("tij,tj->ti", Rp, trans))
        rot.append(Rp if local is None else Rp @ local)
    return np.stack(pos, axis=1), np.stack(rot, axis=1)


def rest_positions(parents: Sequence[int] | np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Rest-pose joint positions ``(J, 3)``: offsets accumulated with identity rotations."""
    offsets = np.asarray(offsets, dtype=float)
    out = np.empty_like(offsets)
    for j, p in enumerate(parents):
        out[j] = offsets[j] if p < 0 else out[p] + offsets[j]
    return out


# --------------------------------------------------------------------------- reading


def _read_lines(path: Path) -> list[str]:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise BVHError("file not found", path) from None
    except IsADirectoryError:
        raise BVHError("is a directory, not a BVH file", path) from None
    except OSError as e:
        raise BVHError(f"cannot read: {e.strerror or e}", path) from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    # Line numbers as an editor shows them: \n, \r\n or a lone \r end a line.
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    return lines


def read_bvh_joint_names(path: str | Path) -> list[str]:
    """Joint names of a BVH file's hierarchy (End Sites as ``"<parent>_end"``), without its motion."""
    path = Path(path)
    return _parse_hierarchy(_read_lines(path), path).names


def read_bvh(path: str | Path, scale: float = 0.01, up: str = "y", check_height: bool = True,
             check_motion: bool = True) -> Motion:
    """Read a BVH file into a :class:`Motion` (metres, world Z up).

    ``scale``: metres per file unit (inch 0.0254, cm 0.01, m 1). ``up``: the file's
    up axis, ``"y"`` (converted) or ``"z"`` (kept). ``check_height``: reject clips
    whose body height is implausible (see :func:`check_body_height`), which
    catches a wrong unit. Always refused, naming file:line: a frame time outside
    :data:`FRAME_TIME_RANGE`, more than :data:`MAX_DURATION_S` of motion, rotation
    channels beyond :data:`MAX_ROTATION_DEG`, positions and offsets beyond
    :data:`MAX_POSITION_M` in metres (the map's unit applied); with
    ``check_motion`` (default) also any joint moving faster than
    :data:`MAX_JOINT_SPEED` between two frames (hand-made FK fixtures turn it off).
    """
    path = Path(path)
    if up not in ("y", "z"):
        raise ValueError(f"up must be 'y' or 'z', got {up!r}")
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a positive number of metres per unit, got {scale!r}")
    lines = _read_lines(path)
    h = _parse_hierarchy(lines, path)
    frames, frame_time, _, linenos = _parse_motion(lines, h.motion_index, h, path)

    parents = np.array(h.parents, dtype=int)
    offsets = np.array(h.offsets, dtype=float)
    _check_positions(h, frames, scale, linenos, path)
    pos, rot = forward_kinematics(parents, offsets, h.channels, frames, up=up)
    pos *= scale
    offsets = offsets * scale
    if up == "y":
        offsets = offsets @ Y_UP_TO_Z_UP.T
    motion = Motion(
        path=path,
        names=list(h.names),
        is_end=np.array(h.is_end, dtype=bool),
        parents=parents,
        offsets=offsets,
        fps=1.0 / frame_time,
        frame_time=frame_time,
        positions=pos,
        rotations=rot,
        channels=list(h.channels),
        scale=float(scale),
        up=up,
    )
    if check_height:
        check_body_height(motion)  # first: a wrong unit is the likelier cause of huge speeds too
    if check_motion:
        _check_joint_speeds(h, pos, frame_time, linenos, path)
    return motion


def _check_positions(h: _Hierarchy, values: np.ndarray, scale: float, linenos: list[int], path: Path) -> None:
    """Position channels in metres (file unit x ``scale``) within :data:`MAX_POSITION_M`, and offsets too."""
    cols = np.array([ch.lower().endswith("position") for chans in h.channels for ch in chans])
    off = np.abs(np.asarray(h.offsets, dtype=float)) * scale
    if off.size and off.max() > MAX_POSITION_M:
        j = int(np.argmax(off.max(axis=1)))
        raise BVHError(f"implausible OFFSET of {h.names[j]}: {off[j].max():.3g} m with the map's unit "
                       f"({scale:g} m/unit; more than {MAX_POSITION_M:g} m)", path)
    if not cols.any():
        return
    big = np.abs(values[:, cols]) * scale > MAX_POSITION_M
    if big.any():
        r, k = np.argwhere(big)[0]
        c = int(np.flatnonzero(cols)[k])
        joint, chan = _column_name(h, c)
        raise BVHError(f"implausible position {values[r, c]:g} ({values[r, c] * scale:.3g} m at {scale:g} m/unit) in "
                       f"frame {r + 1} ({joint} {chan}; more than {MAX_POSITION_M:g} m)", path, linenos[r])


def _check_joint_speeds(h: _Hierarchy, pos: np.ndarray, frame_time: float, linenos: list[int], path: Path) -> None:
    """No joint moves faster than :data:`MAX_JOINT_SPEED` between two frames (a glitch or a wrong value)."""
    if pos.shape[0] < 2:
        return
    speed = np.linalg.norm(np.diff(pos, axis=0), axis=-1) / frame_time  # (T-1, J) m/s
    if not np.isfinite(speed).all() or speed.max() > MAX_JOINT_SPEED:
        bad = ~np.isfinite(speed) | (speed > MAX_JOINT_SPEED)
        r, j = np.argwhere(bad)[0]
        raise BVHError(f"implausible jump of joint {h.names[j]} between frames {r + 1} and {r + 2}: "
                       f"{speed[r, j]:.3g} m/s (more than {MAX_JOINT_SPEED:g} m/s)", path, linenos[r + 1])


def body_height(motion: Motion) -> float:
    """Estimated body height (m): the larger vertical extent of the rest pose and the first frame.

    Both are lower bounds of the standing height (a rest pose may not be upright,
    e.g. Bandai's bone-along-x frames; a first frame may be crouched), so the
    larger is the better estimate.
    """
    rest = motion.rest_positions()[:, 2]
    first = motion.positions[0, :, 2]
    return float(max(np.ptp(rest), np.ptp(first)))


def check_body_height(motion: Motion) -> None:
    """Raise :class:`BVHError` unless the body height lies in :data:`BODY_HEIGHT_RANGE`."""
    height = body_height(motion)
    lo, hi = BODY_HEIGHT_RANGE
    if not (lo <= height <= hi):
        raise BVHError(
            f"implausible body height {height:.2f} m with scale {motion.scale:g} m/unit; "
            f"is the unit right (inch=0.0254, cm=0.01, m=1)?",
            motion.path,
        )
