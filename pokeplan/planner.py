"""Planning pushes with OMPL and a learned forward model (Kayser et al., III-C).

State space: OMPL ``SE2StateSpace`` bounded by the scene's workspace (world
frame, meters, radians). Control space: ``RealVectorControlSpace`` of the push
``(s, beta, d)`` within the exploration bounds; one control is one push, and
the forward model maps (state, control) to the next state:
``next = compose(pose, model.predict(features(control)))``.

Planners:
    kayser   the paper's RRT variant (:class:`KayserPlanner`, an ``ob.Planner``
             subclass): goal-biased target, nearest node under an SE(2)
             distance, k candidate pushes scored in one batched model call,
             preferring contacts near the node's incoming contact.
    rrt, kpiece, est
             OMPL's own control planners with a Python state propagator that
             calls the model once per control (SST and PDST have no Python
             constructor in OMPL 2.0.1's bindings).

All OMPL-specific code lives in this module; :meth:`Planner.plan` returns a
:class:`Plan` of NumPy arrays.
"""

from __future__ import annotations

import gc
import math
import time
from dataclasses import dataclass, field

import numpy as np

from . import se2
from .collision import CollisionChecker
from . import validate
from .errors import InvalidArgument, InvalidArgumentType, MissingDependency, PokeplanError
from .model import ForwardModel, load_model
from .objects import ObjectSpec, PushBounds
from .scene import Scene, load_scene
from .validate import integer, number

__all__ = ["GoalRegion", "PlannerOptions", "Plan", "Planner", "PlanningError", "STOCK_PLANNERS", "PLANNERS"]

STOCK_PLANNERS = ("rrt", "kpiece", "est")
# OMPL 2.0.1's Python bindings declare these classes without a constructor
UNAVAILABLE_PLANNERS = ("sst", "pdst")
PLANNERS = ("kayser", *STOCK_PLANNERS)
MAX_K = 4096  # candidate pushes per extension
MAX_ITERATIONS = 100_000_000
MAX_NODES = 10_000_000


class PlanningError(PokeplanError):
    """A planning query that cannot be posed (bad start, goal, options)."""


def _ompl():
    try:
        from ompl import base as ob
        from ompl import control as oc
        from ompl import util as ou
    except ImportError:  # pragma: no cover
        raise MissingDependency("planning needs the 'ompl' package (pip install ompl)") from None
    return ob, oc, ou


_OMPL_SEEDED: list[int] = []


def _seed_ompl_once(ou, seed: int):
    """Seed OMPL's process-wide RNG; OMPL allows this only before its first random draw.

    The Kayser planner draws from its own ``np.random.Generator(seed)`` and is
    reproducible for every call; OMPL's stock planners are reproducible for
    the first seed a process plans with (run each seed in a fresh process).
    """
    if not _OMPL_SEEDED:
        ou.RNG.setSeed(int(seed) & 0x7FFFFFFF or 1)
        _OMPL_SEEDED.append(int(seed))


def _scores(ranked, k: int) -> np.ndarray:
    """A scorer's answer as (k,) finite floats, or PlanningError saying what it returned."""
    try:
        s = np.asarray(ranked, dtype=float)
    except (TypeError, ValueError):
        raise PlanningError(f"the scorer's rank() returned {type(ranked).__name__}, not {k} numbers") from None
    if s.shape != (k,) or not np.all(np.isfinite(s)):
        raise PlanningError(f"the scorer's rank() must return {k} finite numbers (one per candidate), got shape "
                            f"{s.shape}")
    return s


