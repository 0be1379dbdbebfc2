"""What a plan costs: pushes, the pusher's travel between pushes, and (optionally) clearance.

A push costs 1. The pusher's travel from the end of one stroke to the pre-push
point of the next (world frame, meters) costs ``travel_weight`` per meter: the
"short arm motion" Kayser et al. prefer. A pose whose footprint lies within
``clearance_distance`` (m) of an obstacle costs up to ``clearance_weight``
(linearly more the closer it is). The first push's travel counts from the
previous executed push (after a replan), and is 0 for a fresh plan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["PlanCost", "edge_cost", "edge_costs", "clearance_penalty", "plan_cost"]


@dataclass(frozen=True)
class PlanCost:
    """The cost terms of a plan; ``total`` = pushes + travel_weight * travel_m + clearance_weight * clearance."""

    pushes: int
    travel_m: float
    clearance: float
    travel_weight: float
    clearance_weight: float

    @property
    def total(self) -> float:
        return self.pushes + self.travel_weight * self.travel_m + self.clearance_weight * self.clearance

    def to_dict(self) -> dict:
        return {"total": self.total, "pushes": self.pushes, "travel_m": self.travel_m,
                "travel_weight": self.travel_weight, "clearance": self.clearance,
                "clearance_weight": self.clearance_weight}


def clearance_penalty(problem, poses) -> np.ndarray:
    """(N,) in [0, 1]: 1 for a footprint touching an obstacle, 0 beyond ``clearance_distance``.

    The footprint's clearance is bounded below by the centre's clearance minus the
    footprint's radius (a cheap, conservative estimate)."""
    poses = np.atleast_2d(poses)
    o = problem.options
    if o.clearance_weight <= 0:
        return np.zeros(len(poses))
    c = problem.checker.clearance_of(poses[:, :2]) - problem.spec.contour.radius
    return np.clip(1.0 - c / o.clearance_distance, 0.0, 1.0)


def travel(previous_end, prepush) -> np.ndarray:
    """Pusher travel (N,) m from a stroke end (2,) to pre-push points (N, 2); 0 when the end is unknown (NaN)."""
    previous_end = np.asarray(previous_end, float)
    prepush = np.atleast_2d(prepush)
    if not np.all(np.isfinite(previous_end)):
        return np.zeros(len(prepush))
    return np.hypot(prepush[:, 0] - previous_end[0], prepush[:, 1] - previous_end[1])


def edge_costs(problem, previous_end, prepush, next_poses) -> np.ndarray:
    """Cost (N,) of pushes with pre-push points (N, 2) that end at next_poses (N, 3), the pusher's
    last stroke having ended at ``previous_end`` (2,) (NaN: unknown, no travel)."""
    o = problem.options
    cost = 1.0 + o.travel_weight * travel(previous_end, prepush)
    if o.clearance_weight > 0:
        cost = cost + o.clearance_weight * clearance_penalty(problem, next_poses)
    return cost


def edge_cost(problem, previous_end, prepush, next_pose) -> float:
    """:func:`edge_costs` of one push (pre-push point (2,), end pose (3,)): the first solution's
    fast path, in plain floats."""
    o = problem.options
    if o.clearance_weight > 0:
        return float(edge_costs(problem, previous_end, np.asarray(prepush)[None], np.asarray(next_pose)[None])[0])
    if o.travel_weight == 0 or math.isnan(previous_end[0]):
        return 1.0
    return 1.0 + o.travel_weight * math.hypot(prepush[0] - previous_end[0], prepush[1] - previous_end[1])


def plan_cost(problem, poses, controls) -> PlanCost:
    """The cost terms of K pushes ``controls`` (K, 3) between ``poses`` (K + 1, 3), recomputed from the pushes."""
    poses, controls = np.atleast_2d(poses), np.asarray(controls, float).reshape(-1, 3)
    o = problem.options
    moved = 0.0
    end = problem.incoming_end
    for i in range(len(controls)):
        st = problem.stroke(poses[i], controls[i:i + 1])
        moved += float(travel(end, st.prepush)[0])
        end = st.end[0]
    clear = float(clearance_penalty(problem, poses[1:]).sum()) if len(controls) else 0.0
    return PlanCost(len(controls), moved, clear, o.travel_weight, o.clearance_weight)
