"""Planning pushes with OMPL and a learned forward model (Kayser et al., III-C).

State space: OMPL ``SE2StateSpace`` bounded by the scene's workspace (world
frame, meters, radians). Control space: ``RealVectorControlSpace`` of the push
``(s, beta, d)`` within the exploration bounds; one control is one push, and
the forward model maps (state, control) to the next state:
``next = compose(pose, model.predict(features(control)))``.

Planners:
    kayser   the paper's RRT variant, with optional anytime optimisation; the
             search itself is :mod:`pokeplan.search` (NumPy, no OMPL), and
             :class:`KayserPlanner` is the thin ``ob.Planner`` wrapper that runs
             it and hands OMPL the solution (``oc.PathControl``) and the tree
             (``PlannerData``).
    rrt, kpiece, est
             OMPL's own control planners with a Python state propagator that
             calls the model once per control (SST and PDST have no Python
             constructor in OMPL 2.0.1's bindings).

All OMPL-specific code lives in this module; :meth:`Planner.plan` returns a
:class:`Plan` of NumPy arrays.
"""

from __future__ import annotations

import dataclasses
import gc
import math
import time
from dataclasses import dataclass, field

import numpy as np

from . import validate
from .collision import CollisionChecker
from .errors import InvalidArgument, InvalidArgumentType, MissingDependency
from .model import load_model
from .objects import ObjectSpec
from .scene import Scene, load_scene
from .search import GoalRegion, OverhangGoal, PlannerOptions, PlanningError, SearchProblem, plan_cost, solve
from .search.cost import PlanCost
from .search.problem import MAX_K
from .validate import number

__all__ = ["GoalRegion", "OverhangGoal", "PlannerOptions", "Plan", "Planner", "PlanningError", "STOCK_PLANNERS", "PLANNERS",
           "MAX_K"]

STOCK_PLANNERS = ("rrt", "kpiece", "est")
# OMPL 2.0.1's Python bindings declare these classes without a constructor
UNAVAILABLE_PLANNERS = ("sst", "pdst")
PLANNERS = ("kayser", *STOCK_PLANNERS)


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


def _set_pose(state, pose):
    state.setX(float(pose[0]))
    state.setY(float(pose[1]))
    state.setYaw(float(pose[2]))


