"""The planning query: goal region, planner options, and the problem the search core solves.

:class:`SearchProblem` ties a forward model, an object, a collision checker
and a goal together and answers what the search asks (NumPy only, no OMPL):
the predicted next poses of candidate pushes, whether a push is collision-free,
and what a push costs. World frame, meters, radians; controls are pushes
``(s, beta, d)`` in the object frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from .. import se2
from ..errors import InvalidArgument, InvalidArgumentType, PokeplanError
from ..objects import ObjectSpec, PushBounds
from ..validate import integer, number
from .goal import Goal, GoalRegion, OverhangGoal

__all__ = ["ContactPrior", "Goal", "GoalRegion", "OverhangGoal", "PlannerOptions", "PlanningError", "Scorer", "SearchProblem",
           "MAX_K", "OPTIMIZERS"]

MAX_K = 4096  # candidate pushes per extension
MAX_ITERATIONS = 100_000_000
MAX_NODES = 10_000_000
OPTIMIZERS = ("shortcut", "sst", "beam", "all")


class PlanningError(PokeplanError):
    """A planning query that cannot be posed (bad start, goal, options)."""


@runtime_checkable
class Scorer(Protocol):
    """Ranks candidate pushes instead of the model's predicted distance to the target.

    ``rank(pose (3,), target (3,), controls (k, 3)) -> (k,)`` finite scores, lower is
    better (e.g. :class:`pokeplan.pushnet.policy.PushNetScorer`). A scorer may also
    offer ``advance(pose, control)``, called after each executed push.
    """

    def rank(self, pose, target, controls) -> np.ndarray: ...


def scores_of(scorer: Scorer, pose, target, controls) -> np.ndarray:
    """A scorer's answer as (k,) finite floats, or PlanningError saying what it returned."""
    k = len(controls)
    ranked = scorer.rank(pose, target, controls)
    try:
        s = np.asarray(ranked, dtype=float)
    except (TypeError, ValueError):
        raise PlanningError(f"the scorer's rank() returned {type(ranked).__name__}, not {k} numbers") from None
    if s.shape != (k,) or not np.all(np.isfinite(s)):
        raise PlanningError(f"the scorer's rank() must return {k} finite numbers (one per candidate), got shape "
                            f"{s.shape}")
    return s


class ContactPrior:
    """A distribution of candidate contacts over the contour parameter s in [0, 1).

    ``weights`` (M,) >= 0 over M equal cells of s (cell i covers [i/M, (i+1)/M)); a draw picks a
    cell by weight and a uniform s inside it. ``name`` says where the weights came from.
    """

    def __init__(self, weights, name: str = "prior"):
        w = np.asarray(weights, float).ravel()
        if len(w) < 1 or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
            raise InvalidArgument("contact prior weights must be finite, non-negative and not all zero")
        self.weights = w / w.sum()
        self.name = str(name)
        self._cdf = np.cumsum(self.weights)

    @classmethod
    def from_function(cls, weight_of_s, cells: int = 256, name: str = "prior") -> "ContactPrior":
        """Weights from ``weight_of_s(s (cells,)) -> (cells,)`` at the cells' centres."""
        s = (np.arange(cells) + 0.5) / cells
        return cls(weight_of_s(s), name)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """(n,) contact parameters s in [0, 1)."""
        m = len(self.weights)
        cell = np.minimum(np.searchsorted(self._cdf, rng.random(n) * self._cdf[-1], side="right"), m - 1)
        return np.minimum((cell + rng.random(n)) / m, np.nextafter(1.0, 0.0))


