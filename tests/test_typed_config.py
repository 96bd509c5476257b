"""motionkit.typed_config: one typed reader for TOML tables (trainer configs use it): unknown keys, wrong types
and choices outside a Literal are one error naming the file and the dotted key."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import pytest

from motionkit.errors import ConfigError
from motionkit.typed_config import apply_table, from_table, to_dict
from trainer.config import resolve


@dataclass
class Inner:
    weight: float = 0.0
    scale: float | None = None


@dataclass
class Table:
    mode: Literal["a", "b"] = "a"
    n: int = 1
    sizes: tuple[int, ...] = (4,)
    pair: tuple[float, float] = (0.0, 1.0)
    inner: Inner = field(default_factory=Inner)


def test_types_choices_and_nested_tables():
    t = from_table(Table, {"mode": "b", "n": 3.0, "sizes": [1, 2], "pair": [1, 2], "inner": {"scale": "none"}}, "x.toml")
    assert (t.mode, t.n, t.sizes, t.pair, t.inner.scale) == ("b", 3, (1, 2), (1.0, 2.0), None)
    assert to_dict(t)["inner"] == {"weight": 0.0, "scale": None}
    cases = [({"mode": "c"}, "x.toml: mode: expected one of a, b, got 'c'"),
             ({"n": 1.5}, "x.toml: n: expected an integer"),
             ({"pair": [1.0]}, "x.toml: pair: expected 2 values"),
             ({"sizes": ["a"]}, "x.toml: sizes: expected a list of integers"),
             ({"inner": {"weigth": 1.0}}, "x.toml: unknown key inner.weigth"),
             ({"inner": 3}, "x.toml: inner must be a table"),
             ({"inner": {"weight": "heavy"}}, "x.toml: inner.weight: expected a number")]
    for raw, msg in cases:
        with pytest.raises(ConfigError) as e:
            apply_table(Table(), raw, "x.toml")
        assert str(e.value).startswith(msg), (raw, str(e.value))


def test_trainer_config_errors_name_the_file_and_key(tmp_path):
    p = tmp_path / "mine.toml"
    p.write_text('extends = "paper"\n[env]\nbackend = "mjx"\n')
    with pytest.raises(ConfigError, match=r"mine.toml: env.backend: expected one of mujoco, warp, got 'mjx'"):
        resolve(p, "bhl")
    p.write_text('extends = "paper"\n[reward.task]\nwieght = 1\n')
    with pytest.raises(ConfigError, match=r"mine.toml: unknown key reward.task.wieght"):
        resolve(p, "bhl")
    with pytest.raises(ConfigError, match=r"ppo.schedule: expected one of adaptive, fixed"):
        resolve("paper", "bhl", ["ppo.schedule=cosine"])
