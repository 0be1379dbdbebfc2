"""Planner benchmark: the Kayser planner against OMPL's RRT, KPIECE1 and EST on fixed queries
(OMPL 2.0.1's Python bindings cannot construct SST or PDST).

Usage:
    python experiments/bench_plan.py [--planners kayser,rrt,kpiece,est] [--time-limit 10] [--free 40]
        [--per-scene 5] [--model box_uniform] [--workers 2] [--json results/bench_plan.json]
        [--optimize all,beam,...] [--query-seed 0]

A planner label ``kayser@hermans`` draws the candidate contacts from Hermans et al.'s
push-stability prior (``PlannerOptions.contact_prior``).
``--optimize`` adds one Kayser row per optimizer (``kayser+beam`` ...) run with
``PlannerOptions(optimize=True)``: the time limit is its budget. Every row also
reports the median pushes, the median of pushes / lower bound (the bound of
``experiments/lower_bounds.py``: the free path of the object's inscribed disc
over the most one push moves, and the turn over the most one push turns), and
the first solution's median time and pushes. ``--query-seed`` draws other free
goals and planner seeds (fresh queries for checking a target).

Queries (seeded, the same for every planner): ``--free`` queries on the empty
table from (0, 0, 0) to goals 0.1-0.4 m away with turns of -90..90 degrees,
and ``--per-scene`` queries in each obstacle scene (wall_gap, u_trap,
clutter) with planner seeds 0..N-1. Reports success rate, median and 90th
percentile planning time, and the mean number of pushes of solved queries.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import time
from pathlib import Path

import numpy as np
from _results import RESULTS, save  # noqa: E402 (experiments/ is the script's folder)
from lower_bounds import bound_key  # noqa: E402

SCENE_QUERIES = {
    "wall_gap": ((-0.25, 0.0, 0.0), (0.25, 0.0, 0.0)),
    "u_trap": ((0.0, 0.0, 0.0), (0.3, 0.0, 0.0)),
    "clutter": ((-0.3, -0.2, 0.0), (0.3, 0.2, math.pi / 2)),
}


def queries(n_free: int, per_scene: int, seed: int = 0):
    """Free-table queries drawn with ``seed``, and ``per_scene`` planner seeds per scene (from
    ``1000 * seed``, so another seed gives fresh ones)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n_free):
        r, phi = rng.uniform(0.1, 0.4), rng.uniform(-math.pi, math.pi)
        x, y = r * math.cos(phi), r * math.sin(phi)
        if abs(y) > 0.3:  # keep the goal footprint on the default table
            y = math.copysign(0.3, y)
        out.append(("free", (0.0, 0.0, 0.0), (x, y, rng.uniform(-math.pi / 2, math.pi / 2)), 1000 * seed + i))
    for name, (s, g) in SCENE_QUERIES.items():
        out += [(name, s, g, 1000 * seed + i) for i in range(per_scene)]
    return out


def run_one(args):
    label, scene_name, start, goal, seed, time_limit, model, shortcut = args
    from pokeplan.planner import Planner
    from pokeplan.scene import load_scene

    scene = None if scene_name == "free" else load_scene(scene_name)
    label_planner, _, prior = label.partition("@")  # kayser@hermans: candidate contacts from a prior
    planner_name, _, optimizer = label_planner.partition("+")
    extra = {"optimize": True, "optimizer": optimizer} if optimizer else {}
    if prior == "hermans":
        from pokeplan.hermans import search_prior
        from pokeplan.model import load_model
        from pokeplan.objects import ObjectSpec

        extra["contact_prior"] = search_prior(ObjectSpec.from_dict(load_model(model).object_spec))
    planner = Planner(model, scene, planner=planner_name, shortcut=shortcut, **extra)
    t0 = time.perf_counter()
    plan = planner.plan(start, goal, time_limit=time_limit, seed=seed)
    return {"planner": label, "scene": scene_name, "seed": seed, "goal": list(goal),
            "status": plan.status, "time_s": time.perf_counter() - t0, "pushes": plan.num_pushes,
            "tree_size": plan.tree_size, "first_solution_pushes": plan.first_solution_pushes,
            "first_solution_time_s": None if math.isnan(plan.first_solution_time_s) else plan.first_solution_time_s,
            "cost": plan.cost.to_dict()}


def _median(values) -> float:
    return float(np.median(values)) if len(values) else float("nan")


