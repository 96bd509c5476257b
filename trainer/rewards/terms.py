"""The ``[reward]`` configuration: one table per reward term, each with its weight (and its kernel's parameters).

AMP, EC and MT are three reward tables of this one section (``trainer/configs/paper.toml``, ``ec.toml``,
``mt.toml``), not three code paths::

    [reward.style]  weight = 2          # AMP: r_style of the discriminator (0: no discriminator at all)
    [reward.task]   weight = 1          # r_task = max(1 - ||v* - v||, 0); requires_contact: Cassie's Eq. 7
    [reward.alive]  weight = 0.5        # a constant per step (EC)
    [reward.energy] weight = 0.2        # -w P / (m g) (EC)
    [reward.air_time] weight = 1, target = 0   # + w sum_feet (t_air - target) at touchdowns; target 0: the
                                               # skill's mean reference swing duration (dataset foot contacts);
                                               # start_iteration = N: off before training iteration N
    [reward.regularization.action_rate] weight = 0.2, scale = 0.05   # + w exp(-rho e), SPEC 4 (G1 sim-to-real)
    [reward.tracking.q_lower]          weight = 0.25, scale = 5     # MT (needs env.reference_tracking)

Regularisation terms (:data:`REGULARIZATION_TERMS`): ``action_rate`` ||a_t - a_{t-1}||^2 (action units^2),
``angular_velocity`` of the base (root frame, (rad/s)^2), ``torque`` ((N m)^2), ``nominal_pose``
||q - q_nominal||^2 (rad^2). Tracking terms (:data:`TRACKING_TERMS`, the paper's order): ``q_lower``,
``q_upper`` (rad^2), ``qdot`` ((rad/s)^2), ``position`` (root xy vs the anchored reference trajectory, m^2),
``velocity`` (vs the target, (m/s)^2), ``orientation`` (yaw-free, rad^2), ``angular_velocity`` ((rad/s)^2),
``torque`` ((N m)^2), ``contact_force`` (weight shares^2); their errors are
:meth:`trainer.env.LocomotionEnv.tracking_errors`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

REGULARIZATION_TERMS = ("action_rate", "angular_velocity", "torque", "nominal_pose")
TRACKING_TERMS = ("q_lower", "q_upper", "qdot", "position", "velocity", "orientation", "angular_velocity", "torque",
                  "contact_force")


@dataclass
class LinearTerm:
    """``weight * kernel``."""

    weight: float = 0.0


@dataclass
class TaskTerm:
    """``weight * max(1 - ||v* - v||, 0)``; ``requires_contact``: 0 while no foot touches the ground (Eq. 7)."""

    weight: float = 1.0
    requires_contact: bool = False


@dataclass
class AirTimeTerm:
    """``weight * sum_feet (t_air - target)`` at touchdowns; ``target`` 0: each skill's mean reference swing (s).

    ``start_iteration``: the term is 0 before this training iteration (a curriculum: switched on once the
    policy steps; a run resumed or started with ``--init`` past it has it on from its first iteration)."""

    weight: float = 0.0
    target: float = 0.0
    start_iteration: int = 0


@dataclass
class ExpTerm:
    """``weight * exp(-scale * e)`` of a squared error ``e``."""

    weight: float = 0.0
    scale: float = 1.0


def _exp(w: float, s: float):
    return field(default_factory=lambda: ExpTerm(w, s))


@dataclass
class RegularizationTerms:
    """The regularisation extras (all weights 0: off, as for every robot of the paper but G1 sim-to-real)."""

    action_rate: ExpTerm = _exp(0.0, 0.05)
    angular_velocity: ExpTerm = _exp(0.0, 0.1)
    torque: ExpTerm = _exp(0.0, 1e-4)
    nominal_pose: ExpTerm = _exp(0.0, 1.0)


@dataclass
class TrackingTerms:
    """The MT tracking terms (all weights 0: off; ``trainer/configs/mt.toml`` sets them)."""

    q_lower: ExpTerm = _exp(0.0, 5.0)
    q_upper: ExpTerm = _exp(0.0, 5.0)
    qdot: ExpTerm = _exp(0.0, 0.01)
    position: ExpTerm = _exp(0.0, 2.0)
    velocity: ExpTerm = _exp(0.0, 4.0)
    orientation: ExpTerm = _exp(0.0, 5.0)
    angular_velocity: ExpTerm = _exp(0.0, 0.1)
    torque: ExpTerm = _exp(0.0, 1e-4)
    contact_force: ExpTerm = _exp(0.0, 2.0)


# the weights and scales of trainer/configs/mt.toml, in TRACKING_TERMS order (also what a pre-[reward] MT
# checkpoint that stored no mt_weights used)
MT_WEIGHTS = (0.25, 0.1, 0.1, 0.1, 0.15, 0.1, 0.05, 0.05, 0.1)
MT_SCALES = (5.0, 5.0, 0.01, 2.0, 4.0, 5.0, 0.1, 1e-4, 2.0)


@dataclass
class RewardConfig:
    """The reward table (:mod:`trainer.rewards.table`); defaults: the paper's AMP reward, 2 r_style + r_task."""

    style: LinearTerm = field(default_factory=lambda: LinearTerm(2.0))
    task: TaskTerm = field(default_factory=TaskTerm)
    tracking: TrackingTerms = field(default_factory=TrackingTerms)
    alive: LinearTerm = field(default_factory=LinearTerm)
    energy: LinearTerm = field(default_factory=LinearTerm)
    regularization: RegularizationTerms = field(default_factory=RegularizationTerms)
    air_time: AirTimeTerm = field(default_factory=AirTimeTerm)

    @property
    def uses_style(self) -> bool:
        """Whether the discriminator is trained and its style reward used (AMP)."""
        return self.style.weight > 0

    @property
    def uses_tracking(self) -> bool:
        """Whether any MT tracking term is on (the environment must track reference clips)."""
        return any(getattr(self.tracking, k).weight for k in TRACKING_TERMS)

    @property
    def uses_regularization(self) -> bool:
        return any(getattr(self.regularization, k).weight for k in REGULARIZATION_TERMS)

    @property
    def method(self) -> str:
        """``amp`` (style reward), ``mt`` (tracking terms) or ``ec`` (neither: task, energy, alive)."""
        return "amp" if self.uses_style else "mt" if self.uses_tracking else "ec"


def exp_terms(table) -> list[tuple[str, ExpTerm]]:
    """``[(name, term), ...]`` of a RegularizationTerms or TrackingTerms table, in declaration order."""
    return [(f.name, getattr(table, f.name)) for f in fields(table)]
