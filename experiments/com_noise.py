"""The noise model of a centre-of-mass-conditioned model, and what limits its estimate of the centre.

Usage (from the repository root; about 3 minutes on 2 cores):
    python experiments/com_noise.py [--model box_com] [--data-dir data/box_com] [--calibration-centres 8]
        [--trials 25] [--seed 11] [--eval-trials 40] [--eval-seed 6] [--workers 2]
        [--out experiments/results/com_noise.json]

The second step of ``experiments/train_com_model.py``'s pipeline; it writes the noise model into
``models/MODEL.safetensors`` (the network is unchanged) and the measurements into ``--out``.

1. **Per push:** the standard deviation of a push's error as a line in the push distance
   (:func:`pokeplan.conditioned.fit_noise_model`) on the validation split of the training data, as
   :func:`pokeplan.conditioned.fit_conditioned` fits it (a file trained before it gains it here).
2. **Planned pushes:** boxes at ``--calibration-centres`` of the training centres (every k-th) run
   the bench's seeded "both" goals, planned with the model told the true centre (replanning by
   prediction). The scale per component of their pushes' errors (the rms of the errors in units of
   the line, the maximum-likelihood scale of a Gaussian) becomes the noise model's ``planned_scale``.
3. **Diagnosis** on objects none of that saw (box_biased, box_corner and three fresh boxes as
   ``bench_adapt.py --fresh-centres 3 --seed EVAL_SEED`` draws them), the same oracle runs:
   - the errors in units of the old noise (the mean held-out error) and of the new one;
   - the correlation of two pushes' errors in one run and in two runs of the same object, for
     contacts nearer than 1 cm and farther than 3 cm;
   - the centre's estimate after k = 1..6 pushes of a run: its error (rms, mm) and its calibration
     (rms of the error in units of the posterior's std, 1 when calibrated) with the old noise, with
     the new one, and with synthetic observations (the model's prediction at the true centre plus
     independent noise of the new model): what the estimate would reach if the errors were what
     the likelihood assumes.
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import save  # noqa: E402

NEAR, FAR = 0.01, 0.03  # m between two contacts


def run_one(job):
    """One oracle run of the object ``spec`` (the model at its true centre): its controls and the observed
    displacements (object frame before each push)."""
    from pokeplan import se2
    from pokeplan.bench import TOLERANCES, _planner_tolerance, simulate_run
    from pokeplan.execute import ExecutionOptions
    from pokeplan.model import load_model

    spec, model_name, goal, start, seed = job
    model = load_model(model_name).at(spec.com_offset)
    tol = TOLERANCES["pushnet"]
    rec = simulate_run(goal, start, spec, model, None, "kayser", "both", seed=seed, success_tolerance=tol,
                       plan_tolerance=_planner_tolerance("both", tol),
                       options=ExecutionOptions(max_pushes=25, replan="prediction"))
    poses = [rec.start] + [s.observed_pose for s in rec.steps]
    steps = len(rec.steps) - (rec.reason == "object_lost")
    controls = np.array([np.asarray(s.push.control, float) for s in rec.steps[:steps]]).reshape(-1, 3)
    return {"object": spec.name, "com": list(spec.com_offset), "seed": seed,
            "controls": controls.tolist(), "features": spec.features(controls).tolist(),
            "displacements": [se2.relative(poses[i], poses[i + 1]).tolist() for i in range(steps)]}


def centre_data(data_dir: Path, per_centre: int):
    """Features (N, 5), centres (N, 2) and displacements (N, 3) of the datasets ``*_comKK.sqlite`` in
    ``data_dir`` (sorted, as train_com_model.py wrote them; each dataset's object gives its centre),
    the first ``per_centre`` pushes of each."""
    from pokeplan.dataset import Dataset

    paths = sorted(data_dir.glob("*_com[0-9][0-9].sqlite"))
    if not paths:
        raise SystemExit(f"{data_dir}: no datasets *_comKK.sqlite (run experiments/train_com_model.py first)")
    f, c, d = [], [], []
    for p in paths:
        with Dataset.open(p) as ds:
            a, com = ds.arrays(), ds.spec.com_offset
        f.append(a["features"][:per_centre])
        d.append(a["displacement"][:per_centre])
        c.append(np.tile(com, (len(f[-1]), 1)))
    return np.concatenate(f), np.concatenate(c), np.concatenate(d)


def errors_of(model, row):
    """(features (n, 5), errors (n, 3), m and rad, object frame before each push): the model at the run's
    true centre, predicted minus observed."""
    from pokeplan import se2

    f = np.array(row["features"]).reshape(-1, 5)
    e = model.predict_at(f, np.tile(row["com"], (len(f), 1))) - np.array(row["displacements"])
    e[:, 2] = se2.wrap_angle(e[:, 2])
    return f, e


def correlations(runs) -> dict:
    """Correlation per component of two pushes' standardised errors (the mean product over the mean square,
    about zero mean), in one run and in two runs of one object, for contacts nearer than NEAR and farther
    than FAR; ``runs`` [(object, features (n, 5), z (n, 3))]."""
    out = {}
    var = np.mean(np.concatenate([z for _, _, z in runs]) ** 2, axis=0)
    for label, same in (("same_run", True), ("other_run_same_object", False)):
        prods = {"near": [], "far": []}
        for i, (o1, f1, z1) in enumerate(runs):
            for j, (o2, f2, z2) in enumerate(runs):
                if (same and i != j) or (not same and (o1 != o2 or j <= i)):
                    continue
                dist = np.linalg.norm(f1[:, None, :2] - f2[None, :, :2], axis=-1)
                prod = z1[:, None, :] * z2[None, :, :]
                keep = np.triu(np.ones_like(dist, bool), 1) if same else np.ones_like(dist, bool)
                prods["near"].append(prod[keep & (dist < NEAR)])
                prods["far"].append(prod[keep & (dist > FAR)])
        for k, v in prods.items():
            v = np.concatenate(v) if v else np.zeros((0, 3))
            out[f"{label}_{k}"] = {"pairs": int(len(v)),
                                   "xyz": np.round(v.mean(axis=0) / var, 3).tolist() if len(v) else None}
    return out


def estimate_errors(model, old_noise, runs_fy, rng, k_max: int = 6) -> dict:
    """The centre's estimate after k pushes of each run: rms error (mm) and rms z (z^2 = e' C^-1 e / 2, C
    the posterior covariance) per k, for the old noise, the new one and synthetic observations;
    ``runs_fy`` [(true centre (2,) m, features (n, 5), observed displacements (n, 3) m and rad, object
    frame)]. A run of n pushes counts for k <= n only, so the runs behind each k thin out with k."""
    from pokeplan.conditioned import com_posterior

    acc = {}
    for com, f, y in runs_fy:
        synth = model.predict_at(f, np.tile(com, (len(f), 1))) + rng.normal(size=y.shape) * model.push_noise(f)
        for k in range(1, min(len(f), k_max) + 1):
            for label, obs, noise in (("old_noise", y, old_noise), ("new_noise", y, None),
                                      ("synthetic", synth, None)):
                mean, cov = com_posterior(model, f[:k], obs[:k], noise=noise)
                e = mean - np.asarray(com)
                acc.setdefault(label, {}).setdefault(k, []).append((e @ e, e @ np.linalg.solve(cov, e) / 2.0))
    return {label: {str(k): {"runs": len(v), "rms_error_mm": round(1000 * float(np.sqrt(np.mean([a for a, _ in v]))), 2),
                             "rms_z": round(float(np.sqrt(np.mean([b for _, b in v]))), 2)}
                    for k, v in sorted(by_k.items())} for label, by_k in acc.items()}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="box_com")
    ap.add_argument("--models-dir", default="models")
    ap.add_argument("--data-dir", default="data/box_com")
    ap.add_argument("--calibration-centres", type=int, default=8)
    ap.add_argument("--trials", type=int, default=25)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--eval-trials", type=int, default=40)
    ap.add_argument("--eval-seed", type=int, default=6)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="experiments/results/com_noise.json")
    args = ap.parse_args()
    if min(args.calibration_centres, args.trials, args.eval_trials, args.workers) < 1:
        raise SystemExit("--calibration-centres, --trials, --eval-trials and --workers must be at least 1")
    from pokeplan.bench import make_trials
    from pokeplan.conditioned import noise_model_of
    from pokeplan.model import load_model, split_indices
    from pokeplan.objects import ObjectSpec, load_object
    from bench_adapt import fresh_boxes

    t0 = time.perf_counter()
    path = Path(args.models_dir) / f"{args.model}.safetensors"
    model = load_model(str(path))
    if model.kind != "conditioned":
        raise SystemExit(f"{path} is a {model.kind} model, not one conditioned on the centre of mass")
    old_noise = model.noise()
    meta = model.meta
    per_centre = meta["num_samples"] // meta["num_centres"]
    f, c, d = centre_data(Path(args.data_dir), per_centre)
    from pokeplan.model import data_hash

    if len(f) != meta["num_samples"] or data_hash(np.column_stack([f, c]), d) != meta.get("data_hash"):
        raise SystemExit(f"{args.data_dir} does not hold the pushes {path} was trained on")
    _, va, _ = split_indices(len(f), meta["split"]["seed"])
    noise = noise_model_of(model, f[va], c[va], d[va])  # as fit_conditioned fits it
    model.meta["noise_model"] = noise  # the line alone while the calibration runs measure against it

    base = ObjectSpec.from_dict(meta["object"])
    centres = np.unique(c, axis=0)
    step = max(1, len(centres) // args.calibration_centres)
    calib = [dataclasses.replace(base, name=f"{base.name}_calib{k:02d}", com_offset=tuple(map(float, centres[k])))
             for k in range(0, len(centres), step)][:args.calibration_centres]
    evals = [load_object("box_biased"), load_object("box_corner"), *fresh_boxes(3, args.eval_seed)]
    jobs = []
    for objs, trials_n, seed in ((calib, args.trials, args.seed), (evals, args.eval_trials, args.eval_seed)):
        trials = make_trials(["both"], ["box_uniform"], trials_n, seed=seed)
        jobs += [(o, str(path), t.goal, t.start, t.index) for o in objs for t in trials]
    from pokeplan.backends import one_blas_thread_per_worker

    with one_blas_thread_per_worker(), mp.get_context("spawn").Pool(args.workers) as pool:
        rows = pool.map(run_one, jobs, chunksize=1)
    names = {o.name for o in calib}
    cal_rows = [r for r in rows if r["object"] in names and r["controls"]]
    ev_rows = [r for r in rows if r["object"] not in names and r["controls"]]

    z_cal = np.concatenate([e / model.push_noise(f) for f, e in (errors_of(model, r) for r in cal_rows)])
    scale = np.sqrt(np.mean(z_cal ** 2, axis=0))
    noise["planned_scale"] = [round(float(v), 4) for v in scale]
    noise["planned_pushes"] = int(len(z_cal))
    noise["made_by"] = (f"python experiments/com_noise.py --model {args.model} --data-dir {args.data_dir} "
                        f"--calibration-centres {args.calibration_centres} --trials {args.trials} --seed {args.seed}")

    ev = [(r["object"], *errors_of(model, r)) for r in ev_rows]  # (object, features, errors), once per run
    z_old = np.concatenate([e / old_noise for _, _, e in ev])
    z_new = np.concatenate([e / model.push_noise(f) for _, f, e in ev])
    rng = np.random.default_rng([args.eval_seed, 31])
    result = {
        "model": str(path), "noise_model": noise,
        "calibration": {"objects": {o.name: list(o.com_offset) for o in calib}, "runs": len(cal_rows),
                        "pushes": int(len(z_cal)), "rms_z_of_the_line": np.round(scale, 3).tolist()},
        "evaluation": {
            "objects": {o.name: list(o.com_offset) for o in evals}, "runs": len(ev_rows), "pushes": int(len(z_new)),
            "rms_z_old_noise": np.round(np.sqrt(np.mean(z_old ** 2, axis=0)), 3).tolist(),
            "rms_z_new_noise": np.round(np.sqrt(np.mean(z_new ** 2, axis=0)), 3).tolist(),
            "correlations_new_noise": correlations([(o, f, e / model.push_noise(f)) for o, f, e in ev]),
            "estimate_after_k_pushes": estimate_errors(
                model, old_noise, [(r["com"], f, np.array(r["displacements"])) for r, (_, f, _) in zip(ev_rows, ev)],
                rng),
        },
        "seconds": time.perf_counter() - t0,
    }
    out = model.save(path)
    print(f"noise model: {noise}\nwrote {out}", flush=True)
    ev_res = result["evaluation"]
    print(f"evaluation, rms error / noise: old {ev_res['rms_z_old_noise']}, new {ev_res['rms_z_new_noise']}")
    for label, by_k in ev_res["estimate_after_k_pushes"].items():
        print(f"{label:10s} " + "  ".join(f"k{k}: {v['rms_error_mm']:.1f} mm z {v['rms_z']:.1f}"
                                          for k, v in by_k.items()))
    save(args.out, result)


if __name__ == "__main__":
    main()
