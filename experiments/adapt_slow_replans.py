"""Why some replans with adaptation take the whole time limit: the slowest runs of a bench_adapt.py result, rerun.

Usage (from the repository root):
    python experiments/adapt_slow_replans.py experiments/results/bench_track_time.json \
        [--object box_corner] [--method auto+predict+track] [--runs 3] [--out experiments/results/adapt_slow_replans.json]

Takes the ``--runs`` runs of ``--method`` on ``--object`` that spent the most time planning (box_uniform's
network; seed and queries as ``bench_adapt.py --seed`` made them, read from the result's command), reruns
each (the same run: planning is seeded) and records every plan call: its time, status and pushes, which
correction the adaptation had chosen (``auto``: none, physics or last_layer) and its one-step errors so far
(``auto``'s scores: the sums of one-step SE(2) errors it chose by when this was made, its negative log
predictive densities since it weighs the correction, 2026-12-17; then also the correction's weight),
and the spread of the rotation the planning model predicts over 4000 random pushes (quantiles 5/50/95 %,
the fraction turning clockwise by more than 0.1 rad), beside the same for box_com told the object's true
centre of mass (a model that is about right).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import load_results, save  # noqa: E402


def rotation_spread(model, features) -> dict:
    d = model.predict(features)[:, 2]
    return {"quantiles_5_50_95": [round(float(v), 3) for v in np.quantile(d, [0.05, 0.5, 0.95])],
            "clockwise_over_0.1": round(float(np.mean(d < -0.1)), 3)}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("result")
    ap.add_argument("--object", default="box_corner")
    ap.add_argument("--method", default="auto+predict+track")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--out", default="experiments/results/adapt_slow_replans.json")
    args = ap.parse_args()
    data = load_results(args.result)
    from bench_adapt import fresh_boxes, parse_variant

    prov = json.loads(Path(args.result).read_text())["provenance"]["command"].split()
    seed = int(prov[prov.index("--seed") + 1]) if "--seed" in prov else 0
    fresh = int(prov[prov.index("--fresh-centres") + 1]) if "--fresh-centres" in prov else 0
    rows = [r for r in data["rows"] if r["object"] == args.object and r["method"] == args.method]
    if not rows:
        raise SystemExit(f"error: {args.result} has no runs of {args.method} on {args.object}")
    rows.sort(key=lambda r: -r["plan_time_per_call_s"] * r["plan_calls"])
    from pokeplan import adapt as A
    from pokeplan import planner as P
    from pokeplan.adapt import with_centre_of_mass
    from pokeplan.bench import TOLERANCES, _planner_tolerance, make_trials, simulate_run
    from pokeplan.execute import ExecutionOptions
    from pokeplan.model import load_model
    from pokeplan.objects import PushBounds, load_object

    boxes = {b.name: b for b in fresh_boxes(fresh, seed)}
    obj = boxes.get(args.object, args.object)
    spec = obj if not isinstance(obj, str) else load_object(obj)
    features = spec.features(PushBounds().sample(np.random.default_rng(0), 4000))
    truth = rotation_spread(with_centre_of_mass(load_model("box_com"), spec.com_offset), features)
    method, suffixes, _ = parse_variant(args.method)
    opts = ExecutionOptions(max_pushes=25, adapt=True, adapt_options=A.AdaptOptions(method=method),
                            replan="prediction" if "predict" in suffixes else "deviation", track="track" in suffixes)
    trials = make_trials(["both"], ["box_uniform"], max(r["seed"] for r in rows) + 1, seed=seed)
    state: dict = {}
    calls: list = []
    select = A.OnlineAdapter._select

    def logged_select(self, f, y):
        out = select(self, f, y)
        state.update(chosen=self.chosen, scores={k: round(float(v), 4) for k, v in self._scores.items()},
                     weight=getattr(self, "weight", None))
        return out

    plan = P.Planner.plan

    def logged_plan(self, start, goal, **kw):
        t0 = time.perf_counter()
        p = plan(self, start, goal, **kw)
        calls.append({"time_s": round(time.perf_counter() - t0, 3), "status": p.status, "pushes": p.num_pushes,
                      "chosen": state.get("chosen", "none"), "one_step_errors": state.get("scores"),
                      "weight": state.get("weight"),
                      "rotation": rotation_spread(self.model, features)})
        return p

    A.OnlineAdapter._select, P.Planner.plan = logged_select, logged_plan
    out = {"source": args.result, "object": args.object, "method": args.method, "true_centre_rotation": truth,
           "runs": []}
    tol = TOLERANCES["pushnet"]
    for r in rows[:args.runs]:
        t = trials[r["seed"]]
        state.clear()
        calls.clear()
        rec = simulate_run(t.goal, t.start, obj, "box_uniform", None, "kayser", "both", seed=t.index,
                           success_tolerance=tol, plan_tolerance=_planner_tolerance("both", tol), options=opts)
        out["runs"].append({"seed": r["seed"], "pushes": rec.num_pushes, "replans": rec.num_replans,
                            "same_as_result": (rec.num_pushes, rec.num_replans) == (r["pushes"], r["replans"]),
                            "calls": list(calls)})
        print(f"seed {r['seed']}: {rec.num_pushes} pushes, {rec.num_replans} replans")
        for c in calls:
            print(f"  {c['time_s']:6.2f} s {c['status']:11s} {c['pushes']:3d} pushes, chosen {c['chosen']:10s} "
                  f"rotation {c['rotation']}")
    print(f"box_com at the true centre: rotation {truth}")
    save(args.out, out)


if __name__ == "__main__":
    main()
