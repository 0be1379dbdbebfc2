"""Choosing a run's first push among several plans' first pushes: hedging over the centre of mass, or not.

Usage (from the repository root):
    python experiments/first_push_choice.py [--trials 100] [--seed 16] [--workers 2]
        [--objects box_uniform,box_biased,box_corner] [--arms base,seeds_centre,seeds_prior,centres_prior]
        [--out experiments/results/first_push_choice.json]
    python experiments/first_push_choice.py --summarise experiments/results/first_push_choice.json --against seeds_centre \
        --out experiments/results/first_push_choice_vs_seeds_centre.json

With box_com a run's first push is planned before anything is known of the centre of mass; on
box_corner that push costs about 0.4 pushes per run (``bench_adapt.py``'s ``oracle1`` against
``oracle``). This asks whether a first push chosen for its expected progress under the centre's
prior (QMDP: act as if the centre were known after the push, which box_com's estimate nearly is)
recovers part of it. Per query (the bench's seeded "both" goals), an arm gathers candidate first
pushes, scores each by a progress value of the pose it leads to, and executes the best in PyBullet;
the run then continues as ``bench_adapt.py``'s ``auto+predict+track@box_com`` from where the push
left the object, its adapter starting from that push (an object memory of one push). Pushes per run
count the first one. Arms:

- ``base``: the first push of the plan made with box_com at its start centre (what the bench does);
- ``seeds_centre``: the first pushes of 9 such plans (seeds ``seed + 1000 j``), scored at the start
  centre: choosing among plans alone, with no hedging;
- ``seeds_prior``: the same candidates, scored by the mean value over 9 centres spread over box_com's
  trained range (the start centre and the 8 points at ±80 % of its half ranges);
- ``centres_prior``: the first pushes of plans made with box_com at each of those 9 centres, scored
  over them (QMDP with candidates from every hypothesis).

The value of a pose is the continuous lower bound ``max(d / T, r / W)`` on the pushes left, with
``d`` and ``r`` the distance and turn to the goal beyond the planner's tolerances and ``T``, ``W``
box_com's largest translation and turn in one push (:class:`pokeplan.bounds.PushReach`). The JSON
gives, per object and arm, the pushes and replans per run and their paired difference from ``base``
with its standard error, and how often the arm chose a push other than ``base``'s. ``--summarise FILE``
pairs the runs of a result again, against the arm ``--against`` instead of ``base``, without running.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import save  # noqa: E402

ARMS = ("base", "seeds_centre", "seeds_prior", "centres_prior")
SPREAD = [(a, b) for a in (-0.8, 0.0, 0.8) for b in (-0.8, 0.0, 0.8) if (a, b) != (0.0, 0.0)]


def progress_value(pose, goal, reach, tol) -> float:
    """Continuous lower bound on the pushes from ``pose`` to ``goal`` (world poses; reach (T m, W rad);
    tol (m, rad))."""
    from pokeplan import se2

    d = max(0.0, math.hypot(goal[0] - pose[0], goal[1] - pose[1]) - tol[0])
    r = max(0.0, abs(float(se2.angle_difference(goal[2], pose[2]))) - tol[1])
    return max(d / reach[0], r / reach[1])


def run_one(job) -> dict:
    """One query, one arm: choose and execute the first push, then the rest of the run."""
    from pokeplan import se2
    from pokeplan.bench import TOLERANCES, _planner_tolerance, simulate_run
    from pokeplan.execute import ExecutionOptions
    from pokeplan.memory import ObjectMemory
    from pokeplan.model import load_model
    from pokeplan.objects import load_object
    from pokeplan.planner import Planner
    from pokeplan.worlds import load_factory

    obj, goal, start, seed, arm, reach = job
    cm = load_model("box_com")
    spec, mspec = load_object(obj), load_object("box_uniform")
    tol = TOLERANCES["pushnet"]
    pt = _planner_tolerance("both", tol)
    lo, hi = cm.com_range[:, 0], cm.com_range[:, 1]
    centres = [cm.com.copy()] + [(lo + hi) / 2 + np.array(f) * (hi - lo) / 2 for f in SPREAD]
    plans = {"base": [(centres[0], seed)], "centres_prior": [(c, seed) for c in centres]}.get(
        arm, [(centres[0], seed + 1000 * j) for j in range(len(centres))])
    cands = []
    for c, s in plans:
        p = Planner(cm.at(c), None, position_tolerance=pt[0], orientation_tolerance=pt[1]).plan(
            start, goal, time_limit=5.0, seed=s)
        if len(p.controls):
            cands.append(np.asarray(p.controls[0], float))
    feats = mspec.features(np.array(cands))
    scored = centres if arm in ("seeds_prior", "centres_prior") else centres[:1]
    models = [cm.at(c) for c in scored]
    start_pose = np.asarray(start, float)[None]
    scores = [np.mean([progress_value(se2.compose(start_pose, m.predict(feats[k:k + 1]))[0], goal, reach, pt)
                       for m in models]) for k in range(len(cands))]
    best = int(np.argmin(scores))
    w = load_factory(None)(spec, None, seed, False)
    try:
        w.reset(start)
        before = w.observe()
        w.push(cands[best])
        after = w.observe()
    finally:
        w.close()
    memory = ObjectMemory(mspec, obj)
    memory.add(feats[best], se2.relative(before, after))
    opts = ExecutionOptions(max_pushes=24, adapt=True, replan="prediction", track=True)
    rec = simulate_run(goal, after, obj, "box_com", None, "kayser", "both", seed=seed, success_tolerance=tol,
                       plan_tolerance=pt, options=opts, memory=memory)
    return {"object": obj, "arm": arm, "seed": seed, "success": rec.success, "pushes": 1 + rec.num_pushes,
            "replans": rec.num_replans, "other_than_base_candidate": best != 0}


def summarise(rows, objects, arms, against: str = "base") -> dict:
    """Per object and arm: pushes and replans per run and, for the arms other than ``against``, their
    difference from it paired by query, with its standard error."""
    out = {}
    for o in objects:
        base = {r["seed"]: r for r in rows if r["object"] == o and r["arm"] == against}
        for arm in arms:
            mine = {r["seed"]: r for r in rows if r["object"] == o and r["arm"] == arm}
            ks = sorted(set(base) & set(mine))
            cell = {"runs": len(ks), "success_pct": 100.0 * np.mean([mine[k]["success"] for k in ks]),
                    "pushes_per_run": float(np.mean([mine[k]["pushes"] for k in ks])),
                    "replans_per_run": float(np.mean([mine[k]["replans"] for k in ks]))}
            if arm != against:
                for key in ("pushes", "replans"):
                    d = np.array([mine[k][key] - base[k][key] for k in ks], float)
                    cell[f"{key}_minus_{against}"] = {"mean": float(d.mean()),
                                                 "standard_error": float(d.std(ddof=1) / math.sqrt(len(d)))}
                cell["other_than_base_pct"] = 100.0 * np.mean([mine[k]["other_than_base_candidate"] for k in ks])
            out[f"{o}|{arm}"] = cell
    return out


def report(summary: dict, against: str = "base") -> None:
    for k, v in summary.items():
        d = v.get(f"pushes_minus_{against}")
        print(f"{k:28s} pushes {v['pushes_per_run']:.2f}  replans {v['replans_per_run']:.2f}"
              + (f"  vs {against} {d['mean']:+.2f} ± {d['standard_error']:.2f}" if d else ""))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--seed", type=int, default=16)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--objects", default="box_uniform,box_biased,box_corner")
    ap.add_argument("--arms", default=",".join(ARMS))
    ap.add_argument("--out", default="experiments/results/first_push_choice.json")
    ap.add_argument("--summarise", default=None, help="a result of this script: pair its runs again, without running")
    ap.add_argument("--against", default="base", help="with --summarise: the arm the others are paired with")
    args = ap.parse_args()
    if args.summarise:
        from _results import load_results

        rows = load_results(args.summarise)["rows"]
        objects = list(dict.fromkeys(r["object"] for r in rows))
        arms = list(dict.fromkeys(r["arm"] for r in rows))
        if args.against not in arms:
            raise SystemExit(f"--against: {args.summarise} has no arm {args.against!r} ({', '.join(arms)})")
        summary = summarise(rows, objects, arms, args.against)
        report(summary, args.against)
        save(args.out, {"source": args.summarise, "against": args.against, "summary": summary})
        return
    arms = args.arms.split(",")
    if "base" not in arms or any(a not in ARMS for a in arms):
        raise SystemExit(f"--arms must include base and be among {', '.join(ARMS)}")
    if args.trials < 2 or args.workers < 1:
        raise SystemExit("--trials must be at least 2 and --workers at least 1")
    from pokeplan.backends import one_blas_thread_per_worker
    from pokeplan.bench import make_trials
    from pokeplan.bounds import PushReach
    from pokeplan.errors import PokeplanError
    from pokeplan.model import load_model
    from pokeplan.objects import load_object
    from pokeplan.planner import Planner

    objects = args.objects.split(",")
    try:
        for o in objects:
            load_object(o)
    except PokeplanError as exc:
        raise SystemExit(f"error: {exc}") from None
    cm = load_model("box_com")
    r = PushReach.of_model(cm, load_object("box_uniform"), Planner(cm).options.bounds)
    reach = (r.translation, r.rotation)
    trials = make_trials(["both"], ["box_uniform"], args.trials, seed=args.seed)
    jobs = [(o, t.goal, t.start, t.index, arm, reach) for o in objects for t in trials for arm in arms]
    with one_blas_thread_per_worker(), mp.get_context("spawn").Pool(args.workers) as pool:
        rows = pool.map(run_one, jobs, chunksize=1)
    summary = summarise(rows, objects, arms)
    report(summary)
    save(args.out, {"reach": {"translation_m": reach[0], "rotation_rad": reach[1]}, "summary": summary, "rows": rows})


if __name__ == "__main__":
    main()
