"""Closed loop in the obstacle scenes: executed pushes against the first plan's own count.

Usage (from the repository root):
    python experiments/closed_loop_scenes.py [--trials 10] [--policies kayser,kayser_opt,kayser_opt_all]
        [--workers 2] [--seed 0] [--out experiments/results/closed_loop_scenes]

Runs ``pokeplan bench --scenes wall_gap,u_trap,clutter`` (the planner benchmark's queries,
planner seeds = trial index, box_uniform, PyBullet) for the given policies: ``kayser``
(first solutions), ``kayser_opt`` (the first plan optimised for 2 s, replans fast) and
``kayser_opt_all`` (every plan optimised). Writes OUT/rows.jsonl (resumable) and OUT/summary.json
with, per scene and policy, the success rate, the median executed pushes, the median pushes of
the first plan, the median of their ratio (executed / planned) and the median replans.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from _results import RESULTS, save


def summarise(rows) -> list[dict]:
    out = []
    for key in sorted({(r["task"], r["policy"]) for r in rows}):
        rs = [r for r in rows if (r["task"], r["policy"]) == key]
        ok = [r for r in rs if r["success"]]
        planned = [r for r in ok if r.get("planned_pushes")]
        out.append({"scene": key[0].split(":", 1)[1], "policy": key[1], "trials": len(rs),
                    "success_rate": len(ok) / len(rs),
                    "median_pushes": float(np.median([r["pushes"] for r in ok])) if ok else None,
                    "median_first_plan_pushes": float(np.median([r["planned_pushes"] for r in planned]))
                    if planned else None,
                    "median_executed_over_planned": float(np.median([r["pushes"] / r["planned_pushes"]
                                                                     for r in planned])) if planned else None,
                    "median_replans": float(np.median([r["replans"] for r in ok])) if ok else None,
                    "median_time_s": float(np.median([r["time_s"] for r in ok])) if ok else None})
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--policies", default="kayser,kayser_opt,kayser_opt_all")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(RESULTS / "closed_loop_scenes"))
    args = ap.parse_args()
    cmd = [sys.executable, "-m", "pokeplan.cli", "bench", "--tasks", "", "--scenes", "wall_gap,u_trap,clutter",
           "--policies", args.policies, "--trials", str(args.trials), "--seed", str(args.seed), "--workers",
           str(args.workers), "--out", args.out, "--no-adapt"]
    rc = subprocess.call(cmd)
    if rc not in (0, 3):
        return rc
    rows = [json.loads(line) for line in (Path(args.out) / "rows.jsonl").read_text().splitlines() if line.strip()]
    summary = summarise(rows)
    print("| scene | policy | success | median pushes | median first-plan pushes | median executed / planned | "
          "median replans |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for s in summary:
        print(f"| {s['scene']} | {s['policy']} | {s['success_rate']:.0%} | {s['median_pushes']} | "
              f"{s['median_first_plan_pushes']} | {s['median_executed_over_planned']:.2f} | {s['median_replans']} |")
    save(f"{args.out}/summary.json", {"summary": summary, "pokeplan_command": " ".join(["pokeplan", *cmd[3:]])})
    return 0


if __name__ == "__main__":
    sys.exit(main())
