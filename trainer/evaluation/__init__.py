"""Evaluation of trained policies, one part a module:

``policy`` (loading a checkpoint's policy, its dataset and its evaluation environment), ``rollout`` (the one
rollout loop shared by ``trainer eval``, ``schedule`` and ``rollout``, and evaluation episodes), ``gait``
(gait statistics of contacts), ``metrics`` (the paper's metric formulas, numpy), ``summary`` (per-episode,
per-skill and over-runs numbers), ``report`` (eval.json / eval.md / collapse.png) and ``evaluate`` (the
``trainer eval`` pipeline).
"""
