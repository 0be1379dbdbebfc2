"""The physics model's speed and integration accuracy, beside the network's speed.

Usage (from the repository root):
    python experiments/bench_physics.py [--object box_uniform] [--pushes 500] [--seed 0]
        [--out experiments/results/physics_model.json]

Speed: microseconds per ``predict`` call for batches of 1, 32 and 1000 random pushes (best of 5
timeit repeats), for the quasi-static model (default parameters, 8 substeps) and the shipped
network of the object. Accuracy: the relative error |pred(steps) - pred(512)| / |pred(512)|
(translation and angle together, meters plus radians) over ``--pushes`` random pushes, median,
95th percentile and maximum, for 4, 8, 16 and 32 substeps.
"""

from __future__ import annotations

import argparse
import sys
import timeit
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import save  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--object", default="box_uniform")
    ap.add_argument("--pushes", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="experiments/results/physics_model.json")
    args = ap.parse_args()
    from pokeplan.model import load_model
    from pokeplan.objects import PushBounds, load_object
    from pokeplan.physics import QuasiStaticModel

    spec = load_object(args.object)
    rng = np.random.default_rng(args.seed)
    f = spec.features(PushBounds().sample(rng, max(args.pushes, 1000)))
    phys, net = QuasiStaticModel.from_spec(spec), load_model(args.object)
    speed = {}
    for n in (1, 32, 1000):
        for name, m in (("physics", phys), ("network", net)):
            t = min(timeit.repeat(lambda: m.predict(f[:n]), number=20, repeat=5)) / 20
            speed[f"{name}|{n}"] = t * 1e6
            print(f"{name:8s} batch {n:5d}: {t * 1e6:9.1f} us/call", flush=True)
    ref = QuasiStaticModel.from_spec(spec, steps=512).predict(f[:args.pushes])
    size = np.hypot(ref[:, 0], ref[:, 1]) + np.abs(ref[:, 2])
    accuracy = {}
    for steps in (4, 8, 16, 32):
        p = QuasiStaticModel.from_spec(spec, steps=steps).predict(f[:args.pushes])
        err = (np.hypot(*(p[:, :2] - ref[:, :2]).T) + np.abs(p[:, 2] - ref[:, 2])) / np.maximum(size, 1e-9)
        accuracy[steps] = {"median": float(np.median(err)), "p95": float(np.percentile(err, 95)),
                           "max": float(err.max())}
        print(f"steps {steps:3d}: relative error median {accuracy[steps]['median']:.2e}, 95 % "
              f"{accuracy[steps]['p95']:.2e}, max {accuracy[steps]['max']:.2e}", flush=True)
    save(args.out, {"object": args.object, "us_per_call": speed, "integration_error_vs_512_steps": accuracy})


if __name__ == "__main__":
    main()
