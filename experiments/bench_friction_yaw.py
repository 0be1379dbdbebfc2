"""Measure how much PyBullet's push outcomes depend on the object's world yaw.

The same object-frame pushes are executed with the object starting at several
world yaws. An object-centric forward model cannot see the world yaw, so the
spread of outcomes across yaws is a floor under its error (bullet3 issue 2590:
Bullet's pyramid friction approximation is anisotropic in the world frame).

Usage:
    python experiments/bench_friction_yaw.py [--object box_uniform] [--pushes 200] [--seed 0]

Prints, for each friction model, the mean translation and angle difference
between yaw 0 and yaw pi/4, and the mean absolute deviation from the
per-push mean over all yaws (the error of the best possible yaw-blind model).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from pokeplan import se2
from pokeplan.objects import PushBounds, load_object
from pokeplan.worlds import PushWorld, WorldConfig
from _results import RESULTS, save  # noqa: E402 (experiments/ is the script's folder)


def outcomes(spec, controls, yaws, friction_model):
    """Displacements (len(yaws), N, 3) of each control from rest at each world yaw."""
    out = np.zeros((len(yaws), len(controls), 3))
    with PushWorld(spec, WorldConfig(friction_model=friction_model)) as world:
        for i, yaw in enumerate(yaws):
            for j, u in enumerate(controls):
                world.reset_object((0.0, 0.0, yaw))
                out[i, j] = world.push(u).displacement
    return out


def spread(d):
    """Summary statistics of displacements (Y, N, 3) across the Y yaws."""
    pair_t = np.hypot(*(d[0, :, :2] - d[len(d) // 2, :, :2]).T)
    pair_a = np.abs(se2.angle_difference(d[0, :, 2], d[len(d) // 2, :, 2]))
    mean = d.mean(axis=0)
    dev_t = np.hypot(*(d[..., :2] - mean[None, :, :2]).transpose(2, 0, 1))
    dev_a = np.abs(se2.angle_difference(d[..., 2], mean[None, :, 2]))
    return {
        "yaw0_vs_pi4_translation_m": float(pair_t.mean()),
        "yaw0_vs_pi4_angle_rad": float(pair_a.mean()),
        "floor_translation_m": float(dev_t.mean()),
        "floor_angle_rad": float(dev_a.mean()),
        "floor_se2": float(dev_t.mean() + 0.5 * dev_a.mean()),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--object", default="box_uniform")
    ap.add_argument("--pushes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(RESULTS / "friction_yaw.json"), help="results JSON")
    args = ap.parse_args()
    spec = load_object(args.object)
    controls = PushBounds().sample(np.random.default_rng(args.seed), args.pushes)
    yaws = np.array([0.0, np.pi / 8, np.pi / 4, 3 * np.pi / 8])  # index 2 is pi/4
    yaws = np.array([0.0, np.pi / 8, np.pi / 4, 3 * np.pi / 8, np.pi / 2])
    report = {}
    for model in ("pyramid", "cone"):
        d = outcomes(spec, controls, yaws, model)
        # compare yaw 0 with yaw pi/4 (index 2)
        s = spread(d[[0, 1, 2, 3, 4]])
        s["yaw0_vs_pi4_translation_m"] = float(np.hypot(*(d[0, :, :2] - d[2, :, :2]).T).mean())
        s["yaw0_vs_pi4_angle_rad"] = float(np.abs(se2.angle_difference(d[0, :, 2], d[2, :, 2])).mean())
        s["mean_translation_m"] = float(np.hypot(*d[0, :, :2].T).mean())
        report[model] = s
        print(f"{model:8s} " + "  ".join(f"{k}={v:.4f}" for k, v in s.items()))
    out = {"object": args.object, "pushes": args.pushes, "seed": args.seed, "yaws": yaws.tolist(), "results": report}
    print(json.dumps(out))
    save(args.out, out)


if __name__ == "__main__":
    main()