# --- options and result ----------------------------------------------------------------------------
@dataclass(frozen=True)
class PlannerOptions:
    """Planner settings (meters, radians).

    k: candidate pushes scored per extension; of those whose predicted end pose
    is valid, the ``max_push_checks`` best get the full push check (object
    swept between the poses, pusher stroke). goal_bias: probability that the
    target is the goal. orientation_weight: meters per radian in the SE(2)
    distance used for nearest neighbours and scoring. contact_weight: score
    penalty per meter of contact-point change along the perimeter (the paper
    prefers short arm movements). max_iterations / max_nodes: budgets that
    make a plan reproducible regardless of machine speed. obstacle_margin: plans
    keep the object and the pusher this far (m) from every obstacle, so that a
    push that lands a few millimetres off the prediction does not end on a wall
    (start and goal are checked against the obstacles as they are).
    workspace_margin: plans keep the object's footprint this far (m) inside the
    workspace's walls, for the same reason (a kept plan drifting by a push's
    error would otherwise leave the workspace and end the run); start and goal
    are checked against the workspace itself, and a goal against a wall is
    reached where its tolerance leaves room beyond the margin. shortcut:
    after the first solution, try greedy goal-directed branches from its nodes
    (earliest first) and keep any that needs fewer pushes, repeatedly, within as
    half the extension attempts the search took. scorer: an object with
    ``rank(pose, target, controls (k, 3)) -> (k,)`` (lower is better) that ranks
    the candidates instead of the model's predicted distance, e.g.
    :class:`pokeplan.pushnet.policy.PushNetScorer`; the model still propagates.
    risk: score penalty per unit of the model's predicted spread (an ensemble's
    std: ``spread_x + spread_y + orientation_weight * spread_theta``, meters), so
    plans prefer pushes the model is sure of; 0 ignores it. It needs the Kayser
    planner (the stock planners score no candidates: refused) and an ensemble or
    residual model with two or more networks, or a model conditioned on the
    centre of mass (its spread: what the centre's uncertainty changes; one
    network has no spread, so it changes nothing there).

    contact_prior: a :class:`ContactPrior` the candidate contacts are drawn from
    (e.g. Hermans et al.'s predicted push stability); None draws them uniformly
    along the perimeter.

    Optimising (the search core's :mod:`pokeplan.search.optimize`): with
    ``optimize`` the planner keeps improving the plan after its first solution
    until the time limit (or ``optimize_iterations`` extension attempts, which
    makes the result independent of machine speed) and returns the cheapest
    plan found. optimizer: "shortcut" (model-based shortcuts between
    non-adjacent nodes of the best path), "sst" (Stable Sparse RRT: best-first
    selection within ``selection_radius``, one node per witness ball of
    ``witness_radius``, branch and bound on a lower bound of the pushes to go),
    "beam" (beam searches guided by that bound, widening until the budget ends)
    or "all" (the beams, each better plan shortcut, then SST). The beam ranks by
    the bound, not by ``scorer`` or ``risk`` (they rank the other extensions).

    Costs (:class:`pokeplan.search.cost.PlanCost`): one per push, plus
    ``travel_weight`` per meter the pusher travels between pushes (end of one
    stroke to the pre-push point of the next), plus ``clearance_weight`` per
    pose that touches an obstacle, falling linearly to 0 at
    ``clearance_distance`` (m) of free space around the footprint.
    """

    k: int = 32
    max_push_checks: int = 8
    goal_bias: float = 0.1
    orientation_weight: float = 0.1
    contact_weight: float = 0.05
    position_tolerance: float = 0.02
    orientation_tolerance: float = 0.1
    max_iterations: int | None = None
    max_nodes: int | None = None
    bounds: PushBounds = field(default_factory=PushBounds)
    pusher_radius: float = 0.01
    clearance: float = 0.005
    obstacle_margin: float = 0.005
    workspace_margin: float = 0.005
    shortcut: bool = True
    risk: float = 0.0
    contact_prior: object = field(default=None, compare=False, repr=False)
    optimize: bool = False
    optimizer: str = "all"
    optimize_iterations: int | None = None
    travel_weight: float = 0.2
    clearance_weight: float = 0.0
    clearance_distance: float = 0.03
    selection_radius: float = 0.03
    witness_radius: float = 0.01
    scorer: object = field(default=None, compare=False, repr=False)

    def __post_init__(self):
        integer(self.k, "k", 1, MAX_K)
        integer(self.max_push_checks, "max_push_checks", 1, 256)
        number(self.goal_bias, "goal_bias", 0.0, 1.0)
        number(self.orientation_weight, "orientation_weight", 0.0, 10.0, unit="m/rad")
        number(self.contact_weight, "contact_weight", 0.0, 10.0)
        number(self.position_tolerance, "position_tolerance", 0.0, 1.0, low_open=True, unit="m")
        number(self.orientation_tolerance, "orientation_tolerance", 0.0, math.pi, low_open=True, unit="rad")
        if self.max_iterations is not None:
            integer(self.max_iterations, "max_iterations", 1, MAX_ITERATIONS)
        if self.max_nodes is not None:
            integer(self.max_nodes, "max_nodes", 1, MAX_NODES)
        if not isinstance(self.bounds, PushBounds):
            raise InvalidArgumentType(f"bounds must be a PushBounds, got {type(self.bounds).__name__}")
        number(self.pusher_radius, "pusher_radius", 0.0, 0.1, low_open=True, unit="m")
        number(self.clearance, "clearance", 0.0, 0.1, unit="m")
        number(self.obstacle_margin, "obstacle_margin", 0.0, 0.1, unit="m")
        number(self.workspace_margin, "workspace_margin", 0.0, 0.1, unit="m")
        number(self.risk, "risk", 0.0, 1000.0)
        if self.optimize_iterations is not None:
            integer(self.optimize_iterations, "optimize_iterations", 1, MAX_ITERATIONS)
        number(self.travel_weight, "travel_weight", 0.0, 1000.0, unit="pushes/m")
        number(self.clearance_weight, "clearance_weight", 0.0, 1000.0, unit="pushes")
        number(self.clearance_distance, "clearance_distance", 0.0, 1.0, low_open=True, unit="m")
        number(self.selection_radius, "selection_radius", 0.0, 1.0, low_open=True, unit="m")
        number(self.witness_radius, "witness_radius", 0.0, 1.0, low_open=True, unit="m")
        if self.optimizer not in OPTIMIZERS:
            raise InvalidArgument(f"optimizer must be one of {', '.join(OPTIMIZERS)}, got {self.optimizer!r:.40}")
        for name in ("shortcut", "optimize"):
            if not isinstance(getattr(self, name), bool):
                raise InvalidArgumentType(f"{name} must be True or False, got {getattr(self, name)!r:.20}")
        if not isinstance(self.shortcut, bool):
            raise InvalidArgumentType(f"shortcut must be True or False, got {self.shortcut!r:.20}")
        if self.contact_prior is not None and not isinstance(self.contact_prior, ContactPrior):
            raise InvalidArgumentType(f"contact_prior must be a ContactPrior, got {type(self.contact_prior).__name__}")
        if self.scorer is not None and not isinstance(self.scorer, Scorer):
            raise InvalidArgumentType("scorer must have a method rank(pose, target, controls) -> scores")




