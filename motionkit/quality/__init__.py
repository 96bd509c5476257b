"""Quality metrics of retargeted clips: what `motionkit validate` reports.

:func:`evaluate_clip` poses the robot's MuJoCo model (``spec.ik_model`` plus a
floor plane at z = 0) at every frame of a :class:`~motionkit.clip.RobotClip`
and measures foot skating, ground penetration (sole points and every collision
geom), self-collision, joint-limit violations, smoothness (velocity,
acceleration, jerk and jerk spikes), IK and closed-chain residuals, the gait
(contact pattern, duty factor, cadence, forward speed) and the consistency of
the stored arrays with ``qpos``. Each check compares against a
:class:`Thresholds` value (defaults in ``motionkit/config/quality.toml``) and a
failing check adds a reason that states its threshold. Definitions, units and
defaults: ``docs/quality.md``.

Parts: ``thresholds`` (the limits, motionkit/config/quality.toml), ``context`` (the posed model with a
floor), ``checks`` (the per-frame pass and one function per check), ``gait`` (contact-pattern statistics),
``report`` (:class:`QualityReport` and the JSON document), ``evaluate`` (:func:`evaluate_clip` and the clip
files), ``plots`` (the feet and joints figures).
"""

from motionkit.quality.checks import compared, jerk_spikes  # noqa: F401
from motionkit.quality.context import FLOOR_GEOM, SIDES, check_compatible, model_joints, self_collision_depths  # noqa: F401
from motionkit.quality.evaluate import evaluate_clip, find_clips, is_clip_file, validate_clips  # noqa: F401
from motionkit.quality.gait import GaitStats, gait_statistics, lifted_contact, runs  # noqa: F401
from motionkit.quality.plots import plot_report  # noqa: F401
from motionkit.quality.report import QualityReport, QualitySeries, report_document  # noqa: F401
from motionkit.quality.thresholds import Thresholds  # noqa: F401