# --- goal ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class GoalRegion:
    """Poses within ``position_tolerance`` (m) and ``orientation_tolerance`` (rad) of ``pose``."""

    pose: tuple[float, float, float]
    position_tolerance: float = 0.02
    orientation_tolerance: float = 0.1

    def __post_init__(self):
        object.__setattr__(self, "pose", tuple(validate.pose(self.pose, "goal")))
        number(self.position_tolerance, "position_tolerance", 0.0, 1.0, low_open=True, unit="m")
        number(self.orientation_tolerance, "orientation_tolerance", 0.0, math.pi, low_open=True, unit="rad")

    def errors(self, poses):
        """Position (m) and orientation (rad) errors of poses (N, 3)."""
        p = np.atleast_2d(poses)
        g = np.asarray(self.pose, float)
        return np.hypot(p[:, 0] - g[0], p[:, 1] - g[1]), np.abs(se2.angle_difference(p[:, 2], g[2]))

    def contains(self, poses):
        dp, da = self.errors(poses)
        return (dp <= self.position_tolerance) & (da <= self.orientation_tolerance)

    def distance(self, poses, orientation_weight: float):
        """How far outside the region: excess position + weight * excess angle (0 inside)."""
        dp, da = self.errors(poses)
        return (np.maximum(dp - self.position_tolerance, 0.0)
                + orientation_weight * np.maximum(da - self.orientation_tolerance, 0.0))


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
    (start and goal are checked against the obstacles as they are). shortcut:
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
    residual model with two or more networks (one network has no spread, so it
    changes nothing there).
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
    shortcut: bool = True
    risk: float = 0.0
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
        number(self.risk, "risk", 0.0, 1000.0)
        if not isinstance(self.shortcut, bool):
            raise InvalidArgumentType(f"shortcut must be True or False, got {self.shortcut!r:.20}")
        if self.scorer is not None and not callable(getattr(self.scorer, "rank", None)):
            raise InvalidArgumentType("scorer must have a method rank(pose, target, controls) -> scores")


@dataclass(frozen=True)
class Plan:
    """A push plan: K pushes between K + 1 poses (world frame, meters, radians).

    Arrays: ``poses`` (K+1, 3); ``controls`` (K, 3) (s, beta, d);
    ``contact_object`` (K, 2) object frame; ``contact_world``,
    ``direction_world`` (unit), ``prepush_world`` (K, 2). ``tree_states``
    (T, 3) and ``tree_parents`` (T,) describe the explored tree (parent -1
    for the root). ``status`` is "exact", "approximate" or "failed";
    ``goal_distance`` the final pose's distance outside the goal region.
    """

    status: str
    start: np.ndarray
    goal: np.ndarray
    poses: np.ndarray
    controls: np.ndarray
    contact_object: np.ndarray
    contact_world: np.ndarray
    direction_world: np.ndarray
    prepush_world: np.ndarray
    planning_time_s: float
    tree_size: int
    seed: int
    planner: str
    goal_distance: float
    tree_states: np.ndarray = field(repr=False)
    tree_parents: np.ndarray = field(repr=False)

    @property
    def num_pushes(self) -> int:
        return len(self.controls)

    @property
    def success(self) -> bool:
        return self.status == "exact"

    def push(self, i: int, spec: ObjectSpec, pusher_radius: float = 0.01, clearance: float = 0.005):
        """Push ``i`` as a :class:`pokeplan.objects.Push` at its planned pose."""
        return spec.push_at(self.poses[i], self.controls[i], pusher_radius, clearance)

    def to_dict(self) -> dict:
        pushes = [{
            "contact_object": self.contact_object[i].tolist(),
            "contact_world": self.contact_world[i].tolist(),
            "direction_world": self.direction_world[i].tolist(),
            "beta": float(self.controls[i, 1]),
            "distance": float(self.controls[i, 2]),
            "s": float(self.controls[i, 0]),
            "prepush_world": self.prepush_world[i].tolist(),
        } for i in range(self.num_pushes)]
        return {
            "status": self.status, "planning_time_s": self.planning_time_s, "seed": self.seed,
            "planner": self.planner, "start": self.start.tolist(), "goal": self.goal.tolist(),
            "poses": self.poses.tolist(), "pushes": pushes, "tree_size": self.tree_size,
            "goal_distance": self.goal_distance,
        }


