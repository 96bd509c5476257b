"""Where the project's data lives: robots/, raw_mocap/, processed/.

The package is installed editable from the repository, so data directories are
found next to it. ``MOTIONKIT_ROBOTS`` overrides the robots directory.
"""

from __future__ import annotations

import os
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parent.parent


def robots_dir() -> Path:
    return Path(os.environ.get("MOTIONKIT_ROBOTS", PROJECT_ROOT / "robots"))


def raw_mocap_dir() -> Path:
    return PROJECT_ROOT / "raw_mocap"


def processed_dir() -> Path:
    return PROJECT_ROOT / "processed"


def skeletons_dir() -> Path:
    return Path(__file__).resolve().parent / "skeletons"


def tool_command(name: str) -> str:
    """How to call the console script ``name`` (``rerun``, ``trainer``) from the user's shell.

    The bare name when the shell finds this environment's script on PATH (an
    activated venv), else its path in this interpreter's ``bin/`` (e.g.
    ``.venv/bin/rerun``, relative to the working directory when inside it), so
    a printed hint works in a fresh shell too.
    """
    import shutil
    import sys

    here = Path(sys.executable).parent / name
    found = shutil.which(name)
    if found is not None and (not here.exists() or Path(found).resolve() == here.resolve()):
        return name
    if not here.exists():
        return name
    try:
        return str(here.relative_to(Path.cwd()))
    except ValueError:
        return str(here)
