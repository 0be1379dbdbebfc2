"""Following a plan's poses: the next push adjusted to reach the plan's next pose.

A plan's pushes were chosen, at planning time, from the poses the plan expected
and with the model of that time. During execution the object is where the
tracker observes it (within the replan thresholds of the plan), and the run's
model may have been adapted since (:mod:`pokeplan.adapt`). Applying the plan's
next control unchanged then carries both errors into the next pose.
:func:`tracking_control` instead chooses, near the plan's control, the push
whose predicted outcome from the observed pose lands closest to the plan's
next pose, so the plan is followed as a reference (one-step model-predictive
tracking); the plan itself, its poses and its replan rule stay as they are.

The search is a fixed lattice around the plan's control (deterministic, no
seed): the contact moved along the perimeter by up to ``contact_step`` × 2
(m), the push angle by up to ``beta_step`` × 2 (rad) and the distance scaled
by ``1 ± distance_step`` × {1, 2}, 125 candidates in one model call, clipped
to the exploration bounds. The cost is the predicted pose's distance to the
target, each component in units of its replan threshold (m / m, rad / rad),
squared and summed. The plan's own control wins ties, and another candidate
is taken only when its push is collision-free (the planner's checks); the
plan's own control is returned unchecked, as an untracked executor applies it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import se2
from .validate import number

__all__ = ["TrackingOptions", "tracking_control"]

_STEPS = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
_S_MAX = np.nextafter(1.0, 0.0)  # s lies in [0, 1): np.mod can round up to 1.0


@dataclass(frozen=True)
class TrackingOptions:
    """The lattice of :func:`tracking_control`: contact_step (m along the perimeter), beta_step
    (rad), distance_step (a fraction of the planned distance)."""

    contact_step: float = 0.005
    beta_step: float = 0.1
    distance_step: float = 0.15

    def __post_init__(self):
        number(self.contact_step, "contact_step", 0.0, 0.1, unit="m")
        number(self.beta_step, "beta_step", 0.0, 1.0, unit="rad")
        number(self.distance_step, "distance_step", 0.0, 0.45)


def candidate_controls(control, perimeter: float, bounds, options: TrackingOptions) -> np.ndarray:
    """The lattice (125, 3) of controls (s, beta, d) around ``control``; row 62 is ``control`` itself
    (clipped to ``bounds``, a :class:`pokeplan.objects.PushBounds`)."""
    s, beta, d = (float(v) for v in np.asarray(control, float).reshape(3))
    ds, db, dd = np.meshgrid(_STEPS * options.contact_step / perimeter, _STEPS * options.beta_step,
                             _STEPS * options.distance_step, indexing="ij")
    c = np.column_stack([np.minimum(np.mod(s + ds.ravel(), 1.0), _S_MAX), beta + db.ravel(), d * (1.0 + dd.ravel())])
    c[:, 1] = np.clip(c[:, 1], -bounds.beta_max * (1 - 1e-9), bounds.beta_max * (1 - 1e-9))
    c[:, 2] = np.clip(c[:, 2], bounds.d_min, bounds.d_max)
    return c


def tracking_control(model, spec, pose, control, target_pose, bounds, thresholds, push_valid,
                     options: TrackingOptions | None = None) -> np.ndarray:
    """The control (3,) near ``control`` whose push from ``pose`` is predicted by ``model`` to land
    closest to ``target_pose`` (world poses (3,), m and rad).

    ``thresholds``: (m, rad), the units of the cost. ``push_valid(pose, control, next_pose) -> bool``:
    the collision check of a push (:meth:`pokeplan.collision.CollisionChecker.push_valid_from`). Returns
    ``control`` itself when no collision-free candidate is predicted closer."""
    options = options or TrackingOptions()
    control = np.asarray(control, float).reshape(3)
    cands = candidate_controls(control, spec.contour.perimeter, bounds, options)
    cands[len(cands) // 2] = control  # the plan's own control, unclipped
    moves = model.predict(spec.features(cands))
    ends = se2.compose(np.asarray(pose, float)[None], moves)
    target = np.asarray(target_pose, float)
    dp = np.hypot(ends[:, 0] - target[0], ends[:, 1] - target[1]) / thresholds[0]
    da = se2.angle_difference(ends[:, 2], target[2]) / thresholds[1]
    cost = dp ** 2 + da ** 2
    nominal = cost[len(cands) // 2]
    for k in np.argsort(cost, kind="stable"):
        if cost[k] >= nominal:
            break
        if push_valid(pose, cands[k], ends[k]):
            return cands[k]
    return control