# --- the planning problem ------------------------------------------------------------------------------
class _Problem:
    """The model, object, collision checker and goal of one query; NumPy only."""

    def __init__(self, model: ForwardModel, spec: ObjectSpec, checker: CollisionChecker, start, goal: GoalRegion,
                 options: PlannerOptions):
        self.model, self.spec, self.checker, self.goal, self.options = model, spec, checker, goal, options
        self.start = np.asarray(start, float)
        self.perimeter = spec.contour.perimeter
        self._spread_weights = np.array([1.0, 1.0, options.orientation_weight]) * options.risk
        self.uses_risk = options.risk > 0 and len(getattr(model, "members", ())) > 1

    def successors(self, pose, controls):
        """Predicted next poses (N, 3) for controls (N, 3) applied at pose (3,)."""
        disp = self.model.predict(self.spec.features(controls))
        return se2.compose(pose, disp)

    def successors_with_risk(self, pose, controls):
        """Predicted next poses (N, 3) and the risk penalty (N,) of each control (see PlannerOptions.risk)."""
        disp, spread = self.model.predict_with_uncertainty(self.spec.features(controls))
        return se2.compose(pose, disp), spread @ self._spread_weights

    def build_plan(self, poses, controls, status, elapsed, tree_states, tree_parents, seed, name) -> Plan:
        poses = np.asarray(poses, float).reshape(-1, 3)
        controls = np.asarray(controls, float).reshape(-1, 3)
        k = len(controls)
        cw = np.zeros((k, 2))
        dw = np.zeros((k, 2))
        pw = np.zeros((k, 2))
        co = self.spec.features(controls)[:, :2] if k else np.zeros((0, 2))
        for i in range(k):
            st = self.spec.stroke(poses[i], controls[i:i + 1], self.options.pusher_radius, self.options.clearance)
            cw[i], dw[i], pw[i] = st.contact[0], st.direction[0], st.prepush[0]
        gd = float(self.goal.distance(poses[-1:], self.options.orientation_weight)[0])
        return Plan(status, poses[0].copy(), np.asarray(self.goal.pose, float), poses, controls, co, cw, dw, pw,
                    float(elapsed), int(len(tree_states)), int(seed), name, gd,
                    np.asarray(tree_states, float), np.asarray(tree_parents, int))


