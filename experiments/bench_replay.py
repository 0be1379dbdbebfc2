"""How long an adapter takes to learn an object's memory before a run's first plan.

Usage (from the repository root):
    python experiments/bench_replay.py [--pushes 30] [--repeats 5] [--seed 0]
        [--out experiments/results/bench_replay.json]

``--pushes`` seeded random pushes of box_corner (features of box_uniform's footprint, displacements
predicted by box_com at box_corner's centre of mass plus 3 mm / 0.03 rad of seeded noise: only their
number matters for the time) are replayed (:meth:`pokeplan.adapt.OnlineAdapter.replay`, default
options) into a fresh adapter of box_com (method ``latent``) and of the uniform box's network
(``auto``), ``--repeats`` times each after one warm-up; then one more push is learned (``update``), the
cost of every push of a run once the window is full. The JSON gives the median, minimum and maximum
seconds of each.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import save  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pushes", type=int, default=30)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="experiments/results/bench_replay.json")
    args = ap.parse_args()
    if not (1 <= args.pushes <= 1000 and 1 <= args.repeats <= 100):
        raise SystemExit("--pushes must lie in 1..1000 and --repeats in 1..100")
    from pokeplan.adapt import OnlineAdapter
    from pokeplan.model import load_model
    from pokeplan.objects import load_object

    spec = load_object("box_uniform")
    com = np.asarray(load_object("box_corner").com_offset, float)
    rng = np.random.default_rng(args.seed)
    n = args.pushes + 1
    controls = np.column_stack([rng.uniform(0, 1, n), rng.uniform(-0.5, 0.5, n), rng.uniform(0.02, 0.07, n)])
    feats = spec.features(controls)
    disp = load_model("box_com").at(com).predict(feats) + rng.normal(0, 1, (n, 3)) * (0.003, 0.003, 0.03)
    out = {}
    for name in ("box_com", "box_uniform"):
        model = load_model(name)
        replay, update = [], []
        for k in range(args.repeats + 1):
            a = OnlineAdapter(model)
            t0 = time.perf_counter()
            a.replay(feats[:-1], disp[:-1])
            t1 = time.perf_counter()
            a.update(feats[-1], disp[-1])
            t2 = time.perf_counter()
            if k:  # the first is a warm-up
                replay.append(t1 - t0)
                update.append(t2 - t1)
        out[name] = {"method": a.method, "pushes": args.pushes,
                     **{f"{what}_s": {"median": float(np.median(v)), "min": float(np.min(v)), "max": float(np.max(v))}
                        for what, v in (("replay", replay), ("next_update", update))}}
        print(f"{name:12s} ({a.method}): replay of {args.pushes} pushes {np.median(replay):.3f} s, "
              f"the next push {np.median(update):.3f} s (medians of {args.repeats})")
    save(args.out, out)


if __name__ == "__main__":
    main()
