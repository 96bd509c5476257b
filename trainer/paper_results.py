"""The paper's published results (Piseno et al., Table II and Table III; SPEC 9), for reports that put
a measured policy beside them. Means over 5 seeds; pose error in rad, energy in J, velocity RMSE in m/s."""

from __future__ import annotations

# robot -> metric -> (cat-walk, walk, jog)
TABLE2: dict[str, dict[str, tuple[float, float, float]]] = {
    "digit": {"pose_error": (0.42, 0.37, 0.33), "energy": (493.0, 402.0, 476.0), "velocity_rmse": (0.13, 0.15, 0.13)},
    "bhl": {"pose_error": (0.50, 0.59, 0.52), "energy": (43.0, 47.0, 63.0), "velocity_rmse": (0.26, 0.25, 0.19)},
    "g1": {"pose_error": (0.82, 0.87, 0.88), "energy": (138.0, 139.0, 129.0), "velocity_rmse": (0.24, 0.25, 0.25)},
    "cassie": {"pose_error": (0.19, 0.14, 0.21), "energy": (121.0, 81.0, 118.0), "velocity_rmse": (0.21, 0.32, 0.25)},
}
TABLE2_SKILLS = ("cat-walk", "walk", "jog")

# Table III, success rate: (Sim, Sim-DR)
TABLE3: dict[str, tuple[float, float]] = {"multi": (1.0, 0.96), "ss": (0.98, 0.87)}


def table2_row(robot: str, metric: str, skill: str) -> float | None:
    """The paper's Table II value, or None where it gives none (another robot or skill)."""
    vals = TABLE2.get(robot, {}).get(metric)
    if vals is None or skill not in TABLE2_SKILLS:
        return None
    return vals[TABLE2_SKILLS.index(skill)]
