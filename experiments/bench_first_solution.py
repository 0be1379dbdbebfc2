"""The fast path: planning time of the Kayser planner's first solution (with its shortening),
the plan the executor makes when it replans in a hurry.

Usage:
    python experiments/bench_first_solution.py [--free 20] [--per-scene 3] [--json FILE]

Plans bench_plan.py's queries (query seed 0) with the default options (no optimiser), one after
another in this process, and prints the total and per-scene planning time and the pushes.
Compare two checkouts by running it with each on PYTHONPATH, e.g. against an older commit
(``git worktree add /tmp/old COMMIT``)::

    PYTHONPATH=/tmp/old python experiments/bench_first_solution.py
    PYTHONPATH=. python experiments/bench_first_solution.py
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(1, str(Path(__file__).resolve().parent))  # bench_plan, after PYTHONPATH's pokeplan


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--free", type=int, default=20)
    ap.add_argument("--per-scene", type=int, default=3)
    ap.add_argument("--json", default=None, help="also write the figures here")
    args = ap.parse_args()
    from bench_plan import queries

    import pokeplan.planner as planner_module
    from pokeplan.planner import Planner
    from pokeplan.scene import load_scene

    planners = {}
    per_scene = {}
    for scene, start, goal, seed in queries(args.free, args.per_scene):
        if scene not in planners:
            planners[scene] = Planner("box_uniform", None if scene == "free" else load_scene(scene))
        t0 = time.perf_counter()
        plan = planners[scene].plan(start, goal, time_limit=30.0, seed=seed)
        dt = time.perf_counter() - t0
        s = per_scene.setdefault(scene, {"time_s": 0.0, "pushes": 0, "solved": 0, "queries": 0})
        s["time_s"] += dt
        s["pushes"] += plan.num_pushes
        s["solved"] += plan.success
        s["queries"] += 1
    total = sum(s["time_s"] for s in per_scene.values())
    out = {"code": str(Path(planner_module.__file__).resolve().parent.parent), "total_time_s": total,
           "per_scene": per_scene}
    print(json.dumps(out))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
