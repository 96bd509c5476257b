"""Configurations written before the ``[reward]`` section, read as the reward table they meant.

Until issue 14 the reward's weights were keys of ``[train]`` (``reward = "amp" | "ec" | "mt"``, ``w_style``,
``w_task``, ``w_energy``, ``alive_bonus``, ``w_air_time``, ``air_time_target``, and the positional tuples
``reg_weights`` / ``reg_scales`` (4, :data:`~trainer.rewards.terms.REGULARIZATION_TERMS` order) and
``mt_weights`` / ``mt_scales`` (9, :data:`~trainer.rewards.terms.TRACKING_TERMS` order; 7 in checkpoints
written before 2026-12-13, without ``position`` and ``contact_force``)), plus
``env.task_reward_requires_contact``. Checkpoints store such configurations, and a config file or ``--set``
may still use the old keys: :func:`reward_tables` turns them into ``[reward]`` tables, so they give the
same reward as before. Only ``reward = "mt"`` (or a file without ``reward``) makes ``mt_weights`` the
tracking terms; ``"ec"`` and ``"mt"`` turn the style term off, ``"mt"`` also the task term (its tracking
terms replaced it).
"""

from __future__ import annotations

from typing import Any

from motionkit.errors import ConfigError
from trainer.rewards.terms import MT_SCALES, MT_WEIGHTS, REGULARIZATION_TERMS, TRACKING_TERMS

_LINEAR = {"w_style": ("style", "weight"), "w_task": ("task", "weight"), "w_energy": ("energy", "weight"),
           "alive_bonus": ("alive", "weight"), "w_air_time": ("air_time", "weight"),
           "air_time_target": ("air_time", "target")}
_MT_V1_TO_V2 = (0, 1, 2, None, 3, 4, 5, 6, None)  # 9-term index k <- 7-term index (None: the two new terms)
OLD_TRAIN_KEYS = (*_LINEAR, "reward", "reg_weights", "reg_scales", "mt_weights", "mt_scales")


def reward_tables(raw: dict[str, Any]) -> dict[str, Any]:
    """``raw`` with the old reward keys of ``[train]`` / ``[env]`` moved into ``[reward]`` (new keys win)."""
    train, env = raw.get("train"), raw.get("env")
    old = {k: train[k] for k in OLD_TRAIN_KEYS if isinstance(train, dict) and k in train}
    contact = env.get("task_reward_requires_contact") if isinstance(env, dict) else None
    if not old and contact is None:
        return raw
    reward: dict[str, Any] = {}

    def put(term: str, key: str, value: Any, group: str | None = None) -> None:
        t = reward.setdefault(group, {}) if group else reward
        t.setdefault(term, {})[key] = value

    for k, (term, key) in _LINEAR.items():
        if k in old:
            put(term, key, old[k])
    if contact is not None:
        put("task", "requires_contact", contact)
    _positional(old, "reg_weights", "reg_scales", REGULARIZATION_TERMS, "regularization", put)
    method = old.get("reward")
    if method is not None and method not in ("amp", "ec", "mt"):
        raise ConfigError(f"train.reward must be amp, ec or mt, not '{method}'")
    if method in ("ec", "mt"):
        put("style", "weight", 0.0)
    if method == "mt":
        put("task", "weight", 0.0)
        old.setdefault("mt_weights", list(MT_WEIGHTS))
        old.setdefault("mt_scales", list(MT_SCALES))
    if method in (None, "mt"):
        _positional(_mt_v2(old), "mt_weights", "mt_scales", TRACKING_TERMS, "tracking", put)
    out = {**raw, "train": {k: v for k, v in train.items() if k not in OLD_TRAIN_KEYS}} if train is not None else dict(raw)
    if contact is not None:
        out["env"] = {k: v for k, v in env.items() if k != "task_reward_requires_contact"}
    out["reward"] = _merge(reward, raw.get("reward", {}))
    return out


def _positional(old: dict[str, Any], wkey: str, skey: str, names: tuple[str, ...], group: str, put) -> None:
    for key, field in ((wkey, "weight"), (skey, "scale")):
        if key not in old:
            continue
        values = old[key]
        if not isinstance(values, (list, tuple)) or len(values) != len(names):
            raise ConfigError(f"train.{key} needs {len(names)} values ({', '.join(names)}), got {values!r}")
        for name, v in zip(names, values):
            put(name, field, v, group)


def _mt_v2(old: dict[str, Any]) -> dict[str, Any]:
    """7 MT weights/scales (before the position and contact-force terms) as the 9 of today, the new terms at
    weight 0 (so an old run keeps its reward) with today's scales."""
    w, s = old.get("mt_weights"), old.get("mt_scales")
    if not isinstance(w, (list, tuple)) or len(w) != 7:
        return old
    if s is None:
        s = [MT_SCALES[k] for k, o in enumerate(_MT_V1_TO_V2) if o is not None]
    if not isinstance(s, (list, tuple)) or len(s) != 7:
        return old  # inconsistent: _positional names the problem
    return {**old, "mt_weights": [0.0 if o is None else w[o] for o in _MT_V1_TO_V2],
            "mt_scales": [MT_SCALES[k] if o is None else s[o] for k, o in enumerate(_MT_V1_TO_V2)]}


def _merge(a: dict[str, Any], b: Any) -> dict[str, Any]:
    if not isinstance(b, dict):
        return b
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(out.get(k), dict) and isinstance(v, dict) else v
    return out
