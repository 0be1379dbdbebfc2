"""What the physics correction of a network can express: held-out errors at the object's true centre of mass.

Usage (from the repository root):
    python experiments/physics_correction_limit.py [--objects box_biased,box_corner] [--model box_uniform]
        [--samples 1000] [--seed 1000] [--own box_corner=data/own_models/box_corner.safetensors,box_biased=box_biased]
        [--out experiments/results/physics_correction_limit.json]

For each object, ``--samples`` fresh random pushes explored in PyBullet (seed ``--seed``, into
``data/correction_limit/OBJECT_sSEED.sqlite``, reused when it exists) are predicted by:

- ``start``: ``--model`` as it is (what ``none`` plans with);
- ``distilled``: ``with_centre_of_mass(model, true centre)``, i.e. the physics adaptation's correction
  once it has found the true centre, distilled into the output layer as the planner uses it (the
  oracle of ``bench_adapt.py``);
- ``undistilled``: the model plus ``physics(true centre) - physics(start)`` of its physics proxy,
  evaluated directly (what the distillation approximates);
- ``physics``: the physics proxy alone, moved to the true centre;
- ``box_com``: the shipped centre-conditioned network at the true centre;
- ``own``: a network trained on the object's own pushes (``--own OBJECT=MODEL``), when given.

Mean translation error (mm) and angle error (rad) of each.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import save  # noqa: E402


def errors(pred, y) -> dict:
    from pokeplan import se2

    e = pred - y
    e[:, 2] = se2.wrap_angle(e[:, 2])
    return {"translation_mm": round(float(np.hypot(e[:, 0], e[:, 1]).mean() * 1000), 2),
            "angle_rad": round(float(np.abs(e[:, 2]).mean()), 4)}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--objects", default="box_biased,box_corner")
    ap.add_argument("--model", default="box_uniform")
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--own", default="", help="OBJECT=MODEL pairs, comma-separated")
    ap.add_argument("--out", default="experiments/results/physics_correction_limit.json")
    args = ap.parse_args()
    from pokeplan.adapt import physics_proxy, with_centre_of_mass
    from pokeplan.dataset import Dataset
    from pokeplan.explore import explore
    from pokeplan.model import load_model
    from pokeplan.objects import load_object

    if args.samples < 1:
        raise SystemExit("--samples must be at least 1")
    own = dict(p.split("=", 1) for p in args.own.split(",") if p)
    net = load_model(args.model)
    phys0 = getattr(net, "prior", None) or physics_proxy(net)  # what the physics adaptation starts from
    start_com = np.asarray(net.object_spec.get("com_offset", (0.0, 0.0)), float)
    out = {}
    for name in args.objects.split(","):
        spec = load_object(name)
        path = Path("data/correction_limit") / f"{spec.name}_s{args.seed}.sqlite"
        path.parent.mkdir(parents=True, exist_ok=True)
        explore(spec, args.samples, path, seed=args.seed, workers=2)
        with Dataset.open(path) as ds:
            a = ds.arrays()
        f, y = a["features"][: args.samples], a["displacement"][: args.samples]
        com = np.asarray(spec.com_offset, float)
        theta = phys0.params.copy()
        theta[2:] += com - start_com
        moved = phys0.with_params(theta)
        rows = {"start": errors(net.predict(f), y),
                "distilled": errors(with_centre_of_mass(net, com).predict(f), y),
                "undistilled": errors(net.predict(f) + moved.predict(f) - phys0.predict(f), y),
                "physics": errors(moved.predict(f), y),
                "box_com": errors(load_model("box_com").at(com).predict(f), y)}
        if name in own:
            rows["own"] = errors(load_model(own[name]).predict(f), y)
        out[name] = {"centre_of_mass_m": com.tolist(), "samples": int(len(f)), "errors": rows}
        for k, v in rows.items():
            print(f"{name:12s} {k:12s} {v['translation_mm']:6.2f} mm {v['angle_rad']:.4f} rad", flush=True)
    save(args.out, out)


if __name__ == "__main__":
    main()
