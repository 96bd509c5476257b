"""Errors that the CLI turns into one-line messages and a non-zero exit."""

from __future__ import annotations

from pathlib import Path


class MotionkitError(Exception):
    """A user-facing error. ``str(err)`` is a complete one-line message.

    ``path`` names the offending file, ``line`` the 1-based line when known.
    """

    def __init__(self, message: str, path: str | Path | None = None, line: int | None = None):
        self.path = None if path is None else Path(path)
        self.line = line
        self.message = message
        where = ""
        if self.path is not None:
            where = f"{self.path}"
            if line is not None:
                where += f":{line}"
            where += ": "
        super().__init__(f"{where}{message}")


class BVHError(MotionkitError):
    """Malformed or implausible BVH input."""


class SchemaError(MotionkitError):
    """A file that does not follow its documented schema (HDF5 clip, dataset, TOML)."""


class ConfigError(MotionkitError):
    """A bad robot.toml, skeleton map, manifest or dataset spec."""


class DiskFullError(MotionkitError):
    """The output's filesystem is full (or over quota); nothing partial is left under the output's name."""


class OutputExistsError(MotionkitError):
    """The output file exists (and ``--force`` was not given), or appeared while this process wrote it."""
