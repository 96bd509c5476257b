"""Pass/fail limits of the quality checks (defaults in ``motionkit/config/quality.toml``)."""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path
from typing import Any

from motionkit.errors import ConfigError
from motionkit.typed_config import coerce, read_toml

# [table] -> key -> type; the Thresholds field is "<table>_<key>".
_THRESHOLD_KEYS: dict[str, dict[str, Any]] = {
    "penetration": {"max_depth": float, "tolerance": float},
    "skating": {"max_p95": float},
    "self_collision": {"max_depth": float, "tolerance": float, "ignore_nominal_contacts": bool},
    "joint_limits": {"max_violations": int, "tolerance": float},
    "smoothness": {"max_joint_velocity": float, "spike_k": float, "spike_floor": float, "max_spikes": int},
    "ik": {"max_residual_mean": float, "max_constraint_residual": float},
    "consistency": {"max_error": float},
    "clip": {"min_duration": float},
    "locomotion": {"skills": tuple[str, ...], "min_speed": float},
}


@dataclass(frozen=True)
class Thresholds:
    """Pass/fail limits of every check. Build with :meth:`default` or :meth:`load`."""

    penetration_max_depth: float
    penetration_tolerance: float
    skating_max_p95: float
    self_collision_max_depth: float
    self_collision_tolerance: float
    self_collision_ignore_nominal_contacts: bool
    joint_limits_max_violations: int
    joint_limits_tolerance: float
    smoothness_max_joint_velocity: float
    smoothness_spike_k: float
    smoothness_spike_floor: float
    smoothness_max_spikes: int
    ik_max_residual_mean: float
    ik_max_constraint_residual: float
    consistency_max_error: float
    clip_min_duration: float
    locomotion_skills: tuple[str, ...]
    locomotion_min_speed: float

    @classmethod
    def default(cls) -> "Thresholds":
        """The packaged defaults (``motionkit/config/quality.toml``)."""
        ref = resources.files("motionkit").joinpath("config/quality.toml")
        return cls._from_tables({}, tomllib.loads(ref.read_text()), Path(str(ref)), complete=True)

    @classmethod
    def load(cls, path: str | Path | None = None) -> "Thresholds":
        """Defaults, overridden by the tables of a user file (unknown keys are an error)."""
        base = cls.default()
        if path is None:
            return base
        path = Path(path)
        if not path.is_file():
            raise ConfigError("thresholds file not found", path)
        tables = read_toml(path)
        return cls._from_tables(base.to_dict(), tables, path, complete=False)

    @classmethod
    def _from_tables(cls, base: dict, tables: dict, path: Path, complete: bool) -> "Thresholds":
        values = {f"{t}_{k}": v for t, kv in base.items() for k, v in kv.items()}
        unknown = sorted(set(tables) - set(_THRESHOLD_KEYS))
        if unknown:
            raise ConfigError(f"unknown threshold tables {unknown} (known: {', '.join(_THRESHOLD_KEYS)})", path)
        for table, kv in tables.items():
            if not isinstance(kv, dict):
                raise ConfigError(f"'{table}' must be a table ([{table}])", path)
            known = _THRESHOLD_KEYS[table]
            bad = sorted(set(kv) - set(known))
            if bad:
                raise ConfigError(f"[{table}]: unknown keys {bad} (known: {', '.join(known)})", path)
            for key, value in kv.items():
                values[f"{table}_{key}"] = _coerce(value, known[key], f"{table}.{key}", path)
        missing = [f.name for f in fields(cls) if f.name not in values]
        if missing and complete:
            raise ConfigError(f"missing threshold keys {missing}", path)
        return cls(**values)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Nested like the TOML file: {table: {key: value}}."""
        return {t: {k: getattr(self, f"{t}_{k}") for k in keys} for t, keys in _THRESHOLD_KEYS.items()}


def _coerce(value: Any, kind: Any, key: str, path: Path) -> Any:
    """The typed reader's check of ``value``, and every limit a finite number >= 0."""
    v = coerce(value, kind, key, path)
    if kind in (int, float) and (not math.isfinite(v) or v < 0):
        raise ConfigError(f"{key} must be finite and >= 0, got {value!r}", path)
    return v
