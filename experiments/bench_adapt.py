"""Closed loop with the wrong model, with and without online adaptation, side by side.

Usage (from the repository root):
    python experiments/bench_adapt.py [--trials 20] [--seed 0] [--workers 2] [--model box_uniform]
        [--objects box_uniform,box_biased,box_corner] [--fresh-centres 0]
        [--methods none,auto,auto+predict,auto+predict+track@box_com,auto+predict+memory@box_com] [--sequence 1]
        [--scene u_trap] [--risk 0] [--optimize-iterations N] [--noise obs=0.002,0.02 --noise exec=0.003,0.05]
        [--randomize friction=0.7:1.3] [--out experiments/results/bench_adapt.json]

Every object in ``--objects`` is simulated in PyBullet and planned for with ``--model`` (a model of
the uniform box: box_biased and box_corner have their centre of mass elsewhere, which the model
does not know). Each trial is Push-Net's "both" task (a goal position and orientation, ±5 cm /
±10°, at most 25 pushes) from the bench's seeded goals; with ``--scene`` the fixed query of that
scene instead (60 pushes). For each method (``none``: no adaptation; ``auto``, ``physics``,
``last_layer``: :mod:`pokeplan.adapt`; ``oracle``: no adaptation, the model corrected to the simulated
object's true centre of mass by :func:`pokeplan.adapt.with_centre_of_mass`, the ceiling of
adaptation; ``oracleK`` (K = 1, 2, ...): the start model until the run's K-th push is executed, then the
oracle (used, like an adapted model, from the run's next check or replan on): what an estimator that
found the true centre of mass after K pushes would reach within a run, whose first pushes are planned
before anything is learned; a ``+predict`` suffix replans with ``ExecutionOptions(replan="prediction")``: a
deviation keeps the plan while the rest of it, predicted from the observed pose by the adapted
model, still reaches the goal; a ``+track`` suffix follows the plan's poses with
``ExecutionOptions(track=True)``, :mod:`pokeplan.tracking`; an ``@MODEL`` suffix plans with that model instead of ``--model``,
e.g. ``auto+predict@box_com``, the model conditioned on the centre of mass, whose ``auto``
adaptation estimates that centre; a ``+memory`` suffix carries what a run learned into the next run of
the object, :mod:`pokeplan.memory`, within ``--sequence`` runs) the same trials run, and the JSON
reports per object and method: success rate, pushes and replans per run (mean over all runs), planning
time per (re)plan call, and the time of each run's first plan (the same query for every method, so it
compares the planner's cost with each model; the mean per call also depends on how many short replans
a method makes; each row has its run's place in its sequence, which ``experiments/memory_by_run.py``
tabulates). ``--optimize-iterations N`` optimises every plan with that budget of extension
attempts (``pokeplan run`` optimises every plan by default); without it the plans are first solutions.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import re
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import save  # noqa: E402


def parse_variant(variant: str):
    """(method, suffixes, model or None) of a --methods entry ``METHOD[+predict][+memory][+track][@MODEL]``."""
    head, _, model = variant.partition("@")
    method, *suffixes = head.split("+")
    return method, set(suffixes), model or None


def run_sequence(job):
    """The runs of one job: its queries one after another, for one object and method; a ``+memory``
    method carries an :class:`pokeplan.memory.ObjectMemory` from each run to the next."""
    from pokeplan.adapt import AdaptOptions
    from pokeplan.bench import SCENE_PUSH_BUDGET, TOLERANCES, _planner_tolerance, simulate_run
    from pokeplan.execute import ExecutionOptions
    from pokeplan.memory import ObjectMemory
    from pokeplan.objects import load_object

    obj, model, variant, queries, scene, risk, optimize_iterations, realism = job
    name = obj if isinstance(obj, str) else obj.name
    spec = load_object(obj) if isinstance(obj, str) else obj
    method, suffixes, model_name = parse_variant(variant)
    model = model_name or model
    budget = SCENE_PUSH_BUDGET if scene else 25
    late_k = late_oracle_pushes(method)
    late = None
    if method == "oracle" or late_k:  # the start model corrected to the simulated object's true centre of mass
        from pokeplan.adapt import with_centre_of_mass
        from pokeplan.model import load_model

        oracle = with_centre_of_mass(load_model(model), spec.com_offset)
        if late_k:  # the start model for the first K pushes, then the oracle: see the module docstring
            late = _late_oracle(late_k, oracle)
        else:
            model = oracle
    adapting = method not in ("none", "oracle")
    opts = ExecutionOptions(max_pushes=budget, adapt=adapting,
                            # oracleK's adapter replaces OnlineAdapter below and ignores the options
                            adapt_options=AdaptOptions(method="auto" if late else method) if adapting else None,
                            replan="prediction" if "predict" in suffixes else "deviation", track="track" in suffixes,
                            optimize="all" if optimize_iterations else None, optimize_iterations=optimize_iterations)
    tol = TOLERANCES["pushnet"]
    memory = ObjectMemory(spec, name) if "memory" in suffixes else None
    rows = []
    import pokeplan.execute as execute

    adapter_class = execute.OnlineAdapter
    if late is not None:  # the executor builds this in place of an OnlineAdapter
        execute.OnlineAdapter = late
    try:
        for k, (goal, start, seed) in enumerate(queries):
            rec = simulate_run(goal, start, obj, model, scene, "kayser", "both", seed=seed, success_tolerance=tol,
                               plan_tolerance=_planner_tolerance("both", tol), options=opts,
                               planner_options={"risk": risk} if risk else None, memory=memory, realism=realism)
            calls = len(rec.plans)
            rows.append({"object": name, "method": variant, "seed": seed, "sequence_index": k,
                         "success": rec.success, "reason": rec.reason, "pushes": rec.num_pushes,
                         "replans": rec.num_replans, "plan_calls": calls,
                         "plan_time_per_call_s": sum(p.planning_time_s for p in rec.plans) / max(calls, 1),
                         "first_plan_time_s": rec.plans[0].planning_time_s if rec.plans else None,
                         # the run's wall time, and of it the world's pushes (the rest: planning, adapting, tracking)
                         "run_time_s": rec.time_s, "execute_time_s": sum(s.execute_time_s for s in rec.steps),
                         "adaptation": rec.adaptation})
    finally:
        execute.OnlineAdapter = adapter_class
    return rows


def late_oracle_pushes(method: str) -> int | None:
    """K of a method ``oracleK`` (K a positive integer without leading zeros), else None."""
    m = re.fullmatch(r"oracle([1-9][0-9]*)", method)
    return int(m.group(1)) if m else None


def _late_oracle(k: int, oracle):
    """For ``oracleK``: a class built like :class:`pokeplan.adapt.OnlineAdapter` whose model is the start
    model until ``k`` pushes were learned from, then ``oracle``."""

    class LateOracle:
        def __init__(self, model, options=None):
            self.model, self.updates = model, 0

        def update(self, features, displacement):
            if not (np.all(np.isfinite(features)) and np.all(np.isfinite(displacement))):
                return self.model  # as OnlineAdapter: a lost track teaches nothing
            self.updates += 1
            if self.updates >= k:
                self.model = oracle
            return self.model

        def replay(self, features, displacements):
            raise RuntimeError("oracleK does not take a memory")

        def summary(self):
            return {"method": f"oracle{k}", "updates": self.updates}

    return LateOracle


def fresh_boxes(n: int, seed: int) -> list:
    """``n`` copies of box_uniform named box_freshK, the centre of mass of each drawn uniformly over
    +-55 % of the footprint's half extents (seeded)."""
    import dataclasses

    from pokeplan.objects import load_object

    base = load_object("box_uniform")
    v = base.contour.vertices
    half = 0.55 * (v.max(axis=0) - v.min(axis=0)) / 2.0  # inside box_com's trained range (+-60 %, jittered)
    rng = np.random.default_rng([seed, 9107])
    return [dataclasses.replace(base, name=f"box_fresh{k}", com_offset=tuple(float(c) for c in
                                                                          rng.uniform(-half, half)))
            for k in range(n)]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--model", default="box_uniform")
    ap.add_argument("--objects", default="box_uniform,box_biased,box_corner")
    ap.add_argument("--fresh-centres", type=int, default=0,
                    help="also simulate this many copies of box_uniform with the centre of mass drawn uniformly "
                         "over +-55 %% of its half extents (seeded by --seed; inside the range box_com is trained "
                         "on, none of its training centres)")
    ap.add_argument("--methods", default="none,auto")
    ap.add_argument("--scene", default=None)
    ap.add_argument("--risk", type=float, default=0.0)
    ap.add_argument("--optimize-iterations", type=int, default=None,
                    help="optimise every plan with this budget of extension attempts (as pokeplan run optimises "
                         "every plan by default); without it the plans are first solutions")
    ap.add_argument("--sequence", type=int, default=1,
                    help="run the trials in sequences of this many, one after another per object and method; a "
                         "+memory method carries what each run learned (pokeplan.memory) into the next of its "
                         "sequence")
    ap.add_argument("--noise", action="append", default=[],
                    help="as pokeplan run's --noise (obs=SXY,STHETA, exec=LAT,DIR[,SCALE]; repeatable), seeded by "
                         "each run's seed")
    ap.add_argument("--randomize", default=None, help="as pokeplan run's --randomize (friction=LO:HI,mass=LO:HI,com=R)")
    ap.add_argument("--out", default="experiments/results/bench_adapt.json")
    args = ap.parse_args()
    from pokeplan.errors import PokeplanError
    from pokeplan.worlds.realism import parse_realism

    try:
        realism = parse_realism(args.noise, args.randomize)
    except PokeplanError as exc:
        raise SystemExit(f"error: {exc}")
    realism = realism if realism.active else None
    from pokeplan.adapt import ADAPT_METHODS
    from pokeplan.bench import SCENE_QUERIES, make_trials

    objects, methods = args.objects.split(","), args.methods.split(",")
    objects += fresh_boxes(args.fresh_centres, args.seed)
    known = ("none", *ADAPT_METHODS, "oracle")
    for m in methods:
        base, suffixes, _ = parse_variant(m)
        if late_oracle_pushes(base) is not None:
            base = "oracle"  # what the checks below allow for it
        if base not in known or not suffixes <= {"predict", "memory", "track"}:
            raise SystemExit(f"--methods: {m!r} is not one of {', '.join(known)}, oracleK (K = 1, 2, ...) with "
                             "optional +predict, +memory, +track and @MODEL")
        if "memory" in suffixes and base in ("none", "oracle"):
            raise SystemExit(f"--methods: {m!r}: +memory needs an adapting method (it is learned from)")
    if args.sequence < 1:
        raise SystemExit("--sequence must be at least 1")
    if args.sequence < 2 and any("memory" in parse_variant(m)[1] for m in methods):
        raise SystemExit("--methods: +memory carries a run's pushes to the next of its sequence: give --sequence 2 "
                         "or more")
    if args.optimize_iterations is not None and args.optimize_iterations < 1:
        raise SystemExit("--optimize-iterations must be at least 1")
    if args.scene:
        start, goal = SCENE_QUERIES[args.scene]
        queries = [(goal, start, args.seed + i) for i in range(args.trials)]
    else:
        trials = make_trials(["both"], ["box_uniform"], args.trials, seed=args.seed)  # goals depend on seed, task, index only
        queries = [(t.goal, t.start, t.index) for t in trials]
    chunks = [queries[i:i + args.sequence] for i in range(0, len(queries), args.sequence)]
    jobs = [(o, args.model, m, chunk, args.scene, args.risk, args.optimize_iterations, realism)
            for o in objects for m in methods for chunk in chunks]
    t0 = time.perf_counter()
    from pokeplan.backends import one_blas_thread_per_worker

    with one_blas_thread_per_worker(), mp.get_context("spawn").Pool(args.workers) as pool:
        blas_threads = os.environ.get("OPENBLAS_NUM_THREADS")  # what the workers were started with
        rows = [r for rs in pool.map(run_sequence, jobs, chunksize=1) for r in rs]
    summary = {}
    for o in (o if isinstance(o, str) else o.name for o in objects):
        for m in methods:
            rs = [r for r in rows if r["object"] == o and r["method"] == m]
            summary[f"{o}|{m}"] = {
                "runs": len(rs), "success_pct": 100.0 * np.mean([r["success"] for r in rs]),
                "pushes_per_run": float(np.mean([r["pushes"] for r in rs])),
                "replans_per_run": float(np.mean([r["replans"] for r in rs])),
                "plan_time_per_call_s": float(np.mean([r["plan_time_per_call_s"] for r in rs])),
                # the first call plans the same query for every method: the planner's cost with each model
                "first_plan_time_s": float(np.mean([r["first_plan_time_s"] for r in rs if r["first_plan_time_s"]
                                                    is not None] or [np.nan])),
            }
            s = summary[f"{o}|{m}"]
            print(f"{o:12s} {m:10s} success {s['success_pct']:5.1f}%  pushes {s['pushes_per_run']:5.2f}  "
                  f"replans {s['replans_per_run']:5.2f}  plan {s['plan_time_per_call_s'] * 1000:6.1f} ms/call, first "
                  f"{s['first_plan_time_s'] * 1000:6.1f} ms",
                  flush=True)
    save(args.out, {"summary": summary, "rows": rows, "seconds": time.perf_counter() - t0,
                    "worker_blas_threads": blas_threads})


if __name__ == "__main__":
    main()
