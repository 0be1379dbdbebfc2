"""How fast online adaptation learns a wrong centre of mass, push by push, on the pushes a planner chooses.

Usage (from the repository root):
    python experiments/adapt_replay.py [--trials 30] [--seed 0] [--workers 1] [--model box_uniform]
        [--objects box_biased,box_corner] [--conditioned box_com] [--out experiments/results/adapt_replay.json]

First, closed-loop runs: each object in ``--objects`` is simulated in PyBullet and planned for with
``--model`` (the bench's seeded "both" goals, ``physics`` adaptation, replanning by prediction), and
the executed pushes with their observed displacements are kept. Then every run is replayed through
several predictors, each predicting push k before it learns from it (the error a replan decision
sees):

- ``start``: the model the runs start with;
- ``auto``, ``physics``: :class:`pokeplan.adapt.OnlineAdapter` with its default options;
- ``physics_noise3``: ``physics`` with the smaller observation noise that was the default until 2026-12-17
  (3 mm, 0.03 rad; the default is 7 mm, 0.09 rad, about what is left of a planned push's error once the
  centre of mass is known);
- ``oracle``: the start model corrected to the object's true centre of mass
  (:func:`pokeplan.adapt.with_centre_of_mass`): what physics adaptation reaches once it knows it;
- ``own``: the object's own shipped model, where there is one (models/OBJECT.safetensors);
- with ``--conditioned MODEL`` (a model conditioned on the centre of mass, :mod:`pokeplan.conditioned`):
  ``com_start`` (that model at its start centre), ``com_latent`` (its default adaptation, the posterior
  mean of the centre) and ``com_oracle`` (that model at the object's true centre).

The JSON gives, per object and predictor, the mean translation error (mm) and angle error (rad) of
push k = 0, 1, 2, 3 and of the pushes after (k >= 4), over all runs.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import save  # noqa: E402

STEPS = 5  # push 0..3, then every later push pooled


def run_one(job):
    from pokeplan import se2
    from pokeplan.adapt import AdaptOptions
    from pokeplan.bench import TOLERANCES, _planner_tolerance, simulate_run
    from pokeplan.execute import ExecutionOptions

    obj, model, goal, start, seed = job
    opts = ExecutionOptions(max_pushes=25, adapt=True, adapt_options=AdaptOptions(method="physics"),
                            replan="prediction")
    tol = TOLERANCES["pushnet"]
    rec = simulate_run(goal, start, obj, model, None, "kayser", "both", seed=seed, success_tolerance=tol,
                       plan_tolerance=_planner_tolerance("both", tol), options=opts)
    poses = [rec.start] + [s.observed_pose for s in rec.steps]
    steps = len(rec.steps) - (rec.reason == "object_lost")  # a lost object's last push taught the adapter nothing
    controls = [np.asarray(s.push.control, float).tolist() for s in rec.steps[:steps]]
    disps = [se2.relative(poses[i], poses[i + 1]).tolist() for i in range(steps)]
    return {"object": obj, "seed": seed, "reason": rec.reason, "controls": controls, "displacements": disps}


def replay(rows, model_name: str, obj: str, conditioned: str | None = None) -> dict:
    from pokeplan.adapt import AdaptOptions, OnlineAdapter, with_centre_of_mass
    from pokeplan.model import load_model, se2_errors, shipped_model_names
    from pokeplan.objects import ObjectSpec, load_object

    start = load_model(model_name)
    spec = ObjectSpec.from_dict(start.object_spec)
    fixed = {"start": start, "oracle": with_centre_of_mass(start, load_object(obj).com_offset)}
    if obj in shipped_model_names():
        fixed["own"] = load_model(obj)
    adapting = {"auto": (start, AdaptOptions()), "physics": (start, AdaptOptions(method="physics")),
                "physics_noise3": (start, AdaptOptions(method="physics", noise=(0.003, 0.03)))}
    if conditioned:
        cm = load_model(conditioned)
        fixed["com_start"], fixed["com_oracle"] = cm, with_centre_of_mass(cm, load_object(obj).com_offset)
        adapting["com_latent"] = (cm, AdaptOptions())
    errors = {name: [[] for _ in range(STEPS)] for name in [*fixed, *adapting]}
    for r in rows:
        f = spec.features(np.array(r["controls"]).reshape(-1, 3))
        y = np.array(r["displacements"]).reshape(-1, 3)
        adapters = {name: OnlineAdapter(m, o) for name, (m, o) in adapting.items()}
        for k in range(len(f)):
            models = {**fixed, **{n: a.model for n, a in adapters.items()}}
            for name, m in models.items():
                t, a = se2_errors(m.predict(f[k:k + 1]), y[k:k + 1])
                errors[name][min(k, STEPS - 1)].append((1000 * t[0], a[0]))
            for a in adapters.values():
                a.update(f[k], y[k])
    out = {}
    for name, per_k in errors.items():
        out[name] = [{"push": k if k < STEPS - 1 else f">={k}", "n": len(e),
                      "translation_mm": float(np.mean([x[0] for x in e])) if e else None,
                      "angle_rad": float(np.mean([x[1] for x in e])) if e else None} for k, e in enumerate(per_k)]
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--model", default="box_uniform")
    ap.add_argument("--objects", default="box_biased,box_corner")
    ap.add_argument("--conditioned", default=None, help="also replay through this centre-of-mass-conditioned model")
    ap.add_argument("--out", default="experiments/results/adapt_replay.json")
    args = ap.parse_args()
    if args.trials < 1 or args.workers < 1:
        raise SystemExit("--trials and --workers must be at least 1")
    from pokeplan.bench import make_trials
    from pokeplan.errors import PokeplanError
    from pokeplan.model import load_model
    from pokeplan.objects import load_object

    objects = args.objects.split(",")
    try:
        if not load_model(args.model).object_spec:
            raise SystemExit(f"--model: {args.model} does not say which object it was trained for")
        for o in objects:
            load_object(o)
        if args.conditioned and load_model(args.conditioned).kind != "conditioned":
            raise SystemExit(f"--conditioned: {args.conditioned} is not conditioned on the centre of mass")
    except PokeplanError as exc:
        raise SystemExit(f"error: {exc}") from None
    trials = make_trials(["both"], ["box_uniform"], args.trials, seed=args.seed)
    jobs = [(o, args.model, t.goal, t.start, t.index) for o in objects for t in trials]
    t0 = time.perf_counter()
    from pokeplan.backends import one_blas_thread_per_worker

    with one_blas_thread_per_worker(), mp.get_context("spawn").Pool(args.workers) as pool:
        rows = pool.map(run_one, jobs, chunksize=1)
    result = {}
    for o in objects:
        result[o] = replay([r for r in rows if r["object"] == o], args.model, o, args.conditioned)
        print(o)
        for name, per_k in result[o].items():
            print(f"  {name:15s}", "  ".join(f"{p['push']}: {p['translation_mm']:5.2f} mm / {p['angle_rad']:.3f}"
                                            for p in per_k if p["n"]), flush=True)
    save(args.out, {"errors": result, "runs": rows, "seconds": time.perf_counter() - t0})


if __name__ == "__main__":
    main()
