"""Lower bounds on the pushes each planner-benchmark query needs (pokeplan.bounds).

Usage:
    python experiments/lower_bounds.py [--free 40] [--per-scene 5] [--model box_uniform]
        [--query-seed 0] [--json results/lower_bounds.json]

The queries are bench_plan.py's (the same seeds): ``--free`` goals on the empty table and
``--per-scene`` planner seeds in each obstacle scene. For each one the bound is the fewest
pushes K whose mean demand ((geodesic path of the object's inscribed disc - position
tolerance) / K, (turn - orientation tolerance) / K) lies within the convex hull of what one
push achieves under the model (at least the two ceilings path / reach and turn / turn reach),
with the planner's default tolerances and its obstacle margin. The JSON also records how
stable the model's refined one-push maxima are across sample counts and seeds, the evidence
for PushReach's 1 % margin. Prints a table per scene; bench_plan rows can be
matched to these with :func:`bound_key` to report pushes / lower bound.
"""

from __future__ import annotations

import argparse
import math

import numpy as np
from _results import RESULTS, save  # noqa: E402 (experiments/ is the script's folder)


def bound_key(scene: str, seed: int, goal) -> str:
    """The key that matches a bench_plan row (scene, seed, goal) to its bound row."""
    return f"{scene}|{int(seed)}|" + ",".join(f"{round(float(v), 6) + 0.0:.6f}" for v in goal)


def _json_number(v):
    return None if isinstance(v, float) and not math.isfinite(v) else v


def query_bounds(qs, model="box_uniform") -> list[dict]:
    """One row per query of ``qs`` ((scene, start, goal, seed) as bench_plan.queries gives them),
    in the same order: scene, seed, start, goal, key and push_lower_bound's fields (``bound``
    and the path are ``math.inf`` where the scene does not connect start and goal)."""
    from pokeplan.bounds import PushReach, push_lower_bound
    from pokeplan.model import load_model
    from pokeplan.objects import ObjectSpec
    from pokeplan.planner import PlannerOptions
    from pokeplan.scene import load_scene

    m = load_model(model)
    spec = ObjectSpec.from_dict(m.object_spec)
    opts = PlannerOptions()
    reach = PushReach.of_model(m, spec, opts.bounds)
    scenes = {}
    rows = []
    for scene_name, start, goal, seed in qs:
        if scene_name not in scenes:
            scenes[scene_name] = load_scene(None if scene_name == "free" else scene_name)
        b = push_lower_bound(scenes[scene_name], spec, start, goal, reach, opts.position_tolerance,
                             opts.orientation_tolerance, margin=opts.obstacle_margin)
        rows.append({"scene": scene_name, "seed": int(seed), "start": [float(v) for v in start],
                     "goal": [float(v) for v in goal], "key": bound_key(scene_name, seed, goal),
                     **b})
    return rows


def reach_stability(models=("box_uniform", "box_biased", "triangle", "hexagon")) -> dict:
    """The refined one-push maxima (margin 1) of each shipped model for several sample counts and
    seeds: how far a sampled maximum moves, the evidence for PushReach's margin."""
    from pokeplan.bounds import PushReach
    from pokeplan.model import load_model
    from pokeplan.objects import ObjectSpec, PushBounds

    out = {}
    for name in models:
        m = load_model(name)
        spec = ObjectSpec.from_dict(m.object_spec)
        runs = [PushReach.of_model(m, spec, PushBounds(), samples=n, seed=seed, margin=1.0)
                for n, seed in ((2000, 0), (20000, 0), (20000, 1), (200000, 2))]
        t = [r.translation for r in runs]
        w = [r.rotation for r in runs]
        out[name] = {"samples_and_seeds": [[2000, 0], [20000, 0], [20000, 1], [200000, 2]],
                     "translation_m": t, "rotation_rad": w,
                     "relative_spread": max((max(t) - min(t)) / max(t), (max(w) - min(w)) / max(w))}
    return out


def summarise(rows) -> dict:
    out = {}
    for scene in dict.fromkeys(r["scene"] for r in rows):
        rs = [r for r in rows if r["scene"] == scene]
        bounds = np.array([r["bound"] for r in rs], float)
        paths = np.array([r["path_length_m"] for r in rs], float)
        out[scene] = {"queries": len(rs), "median_bound": float(np.median(bounds)),
                      "min_bound": float(bounds.min()), "max_bound": float(bounds.max()),
                      "median_path_length_m": float(np.median(paths)),
                      "median_translation_pushes": float(np.median([r["translation_pushes"] for r in rs])),
                      "median_rotation_pushes": float(np.median([r["rotation_pushes"] for r in rs])),
                      "queries_where_the_joint_bound_is_higher": int(sum(
                          r["joint_pushes"] > max(r["translation_pushes"], r["rotation_pushes"]) for r in rs)),
                      "euclidean_fallbacks": sum(r["path_metric"] == "euclidean" for r in rs),
                      "unreachable": int(np.sum(~np.isfinite(bounds)))}
    return {k: {kk: _json_number(vv) for kk, vv in v.items()} for k, v in out.items()}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--free", type=int, default=40)
    ap.add_argument("--per-scene", type=int, default=5)
    ap.add_argument("--model", default="box_uniform")
    ap.add_argument("--query-seed", type=int, default=0, help="bench_plan's query seed")
    ap.add_argument("--json", default=str(RESULTS / "lower_bounds.json"), help="write rows and summary here")
    args = ap.parse_args()
    from bench_plan import queries  # here, not at the top: bench_plan imports this module

    qs = queries(args.free, args.per_scene, args.query_seed)
    rows = query_bounds(qs, args.model)
    summary = summarise(rows)
    r0 = rows[0]
    print(f"{len(rows)} queries, model {args.model}: one push moves the centre at most "
          f"{r0['reach_translation_m'] * 100:.2f} cm and turns it at most {r0['reach_rotation_rad']:.3f} rad; "
          f"inscribed radius {r0['inscribed_radius_m'] * 100:.1f} cm")
    print("| scene | queries | median bound | min | max | median path (m) | median translation / rotation pushes |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for scene, s in summary.items():
        print(f"| {scene} | {s['queries']} | {s['median_bound']:g} | {s['min_bound']:g} | {s['max_bound']:g} | "
              f"{s['median_path_length_m']:.3f} | {s['median_translation_pushes']:g} / "
              f"{s['median_rotation_pushes']:g} |")
    if args.json:
        from pokeplan.planner import PlannerOptions

        o = PlannerOptions()
        rows = [{k: _json_number(v) for k, v in r.items()} for r in rows]  # JSON has no inf: None
        save(args.json, {"rows": rows, "summary": summary, "reach_stability": reach_stability(),
                         "settings": {"model": args.model, "reach_translation_m": r0["reach_translation_m"],
                                      "reach_rotation_rad": r0["reach_rotation_rad"],
                                      "position_tolerance_m": o.position_tolerance,
                                      "orientation_tolerance_rad": o.orientation_tolerance,
                                      "obstacle_margin_m": o.obstacle_margin}})


if __name__ == "__main__":
    main()
