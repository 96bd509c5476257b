"""The clip manifest (``raw_mocap/clips.toml``): clip names, skeleton maps, skills, ranges."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from motionkit import paths
from motionkit.errors import ConfigError
from motionkit.typed_config import build, read_toml


@dataclass(frozen=True)
class ClipEntry:
    name: str
    file: Path  # absolute
    skeleton: str
    skill: str
    frames: tuple[int, int] | None = None
    optional: bool = False

    @property
    def present(self) -> bool:
        return self.file.is_file()


@dataclass(frozen=True)
class _Clip:
    """One ``[[clip]]`` as written (``file`` relative to the manifest's folder)."""

    name: str
    file: str
    skeleton: str
    skill: str
    frames: tuple[int, int] | None = None
    optional: bool = False


@dataclass(frozen=True)
class _ManifestFile:
    clip: tuple[_Clip, ...] = ()
    standins: dict[str, str] = field(default_factory=dict)  # paper skill -> shipped skill label


@dataclass(frozen=True)
class Manifest:
    path: Path
    clips: tuple[ClipEntry, ...]
    standins: dict[str, str]

    @classmethod
    def load(cls, path: str | Path | None = None) -> "Manifest":
        path = Path(path) if path is not None else paths.raw_mocap_dir() / "clips.toml"
        if not path.is_file():
            return cls(path=path, clips=(), standins={})
        f: _ManifestFile = build(_ManifestFile, read_toml(path), path)
        clips = []
        for k, c in enumerate(f.clip):
            if c.frames is not None and not 0 <= c.frames[0] < c.frames[1]:
                raise ConfigError(f"clip[{k}].frames ({c.name}) must be [start, end) with 0 <= start < end", path)
            clips.append(ClipEntry(name=c.name, file=(path.parent / c.file).resolve(), skeleton=c.skeleton,
                                   skill=c.skill, frames=c.frames, optional=c.optional))
        names = [c.name for c in clips]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ConfigError(f"duplicate clip names {sorted(dup)}", path)
        return cls(path=path, clips=tuple(clips), standins=dict(f.standins))

    def by_file(self, file: str | Path) -> ClipEntry | None:
        f = Path(file).resolve()
        for c in self.clips:
            if c.file == f:
                return c
        return None

    def by_name(self, name: str) -> ClipEntry | None:
        for c in self.clips:
            if c.name == name:
                return c
        return None

    def skill_clips(self, skill: str, present_only: bool = True) -> list[ClipEntry]:
        return [c for c in self.clips if c.skill == skill and (c.present or not present_only)]
