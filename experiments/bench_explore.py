"""Exploration throughput: pushes per second for one worker and for 1 and 2 processes.

Usage:
    python experiments/bench_explore.py [--object box_uniform] [--samples 600] [--friction-model cone]
        [--solver-iterations N]

"per worker" runs the exploration loop in this process (no dataset writes);
"N workers" runs ``pokeplan.explore.explore`` end to end into a temporary
SQLite file, process start-up included.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from pokeplan.explore import ExploreConfig, explore, explore_worker
from pokeplan.objects import load_object
from pokeplan.worlds import WorldConfig
from _results import RESULTS, save  # noqa: E402 (experiments/ is the script's folder)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--object", default="box_uniform")
    ap.add_argument("--samples", type=int, default=600)
    ap.add_argument("--friction-model", default=WorldConfig.friction_model)
    ap.add_argument("--solver-iterations", type=int, default=WorldConfig.solver_iterations)
    ap.add_argument("--out", default=str(RESULTS / "explore_throughput.json"), help="results JSON")
    args = ap.parse_args()
    spec = load_object(args.object)
    world = WorldConfig(friction_model=args.friction_model, solver_iterations=args.solver_iterations)
    config = dataclasses.replace(ExploreConfig(), world=world)
    print(f"object {spec.name}, friction {world.friction_model}, {world.solver_iterations} solver iterations, "
          f"push speed {world.push_speed} m/s, time step {world.time_step:.5f} s")

    t0 = time.perf_counter()
    n = sum(ev.kind in ("sample", "skipped") for ev in
            explore_worker(spec, args.samples, np.random.SeedSequence(0), 0, config))
    rate1 = n / (time.perf_counter() - t0)
    print(f"per worker (in process):  {rate1:6.1f} pushes/s")
    rates = {}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as tmp:
            s = explore(spec, args.samples * workers, Path(tmp) / "d.sqlite", seed=0, workers=workers,
                        config=config)
        rates[workers] = s.pushes_per_second
        print(f"{workers} worker(s), end to end: {s.pushes_per_second:6.1f} pushes/s "
              f"({s.written} samples in {s.seconds:.1f} s)")
    print(f"speed-up with 2 workers: {rates[2] / rates[1]:.2f}x")
    save(args.out, {"object": spec.name, "samples": args.samples, "friction_model": world.friction_model,
                    "solver_iterations": world.solver_iterations, "per_worker_pushes_per_s": rate1,
                    "end_to_end_pushes_per_s": {str(k): v for k, v in rates.items()},
                    "speedup_2_workers": rates[2] / rates[1]})


if __name__ == "__main__":
    main()
