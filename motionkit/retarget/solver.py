"""The registry of IK backends: :func:`make_solver` builds one by name (mink, placo, pybullet).

The interface and the helpers the backends share live in :mod:`motionkit.retarget.solver_common`, which the
backends import (this module imports the backends: no import circle); its names are re-exported here.
"""

from __future__ import annotations

from typing import Any

from motionkit.errors import MotionkitError
from motionkit.retarget.solver_common import (  # noqa: F401  (re-exported)
    SOLVERS, SolveResult, Solver, clamp_step, collision_geom_pairs, common_settings, initial_qpos, pair_collision_depth,
    posture_costs, project_equalities, register, target_residuals,
)
from motionkit.robot import RobotSpec


def make_solver(name: str, spec: RobotSpec, **options: Any) -> Solver:
    # Importing the backends registers them.
    from motionkit.retarget import mink_solver  # noqa: F401
    try:
        from motionkit.retarget import placo_solver  # noqa: F401
    except ImportError:
        pass
    try:
        from motionkit.retarget import pybullet_solver  # noqa: F401
    except ImportError:
        pass
    if name not in SOLVERS:
        raise MotionkitError(f"unknown solver '{name}' (known: {', '.join(sorted(SOLVERS))})")
    return SOLVERS[name](spec, **options)