@dataclass(frozen=True)
class Plan:
    """A push plan: K pushes between K + 1 poses (world frame, meters, radians).

    Arrays: ``poses`` (K+1, 3); ``controls`` (K, 3) (s, beta, d);
    ``contact_object`` (K, 2) object frame; ``contact_world``,
    ``direction_world`` (unit), ``prepush_world`` (K, 2). ``tree_states``
    (T, 3) and ``tree_parents`` (T,) describe the explored tree (parent -1
    for the root). ``status`` is "exact", "approximate" or "failed";
    ``goal_distance`` the final pose's distance outside the goal region.
    ``cost``: the plan's cost terms (:class:`pokeplan.search.cost.PlanCost`).
    ``first_solution_pushes`` / ``first_solution_time_s``: the Kayser search's
    first solution, before shortening and optimising (-1 / NaN: none, or a
    stock planner). ``optimized``: the anytime optimiser ran on this plan.
    ``goal_spec``: a goal other than a pose region (an overhang goal's
    ``to_dict()``); ``goal`` is then the pose the search aimed at.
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
    cost: PlanCost | None = None
    first_solution_pushes: int = -1
    first_solution_time_s: float = math.nan
    optimized: bool = False
    goal_spec: dict | None = None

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
            "cost": None if self.cost is None else self.cost.to_dict(),
            "optimized": self.optimized,
            "goal_spec": self.goal_spec,
            "first_solution": {"pushes": self.first_solution_pushes,
                               "time_s": None if math.isnan(self.first_solution_time_s)
                               else self.first_solution_time_s},
        }



def _build_plan(problem: SearchProblem, poses, controls, status, elapsed, tree_states, tree_parents, seed, name,
                first_pushes=-1, first_time=math.nan) -> Plan:
    """A :class:`Plan` from its poses (K+1, 3) and pushes (K, 3), with strokes and cost terms."""
    poses = np.asarray(poses, float).reshape(-1, 3)
    controls = np.asarray(controls, float).reshape(-1, 3)
    k = len(controls)
    cw, dw, pw = np.zeros((k, 2)), np.zeros((k, 2)), np.zeros((k, 2))
    co = problem.spec.features(controls)[:, :2] if k else np.zeros((0, 2))
    for i in range(k):
        st = problem.stroke(poses[i], controls[i:i + 1])
        cw[i], dw[i], pw[i] = st.contact[0], st.direction[0], st.prepush[0]
    gd = float(problem.goal.distance(poses[-1:], problem.options.orientation_weight)[0])
    return Plan(status, poses[0].copy(), problem.goal_pose.copy(), poses, controls, co, cw, dw, pw,
                float(elapsed), int(len(tree_states)), int(seed), name, gd,
                np.asarray(tree_states, float), np.asarray(tree_parents, int),
                plan_cost(problem, poses, controls), int(first_pushes), float(first_time),
                bool(problem.options.optimize and name == "kayser"),
                problem.goal.to_dict() if hasattr(problem.goal, "to_dict") else None)


def _make_kayser_class(ob, oc):
    """The Kayser planner class (built lazily so ``import pokeplan`` does not load OMPL)."""

    class KayserPlanner(ob.Planner):
        """OMPL's face of :func:`pokeplan.search.solve`: runs the search, adds its solution to the
        problem definition as an ``oc.PathControl`` and exports its tree to ``PlannerData``."""

        def __init__(self, si, problem: SearchProblem, rng: np.random.Generator, reach=None, pushes_to_go=None):
            super().__init__(si, "Kayser")
            self.si, self.problem, self.rng = si, problem, rng
            self.reach, self.pushes_to_go = reach, pushes_to_go
            self.result = None

        def solve(self, ptc):
            pr = self.problem
            # the start comes from the problem, not pdef.getStartState(): the bindings hand
            # that pointer to Python as owned, and freeing it twice crashes
            self.result = res = solve(pr, self.rng, ptc, self.reach, self.pushes_to_go)
            tree = res.tree
            path = oc.PathControl(self.si)
            for j, idx in enumerate(res.solution):
                st = self.si.allocState()
                _set_pose(st, tree.states[idx])
                if j == 0:
                    path.append(st)
                else:
                    c = self.si.allocControl()
                    for k in range(3):
                        c[k] = float(tree.controls[idx, k])
                    path.append(st, c, 1.0)
            last = res.solution[-1]
            gd = float(pr.goal.distance(tree.states[last:last + 1], pr.options.orientation_weight)[0])
            self.path = path  # the problem definition points at it: keep it alive as long as the planner
            self.getProblemDefinition().addSolutionPath(path, not res.exact, gd, self.getName())
            return ob.PlannerStatus(True, not res.exact)

        def getPlannerData(self, data):
            """Fill ``data`` with the tree (call it directly on the planner: OMPL 2.0.1's
            SimpleSetup.getPlannerData aborts on a Python planner). The vertices are copied
            into ``data`` (decoupleFromPlanner), so it stays valid after the planner is gone."""
            tree = self.result.tree
            states = []  # PlannerData keeps pointers: hold the states until it has copied them
            ids = []
            for i in range(tree.n):
                st = self.si.allocState()
                _set_pose(st, tree.states[i])
                states.append(st)
                v = ob.PlannerDataVertex(st)
                ids.append(data.addStartVertex(v) if i == 0 else data.addVertex(v))
            for i in range(1, tree.n):
                data.addEdge(ids[int(tree.parents[i])], ids[i])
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
                                f"(its bindings define no constructor); choose one of {', '.join(PLANNERS)} "
                                "(the Kayser planner's optimize option runs the search core's own SST)")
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
        if planner != "kayser":
            for name, off in (("risk", 0.0), ("optimize", False)):
                if getattr(self.options, name) != off:
                    raise InvalidArgument(f"{name} needs the Kayser planner; OMPL's {planner.upper()} scores no "
                                          "candidates (use planner 'kayser')")
        # the query's poses are judged against the real obstacles and walls, the plan with the margins
        self.exact_checker = CollisionChecker(self.scene, self.spec, self.options.pusher_radius,
                                              self.options.clearance)
        self.checker = self._planning_checker(self.exact_checker)
        self._bounds_cache: dict = {}
        self._edge_checkers: dict = {}

    def check_pose(self, pose, what: str, checker: CollisionChecker | None = None):
        """Raise PlanningError if the object cannot be at ``pose``; ``what`` names it (start, goal)."""
        pose = validate.pose(pose, what)
        why = (checker or self.exact_checker).why_invalid(pose)
        if why:
            raise PlanningError(f"the {what} pose ({pose[0]:+.3f}, {pose[1]:+.3f}, {pose[2]:+.3f}) is invalid: {why}")

    def overhang_goal(self, edge: str, overhang: float, com_margin: float = 0.02, along: float = 0.0) -> OverhangGoal:
        """The goal "the footprint overhangs workspace edge ``edge`` ("+x", "-x", "+y", "-y") by at
        least ``overhang`` m, the centre of mass ``com_margin`` m inside it" for this planner's
        object and scene; ``along`` (m, world) places its representative pose along the edge."""
        return OverhangGoal.for_object(self.spec, edge, overhang, self.scene.workspace, com_margin, along)

    def _planning_checker(self, exact: CollisionChecker, **edge) -> CollisionChecker:
        """The checker plans are made with: the obstacles grown by ``obstacle_margin`` and the
        walls moved in by ``workspace_margin`` (``exact`` itself when both are 0); ``edge``: the
        open edge and com margin of an overhang goal."""
        o = self.options
        grow = o.obstacle_margin > 0 and bool(self.scene.obstacles)
        if not grow and o.workspace_margin <= 0:
            return exact
        return CollisionChecker(self.scene.inflated(o.obstacle_margin) if grow else self.scene, self.spec,
                                o.pusher_radius, o.clearance, workspace_margin=o.workspace_margin, **edge)

    def _checkers(self, goal):
        """(exact, planning) collision checkers for a goal: an overhang goal opens its edge."""
        if not isinstance(goal, OverhangGoal):
            return self.exact_checker, self.checker
        key = (goal.edge, goal.com_margin)
        if key not in self._edge_checkers:
            o = self.options
            exact = CollisionChecker(self.scene, self.spec, o.pusher_radius, o.clearance, open_edge=goal.edge,
                                     com_margin=goal.com_margin)
            planning = self._planning_checker(exact, open_edge=goal.edge, com_margin=goal.com_margin)
            self._edge_checkers[key] = (exact, planning)
        return self._edge_checkers[key]

    def plan(self, start, goal, time_limit: float = 5.0, seed: int = 0, start_may_touch: bool = False,
             previous_push=None, optimize: bool | None = None, optimize_iterations: int | None = None) -> Plan:
        """Plan from ``start`` to ``goal`` (poses (3,), world frame; or an :class:`OverhangGoal`,
        see :meth:`overhang_goal`).

        The Kayser planner searches until its first exact solution, then (with
        ``shortcut``) shortens it with greedy goal-directed branches, within
        half the search's extension attempts, and (with ``optimize``) improves
        it until the time limit or ``optimize_iterations``; everything stops at
        ``time_limit`` seconds (``inf`` is allowed with an iteration or node
        budget) or at the options' iteration or node budget. Never raises for
        an unreachable goal: the result's status says "approximate" or "failed".
        ``start`` and ``goal`` are poses (x, y, theta); theta is wrapped to
        [-pi, pi]. ``seed`` is a non-negative integer.

        ``start_may_touch``: the start may overlap an obstacle or reach past the
        workspace's edge, its centre inside (an executed push left the object
        there); the planner then accepts first pushes that end in a valid pose
        with a free pusher path inside the workspace.
        ``previous_push``: the :class:`pokeplan.objects.Push` executed just
        before (after a replan); the first push then prefers a contact near it,
        and its pusher travel is costed. ``optimize``: True or False overrides
        the options' ``optimize`` for this plan (None keeps it);
        ``optimize_iterations`` likewise overrides the options' budget of
        optimiser extension attempts.
        """
        o = self.options
        if optimize_iterations is not None and optimize_iterations != o.optimize_iterations:
            o = dataclasses.replace(o, optimize_iterations=optimize_iterations)  # validated by PlannerOptions
        if optimize is not None and optimize != o.optimize:
            if not isinstance(optimize, bool):
                raise InvalidArgumentType(f"optimize must be True, False or None, got {optimize!r:.20}")
            if optimize and self.planner_name != "kayser":
                raise InvalidArgument(f"optimize needs the Kayser planner, not OMPL's {self.planner_name.upper()}")
            o = dataclasses.replace(o, optimize=optimize)
        budget = o.max_iterations is not None or o.max_nodes is not None
        if o.optimize and o.optimize_iterations is None:
            budget = False  # the time limit ends the optimiser
        time_limit = number(time_limit, "time_limit", 0.0, low_open=True, allow_inf=budget, unit="s")
        seed = validate.seed(seed)
        start = validate.pose(start, "start")
        if isinstance(goal, OverhangGoal):
            v = self.spec.contour.vertices
            if goal.vertices.shape != v.shape or not np.allclose(goal.vertices, v, atol=1e-6):
                raise PlanningError("the overhang goal was made for another footprint; build it with "
                                    "planner.overhang_goal(edge, overhang)")
            if tuple(goal.workspace) != tuple(self.scene.workspace):
                raise PlanningError("the overhang goal was made for another workspace; build it with "
                                    "planner.overhang_goal(edge, overhang)")
        else:
            goal = validate.pose(goal, "goal")
        exact, checker = self._checkers(goal)
        if previous_push is not None and not hasattr(previous_push, "end_world"):
            raise InvalidArgumentType(f"previous_push must be a pokeplan.objects.Push, got "
                                      f"{type(previous_push).__name__}")
        touching_allowed = start_may_touch
        # after a push the object may rest on a wall, reach past the workspace's edge with its centre
        # inside, or (an overhang goal) have its centre of mass nearer the open edge than the margin
        # but still on the table: the first push must fix that
        inside = bool(exact.in_workspace(start, com_margin=0.0)[0]) or (
            not isinstance(goal, OverhangGoal) and bool(self.scene.contains(start[None, :2])[0]))
        if not (touching_allowed and inside):
            self.check_pose(start, "start", exact)
            # a start free of the real obstacles but within the margin: the first push must leave it
            touching_allowed = touching_allowed or not checker.pose_valid(start)
        if isinstance(goal, OverhangGoal):
            region = goal
        else:
            self.check_pose(goal, "goal")
            region = GoalRegion(tuple(goal), o.position_tolerance, o.orientation_tolerance)
        problem = SearchProblem(self.model, self.spec, checker, start, region, o,
                                previous_push=previous_push, start_may_touch=touching_allowed)
        ob, oc, ou = _ompl()
        t0 = time.perf_counter()
        level = ou.getLogLevel()
        ou.setLogLevel(ou.LogLevel.LOG_WARN)  # OMPL's Info lines are noise for a library user
        try:
            return self._solve(ob, oc, ou, problem, time_limit, seed, t0)
        finally:
            ou.setLogLevel(level)
            gc.collect()  # release OMPL objects now, not at interpreter exit

    # --- the steps of one query ------------------------------------------------------------------
    def _space_information(self, ob, oc, problem: SearchProblem):
        """OMPL's SE(2) state space, push control space and space information for the query."""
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
        checker = problem.checker

        start = tuple(problem.start) if problem.start_touching else None  # a start within a margin

        def valid(state):
            x, y, yaw = state.getX(), state.getY(), state.getYaw()
            return math.isfinite(x) and ((x, y, yaw) == start or checker.pose_valid((x, y, yaw)))

        si.setStateValidityChecker(valid)

        def propagate(state, control, duration, result):
            pose = np.array([state.getX(), state.getY(), state.getYaw()])
            u = np.array([min(control[0], np.nextafter(1.0, 0.0)), control[1], control[2]])
            nxt = problem.successors(pose, u[None])[0]
            # leaving a margin from the start: only the end pose and the pusher's path must be free
            ok = checker.push_valid_from(pose, u, nxt) if tuple(pose) == start else checker.push_valid(pose, u, nxt)
            if not ok:
                nxt[0] = math.nan  # the validity checker rejects it
            _set_pose(result, nxt)

        si.setStatePropagator(propagate)
        si.setPropagationStepSize(1.0)
        si.setMinMaxControlDuration(1, 1)
        si.setup()
        return space, cspace, si

    @staticmethod
    def _problem_definition(ob, si, problem: SearchProblem):
        """OMPL's problem definition: the start state and the goal region as an ``ob.GoalRegion``."""
        w = problem.options.orientation_weight

        class OmplGoal(ob.GoalRegion):
            def __init__(self, si_):
                super().__init__(si_)
                self.setThreshold(1e-9)

            def distanceGoal(self, state):
                return float(problem.goal.distance(
                    np.array([[state.getX(), state.getY(), state.getYaw()]]), w)[0])

        pdef = ob.ProblemDefinition(si)
        s = si.allocState()
        _set_pose(s, problem.start)
        pdef.addStartState(s)
        goal = OmplGoal(si)
        pdef.setGoal(goal)
        return pdef, s, goal

    def _heuristics(self, problem: SearchProblem):
        """The optimiser's reach of one push (translation m, rotation rad) and its lower bound on the
        pushes to go (around the obstacles, by a distance field of the goal); None without optimize.
        Both are cached: the reach per model, the field per goal."""
        if not (self.planner_name == "kayser" and problem.options.optimize):
            return None, None
        from .bounds import DistanceField, PushReach, inscribed_radius
        from .search.optimize import PushesToGo

        key = ("reach", id(self.model))
        if key not in self._bounds_cache:
            r = PushReach.of_model(self.model, self.spec, self.options.bounds, refine=0, margin=1.05)
            self._bounds_cache = {k: v for k, v in self._bounds_cache.items() if k[0] != "reach"}
            self._bounds_cache[key] = (r.translation, r.rotation)
        reach = self._bounds_cache[key]
        field = None
        if problem.checker.scene.obstacles and isinstance(problem.goal, GoalRegion):
            key = ("field", *np.round(problem.goal_pose[:2], 6))
            if key not in self._bounds_cache:
                self._bounds_cache = {k: v for k, v in self._bounds_cache.items() if k[0] != "field"}
                self._bounds_cache[key] = DistanceField(problem.checker.scene, problem.goal_pose[:2],
                                                        inscribed_radius(self.spec.contour))
            field = self._bounds_cache[key]
        return reach, PushesToGo(problem.goal, *reach, distance=field)

    def _run(self, ob, oc, si, pdef, problem: SearchProblem, time_limit: float, seed: int):
        """Build the planner and run it until the time limit or its budget; returns the planner."""
        deadline = time.perf_counter() + time_limit
        if self.planner_name == "kayser":
            reach, pushes_to_go = self._heuristics(problem)
            planner = _make_kayser_class(ob, oc)(si, problem, np.random.default_rng(seed), reach, pushes_to_go)
        else:
            planner = {"rrt": oc.RRT, "kpiece": oc.KPIECE1, "est": oc.EST}[self.planner_name](si)
        planner.setProblemDefinition(pdef)
        planner.setup()
        if self.planner_name == "kayser":
            planner.solve(lambda: time.perf_counter() > deadline)
            return planner
        iters = problem.options.max_iterations
        count = [0]

        def stop():
            count[0] += 1
            return time.perf_counter() > deadline or (iters is not None and count[0] > iters)

        ptc = ob.PlannerTerminationCondition(stop)
        planner.solve(ptc)
        del ptc
        return planner

    def _extract(self, ob, planner, si, pdef, problem: SearchProblem, elapsed: float, seed: int) -> Plan:
        """The :class:`Plan`: the Kayser planner's arrays, or a stock planner's path and PlannerData."""
        first_pushes, first_time = -1, math.nan
        if self.planner_name == "kayser":
            res = planner.result
            states = res.tree.states[:res.tree.n].copy()
            parents = res.tree.parents[:res.tree.n].copy()
            poses = states[res.solution]
            controls = res.tree.controls[res.solution[1:]] if len(res.solution) > 1 else np.zeros((0, 3))
            first_pushes, first_time = res.first_pushes, res.first_time_s
        else:
            states, parents = self._stock_tree(ob, planner, si)
            poses, controls = self._stock_path(pdef, problem.start)
        if pdef.hasExactSolution():
            label = "exact"
        elif len(poses) > 1:
            label = "approximate"
        else:
            label = "failed"
        return _build_plan(problem, poses, controls, label, elapsed, states, parents, seed, self.planner_name,
                           first_pushes, first_time)

    def _solve(self, ob, oc, ou, problem, time_limit, seed, t0) -> Plan:
        _seed_ompl_once(ou, seed)
        space, cspace, si = self._space_information(ob, oc, problem)
        pdef, s, goal = self._problem_definition(ob, si, problem)
        planner = self._run(ob, oc, si, pdef, problem, time_limit, seed)
        plan = self._extract(ob, planner, si, pdef, problem, time.perf_counter() - t0, seed)
        # free OMPL objects in dependency order. The problem definition points at the
        # Python-owned solution path of the Kayser planner: drop that link first.
        pdef.clearSolutionPaths()
        del s, pdef, goal, planner, si, cspace, space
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
