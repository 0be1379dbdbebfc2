"""Held-out error against the number of training pushes, for each kind of model.

Usage (from the repository root):
    python experiments/learning_curve.py [--object box_uniform] [--sizes 50,100,200,400,800,1600,3000]
        [--seeds 0,1,2] [--kinds mlp,physics,residual,residual5,active_residual,residual_sym] [--active-max 800]
        [--test-samples 1000] [--merge]
        [--out experiments/results/learning_curve.json] [--plot experiments/results/learning_curve.png]

For every seed, one random exploration of ``max(sizes)`` pushes in PyBullet (``data/curve/OBJECT_sSEED.sqlite``,
resumed when it exists); a model of each kind is trained on its first N pushes (what a robot has
after N pushes), with the usual 70/15/15 split of those N. ``active_residual`` explores actively
instead (``pokeplan explore --active residual``: 50 random pushes, then the push a residual
ensemble disagrees on most, refitted every 100; ``data/curve/OBJECT_active_sSEED.sqlite``) up to
``--active-max`` pushes and fits the residual model on its first N; ``residual5`` is the residual
model with an ensemble of 5 networks (bootstrap resamples), also up to ``--active-max``;
``residual_sym`` is the residual model trained also on the images of its training pushes under the
object's symmetries (``pokeplan fit --symmetric``, :mod:`pokeplan.symmetry`). ``--merge`` keeps the
rows of the other kinds already in ``--out`` (and their provenance under ``earlier_runs``). Every point is scored on the same
held-out set of fresh pushes (``--test-samples`` from an exploration with seed 1000), never seen
in training. The JSON holds every (kind, N, seed) score and the mean and spread over seeds; the
plot shows the mean with the min-max band.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import save  # noqa: E402


def _explored(spec, n, seed, folder, active: bool = False):
    from pokeplan.active import ActiveOptions
    from pokeplan.dataset import Dataset
    from pokeplan.explore import explore

    path = Path(folder) / f"{spec.name}{'_active' if active else ''}_s{seed}.sqlite"
    explore(spec, n, path, seed=seed, workers=1, active=ActiveOptions(model="residual") if active else None)
    with Dataset.open(path) as ds:
        a = ds.arrays()
    return a["features"][:n], a["displacement"][:n]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--object", default="box_uniform")
    ap.add_argument("--sizes", default="50,100,200,400,800,1600,3000")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--kinds", default="mlp,physics,residual,residual5,active_residual,residual_sym")
    ap.add_argument("--merge", action="store_true", help="keep the other kinds' rows already in --out")
    ap.add_argument("--active-max", type=int, default=800)
    ap.add_argument("--test-samples", type=int, default=1000)
    ap.add_argument("--data-dir", default="data/curve")
    ap.add_argument("--out", default="experiments/results/learning_curve.json")
    ap.add_argument("--plot", default="experiments/results/learning_curve.png")
    args = ap.parse_args()
    old = None
    if args.merge and Path(args.out).is_file():  # checked before any work: the rows must be of this object
        import json

        old = json.loads(Path(args.out).read_text())
        if old["results"].get("object") != args.object or old["results"].get("test_samples") != args.test_samples:
            raise SystemExit(f"--merge: {args.out} holds {old['results'].get('object')} scored on "
                             f"{old['results'].get('test_samples')} pushes, not {args.object} on {args.test_samples}")
    from pokeplan.composite import fit_model
    from pokeplan.model import Metrics, ModelConfig
    from pokeplan.objects import load_object

    spec = load_object(args.object)
    sizes = [int(s) for s in args.sizes.split(",")]
    seeds = [int(s) for s in args.seeds.split(",")]
    kinds = args.kinds.split(",")
    Path(args.data_dir).mkdir(parents=True, exist_ok=True)
    f_test, y_test = _explored(spec, args.test_samples, 1000, args.data_dir)
    rows = []
    for seed in seeds:
        f_all, y_all = _explored(spec, max(sizes), seed, args.data_dir)
        if "active_residual" in kinds:
            active_sizes = [n for n in sizes if n <= args.active_max]
            f_act, y_act = _explored(spec, max(active_sizes), seed, args.data_dir, active=True)
        for n in sizes:
            for kind in kinds:
                if kind in ("active_residual", "residual5") and n > args.active_max:
                    continue
                f, y = (f_act, y_act) if kind == "active_residual" else (f_all, y_all)
                t0 = time.perf_counter()
                fit_kind = "residual" if kind in ("active_residual", "residual5", "residual_sym") else kind
                res = fit_model(f[:n], y[:n], fit_kind, spec, ModelConfig(), seed=seed,
                                members=5 if kind == "residual5" else 1, symmetric=kind == "residual_sym")
                m = Metrics.of(res.model.predict(f_test), y_test, 0.5)
                rows.append({"kind": kind, "n": n, "seed": seed, "translation_mm": m.translation_error_m * 1000,
                             "angle_rad": m.angle_error_rad, "se2": m.se2_error,
                             "seconds": time.perf_counter() - t0})
                print(f"{kind:9s} n={n:5d} seed={seed} {rows[-1]['translation_mm']:6.2f} mm "
                      f"{rows[-1]['angle_rad']:.4f} rad  ({rows[-1]['seconds']:.1f} s)", flush=True)
    earlier = []
    if old is not None:
        earlier = old["results"].get("earlier_runs", []) + [old["provenance"]]
        kept = [r for r in old["results"]["rows"] if r["kind"] not in kinds]
        kinds = list(dict.fromkeys([r["kind"] for r in kept])) + kinds
        rows = kept + rows
    summary = {}
    for kind in kinds:
        for n in sorted({r["n"] for r in rows if r["kind"] == kind}):
            rs = [r for r in rows if r["kind"] == kind and r["n"] == n]
            if not rs:
                continue
            summary[f"{kind}|{n}"] = {k: {"mean": float(np.mean([r[k] for r in rs])),
                                          "min": float(np.min([r[k] for r in rs])),
                                          "max": float(np.max([r[k] for r in rs]))}
                                      for k in ("translation_mm", "angle_rad", "se2")}
    save(args.out, {"object": args.object, "test_samples": len(f_test), "summary": summary, "rows": rows,
                    **({"earlier_runs": earlier} if earlier else {})})
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
        for ax, key, label in ((axes[0], "translation_mm", "translation error (mm)"),
                               (axes[1], "angle_rad", "angle error (rad)")):
            for kind in kinds:
                ns = sorted({r["n"] for r in rows if r["kind"] == kind})  # merged kinds keep their own sizes
                s = [summary[f"{kind}|{n}"][key] for n in ns]
                ax.plot(ns, [v["mean"] for v in s], marker="o", label=kind)
                ax.fill_between(ns, [v["min"] for v in s], [v["max"] for v in s], alpha=0.2)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel("training pushes")
            ax.set_ylabel(label)
            ax.grid(True, which="both", alpha=0.3)
            ax.legend()
        fig.suptitle(f"{args.object}: held-out error on {len(f_test)} fresh pushes, mean and range over "
                     f"{len(seeds)} seeds")
        fig.tight_layout()
        fig.savefig(args.plot, dpi=110)
        print(f"wrote {args.plot}")


if __name__ == "__main__":
    main()