class SearchProblem:
    """One query for the search core: model, object, collision checker, start and goal.

    ``previous_push`` (a :class:`pokeplan.objects.Push`, optional) is the push executed
    just before this plan (after a replan): the root inherits its contact, so the
    first push prefers a contact near it, and the pusher's travel from its stroke end
    to the first pre-push point is costed like any other.
    """

    def __init__(self, model, spec: ObjectSpec, checker, start, goal: Goal, options: PlannerOptions,
                 previous_push=None, start_may_touch: bool = False):
        self.model, self.spec, self.checker, self.goal, self.options = model, spec, checker, goal, options
        self.start = np.asarray(start, float)
        self.goal_pose = np.asarray(goal.pose, float)
        self.perimeter = spec.contour.perimeter
        self._spread_weights = np.array([1.0, 1.0, options.orientation_weight]) * options.risk
        self.uses_risk = options.risk > 0 and getattr(model, "has_spread", False)
        self.start_touching = start_may_touch and not checker.pose_valid(self.start)
        if previous_push is None:
            self.incoming_control = np.array([np.nan, 0.0, 0.0])
            self.incoming_end = np.array([np.nan, np.nan])
        else:
            self.incoming_control = np.asarray(previous_push.control, float).reshape(3).copy()
            self.incoming_end = np.asarray(previous_push.end_world, float).reshape(2).copy()

    def successors(self, pose, controls):
        """Predicted next poses (N, 3) for controls (N, 3) applied at pose (3,)."""
        disp = self.model.predict(self.spec.features(controls))
        return se2.compose(pose, disp)

    def successors_with_risk(self, pose, controls):
        """Predicted next poses (N, 3) and the risk penalty (N,) of each control (see PlannerOptions.risk);
        the penalty is 0 for a model without spread or with ``risk`` 0."""
        if not self.uses_risk:
            return self.successors(pose, controls), np.zeros(len(controls))
        disp, spread = self.model.predict_with_uncertainty(self.spec.features(controls))
        return se2.compose(pose, disp), spread @ self._spread_weights

    def stroke(self, pose, controls):
        """World-frame strokes of controls (N, 3) at pose (3,) with the planner's pusher."""
        return self.spec.stroke(pose, controls, self.options.pusher_radius, self.options.clearance)

    def push_free(self, pose, next_pose, prepush, end, leaving_contact: bool = False) -> bool:
        """True if the push from ``pose`` to ``next_pose`` (pusher from ``prepush`` to ``end``, world)
        is collision-free; the caller has checked ``next_pose`` itself. ``leaving_contact``: the object
        starts against an obstacle (an executed push left it there); then only the pusher's path and
        the end pose must be free."""
        if leaving_contact:
            return self.checker.sweep_valid(prepush, end)
        return self.checker.push_path_valid(pose, next_pose, prepush, end)

    def contact_change(self, s_in, s) -> np.ndarray:
        """Perimeter distance (m) from contact parameters ``s_in`` (a scalar, or one per element of
        ``s``) to ``s`` (0 where s_in is NaN: no incoming contact)."""
        s_in = np.asarray(s_in, float)
        ds = np.abs(np.asarray(s, float) - s_in)
        return np.where(np.isnan(s_in), 0.0, np.minimum(ds, 1.0 - ds) * self.perimeter)
