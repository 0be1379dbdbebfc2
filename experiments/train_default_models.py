"""Produce the shipped default models: explore, search, fit, evaluate, write models/README.md.

Usage (from the repository root; about 15 minutes on 2 cores with the defaults):
    python experiments/train_default_models.py [--objects box_uniform,box_biased] [--samples 3000]
        [--search 20] [--seed 0] [--data-dir data] [--models-dir models]

For each object: ``pokeplan explore`` (3000 samples, 2 workers, seed 0) into
data/OBJECT.sqlite (reused if it already holds enough samples), a hyperopt
search over the validation split, and a fit of the paper's 1 x 100 network
for comparison. The model that ships (models/OBJECT.safetensors) is the
search's best; the README table reports both on the same held-out test split.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from pokeplan.dataset import Dataset
from pokeplan.explore import explore
from pokeplan.model import ModelConfig, fit, search
from pokeplan.objects import load_object


def row(name, m):
    return f"| {name} | {m.translation_error_m * 1000:.2f} | {m.angle_error_rad:.4f} | {m.se2_error:.4f} |"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--objects", default="box_uniform,box_biased")
    ap.add_argument("--samples", type=int, default=3000)
    ap.add_argument("--search", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--data-dir", default="data")
    ap.add_argument("--models-dir", default="models")
    args = ap.parse_args()
    models_dir = Path(args.models_dir)
    models_dir.mkdir(parents=True, exist_ok=True)
    sections = []
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    for name in args.objects.split(","):
        spec = load_object(name)
        data = Path(args.data_dir) / f"{name}.sqlite"
        have = 0
        if data.exists():
            with Dataset.open(data) as ds:
                have = len(ds)
        if have < args.samples:
            print(f"[{name}] exploring {args.samples - have} samples into {data}", flush=True)
            explore(spec, args.samples - have, data, seed=args.seed, workers=2)
        with Dataset.open(data) as ds:
            a = ds.arrays()
        f, d = a["features"][: args.samples], a["displacement"][: args.samples]
        t0 = time.perf_counter()
        paper = fit(f, d, ModelConfig(), seed=args.seed, object_spec=spec.to_dict())
        print(f"[{name}] 1x100: {paper.test}", flush=True)
        best, trials = search(f, d, args.search, seed=args.seed, object_spec=spec.to_dict(),
                              on_trial=lambda t: print(f"[{name}] trial {t.number}: {t.config.hidden} "
                                                       f"lr={t.config.learning_rate:.2e} val={t.val_loss:.5f}",
                                                       flush=True))
        print(f"[{name}] search best: {best.test}", flush=True)
        ship = best if best.best_val_loss <= paper.best_val_loss else paper
        ship.model.meta["dataset"] = str(data)
        ship.model.meta["made_by"] = (f"experiments/train_default_models.py --samples {args.samples} "
                                      f"--search {args.search} --seed {args.seed}")
        ship.model.save(models_dir / f"{name}.safetensors")
        cfg = ship.model.config
        sections.append("\n".join([
            f"### {name}",
            "",
            f"{args.samples} samples explored with seed {args.seed} (2 workers, cone friction); "
            f"split 70/15/15 by seed {args.seed}; test split n = {best.test.n}. "
            f"Shipped: `{name}.safetensors`, {'x'.join(map(str, cfg.hidden))} {cfg.activation}, "
            f"lr {cfg.learning_rate:.2e}, weight decay {cfg.weight_decay:.1e}, batch {cfg.batch_size} "
            f"(best validation loss of {args.search} hyperopt trials and the paper's network).",
            "",
            "| predictor | translation error (mm) | angle error (rad) | SE(2) error (η = 0.5) |",
            "| --- | --- | --- | --- |",
            row(f"search best ({'x'.join(map(str, best.model.config.hidden))})", best.test),
            row("paper's 1 x 100 ReLU", paper.test),
            *(row(f"reference: {k}", v) for k, v in paper.baselines.items()),
            "",
            f"Search and fit took {time.perf_counter() - t0:.0f} s.",
        ]))
    text = "\n".join([
        "# Shipped forward models",
        "",
        "Made by `python experiments/train_default_models.py` "
        f"(--samples {args.samples} --search {args.search} --seed {args.seed}) at commit {commit}; "
        "each file is a safetensors file whose metadata holds the object spec, the training-data hash, "
        "the architecture, the test metrics and the search table. Load one with "
        "`pokeplan.model.load_model(\"box_uniform\")`.",
        "",
        "Errors are means over the held-out test split. The reference predictors are the mean "
        "displacement, linear least squares on the normalised features, and 10-nearest neighbours.",
        "",
        *sections,
        "",
    ])
    (models_dir / "README.md").write_text(text)
    print(text)


if __name__ == "__main__":
    sys.exit(main())
