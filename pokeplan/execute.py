"""Closed-loop execution with threshold-triggered replanning (Kayser et al., end of III-C).

The executor follows a plan push by push. After each push it observes the
object and compares the pose with the planned one; only when they differ by
more than ``position_threshold`` or ``orientation_threshold`` does it replan
from the observed pose. Otherwise it keeps following the plan, so that a
sampling-based plan is not thrown away after every step (as plain MPC would).
With ``replan="prediction"`` a deviation is first checked against the model:
the rest of the plan's pushes are predicted from the observed pose (with the
adapted model when the run adapts), and the plan is kept, its expected poses
updated, when those predictions stay collision-free and end in the run's
success region; only a plan the model says no longer succeeds is replanned.
With ``track=True`` (:mod:`pokeplan.tracking`) each push is the one near the
plan's that the current model predicts lands closest to the plan's next pose;
the prediction of the rest of a plan then tracks it the same way, and a kept
plan keeps its own poses as the reference the pushes steer back to.
``run(goal, memory=...)`` starts the run's adaptation from the pushes of the
object's earlier runs and adds this run's (:mod:`pokeplan.memory`).

Pushes are object-centric: the next control (s, beta, d) of the plan (or,
with ``track``, the push chosen near it) is applied to the object where it
*is* (the observed pose), not where the plan expected it, and the executor
hands the world-frame push to ``execute``. Adaptation and the memory learn
from the pushes executed.

The world is two callables, so a real robot plugs in the same way as the
PyBullet world (:class:`SimulatedWorld`):

    observe() -> (x, y, theta)        the object's pose, world frame
    execute(push: Push) -> None       move the pusher from push.prepush_world
                                      to push.end_world (raise ObjectLost if
                                      the object tipped or left the table)
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from . import se2
from .errors import InvalidArgument, InvalidArgumentType
from .adapt import AdaptOptions, OnlineAdapter
from .memory import ObjectMemory
from .objects import ObjectSpec, Push
from .planner import GoalRegion, OverhangGoal, Plan, Planner, PlanningError
from .search.problem import MAX_ITERATIONS
from .tracking import TrackingOptions, tracking_control
from . import validate
from .validate import integer, number
from .worlds import ObjectLost, check_world

__all__ = ["ExecutionOptions", "Step", "RunRecord", "Executor", "ObjectLost", "SimulatedWorld", "REASONS"]

REASONS = ("goal_reached", "budget", "plan_failed", "object_lost")
REPLAN_RULES = ("deviation", "prediction")  # ExecutionOptions.replan
MAX_PUSHES = 10_000  # a push budget per run
OPTIMIZE_PLANS = (None, "none", "first", "all")  # ExecutionOptions.optimize



@dataclass(frozen=True)
class ExecutionOptions:
    """When to replan and when to stop.

    position_threshold, orientation_threshold: replan when the observed pose is
    farther than this from the planned pose (m, rad). The defaults, 1 cm and
    0.1 rad, are about 2.5 times the forward model's mean one-push error on the
    shipped box models (3.7 mm, 0.044 rad): a typical single-push error keeps
    the plan, accumulated drift or a disturbance replans.
    max_pushes: the push budget. plan_time_limit: seconds per (re)plan.
    success_tolerance: (m, rad) of the region that ends the run; None uses the
    planner's goal tolerances. A benchmark plans into a tighter region than it
    scores, so that execution noise near the boundary still counts as success.
    adapt: update the model from the run's executed pushes (:mod:`pokeplan.adapt`);
    the planner gets its model back when the run ends. adapt_options: how.
    optimize: which plans the Kayser planner's anytime optimiser improves
    (:attr:`pokeplan.planner.PlannerOptions.optimize`): None follows the
    planner's options for every plan; "first" optimises the first plan only
    (replans stay fast first solutions); "all" every plan; "none" no plan.
    replan: "deviation" (Kayser's rule: replan when the observed pose leaves the
    plan by more than the thresholds) or "prediction" (on such a deviation,
    replan only when the rest of the plan, predicted from the observed pose by
    the current model, no longer ends in the success region collision-free).
    optimize_time_limit: seconds an optimised plan may take (at most
    ``plan_time_limit``). optimize_iterations: a budget of the optimiser's
    extension attempts for each optimised plan, which makes runs the same on
    every machine (None: the planner's options; the time limit still holds).
    Every replan passes the last executed push to the
    planner, so its first push prefers a contact near it.
    track: follow the plan's poses with :func:`pokeplan.tracking.tracking_control`: each push is
    the one near the plan's whose outcome from the observed pose the current (adapted) model
    predicts closest to the plan's next pose, instead of the plan's control unchanged.
    tracking: the lattice it searches (:class:`pokeplan.tracking.TrackingOptions`; None: the defaults).
    """

    position_threshold: float = 0.01
    orientation_threshold: float = 0.1
    max_pushes: int = 25
    plan_time_limit: float = 5.0
    success_tolerance: tuple[float, float] | None = None
    adapt: bool = False
    adapt_options: AdaptOptions | None = None
    optimize: str | None = None
    optimize_time_limit: float = 2.0
    optimize_iterations: int | None = None
    replan: str = "deviation"
    track: bool = False
    tracking: TrackingOptions | None = None

    def __post_init__(self):
        if self.replan not in REPLAN_RULES:
            raise InvalidArgument(f"replan must be one of {', '.join(REPLAN_RULES)}, got {self.replan!r:.30}")
        if self.optimize not in OPTIMIZE_PLANS:
            raise InvalidArgument(f"optimize must be None or one of {', '.join(OPTIMIZE_PLANS[1:])}, "
                                  f"got {self.optimize!r:.30}")
        number(self.optimize_time_limit, "optimize_time_limit", 0.0, 3600.0, low_open=True, unit="s")
        if self.optimize_iterations is not None:
            integer(self.optimize_iterations, "optimize_iterations", 1, MAX_ITERATIONS)
        for name in ("adapt", "track"):
            if not isinstance(getattr(self, name), bool):
                raise InvalidArgumentType(f"{name} must be True or False, got {getattr(self, name)!r:.30}")
        if self.adapt_options is not None and not isinstance(self.adapt_options, AdaptOptions):
            raise InvalidArgumentType(f"adapt_options must be AdaptOptions, got {type(self.adapt_options).__name__}")
        if self.tracking is not None and not isinstance(self.tracking, TrackingOptions):
            raise InvalidArgumentType(f"tracking must be TrackingOptions, got {type(self.tracking).__name__}")
        integer(self.max_pushes, "max_pushes", 1, MAX_PUSHES)
        number(self.position_threshold, "position_threshold", 0.0, 1.0, low_open=True, unit="m")
        number(self.orientation_threshold, "orientation_threshold", 0.0, math.pi, low_open=True, unit="rad")
        number(self.plan_time_limit, "plan_time_limit", 0.0, 3600.0, low_open=True, unit="s")
        if self.success_tolerance is not None:
            tol = self.success_tolerance
            if not (isinstance(tol, (tuple, list)) and len(tol) == 2):
                raise InvalidArgumentType("success_tolerance must be (meters, radians) or None")
            number(tol[0], "success_tolerance[0]", 0.0, 1.0, low_open=True, unit="m")
            number(tol[1], "success_tolerance[1]", 0.0, math.pi, low_open=True, unit="rad")


@dataclass(frozen=True)
class Step:
    """One executed push and what followed. ``why``: why it was replanned, or (with
    ``replan="prediction"``) why a deviation kept the plan."""

    push: Push
    planned_pose: np.ndarray
    observed_pose: np.ndarray
    replanned: bool
    why: str | None
    execute_time_s: float
    plan_time_s: float

    def to_dict(self) -> dict:
        return {"push": self.push.to_dict(), "planned_pose": self.planned_pose.tolist(),
                "observed_pose": self.observed_pose.tolist(), "replanned": self.replanned, "why": self.why,
                "execute_time_s": self.execute_time_s, "plan_time_s": self.plan_time_s}


@dataclass(frozen=True)
class RunRecord:
    """Everything a run did: its steps, plans and outcome."""

    success: bool
    reason: str
    start: np.ndarray
    goal: np.ndarray
    final_pose: np.ndarray
    steps: tuple[Step, ...]
    plans: tuple[Plan, ...] = field(repr=False)
    time_s: float
    seed: int
    policy: str
    message: str = ""
    adaptation: dict | None = None

    @property
    def num_pushes(self) -> int:
        return len(self.steps)

    @property
    def num_replans(self) -> int:
        return sum(s.replanned for s in self.steps)

    def to_dict(self) -> dict:
        return {"success": self.success, "reason": self.reason, "start": self.start.tolist(),
                "goal": self.goal.tolist(), "final_pose": self.final_pose.tolist(), "num_pushes": self.num_pushes,
                "num_replans": self.num_replans, "time_s": self.time_s, "seed": self.seed, "policy": self.policy,
                "message": self.message, "adaptation": self.adaptation, "planning_time_s": sum(p.planning_time_s for p in self.plans),
                "steps": [s.to_dict() for s in self.steps]}


class Executor:
    """Follows plans of ``planner`` on a world given as ``observe`` and ``execute`` callables.

    Args:
        planner: a :class:`pokeplan.planner.Planner` (its model, scene and goal tolerances).
        observe: () -> pose (3,), world frame.
        execute: (Push) -> None; raises ObjectLost when the object is gone.
        options: thresholds and budget.
    """

    def __init__(self, planner: Planner, observe: Callable[[], np.ndarray], execute: Callable[[Push], None],
                 options: ExecutionOptions | None = None):
        if not isinstance(planner, Planner):
            raise InvalidArgumentType(f"planner must be a Planner, got {type(planner).__name__}")
        if not callable(observe) or not callable(execute):
            raise InvalidArgumentType("observe and execute must be callables: observe() -> (x, y, theta), "
                                      "execute(push) -> None")
        if options is not None and not isinstance(options, ExecutionOptions):
            raise InvalidArgumentType(f"options must be ExecutionOptions, got {type(options).__name__}")
        self.planner = planner
        self._observe_raw = observe
        self.execute = execute
        self.options = options or ExecutionOptions()
        self.spec: ObjectSpec = planner.spec
        o = planner.options
        self.goal_tolerances = self.options.success_tolerance or (o.position_tolerance, o.orientation_tolerance)

    @classmethod
    def for_world(cls, planner: Planner, world, options: ExecutionOptions | None = None) -> "Executor":
        """An executor on any :class:`pokeplan.worlds.World` (its observe and execute)."""
        w = check_world(world, "world")
        return cls(planner, w.observe, w.execute, options)

    def observe(self) -> np.ndarray:
        """The world's pose, checked: a tracker that returns no pose is a PokeplanError, not a crash."""
        return validate.pose(self._observe_raw(), "observe()")

    def _push(self, pose, control) -> Push:
        o = self.planner.options
        return self.spec.push_at(pose, control, o.pusher_radius, o.clearance)

    def run(self, goal, seed: int = 0, memory: ObjectMemory | None = None) -> RunRecord:
        """Push the object to ``goal`` (a pose (3,), or an :class:`OverhangGoal` from
        ``planner.overhang_goal(edge, overhang)``); see :class:`RunRecord` for what comes back.

        With ``options.adapt`` the planner plans with the adapted model during the run
        and gets its own model back at the end, whatever happens. ``memory`` (an
        :class:`pokeplan.memory.ObjectMemory` of this object, needs ``adapt``): the adapter
        first learns from the pushes of earlier runs it holds, and the run adds its own
        pushes to it (the caller saves it)."""
        model = self.planner.model
        if memory is not None:
            if not isinstance(memory, ObjectMemory):
                raise InvalidArgumentType(f"memory must be an ObjectMemory, got {type(memory).__name__}")
            if not self.options.adapt:
                raise InvalidArgument("a memory is learned from by adaptation: run with ExecutionOptions(adapt=True)")
            memory.check(self.spec)
        adapter = OnlineAdapter(model, self.options.adapt_options) if self.options.adapt else None
        try:
            return self._run(goal, seed, adapter, memory)
        finally:
            self.planner.model = model

    def _run(self, goal, seed: int, adapter, memory=None) -> RunRecord:
        opt = self.options
        t0 = time.perf_counter()
        seed = validate.seed(seed)
        if isinstance(goal, OverhangGoal):  # the plans aim at the goal itself; success is being in it
            region, target, goal = goal, goal, np.asarray(goal.pose, float)
        else:
            goal = validate.pose(goal, "goal")
            region, target = GoalRegion(tuple(goal), *self.goal_tolerances), goal
        start = self.observe()
        pose = start
        if memory is not None and len(memory):  # what earlier runs of the object learned, before the first plan
            self.planner.model = adapter.replay(memory.features, memory.displacements)
        steps: list[Step] = []
        plans: list[Plan] = []

        def finish(reason, message=""):
            return RunRecord(reason == "goal_reached", reason, start, goal, np.asarray(pose, float), tuple(steps),
                             tuple(plans), time.perf_counter() - t0, seed, self.planner.planner_name, message,
                             None if adapter is None else adapter.summary())

        def replan(at):
            """The next plan; after the first, None for a pose no plan can start from (the object was
            pushed off the workspace or into an obstacle; the reason goes to ``unplannable``)."""
            optimize = {None: None, "none": False, "all": True, "first": not plans}[opt.optimize]
            if optimize is None:
                optimize = self.planner.options.optimize
            limit = min(opt.plan_time_limit, opt.optimize_time_limit) if optimize else opt.plan_time_limit
            try:
                p = self.planner.plan(at, target, time_limit=limit,
                                      seed=(seed + len(plans)) % (validate.MAX_SEED + 1),
                                      start_may_touch=bool(plans),  # after a push the object may rest on a wall
                                      previous_push=steps[-1].push if steps else None, optimize=optimize,
                                      optimize_iterations=opt.optimize_iterations if optimize else None)
            except PlanningError as exc:
                if not plans:
                    raise  # the query itself cannot be posed
                unplannable.append(str(exc))
                return None
            plans.append(p)
            return p

        unplannable: list[str] = []

        def no_plan(p) -> str:
            """Why a replan gave no pushes: its status, and what is wrong with the pose if anything."""
            exact, planning = self.planner._checkers(target)
            why = exact.why_invalid(pose)
            if not why and not planning.pose_valid(pose):
                o = self.planner.options
                why = (f"it is within the planner's margins ({o.obstacle_margin * 1000:g} mm of an obstacle, "
                       f"{o.workspace_margin * 1000:g} mm of the workspace's edge)")
            return f"no plan from the observed pose ({p.status}{'; ' + why if why else ''})"

        run_index = memory.next_run if memory is not None else 0
        if region.contains(pose[None])[0]:
            return finish("goal_reached")
        plan = replan(pose)
        i = 0
        expected, expected_of = None, None  # the poses the current plan expects (updated when a deviation keeps it)
        while True:
            if region.contains(np.asarray(pose)[None])[0]:
                return finish("goal_reached")
            if len(steps) >= opt.max_pushes:
                return finish("budget", f"{opt.max_pushes} pushes did not reach the goal")
            if plan.num_pushes == 0 or i >= plan.num_pushes:
                plan_t0 = time.perf_counter()
                plan = replan(pose)
                i = 0
                if plan is None:
                    return finish("plan_failed", f"no plan from the observed pose: {unplannable[-1]}")
                if plan.num_pushes == 0:
                    return finish("plan_failed", no_plan(plan))
                if steps:
                    old = steps[-1]
                    steps[-1] = Step(old.push, old.planned_pose, old.observed_pose, True,
                                     old.why or "the plan ended outside the goal region", old.execute_time_s,
                                     old.plan_time_s + time.perf_counter() - plan_t0)
            if expected_of is not plan:
                expected, expected_of = plan.poses.copy(), plan
            control = self._control(plan.controls[i], pose, expected[i + 1], target)
            push = self._push(pose, control)
            te = time.perf_counter()
            try:
                self.execute(push)
            except ObjectLost as exc:
                pose = np.asarray(self.observe(), float)
                steps.append(Step(push, expected[i + 1].copy(), pose, False, None, time.perf_counter() - te, 0.0))
                return finish("object_lost", str(exc))
            exec_time = time.perf_counter() - te
            scorer = self.planner.options.scorer
            if scorer is not None and hasattr(scorer, "advance"):
                scorer.advance(pose, control)  # the scorer's memory follows the executed pushes
            before, pose = pose, np.asarray(self.observe(), float)
            if adapter is not None:
                f, y = self.spec.features(control[None])[0], se2.relative(before, pose)
                self.planner.model = adapter.update(f, y)
                if memory is not None:
                    memory.add(f, y, run_index)
            planned = expected[i + 1].copy()
            dp = float(math.hypot(pose[0] - planned[0], pose[1] - planned[1]))
            da = float(abs(se2.angle_difference(pose[2], planned[2])))
            why = None
            plan_time = 0.0
            in_goal = region.contains(pose[None])[0]
            deviated = not in_goal and (dp > opt.position_threshold or da > opt.orientation_threshold)
            rest = (self._predicted_rest(plan, i + 1, pose, region, target)
                    if deviated and opt.replan == "prediction" else None)
            if rest is not None:  # off the plan, but its remaining pushes still reach the goal: keep it
                if not opt.track:  # (tracking steers back to the plan's poses: they stay its reference)
                    expected[i + 1:] = rest
                steps.append(Step(push, planned, pose, False, f"observed pose {dp * 1000:.1f} mm and {da:.3f} rad "
                                  "from the plan; the rest of it still reaches the goal (kept)", exec_time, 0.0))
                i += 1
            elif deviated:
                why = f"observed pose {dp * 1000:.1f} mm and {da:.3f} rad from the plan"
                tp = time.perf_counter()
                plan = replan(pose)
                plan_time = time.perf_counter() - tp
                i = 0
                steps.append(Step(push, planned, pose, True, why, exec_time, plan_time))
                if plan is None:
                    return finish("plan_failed", f"no plan from the observed pose: {unplannable[-1]}")
                if plan.num_pushes == 0:
                    return finish("plan_failed", no_plan(plan))
            else:
                steps.append(Step(push, planned, pose, False, None, exec_time, 0.0))
                i += 1


    def _control(self, control, pose, reference, target) -> np.ndarray:
        """The control to execute at ``pose`` for the plan's ``control``: itself, or with
        ``options.track`` the push near it that the current model predicts closest to the plan's
        next pose ``reference`` (:func:`pokeplan.tracking.tracking_control`)."""
        opt = self.options
        if not opt.track:
            return np.asarray(control, float)
        return tracking_control(self.planner.model, self.spec, pose, control, reference, self.planner.options.bounds,
                                (opt.position_threshold, opt.orientation_threshold),
                                self.planner._checkers(target)[1].push_valid_from, opt.tracking)

    def _predicted_rest(self, plan: Plan, k: int, pose, region, target) -> np.ndarray | None:
        """The poses (from ``pose`` on) that the plan's pushes ``k:`` reach by the planner's current
        model (with ``options.track``, each push tracking the plan's next pose, which stays the
        reference of a tracked plan), or None when they end outside ``region`` (the run's success
        region) or a push collides (the planner's checks for ``target``)."""
        controls = plan.controls[k:]
        if len(controls) == 0:
            return None
        model = self.planner.model
        poses, executed = [np.asarray(pose, float)], []
        if self.options.track:
            for j, c in enumerate(controls):
                executed.append(self._control(c, poses[-1], plan.poses[k + j + 1], target))
                # predicted alone, as the executor's one push: a batch of 125 can differ in the last bits
                poses.append(se2.compose(poses[-1], model.predict(self.spec.features(executed[-1][None]))[0]))
        else:
            executed = controls
            for m in model.predict(self.spec.features(controls)):  # object frame: independent of the pose
                poses.append(se2.compose(poses[-1], m))
        poses = np.array(poses)
        if not region.contains(poses[-1:])[0]:
            return None
        checker = self.planner._checkers(target)[1]
        for a, c, b in zip(poses[:-1], executed, poses[1:]):
            if not checker.push_valid_from(a, c, b):  # the first may leave a margin, as a plan's first push
                return None
        return poses


class SimulatedWorld:
    """Any :class:`pokeplan.worlds.World` as observe/execute callables for :class:`Executor`,
    with a hook after every push.

    ``after_push`` (optional) is called after every push with (world, push index):
    it may record a frame, or move the object to test replanning. ``results``
    keeps what the world's ``execute`` returned (PyBullet: a PushResult; the
    protocol asks for nothing).
    """

    def __init__(self, world, after_push: Callable | None = None):
        self.world = check_world(world, "world")
        self.after_push = after_push
        self.results = []

    def observe(self):
        return self.world.observe()

    def execute(self, push: Push):
        self.results.append(self.world.execute(push))  # raises ObjectLost when the object is gone
        if self.after_push is not None:
            self.after_push(self.world, len(self.results) - 1)
