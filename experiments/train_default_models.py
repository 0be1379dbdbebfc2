"""Produce the shipped default models: explore, search, fit, evaluate, write models/README.md.

Usage (from the repository root; about 15 minutes on 2 cores with the defaults):
    python experiments/train_default_models.py [--objects box_uniform,box_biased,OBJECT.toml] [--samples 3000]
        [--search 20] [--seed 0] [--data-dir data] [--models-dir models]

For each object (a built-in name or a TOML file; the files are named after the object's name):
``pokeplan explore`` (3000 samples, 2 workers, seed 0) into data/OBJECT.sqlite (reused if it
already holds enough samples of that very object), a hyperopt
search over the validation split, and a fit of the paper's 1 x 100 network
for comparison. The model that ships (models/OBJECT.safetensors) is the
search's best; the README table reports both on the same held-out test split.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from pokeplan.dataset import Dataset
from pokeplan.explore import explore
from pokeplan.model import BASELINE_MODELS, ForwardModel, ModelConfig, fit, search
from pokeplan.objects import load_object

RESULTS = Path(__file__).resolve().parent / "results"


def row(name, m):
    return (f"| {name} | {m['translation_error_m'] * 1000:.2f} | {m['angle_error_rad']:.4f} | "
            f"{m['se2_error']:.4f} |")


def section(path: Path) -> str:
    """A models/README.md section written from a model file's own metadata."""
    m = ForwardModel.load(path)
    meta, cfg = m.meta, m.config
    lines = [f"### {m.object_name}", "",
             f"`{path.name}`: {'x'.join(map(str, cfg.hidden))} {cfg.activation}, lr {cfg.learning_rate:.2e}, "
             f"weight decay {cfg.weight_decay:.1e}, batch {cfg.batch_size}; {meta['num_samples']} samples "
             f"(split {meta['split']['train']}/{meta['split']['validation']}/{meta['split']['test']}, seed "
             f"{meta['split']['seed']}); made by `{meta.get('made_by', '?')}`.", "",
             "| predictor | translation error (mm) | angle error (rad) | SE(2) error (η = 0.5) |",
             "| --- | --- | --- | --- |",
             row("shipped model", meta["test_metrics"])]
    paper = meta.get("paper_network_test_metrics")
    if paper and meta.get("search"):
        lines.append(row("paper's 1 x 100 ReLU (same split)", paper))
    lines += [row(f"reference: {k}", v) for k, v in meta["baselines"].items()]
    return "\n".join(lines) + "\n"


def _own_rows(stem: str) -> str | None:
    p = RESULTS / stem / "README_rows.md"
    return p.read_text() if p.is_file() else None


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--objects", default="box_uniform,box_biased")
    ap.add_argument("--samples", type=int, default=3000)
    ap.add_argument("--search", type=int, default=20, help="hyperopt trials (0: ship the paper's 1 x 100)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--data-dir", default="data")
    ap.add_argument("--models-dir", default="models")
    args = ap.parse_args()
    models_dir = Path(args.models_dir)
    models_dir.mkdir(parents=True, exist_ok=True)
    for name in args.objects.split(","):
        spec = load_object(name)  # a built-in name or a TOML path; the files are named after the object
        data = Path(args.data_dir) / f"{spec.name}.sqlite"
        have = 0
        if data.exists():
            with Dataset.open(data) as ds:
                have = len(ds)
                if ds.spec.fingerprint() != spec.fingerprint():  # another object of the same name
                    raise SystemExit(f"error: {data} holds pushes of another {spec.name!r} than {name}; "
                                     "give another --data-dir")
        if have < args.samples:
            print(f"[{name}] exploring {args.samples - have} samples into {data}", flush=True)
            explore(spec, args.samples, data, seed=args.seed, workers=2)  # samples: the total to reach
        with Dataset.open(data) as ds:
            a = ds.arrays()
        f, d = a["features"][: args.samples], a["displacement"][: args.samples]
        paper = fit(f, d, ModelConfig(), seed=args.seed, object_spec=spec.to_dict())
        print(f"[{name}] 1x100: {paper.test}", flush=True)
        ship = paper
        if args.search > 0:
            best, _ = search(f, d, args.search, seed=args.seed, object_spec=spec.to_dict(),
                             on_trial=lambda t: print(f"[{name}] trial {t.number}: {t.config.hidden} "
                                                      f"lr={t.config.learning_rate:.2e} val={t.val_loss:.5f}",
                                                      flush=True))
            print(f"[{name}] search best: {best.test}", flush=True)
            ship = best if best.best_val_loss <= paper.best_val_loss else paper
        ship.model.meta["paper_network_test_metrics"] = paper.test.to_dict()
        ship.model.meta["dataset"] = str(data)
        ship.model.meta["made_by"] = (f"python experiments/train_default_models.py --objects {name} "
                                      f"--samples {args.samples} --search {args.search} --seed {args.seed}")
        ship.model.save(models_dir / f"{spec.name}.safetensors")
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    text = "\n".join([
        "# Shipped forward models",
        "",
        "Each file is made by `experiments/train_default_models.py` (the command is in its section): "
        "explore in PyBullet (cone friction, 2 workers), fit the paper's 1 x 100 network, and for the boxes "
        "a 20-trial hyperopt search scored on the validation split; the shipped model is the one with the "
        "lowest validation loss. A safetensors file whose metadata holds the object spec, the training-data "
        "hash, the architecture, the test metrics and the search table. Load one with "
        "`pokeplan.model.load_model(\"box_uniform\")`.",
        "",
        "Errors are means over the held-out test split (15 %). The reference predictors are the mean "
        "displacement, linear least squares on the normalised features, and 10-nearest neighbours. "
        "The simulator's own floor (world-yaw friction, `experiments/bench_friction_yaw.py`) is about "
        "3.0 mm and 0.042 rad (SE(2) 0.024) for the box.",
        f"This file was last written at commit {commit}.",
        "",
        # a model another script makes (box_com: train_com_model.py) keeps the section that script wrote
        *(_own_rows(p.stem) or section(p) for p in sorted(models_dir.glob("*.safetensors"))
          if p.stem not in BASELINE_MODELS),
        # the baselines' own models: their sections come from the scripts that made them
        *((RESULTS / name / "README_rows.md").read_text() for name in sorted(BASELINE_MODELS)
          if (models_dir / f"{name}.safetensors").is_file() and (RESULTS / name / "README_rows.md").is_file()),
    ])
    (models_dir / "README.md").write_text(text)
    print(text)


if __name__ == "__main__":
    sys.exit(main())
