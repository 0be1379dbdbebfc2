"""Active vs random exploration: throughput, refit waits, and the held-out error of a model trained on each.

Usage:
    python experiments/bench_active.py [--object box_uniform] [--samples 300] [--test 500] [--seed 0]
        [--active residual] [--fit-kind residual] [--members 5]

Explores ``--samples`` pushes at random and ``--samples`` pushes actively (both with
``--seed``, one worker, into temporary SQLite files), explores ``--test`` random
pushes with seed ``--seed + 1`` as the held-out set, trains a ``--fit-kind`` model
(the default ModelConfig, ``--members`` networks) on each exploration and scores it
on the held-out set (mean translation error in mm, mean angle error in rad). One
seed: a single draw, not a distribution.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from pokeplan.active import ActiveOptions
from pokeplan.composite import fit_model
from pokeplan.dataset import Dataset
from pokeplan.explore import explore
from pokeplan.model import se2_errors
from pokeplan.objects import load_object
from _results import RESULTS, save  # noqa: E402 (experiments/ is the script's folder)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--object", default="box_uniform")
    ap.add_argument("--samples", type=int, default=300)
    ap.add_argument("--test", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--active", default="residual", help="--active of the active run (a kind)")
    ap.add_argument("--fit-kind", default="residual")
    ap.add_argument("--members", type=int, default=5)
    ap.add_argument("--refit-every", type=int, default=100)
    ap.add_argument("--out", default=str(RESULTS / "active_exploration.json"), help="results JSON")
    args = ap.parse_args()
    spec = load_object(args.object)
    out = {"object": spec.name, "samples": args.samples, "test": args.test, "seed": args.seed,
           "active": args.active, "fit_kind": args.fit_kind, "members": args.members, "runs": {}}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        test = explore(spec, args.test, tmp / "test.sqlite", seed=args.seed + 1, workers=1)
        with Dataset.open(tmp / "test.sqlite") as ds:
            t = ds.arrays()
        print(f"held-out: {test.written} random pushes, seed {args.seed + 1}")
        for name, active in (("random", None),
                             ("active", ActiveOptions(args.active, refit_every=args.refit_every,
                                                      members=args.members))):
            s = explore(spec, args.samples, tmp / f"{name}.sqlite", seed=args.seed, workers=1, active=active)
            with Dataset.open(tmp / f"{name}.sqlite") as ds:
                a = ds.arrays()
            r = fit_model(a["features"], a["displacement"], args.fit_kind, spec, seed=args.seed,
                          members=args.members)
            e_t, e_a = se2_errors(r.model.predict(t["features"]), t["displacement"])
            row = {"pushes_per_s": s.pushes_per_second, "seconds": s.seconds, "skipped": s.skipped,
                   "rules": s.rules, "refits": s.refits, "refit_wait_s": s.refit_wait_seconds,
                   "pushes_per_s_without_waits": (s.written + s.skipped) / (s.seconds - s.refit_wait_seconds),
                   "mean_push_distance_m": float(a["features"][:, 4].mean()),
                   "mean_abs_beta_rad": float(np.abs(a["features"][:, 3]).mean()),
                   "held_out_translation_mm": float(e_t.mean() * 1000), "held_out_angle_rad": float(e_a.mean()),
                   "held_out_translation_mm_median": float(np.median(e_t) * 1000),
                   "held_out_angle_rad_median": float(np.median(e_a)), "fit_seconds": r.seconds}
            out["runs"][name] = row
            print(f"{name:7s} {row['pushes_per_s']:6.1f} pushes/s ({row['pushes_per_s_without_waits']:.1f} without "
                  f"the {row['refit_wait_s']:.2f} s of refit waits, {s.refits} refits), rules {s.rules}; "
                  f"{args.fit_kind} x{args.members} on it: held-out {row['held_out_translation_mm']:.2f} mm / "
                  f"{row['held_out_angle_rad']:.4f} rad (median {row['held_out_translation_mm_median']:.2f} mm / "
                  f"{row['held_out_angle_rad_median']:.4f} rad)")
    save(args.out, out)


if __name__ == "__main__":
    main()
