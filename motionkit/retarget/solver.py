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


# The module of each backend (importing it registers it), imported when the backend is first asked for: a
# placo run does not import mink (with qpsolvers, scipy.sparse and scipy.linalg about 0.3 s of CPU time of a
# `motionkit retarget` process's start), a mink run not placo's module and its URDF writer.
BACKENDS = {
    "mink": "motionkit.retarget.mink_solver",
    "placo": "motionkit.retarget.placo_solver",
    "pybullet": "motionkit.retarget.pybullet_solver",
}


def _import_backend(name: str) -> None:
    """Import (and so register) the backend ``name``; one whose package is missing stays unregistered."""
    import importlib

    try:
        importlib.import_module(BACKENDS[name])
    except ImportError:
        if name == "mink":  # a declared dependency: its absence is an installation error
            raise


def make_solver(name: str, spec: RobotSpec, **options: Any) -> Solver:
    """The backend ``name`` for ``spec`` (options as its constructor takes them)."""
    if name not in SOLVERS and name in BACKENDS:
        _import_backend(name)
    if name not in SOLVERS:  # unknown, or its package is missing: name the backends there are
        for backend in BACKENDS:
            _import_backend(backend)
        raise MotionkitError(f"unknown solver '{name}' (known: {', '.join(sorted(SOLVERS))})")
    return SOLVERS[name](spec, **options)
