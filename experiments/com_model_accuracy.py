"""Held-out accuracy of centre-of-mass-conditioned models at centres they were not trained on.

Usage (from the repository root; about 10 minutes on 2 cores with the defaults):
    python experiments/com_model_accuracy.py --models NAME=MODEL[,NAME=MODEL...] [--objects box_biased,box_corner]
        [--fresh-centres 6] [--fresh-seed 2000] [--samples 1000] [--seed 1000]
        [--out experiments/results/com_model_accuracy.json]

Each object (``--objects``, and ``--fresh-centres`` copies of box_uniform with the centre of mass
drawn as ``bench_adapt.py --fresh-centres N --seed FRESH_SEED`` draws them) is explored with
``--samples`` fresh random pushes (seed ``--seed``, into ``data/correction_limit/OBJECT_sSEED.sqlite``,
reused when it exists: the files of ``physics_correction_limit.py``). Every model (a conditioned model
file or name, e.g. ``old=data/box_com_old.safetensors,new=box_com``) predicts them told the object's
true centre of mass (or, outside its trained range, the nearest centre in it; the row's
``clipped_for`` names those models). Per object and model: the mean translation error (mm) and angle error (rad);
per object, each model against the first, paired push by push: the mean difference ± its standard
error. The centres are not training centres of box_com (random points), so this scores how the
model interpolates between and near the edge of its training centres.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import save  # noqa: E402
from bench_adapt import fresh_boxes  # noqa: E402


def paired(a, b) -> dict:
    d = np.asarray(b) - np.asarray(a)
    return {"mean": float(d.mean()), "se": float(d.std(ddof=1) / np.sqrt(len(d)))}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", required=True, help="NAME=MODEL pairs, comma-separated; the first is the reference")
    ap.add_argument("--objects", default="box_biased,box_corner")
    ap.add_argument("--fresh-centres", type=int, default=6)
    ap.add_argument("--fresh-seed", type=int, default=2000)
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--out", default="experiments/results/com_model_accuracy.json")
    args = ap.parse_args()
    from pokeplan.conditioned import ConditionedModel
    from pokeplan.dataset import Dataset
    from pokeplan.errors import PokeplanError
    from pokeplan.explore import explore
    from pokeplan.model import load_model, se2_errors
    from pokeplan.objects import load_object

    pairs = [p.split("=", 1) for p in args.models.split(",")]
    if not all(len(p) == 2 and p[0] and p[1] for p in pairs):
        raise SystemExit(f"--models must be NAME=MODEL pairs, got {args.models!r}")
    if len({k for k, _ in pairs}) != len(pairs):
        raise SystemExit("--models: every NAME must be different")
    if args.samples < 10 or args.fresh_centres < 0 or args.seed < 0 or args.fresh_seed < 0:
        raise SystemExit("--samples must be at least 10, --fresh-centres, --seed and --fresh-seed at least 0")
    try:
        models = {k: load_model(v) for k, v in pairs}
        objects = [load_object(n) for n in args.objects.split(",") if n] + fresh_boxes(args.fresh_centres,
                                                                                        args.fresh_seed)
    except PokeplanError as e:
        raise SystemExit(f"error: {e}") from None
    if not all(isinstance(m, ConditionedModel) for m in models.values()):
        raise SystemExit("--models must all be conditioned models (e.g. box_com)")
    if not objects:
        raise SystemExit("no objects: give --objects or --fresh-centres")
    names = list(models)
    out, per_model = {}, {k: ([], []) for k in names}
    for spec in objects:
        path = Path("data/correction_limit") / f"{spec.name}_s{args.seed}.sqlite"
        if spec.name.startswith("box_fresh"):  # a fresh box's file names its draw too
            path = path.with_name(f"{spec.name}_f{args.fresh_seed}_s{args.seed}.sqlite")
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            explore(spec, args.samples, path, seed=args.seed, workers=2)
            with Dataset.open(path) as ds:
                a = ds.arrays()
        except PokeplanError as e:
            raise SystemExit(f"error: {spec.name}: {e}") from None
        f, y = a["features"][: args.samples], a["displacement"][: args.samples]
        com = np.asarray(spec.com_offset, float)
        row = {"centre_of_mass_m": [round(float(v), 5) for v in com], "samples": int(len(f)), "errors": {},
               "against_" + names[0]: {}}
        errs = {}
        for k, m in models.items():
            c = np.clip(com, m.com_range[:, 0], m.com_range[:, 1])  # a centre outside the range: its nearest point
            if np.any(c != com):
                row.setdefault("clipped_for", []).append(k)
            t, g = se2_errors(m.at(c).predict(f), y)
            errs[k] = (t, g)
            per_model[k][0].append(t)
            per_model[k][1].append(g)
            row["errors"][k] = {"translation_mm": round(float(t.mean() * 1000), 3), "angle_rad": round(float(g.mean()), 5)}
            print(f"{spec.name:12s} ({com[0] * 100:+.2f}, {com[1] * 100:+.2f}) cm  {k:10s} {t.mean() * 1000:6.2f} mm "
                  f"{g.mean():.4f} rad", flush=True)
        for k in names[1:]:
            row["against_" + names[0]][k] = {"translation_mm": {q: round(v * 1000, 3) for q, v in
                                                                 paired(errs[names[0]][0], errs[k][0]).items()},
                                             "angle_rad": {q: round(v, 5) for q, v in
                                                           paired(errs[names[0]][1], errs[k][1]).items()}}
        out[spec.name] = row
    pooled = {k: {"translation_mm": round(float(np.concatenate(v[0]).mean() * 1000), 3),
                  "angle_rad": round(float(np.concatenate(v[1]).mean()), 5)} for k, v in per_model.items()}
    for k in names:
        print(f"all objects  {k:10s} {pooled[k]['translation_mm']:6.2f} mm {pooled[k]['angle_rad']:.4f} rad")
    save(args.out, {"models": dict(pairs), "fresh_seed": args.fresh_seed, "objects": out, "pooled": pooled})


if __name__ == "__main__":
    main()
