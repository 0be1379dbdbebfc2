"""Push-Net's full test protocol (Li, Hsu and Lee, section V-A), in our simulator.

The paper tests each of 24 objects (12 polygon and 12 ellipse prisms) with 5
centre-of-mass positions x 4 start orientations x 10 repeats and reports, per
object and overall, the success rate and the number of steps with their
standard deviation over the repeats. This module builds that structure:

- :func:`protocol_objects`: 24 prisms in the spirit of the paper's test set,
  fixed (no randomness): 12 convex polygons (triangles to octagons, regular and
  stretched, 4-6 cm from centre to corner) and 12 ellipses (24-gons with
  semi-axes 3-6 cm by 2-5 cm), 4 cm tall, 0.3 kg, table friction 0.4.
- :func:`protocol_trials`: for each object, task and repeat, 5 centres of mass
  (the centre, then 4 drawn uniformly inside the footprint shrunk by 5 mm) x 4
  start orientations (0, 90, 180, 270 degrees), with the goals of
  :func:`pokeplan.bench.make_trials` (the same draw for every object and policy).
- :func:`summarise`: success rate and steps per object and overall, with the
  standard deviation over repeats, beside the paper's own numbers.

The Kayser policy plans with a model of the *uniform* object (a real robot does
not know the centre of mass): one model per shape, made by our own pipeline
from exploring the uniform prism. The success criterion is Push-Net's: within
a 5 cm radius and 10 degrees, in at most 25 pushes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from . import validate
from .errors import InvalidArgument, InvalidArgumentType
from .objects import Contour, ObjectSpec, _centred

__all__ = ["protocol_objects", "protocol_object", "ProtocolTrial", "protocol_trials", "summarise", "PAPER",
           "COMS", "ORIENTATIONS"]

COMS = 5
ROW_KEYS = {"key": str, "policy": str, "task": str, "object": str, "repeat": int, "success": bool, "pushes": int}
ORIENTATIONS = (0.0, math.pi / 2, math.pi, 3 * math.pi / 2)
# Push-Net's Table I (all objects, re-positioning and re-orientation together): success %, steps
PAPER = {"Push-Net": (97.88, 9.05), "Push-Net-sim": (95.83, 9.70), "Push-Net-nomem": (74.40, 12.50),
         "GRP": (66.72, 10.97)}

_POLYGONS = [(3, 0.05, 1.0), (3, 0.05, 1.5), (4, 0.045, 1.0), (4, 0.05, 1.6), (5, 0.05, 1.0), (5, 0.05, 1.4),
             (6, 0.05, 1.0), (6, 0.055, 1.3), (7, 0.05, 1.0), (7, 0.05, 1.3), (8, 0.05, 1.0), (8, 0.055, 1.5)]
_ELLIPSES = [(0.03, 0.02), (0.035, 0.025), (0.04, 0.02), (0.04, 0.03), (0.045, 0.025), (0.045, 0.035),
             (0.05, 0.02), (0.05, 0.03), (0.05, 0.04), (0.055, 0.03), (0.06, 0.035), (0.06, 0.05)]


def _prism(name: str, points) -> ObjectSpec:
    """A 4 cm, 0.3 kg uniform prism on ``points``, re-centred on its area centroid (as object files are)."""
    return ObjectSpec(name=name, shape="polygon", contour=_centred(Contour(points), name), height=0.04, mass=0.3,
                      friction=0.4, source="pokeplan.protocol")


def protocol_objects() -> list[ObjectSpec]:
    """The 24 test prisms (uniform mass): ``pn_polygon_01..12`` and ``pn_ellipse_01..12``."""
    out = []
    for i, (n, r, stretch) in enumerate(_POLYGONS, 1):
        a = np.linspace(0, 2 * math.pi, n, endpoint=False) + math.pi / n
        out.append(_prism(f"pn_polygon_{i:02d}", np.column_stack([r * np.cos(a) * stretch ** 0.5,
                                                                    r * np.sin(a) / stretch ** 0.5])))
    t = np.linspace(0, 2 * math.pi, 24, endpoint=False)
    for i, (a, b) in enumerate(_ELLIPSES, 1):
        out.append(_prism(f"pn_ellipse_{i:02d}", np.column_stack([a * np.cos(t), b * np.sin(t)])))
    return out


def protocol_object(name: str, com=(0.0, 0.0)) -> ObjectSpec:
    """One test prism by name, with its centre of mass at ``com`` (object frame, m)."""
    for spec in protocol_objects():
        if spec.name == name:
            return replace(spec, com_offset=(float(com[0]), float(com[1])))
    raise InvalidArgument(f"unknown protocol object {name!r}; they are pn_polygon_01..12 and pn_ellipse_01..12")


def _coms(spec: ObjectSpec, rng: np.random.Generator) -> list[tuple[float, float]]:
    """The centre, then 4 points uniform inside the footprint shrunk by 5 mm."""
    out = [(0.0, 0.0)]
    lo, hi = spec.contour.vertices.min(axis=0), spec.contour.vertices.max(axis=0)
    while len(out) < COMS:
        p = rng.uniform(lo, hi)
        if spec.contour.contains(p[None], margin=0.005)[0]:
            out.append((float(p[0]), float(p[1])))
    return out


@dataclass(frozen=True)
class ProtocolTrial:
    """One trial of the protocol: object, centre of mass (index and point), start orientation, repeat."""

    task: str
    object: str
    com_index: int
    com: tuple[float, float]
    orientation_index: int
    repeat: int
    start: tuple[float, float, float]
    goal: tuple[float, float, float]

    @property
    def key(self) -> str:
        return f"{self.task}|{self.object}|com{self.com_index}|rot{self.orientation_index}|{self.repeat}"


def protocol_trials(objects=None, tasks=("reposition", "reorient", "both"), repeats: int = 10,
                    seed: int = 0) -> list[ProtocolTrial]:
    """The 5 x 4 x ``repeats`` trials of every object and task (seeded; the same for every policy)."""
    from .bench import TASKS, task_goal

    repeats = validate.integer(repeats, "repeats", 1, 1000)
    seed = validate.seed(seed)
    specs = protocol_objects() if objects is None else [
        o if isinstance(o, ObjectSpec) else protocol_object(o) for o in objects]
    out = []
    for task in tasks:
        if task not in TASKS:
            raise InvalidArgument(f"tasks: unknown task {task!r:.30}; choose from {', '.join(TASKS)}")
        grng = np.random.default_rng([seed, TASKS.index(task), 7])
        goals = [(grng.uniform(-0.3, 0.3), grng.uniform(-0.3, 0.3), grng.uniform(-math.pi / 2, math.pi / 2))
                 for _ in range(repeats)]
        for spec in specs:
            coms = _coms(spec, np.random.default_rng([seed, sum(map(ord, spec.name))]))
            for ci, com in enumerate(coms):
                for oi, th in enumerate(ORIENTATIONS):
                    for r, (dx, dy, dth) in enumerate(goals):
                        out.append(ProtocolTrial(task, spec.name, ci, com, oi, r, (0.0, 0.0, float(th)),
                                                 task_goal(task, th, dx, dy, dth)))
    return out


def summarise(rows) -> dict:
    """Per (policy, object) and per policy overall: success rate and mean steps of the successful
    trials, each with its standard deviation over the repeats (a repeat's value averages its
    5 x 4 centre-of-mass x orientation trials, over all tasks). ``rows``: dicts with ``policy``,
    ``object``, ``repeat``, ``success`` and ``pushes``."""
    groups: dict = {}
    for r in rows:
        groups.setdefault(r["policy"], {}).setdefault(r["object"], {}).setdefault(r["repeat"], []).append(r)
    out = {}
    for policy, objs in groups.items():
        per_object = {}
        all_reps: dict = {}
        for obj, reps in objs.items():
            rates, steps = [], []
            for rep, rs in sorted(reps.items()):
                all_reps.setdefault(rep, []).extend(rs)
                rates.append(100.0 * np.mean([x["success"] for x in rs]))
                ok = [x["pushes"] for x in rs if x["success"]]
                if ok:
                    steps.append(float(np.mean(ok)))
            per_object[obj] = _stats(rates, steps, sum(len(v) for v in reps.values()))
        rates = [100.0 * np.mean([x["success"] for x in rs]) for rs in all_reps.values()]
        steps = [float(np.mean([x["pushes"] for x in rs if x["success"]])) for rs in all_reps.values()
                 if any(x["success"] for x in rs)]
        out[policy] = {"objects": per_object, "all": _stats(rates, steps, sum(len(v) for v in all_reps.values()))}
    return out


def _stats(rates, steps, n) -> dict:
    return {"n": int(n), "repeats": len(rates), "success_pct": float(np.mean(rates)),
            "success_std": float(np.std(rates)), "steps": float(np.mean(steps)) if steps else None,
            "steps_std": float(np.std(steps)) if steps else None}


def check_models_dir(policies, models_dir) -> None:
    """The Kayser policies need ``models_dir`` (one model per uniform prism)."""
    if models_dir is None and any(p.startswith("kayser") for p in policies):
        raise InvalidArgument("models_dir is needed for the Kayser policy: one model per uniform prism")


def run_protocol(trials, policy: str = "kayser", models_dir=None, max_pushes: int = 25, world=None,
                 realism=None, pushnet=None, progress=None, workers: int = 1, adapt: bool = False,
                 backend=None, address: str | None = None, optimize_iterations: int | None = None,
                 replan: str = "deviation", track: bool = False) -> list[dict]:
    """Run ``trials`` (from :func:`protocol_trials`) for one policy; returns rows in the trials' order
    (``progress`` sees them as they finish). ``backend`` ("local" or "ray", :mod:`pokeplan.backends`)
    and ``address`` say where the trials run.

    The Kayser policies plan with ``models_dir/NAME.safetensors``, the model of the uniform
    prism NAME; success is Push-Net's criterion (5 cm radius, 10 degrees, ``max_pushes``).
    ``workers`` > 1 runs trials in that many processes (``world`` must then be None or a
    ``"module:function"`` string, which each process resolves). ``adapt``: the Kayser
    policies adapt their model to each run's pushes (:mod:`pokeplan.adapt`). The planner
    plans into the region of :func:`pokeplan.bench._planner_tolerance` (tighter than the
    success region, and free in the dimension a task ignores), as the bench does.
    ``optimize_iterations``: the optimising Kayser policies' budget of extension attempts per
    plan (reproducible on any machine; None: 2 s per plan). ``replan``, ``track``: the Kayser
    policies' execution rule (:func:`pokeplan.bench.check_rule`; default Kayser's).
    """
    from pathlib import Path

    from .bench import POLICIES, check_optimize_iterations, check_rule, policy_name

    if policy not in POLICIES:
        policy = policy_name(policy)
    workers = validate.integer(workers, "workers", 1, 64)
    if isinstance(trials, (str, bytes)) or not all(isinstance(t, ProtocolTrial) for t in trials):
        raise InvalidArgument("trials must be ProtocolTrials (from protocol_trials)")
    check_models_dir([policy], models_dir)
    if not isinstance(adapt, bool):
        raise InvalidArgumentType(f"adapt must be True or False, got {adapt!r:.20}")
    optimize_iterations = check_optimize_iterations(optimize_iterations)
    replan, track = check_rule(replan, track)
    from .backends import backend as get_backend, portable_ref

    bk = get_backend(backend, address)  # a missing Ray fails here, before anything runs
    if bk.name != "local":
        world = portable_ref(world)
    jobs = [(t, policy, None if models_dir is None else str(Path(models_dir).resolve()), max_pushes, world, realism,
             None if pushnet is None else str(pushnet), adapt, optimize_iterations, replan, track) for t in trials]
    by_key = {}
    for row in bk.map_unordered(_run_one, jobs, workers):  # in the order they finish
        by_key[row["key"]] = row
        if progress is not None:
            progress(row)
    return [by_key[t.key] for t in trials]


def _run_one(job) -> dict:
    """One protocol trial as a JSON-able row (a process entry point)."""
    from pathlib import Path

    from .bench import TOLERANCES, _planner_tolerance, _success_tolerance, one_torch_thread, run_options, simulate_run
    from .errors import PokeplanError

    t, policy, models_dir, max_pushes, world, realism, pushnet, adapt, optimize_iterations, replan, track = job
    one_torch_thread(policy)
    model = Path(models_dir) / f"{t.object}.safetensors" if policy.startswith("kayser") else "box_uniform"
    try:  # "box_uniform" is unused by GRP and Push-Net (they need no forward model)
        rec = simulate_run(t.goal, t.start, protocol_object(t.object, t.com), model, None, policy, t.task,
                           seed=t.repeat, success_tolerance=_success_tolerance(t.task, TOLERANCES["pushnet"]),
                           plan_tolerance=_planner_tolerance(t.task, TOLERANCES["pushnet"]),
                           options=run_options(policy, max_pushes, adapt, optimize_iterations, replan, track),
                           world=world, realism=realism,
                           pushnet=pushnet)
        row = {"success": rec.success, "reason": rec.reason, "pushes": rec.num_pushes, "replans": rec.num_replans}
    except PokeplanError as exc:
        row = {"success": False, "reason": "error", "pushes": 0, "error": str(exc)}
    return {"key": t.key, "policy": policy, "task": t.task, "object": t.object, "com_index": t.com_index,
            "orientation_index": t.orientation_index, "repeat": t.repeat, **row}

def cell(s: dict | None) -> str:
    """One table cell: success % ± std over repeats / steps ± std (n runs), from :func:`summarise`."""
    if s is None:
        return "—"
    steps = "—" if s["steps"] is None else f"{s['steps']:.2f} ± {s['steps_std']:.2f}"
    return f"{s['success_pct']:.1f} ± {s['success_std']:.1f}% / {steps} (n={s['n']})"


def table(summary: dict, settings: str = "") -> str:
    """Markdown in the shape of Push-Net's Tables I-III: per object and overall, success % ± std over
    repeats and steps ± std, for each policy, with the paper's own overall numbers beside."""
    policies = sorted(summary)
    objects = sorted({o for p in policies for o in summary[p]["objects"]})

    out = [f"Push-Net protocol: {settings}".rstrip(": "),
           "success within a 5 cm radius and 10°, at most 25 pushes; mean ± std over repeats", "",
           "| object | " + " | ".join(policies) + " |", "| --- |" + " --- |" * len(policies)]
    for o in objects:
        out.append(f"| {o} | " + " | ".join(cell(summary[p]["objects"].get(o)) for p in policies) + " |")
    out.append("| **all** | " + " | ".join(cell(summary[p]["all"]) for p in policies) + " |")
    out += ["", "The paper (its own simulator, Table I, all objects): "
            + "; ".join(f"{k} {v[0]:.2f} % / {v[1]:.2f} steps" for k, v in PAPER.items()) + "."]
    return "\n".join(out) + "\n"
