"""Forward-model speed: predictions per second by batch size on both paths, and fit time.

Usage:
    python experiments/bench_model.py [--model box_uniform] [--data data/box_uniform.sqlite]

Without --data the fit timing is skipped. Numbers are for one process; the
torch path uses torch's default thread count.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from pokeplan.model import ModelConfig, fit, load_model
from pokeplan.objects import PushBounds, load_object
from _results import RESULTS, save  # noqa: E402 (experiments/ is the script's folder)


def rate(fn, f, min_seconds=0.5):
    fn(f)  # warm up
    n, t0 = 0, time.perf_counter()
    while True:
        fn(f)
        n += 1
        dt = time.perf_counter() - t0
        if dt > min_seconds:
            return n * len(f) / dt, dt / n


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="box_uniform")
    ap.add_argument("--data", default=None, help="dataset for the 3000-sample fit timing")
    ap.add_argument("--out", default=str(RESULTS / "model_inference.json"), help="results JSON")
    args = ap.parse_args()
    out = {"model": args.model, "batches": []}
    model = load_model(args.model)
    spec = load_object(model.object_name)
    rng = np.random.default_rng(0)
    print(f"model {args.model}: {'x'.join(map(str, model.config.hidden))} {model.config.activation}")
    print(f"{'batch':>7s} {'numpy pred/s':>14s} {'numpy us/call':>14s} {'torch pred/s':>14s} {'torch us/call':>14s}")
    for n in (1, 32, 1000, 100_000):
        f = spec.features(PushBounds().sample(rng, n))
        r_np, t_np = rate(model.predict, f)
        r_t, t_t = rate(model.predict_torch, f)
        print(f"{n:7d} {r_np:14,.0f} {t_np * 1e6:14.1f} {r_t:14,.0f} {t_t * 1e6:14.1f}")
        out["batches"].append({"batch": n, "numpy_predictions_per_s": r_np, "numpy_us_per_call": t_np * 1e6,
                               "torch_predictions_per_s": r_t, "torch_us_per_call": t_t * 1e6})
    if args.data:
        from pokeplan.dataset import Dataset

        with Dataset.open(args.data) as ds:
            a = ds.arrays()
        n = min(3000, len(a["features"]))
        t0 = time.perf_counter()
        r = fit(a["features"][:n], a["displacement"][:n], ModelConfig(), seed=0)
        dt = time.perf_counter() - t0
        print(f"fit 1x100 on {n} samples: {dt:.1f} s ({r.best_epoch + 1} epochs to the best, "
              f"{len(r.val_loss)} run)")
        out["fit_1x100"] = {"samples": n, "seconds": dt, "epochs_run": len(r.val_loss)}
    save(args.out, out)


if __name__ == "__main__":
    main()
