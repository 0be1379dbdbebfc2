"""Pushes of optimised plans against the optimiser's budget of extension attempts, on a free table.

Usage (from the repository root):
    python experiments/bench_optimize_budget.py [--model data/protocol_models/pn_ellipse_10.safetensors]
        [--goals 12] [--goal-seed 5] [--budgets 0,50,150,400,1000]
        [--out experiments/results/optimize_budget.json]

Random goals (x, y ~ U(-0.3, 0.3) m, θ ~ U(-π, π); a seed of its own, not the benchmark's) from the
origin, planned into (2 cm, π) (re-positioning) and (2 cm, 0.1 rad) (both), planner seed k for goal
k; budget 0 is the first solution (shortened). Reports mean pushes and mean planning seconds per
budget: the budget the Push-Net protocol's optimising policy runs with was chosen here.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import save  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="data/protocol_models/pn_ellipse_10.safetensors")
    ap.add_argument("--goals", type=int, default=12)
    ap.add_argument("--goal-seed", type=int, default=5)
    ap.add_argument("--budgets", default="0,50,150,400,1000")
    ap.add_argument("--out", default="experiments/results/optimize_budget.json")
    args = ap.parse_args()
    from pokeplan.model import load_model
    from pokeplan.planner import Planner

    fm = load_model(args.model)
    rng = np.random.default_rng(args.goal_seed)
    goals = [(rng.uniform(-.3, .3), rng.uniform(-.3, .3), rng.uniform(-math.pi, math.pi)) for _ in range(args.goals)]
    rows = []
    for name, tol in (("reposition", (0.02, math.pi)), ("both", (0.02, 0.1))):
        for budget in map(int, args.budgets.split(",")):
            planner = Planner(fm, None, position_tolerance=tol[0], orientation_tolerance=tol[1],
                              optimize_iterations=budget or None)
            pushes, seconds = [], []
            for k, g in enumerate(goals):
                t0 = time.perf_counter()
                plan = planner.plan((0, 0, 0), g, time_limit=5.0, seed=k, optimize=bool(budget))
                seconds.append(time.perf_counter() - t0)
                pushes.append(plan.num_pushes)
            rows.append({"goal_region": name, "budget": budget, "mean_pushes": float(np.mean(pushes)),
                         "mean_seconds": float(np.mean(seconds)), "pushes": pushes})
            print(f"{name:10s} budget {budget:5d}: {rows[-1]['mean_pushes']:.2f} pushes, "
                  f"{rows[-1]['mean_seconds']:.3f} s a plan", flush=True)
    save(args.out, {"model": args.model, "goals": args.goals, "goal_seed": args.goal_seed, "rows": rows})


if __name__ == "__main__":
    main()