def summarise(rows, bounds=None):
    """Per (scene, planner): success, times, pushes; with ``bounds`` ({bound_key: bound}) also the
    median of pushes / lower bound."""
    table = {}
    for r in rows:
        key = (r["planner"], "free" if r["scene"] == "free" else r["scene"])
        table.setdefault(key, []).append(r)
    out = []
    for (planner, scene), rs in sorted(table.items(), key=lambda kv: (kv[0][1] != "free", kv[0][1], kv[0][0])):
        solved = [r for r in rs if r["status"] == "exact"]
        times = np.array([r["time_s"] for r in solved]) if solved else np.array([np.nan])
        row = {"scene": scene, "planner": planner, "queries": len(rs), "solved": len(solved),
               "success_rate": len(solved) / len(rs), "median_time_s": float(np.median(times)),
               "p90_time_s": float(np.percentile(times, 90)),
               "mean_pushes": float(np.mean([r["pushes"] for r in solved])) if solved else float("nan"),
               "median_pushes": _median([r["pushes"] for r in solved])}
        first = [r for r in solved if r.get("first_solution_time_s") is not None]
        if first:
            row["median_first_solution_time_s"] = _median([r["first_solution_time_s"] for r in first])
            row["median_first_solution_pushes"] = _median([r["first_solution_pushes"] for r in first])
        if bounds:
            ratios = [r["pushes"] / max(bounds[bound_key(r["scene"], r["seed"], r["goal"])], 1) for r in solved]
            row["median_pushes_over_bound"] = _median(ratios)
            row["median_bound"] = _median([bounds[bound_key(r["scene"], r["seed"], r["goal"])] for r in rs])
        out.append(row)
    return out


def speedups(rows, base="kayser"):
    """Median over queries solved by both of (other planner's time / base planner's time)."""
    by = {(r["planner"], r["scene"], r["seed"], tuple(r["goal"])): r for r in rows}
    res = {}
    for other in sorted({r["planner"] for r in rows} - {base}):
        ratios = []
        for (p, sc, sd, g), r in by.items():
            if p != other or r["status"] != "exact":
                continue
            b = by.get((base, sc, sd, g))
            if b and b["status"] == "exact":
                ratios.append(r["time_s"] / b["time_s"])
        res[other] = {"queries_solved_by_both": len(ratios),
                      "median_speedup": float(np.median(ratios)) if ratios else float("nan")}
    return res


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--planners", default="kayser,rrt,kpiece,est")
    ap.add_argument("--time-limit", type=float, default=10.0)
    ap.add_argument("--free", type=int, default=40)
    ap.add_argument("--per-scene", type=int, default=5)
    ap.add_argument("--model", default="box_uniform")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-shortcut", action="store_true", help="turn off the Kayser planner's plan shortening")
    ap.add_argument("--optimize", default="", help="comma-separated optimizers: adds a kayser+NAME row for each")
    ap.add_argument("--query-seed", type=int, default=0, help="draws the free goals and the planner seeds")
    ap.add_argument("--rows", default=str(RESULTS / "bench_plan_rows.jsonl"),
                    help="rows as they finish (resumable)")
    ap.add_argument("--json", default=str(RESULTS / "bench_plan.json"), help="write the summary here")
    args = ap.parse_args()
    qs = queries(args.free, args.per_scene, args.query_seed)
    labels = [p for p in args.planners.split(",") if p] + [f"kayser+{o}" for o in args.optimize.split(",") if o]
    jobs = [(p, sc, s, g, seed, args.time_limit, args.model, not args.no_shortcut)
            for p in labels for sc, s, g, seed in qs]
    rows_path = Path(args.rows)
    rows_path.parent.mkdir(parents=True, exist_ok=True)
    rows, done = [], set()
    if rows_path.exists():
        for line in rows_path.read_text().splitlines():
            r = json.loads(line)
            if r["planner"] in labels:
                rows.append(r)
                done.add((r["planner"], r["scene"], r["seed"], tuple(r["goal"])))
    todo = [j for j in jobs if (j[0], j[1], j[4], tuple(j[3])) not in done]
    print(f"{len(qs)} queries x {len(labels)} planners, {args.time_limit} s limit; "
          f"{len(todo)} to run", flush=True)
    with mp.get_context("spawn").Pool(args.workers) as pool, open(rows_path, "a") as fh:
        for i, r in enumerate(pool.imap(run_one, todo)):
            rows.append(r)
            fh.write(json.dumps(r) + "\n")
            fh.flush()
            if (i + 1) % 20 == 0:
                print(f"  {i + 1}/{len(todo)}", flush=True)
    from lower_bounds import query_bounds

    bounds = {bound_key(b["scene"], b["seed"], b["goal"]): b["bound"] for b in query_bounds(qs, args.model)}
    summary = summarise(rows, bounds)
    print("| scene | planner | solved | median time (s) | first solution: median time (s), pushes | "
          "median pushes | mean pushes | median lower bound | median pushes / bound |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for s in summary:
        first = (f"{s['median_first_solution_time_s']:.3f}, {s['median_first_solution_pushes']:.0f}"
                 if "median_first_solution_time_s" in s else "-")
        print(f"| {s['scene']} | {s['planner']} | {s['solved']}/{s['queries']} | {s['median_time_s']:.3f} | "
              f"{first} | {s['median_pushes']:.1f} | {s['mean_pushes']:.1f} | {s['median_bound']:.0f} | "
              f"{s['median_pushes_over_bound']:.2f} |")
    sp = speedups(rows)
    for k, v in sp.items():
        print(f"{k}: median time ratio to kayser on {v['queries_solved_by_both']} queries both solved: "
              f"{v['median_speedup']:.1f}x")
    if args.json:
        save(args.json, {"summary": summary, "speedups": sp, "rows_file": str(rows_path.name)})


if __name__ == "__main__":
    main()