def _make_kayser_class(ob, oc):
    """The Kayser planner class (built lazily so ``import pokeplan`` does not load OMPL)."""

    class KayserPlanner(ob.Planner):
        """Kayser et al.'s RRT variant with k model-scored candidate pushes per extension.

        The tree lives in this planner's own arrays (states, parents, controls);
        :meth:`getPlannerData` exports it, and the solution goes to the problem
        definition as an ``oc.PathControl``.
        """

        def __init__(self, si, problem: _Problem, rng: np.random.Generator):
            super().__init__(si, "Kayser")
            self.si = si
            self.problem = problem
            self.rng = rng
            self.states = np.zeros((0, 3))
            self.parents = np.zeros(0, dtype=int)
            self.controls = np.zeros((0, 3))
            self.n = 0
            self.iterations = 0
            self.ptc = None  # the running solve's termination condition

        def clear(self):
            super().clear()
            self.n = 0

        def _grow(self, cap):
            if cap > len(self.states):
                new = max(cap, 2 * len(self.states), 256)
                self.states = np.resize(self.states, (new, 3))
                self.parents = np.resize(self.parents, new)
                self.controls = np.resize(self.controls, (new, 3))

        def _add(self, pose, parent, control):
            self._grow(self.n + 1)
            self.states[self.n] = pose
            self.parents[self.n] = parent
            self.controls[self.n] = control
            self.n += 1
            return self.n - 1

        def _extend(self, node: int, target) -> int:
            """Grow the tree from ``node`` towards ``target``: k candidate pushes scored in one
            batched call, the best valid one added. Returns the new node, or -1."""
            pr = self.problem
            o = pr.options
            pose = self.states[node]
            low, high = o.bounds.low, o.bounds.high
            cand = low + (high - low) * self.rng.random((o.k, 3))
            cand[:, 0] = np.minimum(cand[:, 0], np.nextafter(1.0, 0.0))
            if pr.uses_risk:
                nxt, penalty = pr.successors_with_risk(pose, cand)
            else:
                nxt, penalty = pr.successors(pose, cand), 0.0
            if o.scorer is not None:
                score = _scores(o.scorer.rank(pose, target, cand), o.k) + penalty
            else:
                score = se2.distance(nxt, target, o.orientation_weight) + penalty
            s_in = self.controls[node, 0]
            if o.contact_weight > 0 and not math.isnan(s_in):
                ds = np.abs(cand[:, 0] - s_in)
                score = score + o.contact_weight * np.minimum(ds, 1.0 - ds) * pr.perimeter
            # cheap filter first (end poses), then full push checks for the best few
            ok = pr.checker.poses_valid(nxt, stop=self.ptc)
            if ok is None:  # the time limit passed during the check
                return -1
            order = [i for i in np.argsort(score, kind="stable") if ok[i]][:o.max_push_checks]
            if not order:
                return -1
            st = pr.spec.stroke(pose, cand[order], o.pusher_radius, o.clearance)
            root_touching = node == 0 and self.start_touching
            for j, i in enumerate(order):
                if j % 8 == 7 and self.ptc is not None and self.ptc():
                    return -1
                if root_touching:  # leave the contact: the end pose and the pusher's path must be free
                    valid = pr.checker.sweep_valid(st.prepush[j], st.end[j])
                else:
                    valid = pr.checker.push_path_valid(pose, nxt[i], st.prepush[j], st.end[j])
                if valid:
                    return self._add(nxt[i], node, cand[i])
            return -1

        def _chain(self, node: int) -> list[int]:
            out = []
            while node >= 0:
                out.append(node)
                node = int(self.parents[node])
            return out[::-1]

        def _shortcut(self, found: int, ptc) -> int:
            """Try to reach the goal greedily (every target the goal) from the solution's nodes,
            earliest first; return the first branch that needs fewer pushes than the solution
            (or ``found`` itself when none does)."""
            pr = self.problem
            goal = np.asarray(pr.goal.pose, float)
            chain = self._chain(found)
            for i, node in enumerate(chain[:-2]):
                budget = len(chain) - 1 - i - 1  # pushes the branch may use to be shorter
                cur = node
                for _ in range(budget):
                    if ptc() or self.shortcut_attempts <= 0:
                        return found
                    self.shortcut_attempts -= 1
                    cur = self._extend(cur, goal)
                    if cur < 0:
                        break
                    if pr.goal.contains(self.states[cur:cur + 1])[0]:
                        return cur
            return found

        def solve(self, ptc):
            pr = self.problem
            o = pr.options
            pdef = self.getProblemDefinition()
            self.ptc = ptc
            # the start comes from the problem, not pdef.getStartState(): the bindings hand
            # that pointer to Python as owned, and freeing it twice crashes
            self._add(pr.start, -1, [np.nan, 0.0, 0.0])
            self.start_touching = not pr.checker.pose_valid(pr.start)
            x0, x1, y0, y1 = pr.checker.scene.workspace
            goal = np.asarray(pr.goal.pose, float)
            w = o.orientation_weight
            found = -1
            if pr.goal.contains(self.states[:1])[0]:
                found = 0
            while found < 0 and not ptc():
                if o.max_iterations is not None and self.iterations >= o.max_iterations:
                    break
                if o.max_nodes is not None and self.n >= o.max_nodes:
                    break
                self.iterations += 1
                if self.rng.random() < o.goal_bias:
                    target = goal
                else:
                    target = np.array([self.rng.uniform(x0, x1), self.rng.uniform(y0, y1),
                                       self.rng.uniform(-math.pi, math.pi)])
                tree = self.states[:self.n]
                d = np.hypot(tree[:, 0] - target[0], tree[:, 1] - target[1]) \
                    + w * np.abs(se2.angle_difference(tree[:, 2], target[2]))
                idx = self._extend(int(np.argmin(d)), target)
                if idx >= 0 and pr.goal.contains(self.states[idx:idx + 1])[0]:
                    found = idx
            # shortening costs at most half the search's extension attempts (at least 50)
            self.shortcut_attempts = max(50, self.iterations // 2)
            while found > 0 and o.shortcut:  # each round keeps a strictly shorter branch, or stops
                shorter = self._shortcut(found, ptc)
                if shorter == found:
                    break
                found = shorter
            exact = found >= 0
            if not exact:
                found = int(np.argmin(pr.goal.distance(self.states[:self.n], w)))
            self.solution = self._chain(found)
            path = oc.PathControl(self.si)
            for j, idx in enumerate(self.solution):
                st = self.si.allocState()
                st.setX(float(self.states[idx, 0]))
                st.setY(float(self.states[idx, 1]))
                st.setYaw(float(self.states[idx, 2]))
                if j == 0:
                    path.append(st)
                else:
                    c = self.si.allocControl()
                    for k in range(3):
                        c[k] = float(self.controls[idx, k])
                    path.append(st, c, 1.0)
            gd = float(pr.goal.distance(self.states[found:found + 1], w)[0])
            self.path = path  # the problem definition points at it: keep it alive as long as the planner
            pdef.addSolutionPath(path, not exact, gd, self.getName())
            return ob.PlannerStatus(True, not exact)

        def getPlannerData(self, data):
            """Fill ``data`` with the tree (call it directly on the planner: OMPL 2.0.1's
            SimpleSetup.getPlannerData aborts on a Python planner). The vertices are copied
            into ``data`` (decoupleFromPlanner), so it stays valid after the planner is gone."""
            states = []  # PlannerData keeps pointers: hold the states until it has copied them
            ids = []
            for i in range(self.n):
                st = self.si.allocState()
                st.setX(float(self.states[i, 0]))
                st.setY(float(self.states[i, 1]))
                st.setYaw(float(self.states[i, 2]))
                states.append(st)
                v = ob.PlannerDataVertex(st)
                ids.append(data.addStartVertex(v) if i == 0 else data.addVertex(v))
            for i in range(1, self.n):
                data.addEdge(ids[int(self.parents[i])], ids[i])
            data.decoupleFromPlanner()

    return KayserPlanner


# --- the public planner ------------------------------------------------------------------------------------
class Planner:
    """Plans push sequences for one object model in one scene.

    Args:
        model: a ForwardModel, or a shipped name / file path.
        scene: a Scene, a built-in scene name or a TOML path (default: the empty table).
        planner: "kayser" (default) or one of OMPL's "rrt", "kpiece", "est".
        **options: fields of :class:`PlannerOptions`.

    The instance holds no OMPL objects between calls; use one instance per thread.
    Two things are process-wide in OMPL itself: its random seed (set once, by
    the first plan of a process, which makes only that plan of the stock
    planners reproducible) and its log level (raised to warnings while a plan
    runs, then restored).
    """

    def __init__(self, model, scene: Scene | None = None, planner: str = "kayser", **options):
        if planner in UNAVAILABLE_PLANNERS:
            raise PlanningError(f"OMPL's {planner.upper()} cannot be built from Python with the installed ompl "
                                f"(its bindings define no constructor); choose one of {', '.join(PLANNERS)}")
        if planner not in PLANNERS:
            raise PlanningError(f"unknown planner {planner!r}; choose one of {', '.join(PLANNERS)}")
        self.model = load_model(model)
        if not self.model.object_spec:
            raise PlanningError("the model does not say which object it was trained for")
        self.spec = ObjectSpec.from_dict(self.model.object_spec)
        self.scene = load_scene(scene)
        self.planner_name = planner
        try:
            self.options = PlannerOptions(**options)
        except InvalidArgumentType:
            raise
        except TypeError as exc:
            raise InvalidArgumentType(f"bad planner option: {exc}") from None
        if self.options.risk > 0 and planner != "kayser":
            raise InvalidArgument(f"risk weighs the Kayser planner's candidate scores; OMPL's {planner.upper()} "
                                  "scores no candidates (use planner 'kayser')")
        # the query's poses are judged against the real obstacles, the plan against the grown ones
        self.exact_checker = CollisionChecker(self.scene, self.spec, self.options.pusher_radius,
                                              self.options.clearance)
        self.checker = (CollisionChecker(self.scene.inflated(self.options.obstacle_margin), self.spec,
                                         self.options.pusher_radius, self.options.clearance)
                        if self.options.obstacle_margin > 0 and self.scene.obstacles else self.exact_checker)

    def check_pose(self, pose, what: str):
        """Raise PlanningError if the object cannot be at ``pose``; ``what`` names it (start, goal)."""
        pose = validate.pose(pose, what)
        why = self.exact_checker.why_invalid(pose)
        if why:
            raise PlanningError(f"the {what} pose ({pose[0]:+.3f}, {pose[1]:+.3f}, {pose[2]:+.3f}) is invalid: {why}")

    def plan(self, start, goal, time_limit: float = 5.0, seed: int = 0, start_may_touch: bool = False) -> Plan:
        """Plan from ``start`` to ``goal`` (poses (3,), world frame).

        The Kayser planner searches until its first exact solution, then (with
        ``shortcut``) shortens it with greedy goal-directed branches, within
        half the search's extension attempts; everything stops at
        ``time_limit`` seconds (``inf`` is allowed with an iteration or node
        budget) or at the options' iteration or node budget. Never raises for
        an unreachable goal: the result's status says "approximate" or "failed".
        ``start`` and ``goal`` are poses (x, y, theta); theta is wrapped to
        [-pi, pi]. ``seed`` is a non-negative integer.

        ``start_may_touch``: the start may overlap an obstacle (an executed push
        left the object against a wall); the Kayser planner then accepts first
        pushes that end in a valid pose with a free pusher path.
        """
        budget = self.options.max_iterations is not None or self.options.max_nodes is not None
        time_limit = number(time_limit, "time_limit", 0.0, low_open=True, allow_inf=budget, unit="s")
        seed = validate.seed(seed)
        start = validate.pose(start, "start")
        goal = validate.pose(goal, "goal")
        touching_allowed = start_may_touch and self.planner_name == "kayser"
        if not (touching_allowed and bool(self.exact_checker.in_workspace(start)[0])):
            self.check_pose(start, "start")
        self.check_pose(goal, "goal")
        region = GoalRegion(tuple(goal), self.options.position_tolerance, self.options.orientation_tolerance)
        problem = _Problem(self.model, self.spec, self.checker, start, region, self.options)
        ob, oc, ou = _ompl()
        t0 = time.perf_counter()
        level = ou.getLogLevel()
        ou.setLogLevel(ou.LogLevel.LOG_WARN)  # OMPL's Info lines are noise for a library user
        try:
            return self._solve(ob, oc, ou, problem, start, time_limit, seed, t0)
        finally:
            ou.setLogLevel(level)
            gc.collect()  # release OMPL objects now, not at interpreter exit

    def _solve(self, ob, oc, ou, problem, start, time_limit, seed, t0) -> Plan:
        _seed_ompl_once(ou, seed)
        space = ob.SE2StateSpace()
        x0, x1, y0, y1 = self.scene.workspace
        b = ob.RealVectorBounds(2)
        b.setLow(0, x0)
        b.setHigh(0, x1)
        b.setLow(1, y0)
        b.setHigh(1, y1)
        space.setBounds(b)
        cspace = oc.RealVectorControlSpace(space, 3)
        cb = ob.RealVectorBounds(3)
        for i, (lo, hi) in enumerate(zip(self.options.bounds.low, self.options.bounds.high)):
            cb.setLow(i, float(lo))
            cb.setHigh(i, float(hi))
        cspace.setBounds(cb)
        si = oc.SpaceInformation(space, cspace)
        checker = self.checker

        def valid(state):
            x, y, yaw = state.getX(), state.getY(), state.getYaw()
            return math.isfinite(x) and checker.pose_valid((x, y, yaw))

        si.setStateValidityChecker(valid)
        w = self.options.orientation_weight

        def propagate(state, control, duration, result):
            pose = np.array([state.getX(), state.getY(), state.getYaw()])
            u = np.array([min(control[0], np.nextafter(1.0, 0.0)), control[1], control[2]])
            nxt = problem.successors(pose, u[None])[0]
            if not checker.push_valid(pose, u, nxt):
                nxt[0] = math.nan  # the validity checker rejects it
            result.setX(float(nxt[0]))
            result.setY(float(nxt[1]))
            result.setYaw(float(nxt[2]))

        si.setStatePropagator(propagate)
        si.setPropagationStepSize(1.0)
        si.setMinMaxControlDuration(1, 1)
        si.setup()

        class OmplGoal(ob.GoalRegion):
            def __init__(self, si_):
                super().__init__(si_)
                self.setThreshold(1e-9)

            def distanceGoal(self, state):
                return float(problem.goal.distance(
                    np.array([[state.getX(), state.getY(), state.getYaw()]]), w)[0])

        pdef = ob.ProblemDefinition(si)
        s = si.allocState()
        s.setX(float(start[0]))
        s.setY(float(start[1]))
        s.setYaw(float(start[2]))
        pdef.addStartState(s)
        goal = OmplGoal(si)
        pdef.setGoal(goal)
        rng = np.random.default_rng(seed)
        if self.planner_name == "kayser":
            planner = _make_kayser_class(ob, oc)(si, problem, rng)
        else:
            planner = {"rrt": oc.RRT, "kpiece": oc.KPIECE1, "est": oc.EST}[self.planner_name](si)
        planner.setProblemDefinition(pdef)
        planner.setup()
        iters = self.options.max_iterations
        deadline = time.perf_counter() + time_limit

        if self.planner_name == "kayser":
            planner.solve(lambda: time.perf_counter() > deadline)
        else:
            count = [0]

            def stop():
                count[0] += 1
                return time.perf_counter() > deadline or (iters is not None and count[0] > iters)

            ptc = ob.PlannerTerminationCondition(stop)
            planner.solve(ptc)
            del ptc
        elapsed = time.perf_counter() - t0
        if self.planner_name == "kayser":
            states = planner.states[:planner.n].copy()
            parents = planner.parents[:planner.n].copy()
            idx = planner.solution
            poses = states[idx]
            controls = planner.controls[idx[1:]] if len(idx) > 1 else np.zeros((0, 3))
        else:
            states, parents = self._stock_tree(ob, planner, si)
            poses, controls = self._stock_path(pdef, start)
        if pdef.hasExactSolution():
            label = "exact"
        elif len(poses) > 1:
            label = "approximate"
        else:
            label = "failed"
        plan = problem.build_plan(poses, controls, label, elapsed, states, parents, seed, self.planner_name)
        # free OMPL objects in dependency order. The problem definition points at the
        # Python-owned solution path of the Kayser planner: drop that link first.
        pdef.clearSolutionPaths()
        del s
        del pdef
        del goal
        del planner
        del si
        del cspace
        del space
        return plan

    @staticmethod
    def _stock_path(pdef, start):
        if not pdef.hasSolution():
            return np.asarray(start, float)[None], np.zeros((0, 3))
        path = pdef.getSolutionPath()
        n = path.getStateCount()
        poses = np.array([[path.getState(i).getX(), path.getState(i).getY(), path.getState(i).getYaw()]
                          for i in range(n)])
        controls = np.array([[path.getControl(i)[k] for k in range(3)] for i in range(path.getControlCount())])
        return poses, controls.reshape(-1, 3)

    @staticmethod
    def _stock_tree(ob, planner, si):
        data = ob.PlannerData(si)
        planner.getPlannerData(data)
        n = data.numVertices()
        states = np.zeros((n, 3))
        parents = np.full(n, -1, dtype=int)
        for i in range(n):
            st = data.getVertex(i).getState()
            states[i] = (st.getX(), st.getY(), st.getYaw())
        for i in range(n):
            for j in data.getEdges(i):
                parents[int(j)] = i
        return states, parents
