"""Forward models of the 24 uniform prisms of Push-Net's protocol (pokeplan.protocol), by our pipeline.

Usage (from the repository root):
    python experiments/train_protocol_models.py [--samples 3000] [--seed 0] [--objects pn_polygon_01,...]
        [--data-dir data/protocol] [--models-dir data/protocol_models]

For each prism: explore ``--samples`` pushes of the uniform object in PyBullet (two workers;
re-running finishes what is missing), fit the paper's 1 x 100 network, write
MODELS_DIR/NAME.safetensors. ``pokeplan bench --protocol pushnet --models-dir MODELS_DIR`` plans
with them: the Kayser policy assumes a uniform object whatever the trial's centre of mass.
A summary of every model's test error goes to MODELS_DIR/README.md.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from pokeplan.dataset import Dataset
from pokeplan.explore import explore
from pokeplan.model import ModelConfig, fit
from pokeplan.protocol import protocol_objects


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--objects", default=None, help="comma-separated names [default: all 24]")
    ap.add_argument("--data-dir", default="data/protocol")
    ap.add_argument("--models-dir", default="data/protocol_models")
    args = ap.parse_args()
    names = args.objects.split(",") if args.objects else None
    models_dir = Path(args.models_dir)
    models_dir.mkdir(parents=True, exist_ok=True)
    lines = ["| prism | samples | translation error (mm) | angle error (rad) | seconds |", "| --- | --- | --- | --- | --- |"]
    for spec in protocol_objects():
        if names and spec.name not in names:
            continue
        t0 = time.perf_counter()
        data = Path(args.data_dir) / f"{spec.name}.sqlite"
        explore(spec, args.samples, data, seed=args.seed, workers=2)
        with Dataset.open(data) as ds:
            a = ds.arrays()
        res = fit(a["features"], a["displacement"], ModelConfig(), seed=args.seed, object_spec=spec.to_dict())
        res.model.meta["dataset"] = str(data)
        res.model.save(models_dir / f"{spec.name}.safetensors")
        dt = time.perf_counter() - t0
        lines.append(f"| {spec.name} | {len(a['features'])} | {res.test.translation_error_m * 1000:.2f} | "
                     f"{res.test.angle_error_rad:.4f} | {dt:.0f} |")
        print(lines[-1], flush=True)
    (models_dir / "README.md").write_text("Made by `python experiments/train_protocol_models.py "
                                          f"--samples {args.samples} --seed {args.seed}`.\n\n" + "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
