"""The full Push-Net protocol and the obstacle scenes, as in Tables I-III of the Push-Net paper.

Usage (from the repository root):
    python experiments/run_benchmark.py [--trials 20] [--workers 2] [--out experiments/results/bench]

Runs ``pokeplan bench`` for the tasks reposition, reorient and both on every
benchmark object (the shipped models' objects and two centres of mass the box
model has not seen), at Push-Net's tolerance and the tight one, plus the
wall-gap, U-trap and clutter scenes, for the Kayser planner and GRP. The rows
go to OUT/rows.jsonl (an interrupted run resumes) and the tables to
OUT/tables.md; OUT/provenance.json records the command and commit.
"""

from __future__ import annotations

import argparse
import subprocess
import sys

from _results import RESULTS, save


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(RESULTS / "bench"))
    args = ap.parse_args()
    cmd = [sys.executable, "-m", "pokeplan.cli", "bench", "--tasks", "reposition,reorient,both",
           "--policies", "kayser,grp", "--trials", str(args.trials), "--scenes", "wall_gap,u_trap,clutter",
           "--tight", "--seed", str(args.seed), "--workers", str(args.workers), "--out", args.out]
    rc = subprocess.call(cmd)
    if rc == 0:
        save(f"{args.out}/provenance.json", {"pokeplan_command": " ".join(["pokeplan", *cmd[3:]])})
    return rc


if __name__ == "__main__":
    sys.exit(main())
