"""Benchmarks in simulation: one closed-loop run, and Push-Net's protocol (Tables I-III).

Push-Net's protocol (Li, Hsu and Lee, section V-A): the object starts at the
table centre with a random orientation; re-positioning goals move it by
dx, dy ~ U(-0.3, 0.3) m, re-orientation goals turn it by U(-90, 90) degrees,
"both" does both at once; a trial succeeds when the object is within 5 cm
(re-positioning) and 10 degrees (re-orientation) of the goal within 25 pushes.
Every policy gets the same seeded goals. Also: a tight tolerance (1 cm, 5
degrees) and the obstacle scenes of the planner benchmark, whose detours take
20-35 pushes and so get a budget of 60.

Objects are given as ``NAME`` (simulate NAME with the shipped model NAME) or
``NAME:MODEL`` (simulate NAME, plan with MODEL: a centre of mass the model
has not seen).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from . import se2, validate
from .errors import InvalidArgument, InvalidArgumentType, PokeplanError
from .execute import ExecutionOptions, Executor, RunRecord, SimulatedWorld
from .search.goal import OverhangGoal
from .objects import ObjectSpec, load_object
from .scene import Scene, load_scene

__all__ = ["simulate_run", "simulated_object", "policy_name", "Trial", "make_trials", "run_trial", "run_bench",
           "tables", "TOLERANCES", "SCENE_QUERIES", "DEFAULT_OBJECTS", "POLICIES", "TASKS"]

POLICIES = ("kayser", "grp", "pushnet", "kayser_pushnet", "kayser_opt", "kayser_opt_all", "hermans", "omrcen")
REACTIVE_POLICIES = ("grp", "pushnet", "hermans", "omrcen")  # no planner: a policy's next push from the observed pose
PLANNING_POLICIES = ("kayser", "kayser_pushnet", "kayser_opt", "kayser_opt_all")
# the Kayser policies whose plans the anytime optimiser improves: ExecutionOptions.optimize
OPTIMIZING = {"kayser_opt": "first", "kayser_opt_all": "all"}
TOLERANCES = {"pushnet": (0.05, math.radians(10)), "tight": (0.01, math.radians(5))}
SCENE_QUERIES = {
    "wall_gap": ((-0.25, 0.0, 0.0), (0.25, 0.0, 0.0)),
    "u_trap": ((0.0, 0.0, 0.0), (0.3, 0.0, 0.0)),
    "clutter": ((-0.3, -0.2, 0.0), (0.3, 0.2, math.pi / 2)),
}
OVERHANG_TRIAL = ("+x", 0.03)  # edge and overhang (m) of the overhang trials: a 6 cm wide box, graspable
OVERHANG_COM_MARGIN = 0.02  # m the centre of mass stays inside the edge
EDGE_WORLD = "pokeplan.worlds.pybullet:table_edge_world"  # the overhang trials' default world
SCENE_PUSH_BUDGET = 60  # the detours around obstacles take 20-35 pushes: Push-Net's 25 is for the open table
DEFAULT_OBJECTS = ("box_uniform", "box_biased", "triangle", "hexagon", "pentagon_biased",
                   "box_biased:box_uniform", "box_corner:box_uniform")
TASKS = ("reposition", "reorient", "both")
MAX_TRIALS = 10_000  # per task and object
MAX_WORKERS = 64


def policy_name(policy: str, scorer: str = "model") -> str:
    """The benchmark policy for a ``policy`` and candidate ``scorer`` ("model" or "pushnet").

    ``scorer`` ranks the Kayser planner's candidates, so it means nothing to GRP or
    Push-Net's own policy: asking for it there is an error, not a silent no-op.
    """
    if policy not in ("kayser", *REACTIVE_POLICIES):
        raise InvalidArgument(f"policy must be one of kayser, {', '.join(REACTIVE_POLICIES)}, got {policy!r:.30}")
    if scorer not in ("model", "pushnet"):
        raise InvalidArgument(f"scorer must be 'model' or 'pushnet', got {scorer!r:.30}")
    if scorer == "pushnet":
        if policy != "kayser":
            raise InvalidArgument(f"scorer 'pushnet' ranks the Kayser planner's candidates; policy {policy!r} "
                                  "has no planner to rank for")
        return "kayser_pushnet"
    return policy


def simulated_object(object_name=None, model="box_uniform") -> ObjectSpec:
    """The object a run simulates: ``object_name`` (a name, TOML path or spec), or by default
    the object ``model`` was trained for."""
    from .model import load_model

    if object_name is not None:
        return load_object(object_name)
    fm = load_model(model)
    if not fm.object_spec:
        raise PokeplanError("the model does not say which object it was trained for; give the object")
    return ObjectSpec.from_dict(fm.object_spec)


def _check_footprints(model_spec: ObjectSpec, spec: ObjectSpec):
    """The planner's footprint must be the simulated object's: a box model cannot plan a triangle."""
    if not model_spec.same_footprint(spec):
        raise PokeplanError(f"the model is for {model_spec.name!r}, whose footprint ({len(model_spec.contour.vertices)} "
                            f"vertices) is not that of the simulated object {spec.name!r} "
                            f"({len(spec.contour.vertices)} vertices); give a model of {spec.name!r}")


def _success_tolerance(task: str, tol: tuple[float, float]) -> tuple[float, float]:
    """The region that counts as success: a task that ignores a dimension accepts any value of it."""
    if task == "reposition":
        return tol[0], math.pi
    if task == "reorient":
        return 1.0, tol[1]
    return tol


def _planner_tolerance(task: str, tol: tuple[float, float]) -> tuple[float, float]:
    """Plan into a region tighter than the success region, so execution noise at its edge still succeeds."""
    p, a = min(0.02, tol[0] * 0.6), min(0.1, tol[1] * 0.6)
    if task == "reposition":
        return p, math.pi
    if task == "reorient":
        return 0.25, a
    return p, a


def simulate_run(goal, start=(0.0, 0.0, 0.0), object_name: str | None = None, model="box_uniform",
                 scene: Scene | None = None, policy: str = "kayser", task: str = "both", seed: int = 0,
                 success_tolerance: tuple[float, float] | None = None,
                 plan_tolerance: tuple[float, float] | None = None,
                 options: ExecutionOptions | None = None, gui: bool = False,
                 on_frame: Callable[[np.ndarray], None] | None = None, planner_options: dict | None = None,
                 pushnet=None, world=None, realism=None, memory=None) -> RunRecord:
    """One closed-loop run in a world made by the factory ``world`` (default: PyBullet; see
    :mod:`pokeplan.worlds`). The object is reset to ``start``; a world that cannot reset (a
    robot) starts where the object is. ``realism``: a :class:`pokeplan.worlds.realism.Realism`
    (noise and randomisation, seeded by ``seed``) applied to that world.

    Args:
        goal, start: world poses (3,); the goal may be a :class:`pokeplan.search.goal.OverhangGoal`
            (over a workspace edge; build it for the simulated object and the scene). object_name: the simulated object (default: the model's).
        model: forward model (name, path or ForwardModel) for the Kayser policy.
        policy: "kayser" (plan, follow, replan on deviation), "grp", "pushnet" (the Push-Net greedy
            policy), "kayser_pushnet" (the Kayser planner with Push-Net ranking its candidates),
            "kayser_opt" (the first plan optimised, :attr:`ExecutionOptions.optimize` "first"; the
            replans are fast first solutions), "kayser_opt_all" (every plan optimised), "hermans"
            (Hermans et al.'s learned contacts and feedback pushes, :mod:`pokeplan.hermans`) or
            "omrcen" (Omrčen et al.'s retina network and inverse problem, :mod:`pokeplan.omrcen`).
        task: for GRP and Push-Net, which dimensions they work on. on_frame: receives an RGB frame
            after each push (worlds with ``render()`` only). pushnet: a Push-Net file or loaded
            network for the Push-Net policies. memory: an :class:`pokeplan.memory.ObjectMemory` of
            the simulated object for a planning policy with adaptation (:meth:`Executor.run`).
    Raises PokeplanError for a start pose in collision or an object the model's footprint does not fit.
    """
    from .collision import CollisionChecker
    from .model import load_model
    from .planner import Planner
    from .policies import GreedyReactivePolicy, run_policy
    from .worlds import ResetUnavailable, check_world, load_factory

    if policy not in POLICIES:
        raise InvalidArgument(f"policy must be one of {', '.join(POLICIES)}, got {policy!r:.30}")
    if task not in TASKS:
        raise InvalidArgument(f"task must be one of {', '.join(TASKS)}, got {task!r:.30}")
    overhang = goal if isinstance(goal, OverhangGoal) else None
    goal = goal if overhang is not None else validate.pose(goal, "goal")
    start = validate.pose(start, "start")
    seed = validate.seed(seed)
    for name, tol in (("success_tolerance", success_tolerance), ("plan_tolerance", plan_tolerance)):
        if tol is not None and not (isinstance(tol, (tuple, list)) and len(tol) == 2):
            raise InvalidArgumentType(f"{name} must be (meters, radians) or None")
    if options is not None and not isinstance(options, ExecutionOptions):
        raise InvalidArgumentType(f"options must be ExecutionOptions or None, got {type(options).__name__}")
    if planner_options is not None and not isinstance(planner_options, dict):
        raise InvalidArgumentType(f"planner_options must be a dict of PlannerOptions fields, got "
                                  f"{type(planner_options).__name__}")
    if memory is not None and policy not in PLANNING_POLICIES:
        raise InvalidArgument(f"a memory is for the planning policies ({', '.join(PLANNING_POLICIES)}), not {policy}")
    if on_frame is not None and not callable(on_frame):
        raise InvalidArgumentType(f"on_frame must be a callable or None, got {type(on_frame).__name__}")
    net = None
    if policy in ("pushnet", "kayser_pushnet"):
        if pushnet is None:
            raise PokeplanError(f"policy {policy} needs Push-Net weights (--pushnet FILE)")
        from . import pushnet as pn

        net = pn.load(pushnet) if isinstance(pushnet, (str, Path)) else pushnet
    scene = load_scene(scene)
    fm = load_model(model)
    spec = simulated_object(object_name, fm)
    if policy in PLANNING_POLICIES:
        _check_footprints(ObjectSpec.from_dict(fm.object_spec), spec)
    options = options or ExecutionOptions()
    why = CollisionChecker(scene, spec).why_invalid(np.asarray(start, float))
    if why:
        raise PokeplanError(f"the start pose {tuple(round(float(v), 3) for v in start)} is invalid in the "
                            f"simulated world: {why}")
    pt = plan_tolerance or (0.02, 0.1)
    if realism is not None:
        from .worlds.realism import Realism

        if not isinstance(realism, Realism):
            raise InvalidArgumentType(f"realism must be a Realism or None, got {type(realism).__name__}")
    factory = realism.factory(world) if realism is not None and realism.active else load_factory(world)
    w = check_world(factory(spec, scene, seed, gui))
    try:
        try:
            w.reset(start)
        except ResetUnavailable:
            pass  # a robot: the run starts where the object is
        if on_frame is not None and not callable(getattr(w, "render", None)):
            raise InvalidArgument("recording frames needs a world with render() (the PyBullet world has one)")

        def record_frame(world_, i):
            on_frame(world_.render())

        sim = SimulatedWorld(w, record_frame if on_frame is not None else None)
        if on_frame is not None:
            on_frame(w.render())
        if policy in PLANNING_POLICIES:
            extra = dict(planner_options or {})
            if policy == "kayser_pushnet":
                from .pushnet.policy import PushNetScorer

                extra["scorer"] = PushNetScorer(net, ObjectSpec.from_dict(fm.object_spec))
            planner = Planner(fm, scene, position_tolerance=pt[0], orientation_tolerance=pt[1], **extra)
            exec_options = replace(options, success_tolerance=success_tolerance or pt)
            if policy in OPTIMIZING and options.optimize is None:
                exec_options = replace(exec_options, optimize=OPTIMIZING[policy])
            ex = Executor(planner, sim.observe, sim.execute, exec_options)
            return ex.run(goal, seed=seed, memory=memory)
        tol = success_tolerance or pt
        region_goal = np.asarray(goal.pose if overhang is not None else goal, float)

        def success(p):
            if overhang is not None:
                return bool(overhang.contains(np.asarray(p)[None])[0])
            return (math.hypot(p[0] - region_goal[0], p[1] - region_goal[1]) <= tol[0]
                    and abs(float(se2.angle_difference(p[2], region_goal[2]))) <= tol[1])

        if policy == "pushnet":
            from .pushnet.policy import PushNetPolicy

            reactive = PushNetPolicy(net, spec, task, seed=seed)
        elif policy == "hermans":
            from .hermans import HermansPolicy

            reactive = HermansPolicy(spec, task, model=_baseline_model("hermans"),
                                     position_tolerance=min(tol[0], 0.05))
        elif policy == "omrcen":
            from .omrcen import OmrcenPolicy

            reactive = OmrcenPolicy(spec, task, model=_baseline_model("omrcen"), position_tolerance=min(tol[0], 0.05),
                                    overhang=overhang)
        else:
            reactive = GreedyReactivePolicy(spec, task, position_tolerance=min(tol[0], 0.05))
        return run_policy(reactive, sim.observe, sim.execute, region_goal, success, options.max_pushes, seed)
    finally:
        w.close()


_BASELINE_MODELS: dict = {}


def _baseline_model(name: str):
    """A baseline's shipped model, loaded once per process (a benchmark worker runs many trials)."""
    if name not in _BASELINE_MODELS:
        if name == "hermans":
            from .hermans import load_hermans_model

            _BASELINE_MODELS[name] = load_hermans_model(None)
        elif name == "omrcen":
            from .omrcen import load_default_model

            _BASELINE_MODELS[name] = load_default_model()
    return _BASELINE_MODELS[name]


# --- the protocol -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Trial:
    """One benchmark trial: the same for every policy."""

    task: str  # reposition | reorient | both | scene:NAME | overhang
    object: str  # NAME or NAME:MODEL
    tolerance: str  # pushnet | tight
    index: int
    start: tuple[float, float, float]
    goal: tuple[float, float, float]  # an overhang trial: the pose the planner aims at
    edge: str = ""  # an overhang trial: the footprint must overhang this workspace edge
    overhang: float = 0.0  # ... by at least this much (m), the centre of mass OVERHANG_COM_MARGIN inside

    @property
    def key(self) -> str:
        return f"{self.task}|{self.object}|{self.tolerance}|{self.index}"


def task_goal(task: str, theta: float, dx: float, dy: float, dtheta: float) -> tuple[float, float, float]:
    """The goal of a trial starting at (0, 0, theta): re-positioning moves by (dx, dy), re-orientation
    turns by dtheta, "both" does both (world frame, m and rad; theta wrapped)."""
    gx, gy = (dx, dy) if task != "reorient" else (0.0, 0.0)
    return gx, gy, float(se2.wrap_angle(theta + (dtheta if task != "reposition" else 0.0)))


def overhang_goal(trial: Trial, spec: ObjectSpec, scene: Scene | None = None) -> OverhangGoal:
    """The goal of an overhang trial for the object ``spec`` (the simulated one: its true centre of mass)."""
    return OverhangGoal.for_object(spec, trial.edge, trial.overhang, load_scene(scene).workspace,
                                   OVERHANG_COM_MARGIN, along=trial.start[1])


def make_trials(tasks, objects, n_trials: int, seed: int = 0, tolerances=("pushnet",), scenes=(),
                scene_objects=("box_uniform",), overhang: bool = False) -> list[Trial]:
    """Seeded trials; the goals depend on (seed, task, index) only, never on the object or policy.

    ``overhang``: also, for each of ``scene_objects``, trials that push the object from
    (0, y, theta) (y ~ U(-0.2, 0.2) m, theta ~ U(-pi, pi)) until its footprint overhangs
    workspace edge +x by 3 cm with its centre of mass 2 cm inside (:data:`OVERHANG_TRIAL`);
    they run on a PyBullet table with edges (:data:`EDGE_WORLD`) unless a world is given.

    Scene trials use the fixed queries of the planner benchmark for each of ``scene_objects``,
    with the trial index as the planner seed.
    """
    n_trials = validate.integer(n_trials, "n_trials", 1, MAX_TRIALS)
    seed = validate.seed(seed)
    tasks, objects, scenes, scene_objects = (_names(v, k) for v, k in (
        (tasks, "tasks"), (objects, "objects"), (scenes, "scenes"), (scene_objects, "scene_objects")))
    for t in _names(tolerances, "tolerances"):
        if t not in TOLERANCES:
            raise InvalidArgument(f"tolerances must be among {', '.join(TOLERANCES)}, got {t!r:.30}")
    if not tasks and not scenes and not overhang:
        raise InvalidArgument("tasks and scenes are both empty: nothing to run")
    for s in scenes:
        if s not in SCENE_QUERIES:
            raise InvalidArgument(f"scenes: unknown scene {s!r:.30}; choose from {', '.join(SCENE_QUERIES)}")
    for o in [*objects, *(scene_objects if scenes else ())]:  # fail fast on unknown names
        check_bench_object(o)
    out = []
    for task in tasks:
        if task not in TASKS:
            raise InvalidArgument(f"tasks: unknown task {task!r:.30}; choose from {', '.join(TASKS)}")
        rng = np.random.default_rng([seed, ("reposition", "reorient", "both").index(task)])
        draws = [(rng.uniform(-math.pi, math.pi), rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3),
                  rng.uniform(-math.pi / 2, math.pi / 2)) for _ in range(n_trials)]
        for obj in objects:
            for tol in tolerances:
                for i, (th, dx, dy, dth) in enumerate(draws):
                    out.append(Trial(task, obj, tol, i, (0.0, 0.0, th), task_goal(task, th, dx, dy, dth)))
    for name in scenes:
        s, g = SCENE_QUERIES[name]
        for obj in scene_objects:
            out += [Trial(f"scene:{name}", obj, "pushnet", i, s, g) for i in range(n_trials)]
    if overhang:
        rng = np.random.default_rng([seed, 3])
        starts = [(0.0, float(rng.uniform(-0.2, 0.2)), float(rng.uniform(-math.pi, math.pi))) for _ in range(n_trials)]
        edge, o = OVERHANG_TRIAL
        for obj in scene_objects:
            spec = load_object(obj.partition(":")[0])
            for i, st in enumerate(starts):
                t = Trial("overhang", obj, "pushnet", i, st, (0.0, 0.0, 0.0), edge, o)
                out.append(replace(t, goal=tuple(overhang_goal(t, spec).pose)))
    return out


def _names(value, name: str) -> tuple[str, ...]:
    if isinstance(value, str) or not hasattr(value, "__iter__") or not all(isinstance(v, str) for v in value):
        raise InvalidArgumentType(f"{name} must be a list of names, got {value!r:.40}")
    return tuple(value)


def check_bench_object(obj: str) -> None:
    """Raise unless ``obj`` ("NAME" or "NAME:MODEL") names a loadable object and model of one footprint."""
    from .model import load_model

    name, _, model = obj.partition(":")
    spec = load_object(name)
    fm = load_model(model or name)
    _check_footprints(ObjectSpec.from_dict(fm.object_spec) if fm.object_spec else spec, spec)


def one_torch_thread(policy: str) -> None:
    """A Push-Net policy's network runs on one thread in a worker process: the workers already fill
    the cores, and more threads per worker thrash (Push-Net ran about 100 times slower without this).
    The caller's own process (one worker runs there) keeps its thread count."""
    import multiprocessing

    if "pushnet" in policy and multiprocessing.parent_process() is not None:
        import torch

        torch.set_num_threads(1)


def check_optimize_iterations(optimize_iterations: int | None) -> int | None:
    """The optimising policies' budget of extension attempts per plan: None or a positive integer."""
    if optimize_iterations is None:
        return None
    from .search.problem import MAX_ITERATIONS

    return validate.integer(optimize_iterations, "optimize_iterations", 1, MAX_ITERATIONS)


def check_rule(replan: str, track: bool) -> tuple[str, bool]:
    """The Kayser policies' execution rule: ``replan`` ("deviation", Kayser's rule, or "prediction")
    and ``track`` (:attr:`ExecutionOptions.replan`, :attr:`ExecutionOptions.track`), checked by
    :class:`ExecutionOptions` itself before any worker starts."""
    ExecutionOptions(replan=replan, track=track)
    return replan, track


def run_options(policy: str, max_pushes: int, adapt: bool, optimize_iterations: int | None,
                replan: str = "deviation", track: bool = False) -> ExecutionOptions:
    """The executor's options of one benchmark run: the push budget, adaptation and the execution
    rule (replan, track; Kayser policies only) and the optimiser's per-plan budget of extension
    attempts (the optimising policies)."""
    kayser = policy.startswith("kayser")
    return ExecutionOptions(max_pushes=max_pushes, adapt=adapt and kayser,
                            optimize_iterations=optimize_iterations if policy in OPTIMIZING else None,
                            replan=replan if kayser else "deviation", track=track and kayser)


def run_trial(args) -> dict:
    """Run one (trial, policy) pair; returns a JSON-able row."""
    trial, policy, max_pushes, pushnet, world, realism, adapt, optimize_iterations, *rule = args
    replan, track = check_rule(*(rule or ("deviation", False)))  # an 8-tuple (older callers): Kayser's rule
    one_torch_thread(policy)
    obj, _, model = trial.object.partition(":")
    model = model or obj
    tol = TOLERANCES[trial.tolerance]
    goal = trial.goal
    if trial.task.startswith("scene:"):
        scene, task = load_scene(trial.task.split(":", 1)[1]), "both"
        max_pushes = max(max_pushes, SCENE_PUSH_BUDGET)
    elif trial.task == "overhang":  # a goal location at the edge, as Omrcen et al. push to it
        scene, task = None, "reposition"
        goal = overhang_goal(trial, load_object(obj))
        world = world or EDGE_WORLD  # PyBullet on a table with edges: the object can fall off
    else:
        scene, task = None, trial.task
    try:
        rec = simulate_run(goal, trial.start, obj, model, scene, policy, task, seed=trial.index,
                           success_tolerance=_success_tolerance(task, tol),
                           plan_tolerance=_planner_tolerance(task, tol),
                           options=run_options(policy, max_pushes, adapt, optimize_iterations, replan, track),
                           pushnet=pushnet, world=world,
                           realism=realism)
        row = {"success": rec.success, "reason": rec.reason, "pushes": rec.num_pushes, "replans": rec.num_replans,
               "time_s": rec.time_s, "final_pose": rec.final_pose.tolist(),
               "planned_pushes": rec.plans[0].num_pushes if rec.plans else None}
    except PokeplanError as exc:
        row = {"success": False, "reason": "error", "pushes": 0, "replans": 0, "time_s": 0.0, "error": str(exc)}
    return {"key": trial.key, "policy": policy, **asdict(trial), **row}


def check_run_args(policies, workers: int = 2, max_pushes: int = 25, pushnet=None):
    """Validated (policies, workers, max_pushes) of :func:`run_bench`."""
    policies = _names(policies, "policies")
    if not policies:
        raise InvalidArgument("policies is empty")
    for p in policies:
        if p not in POLICIES:
            raise InvalidArgument(f"policies: unknown policy {p!r:.30}; choose from {', '.join(POLICIES)}")
        if "pushnet" in p and pushnet is None:
            raise InvalidArgument(f"policy {p} needs Push-Net weights (pushnet=FILE)")
    if pushnet is not None and not any("pushnet" in p for p in policies):
        raise InvalidArgument("pushnet weights were given but no policy uses them (pushnet, kayser_pushnet)")
    return (policies, validate.integer(workers, "workers", 1, MAX_WORKERS),
            validate.integer(max_pushes, "max_pushes", 1, 10_000))


ROW_KEYS = {"key": str, "policy": str, "task": str, "object": str, "tolerance": str, "success": bool,
            "pushes": int}


def check_rows_path(path) -> None:
    """Raise unless ``path`` (a rows file to resume and append to) is absent or a regular file."""
    if Path(path).is_symlink() or (Path(path).exists() and not Path(path).is_file()):
        raise PokeplanError(f"{path} is not a regular file (a link or a pipe?); give a fresh --out folder")


def read_rows(path, keys: dict | None = None) -> list[dict]:
    """The rows of a ``rows.jsonl`` that :func:`run_bench` wrote (or, with ``keys``, rows with those
    fields and types). Lines that are not such a row (a line cut by an interrupted run, a foreign or
    damaged line) are skipped: their trials run again."""
    check_rows_path(path)
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise PokeplanError(f"cannot read {path}: {exc.strerror}") from None
    rows = []
    for line in raw.splitlines():
        try:
            r = json.loads(line.decode("utf-8"))
        except (UnicodeDecodeError, ValueError, RecursionError):
            continue
        if (isinstance(r, dict) and all(isinstance(r.get(k), t) for k, t in (keys or ROW_KEYS).items())
                and (keys is not None or r["tolerance"] in TOLERANCES)):
            rows.append(r)
    return rows


def run_bench(trials, policies, out: Path | None = None, workers: int = 2, max_pushes: int = 25,
              progress: Callable[[dict], None] | None = None, pushnet=None, world=None,
              realism=None, adapt: bool = False, backend=None, address: str | None = None,
              optimize_iterations: int | None = None, replan: str = "deviation", track: bool = False) -> list[dict]:
    """Run every (trial, policy), in parallel, appending rows to ``out`` (JSON lines).

    ``backend`` ("local", the default, or "ray"; :mod:`pokeplan.backends`) runs the trials,
    at most ``workers`` at a time: local processes, or Ray tasks on the cluster at
    ``address`` (None: a local Ray). Each row depends only on its trial, so both give the
    same rows; this process writes ``out``.

    An existing ``out`` is resumed: rows already there are not run again. ``world``: the
    world factory (None: PyBullet; give ``"module:function"`` or ``"file.py:function"`` for
    several workers, since each worker process resolves it); a single-instance world (a
    robot) runs with one worker. ``adapt``: the Kayser policies adapt their model to each
    run's pushes (:mod:`pokeplan.adapt`). ``optimize_iterations``: the optimising policies'
    budget of extension attempts per plan (:attr:`ExecutionOptions.optimize_iterations`).
    ``replan``, ``track``: the Kayser policies' execution rule (:func:`check_rule`; the
    defaults are Kayser's: replan on a deviation, apply the plan's pushes unchanged).
    """
    policies, workers, max_pushes = check_run_args(policies, workers, max_pushes, pushnet)
    optimize_iterations = check_optimize_iterations(optimize_iterations)
    replan, track = check_rule(replan, track)
    if not isinstance(adapt, bool):
        raise InvalidArgumentType(f"adapt must be True or False, got {adapt!r:.20}")
    if isinstance(trials, (str, bytes)) or not all(isinstance(t, Trial) for t in trials):
        raise InvalidArgumentType("trials must be a list of Trial (from make_trials)")
    if world is not None:
        from .worlds import load_factory

        if getattr(load_factory(world), "single_instance", False) and workers > 1:
            raise InvalidArgument(f"workers must be 1 for a single-instance world (one robot), got {workers}")
    if out is not None:
        from .files import check_output

        check_output(out, (), "out")
    if out is not None:
        check_rows_path(out)
    from .backends import backend as get_backend, portable_ref

    bk = get_backend(backend, address)  # a missing Ray fails here, before anything is written
    if bk.name != "local":
        world = portable_ref(world)
    done: dict[tuple[str, str], dict] = {}
    if out is not None and Path(out).exists():
        for r in read_rows(out):
            done[(r["key"], r["policy"])] = r
    jobs = [(t, p, max_pushes, None if pushnet is None else str(pushnet), world, realism, adapt, optimize_iterations,
             replan, track) for t in trials for p in policies if (t.key, p) not in done]
    rows = [done[(t.key, p)] for t in trials for p in policies if (t.key, p) in done]
    try:
        fh = open(out, "a") if out is not None else None
    except OSError as exc:
        raise PokeplanError(f"cannot append to {out}: {exc.strerror}") from None
    try:
        for r in bk.map_unordered(run_trial, jobs, workers):  # in the order they finish
            rows.append(r)
            if fh is not None:
                fh.write(json.dumps(r) + "\n")
                fh.flush()
            if progress is not None:
                progress(r)
    finally:
        if fh is not None:
            fh.close()
    return rows


def tables(rows) -> str:
    """Markdown tables like Push-Net's Tables I-III: success rate / mean ± std pushes (successful trials)."""
    groups: dict[tuple[str, str], dict[str, dict[str, list]]] = {}
    for r in rows:
        groups.setdefault((r["task"], r["tolerance"]), {}).setdefault(r["object"], {}).setdefault(
            r["policy"], []).append(r)
    policies = sorted({r["policy"] for r in rows}, key=lambda p: (p != "kayser", p))
    out = []
    for (task, tol), objs in sorted(groups.items()):
        t = TOLERANCES[tol]
        if task == "overhang":
            e, o = OVERHANG_TRIAL
            out.append(f"### overhang: the footprint at least {o * 100:g} cm over edge {e}, the centre of mass "
                       f"at least {OVERHANG_COM_MARGIN * 100:g} cm inside\n")
        else:
            out.append(f"### {task}, tolerance ±{t[0] * 100:g} cm / ±{math.degrees(t[1]):g}°\n")
        out.append("| object | " + " | ".join(policies) + " |")
        out.append("| --- |" + " --- |" * len(policies))
        totals = {p: [] for p in policies}
        for obj, by_policy in sorted(objs.items()):
            cells = []
            for p in policies:
                rs = by_policy.get(p, [])
                totals[p] += rs
                cells.append(_cell(rs))
            out.append(f"| {obj} | " + " | ".join(cells) + " |")
        out.append("| **all** | " + " | ".join(_cell(totals[p]) for p in policies) + " |\n")
    return "\n".join(out)


def _cell(rs) -> str:
    if not rs:
        return "—"
    ok = [r["pushes"] for r in rs if r["success"]]
    rate = 100.0 * len(ok) / len(rs)
    if not ok:
        return f"{rate:.1f}% (n={len(rs)})"
    return f"{rate:.1f}% / {np.mean(ok):.2f} ± {np.std(ok):.2f} (n={len(rs)})"
