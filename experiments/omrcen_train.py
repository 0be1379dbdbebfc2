"""Train the shipped Omrčen pushing rule on several objects and check it in closed loop.

Usage (from the repository root):
    python experiments/omrcen_train.py [--objects box_uniform,box_biased,triangle,hexagon,pentagon_biased]
        [--per-object 400] [--restarts 3] [--seed 0] [--out models/omrcen.safetensors]
        [--trials 10] [--unseen pn_polygon_02,pn_polygon_07,pn_ellipse_03,pn_ellipse_10]
        [--json experiments/results/omrcen/train.json] [--rows experiments/results/omrcen/README_rows.md]

Data (git-ignored, under data/; a missing file is explored here with the same settings):
    data/box_uniform.sqlite      pokeplan explore --object box_uniform --samples 3000 --out data/box_uniform.sqlite --seed 0 --workers 2
    data/box_biased.sqlite       pokeplan explore --object box_biased --samples 1000 --out data/box_biased.sqlite --seed 5 --workers 2
    data/triangle.sqlite         pokeplan explore --object triangle --samples 1500 --out data/triangle.sqlite --seed 0 --workers 1
    data/hexagon.sqlite          pokeplan explore --object hexagon --samples 1500 --out data/hexagon.sqlite --seed 0 --workers 1
    data/pentagon_biased.sqlite  pokeplan explore --object pentagon_biased --samples 1500 --out data/pentagon_biased.sqlite --seed 0 --workers 1
    data/protocol/pn_*.sqlite    python experiments/train_protocol_models.py --samples 3000 --seed 0
                                 (Push-Net's protocol prisms, never trained on here: the unseen objects)

Training: ``--per-object`` instances of each object (a seeded draw; the rest of its samples stay
out), 15 % of them for early stopping, Levenberg-Marquardt from ``--restarts`` Nguyen-Widrow
initialisations (seeds ``seed .. seed + restarts - 1``); the one with the lowest validation error
is kept (retraining from a few initialisations is the usual practice with ``trainlm``). Scored on
300 held-out pushes of every training object and 300 of every unseen object: the Fig. 10 error
(mean angle between the predicted and the observed direction of the centre's motion) and, as a
forward model, the translation error of the predicted displacement. Then ``--trials`` closed-loop
re-positioning runs per object in PyBullet (Push-Net's protocol goals: start at the table centre
with a random orientation, goal offset U(-0.3, 0.3) m in x and y, success within 5 cm in at most 25
pushes; seeded). Writes the model, the JSON and a section for models/README.md.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import RESULTS, save  # noqa: E402

SEEN = ("box_uniform", "box_biased", "triangle", "hexagon", "pentagon_biased")
UNSEEN = ("pn_polygon_02", "pn_polygon_07", "pn_ellipse_03", "pn_ellipse_10")
# object -> (dataset, samples, seed, workers) as it was made; a missing file is explored with these
DATA = {
    "box_uniform": ("data/box_uniform.sqlite", 3000, 0, 2),
    "box_biased": ("data/box_biased.sqlite", 1000, 5, 2),
    "triangle": ("data/triangle.sqlite", 1500, 0, 1),
    "hexagon": ("data/hexagon.sqlite", 1500, 0, 1),
    "pentagon_biased": ("data/pentagon_biased.sqlite", 1500, 0, 1),
}
TEST_PER_OBJECT = 300
OUT_DIR = RESULTS / "omrcen"


def dataset(name: str) -> Path:
    """The dataset of ``name``, explored now if it is missing (see the module docstring)."""
    from pokeplan.explore import explore
    from pokeplan.objects import load_object

    path, samples, seed, workers = DATA.get(name, (f"data/protocol/{name}.sqlite", 3000, 0, 2))
    path = Path(path)
    if not path.is_file():
        print(f"exploring {samples} pushes of {name} into {path} (seed {seed}, {workers} workers)", flush=True)
        explore(load_object(name), samples, path, seed=seed, workers=workers)
    return path


def dataset_runs(path) -> list:
    from pokeplan.dataset import Dataset

    with Dataset.open(path) as ds:
        return [{k: r[k] for k in ("seed", "workers", "requested", "status", "samples")} for r in ds.runs()]


def split(ts, seed: int):
    """(test, pool): TEST_PER_OBJECT held-out instances of each object (a seeded draw) and the rest."""
    from pokeplan.omrcen.training import draw_per_object

    test = np.concatenate([draw_per_object(ts, TEST_PER_OBJECT, np.flatnonzero(ts.objects == n), seed + i)
                           for i, n in enumerate(ts.object_names)])
    return np.sort(test), np.setdiff1d(np.arange(len(ts)), test)


def scores(net, ts) -> dict:
    """Per object and over all: the Fig. 10 direction error (mean, median), the same for "moves
    along the push", and the translation error (mm) of the predicted displacement."""
    from pokeplan.errors import PokeplanError
    from pokeplan.model import load_model
    from pokeplan.omrcen.training import direction_errors

    err = direction_errors(net, ts)
    along = np.abs(np.arctan2(ts.targets[:, 1], ts.targets[:, 0]))
    trans = np.zeros(len(ts))
    for name in ts.object_names:
        m = ts.objects == name
        pred = net.predict(ts.specs[name], ts.features[m])
        trans[m] = np.hypot(*(pred[:, :2] - ts.displacement[m, :2]).T) * 1000
    kayser = np.full(len(ts), np.nan)  # reference: the shipped per-object Kayser MLP, where there is one
    for name in ts.object_names:
        m = ts.objects == name
        try:
            fm = load_model(name)
        except PokeplanError:
            continue
        pred = fm.predict(ts.features[m])
        phi = ts.features[m, 2] + ts.features[m, 3]
        a = np.arctan2(pred[:, 1], pred[:, 0]) - phi
        b = np.arctan2(ts.targets[m, 1], ts.targets[m, 0])
        kayser[m] = np.abs((a - b + math.pi) % (2 * math.pi) - math.pi)
    out = {}
    for name in [*ts.object_names, "all"]:
        m = np.ones(len(ts), bool) if name == "all" else ts.objects == name
        k = kayser[m]
        out[name] = {"direction_error_mean": float(err[m].mean()), "direction_error_median": float(np.median(err[m])),
                     "along_push_mean": float(along[m].mean()), "translation_error_mm": float(trans[m].mean()),
                     "kayser_direction_error_mean": float(k.mean()) if np.isfinite(k).all() else None,
                     "instances": int(m.sum())}
    return out


def _trial(task: str, name: str, k: int, seed: int):
    """(start, goal, success, overhang goal or None, world factory) of closed-loop trial k: Push-Net's
    protocol goals (the same for every object), or the bench's overhang trial (edge +x, 3 cm, the
    centre of mass 2 cm inside, from (0, U(-0.2, 0.2), U(-pi, pi)))."""
    from pokeplan.objects import load_object
    from pokeplan.worlds import PushWorld

    rng = np.random.default_rng([seed, k])
    tol, ang = 0.05, math.radians(10)
    if task == "overhang":
        from pokeplan.scene import load_scene
        from pokeplan.search.goal import OverhangGoal
        from pokeplan.worlds.pybullet import table_edge_world

        start = np.array([0.0, rng.uniform(-0.2, 0.2), rng.uniform(-math.pi, math.pi)])
        g = OverhangGoal.for_object(load_object(name), "+x", 0.03, load_scene(None).workspace, 0.02, along=start[1])
        return start, np.asarray(g.pose), (lambda p: bool(g.contains(np.asarray(p)[None])[0])), g, table_edge_world
    start = np.array([0.0, 0.0, rng.uniform(-math.pi, math.pi)])
    dxy = rng.uniform(-0.3, 0.3, 2)
    dth = rng.uniform(-math.pi / 2, math.pi / 2)
    goal = np.array([*(start[:2] + (dxy if task != "reorient" else 0.0)), start[2] + (dth if task != "reposition" else 0.0)])

    def success(p):
        near = math.hypot(p[0] - goal[0], p[1] - goal[1]) <= tol
        turned = abs(math.remainder(p[2] - goal[2], 2 * math.pi)) <= ang
        return {"reposition": near, "reorient": turned, "both": near and turned}[task]

    return start, goal, success, None, (lambda spec, scene=None, seed=0, gui=False: PushWorld(spec))


def closed_loop(net, objects, trials: int, seed: int, task: str) -> dict:
    from pokeplan.errors import InvalidArgument
    from pokeplan.objects import load_object
    from pokeplan.omrcen import OmrcenPolicy
    from pokeplan.policies import run_policy

    out = {}
    for name in objects:
        rows = []
        for k in range(trials):
            try:
                start, goal, success, edge_goal, factory = _trial(task, name, k, seed)
                policy = OmrcenPolicy(name, "reposition" if task == "overhang" else task, model=net,
                                      position_tolerance=0.05, overhang=edge_goal)
            except InvalidArgument as exc:  # an overhang this footprint cannot make
                print(f"  {task} {name}: skipped ({exc})", flush=True)
                break
            t0 = time.perf_counter()
            world = factory(load_object(name))
            try:
                world.reset(start)
                rec = run_policy(policy, world.observe, world.execute, goal, success, 25, seed=k)
            finally:
                world.close()
            rows.append({"success": rec.success, "reason": rec.reason, "pushes": rec.num_pushes,
                         "final_pose": rec.final_pose.tolist(), "goal": goal.tolist(), "start": start.tolist(),
                         "seconds": time.perf_counter() - t0})
        if not rows:
            continue
        ok = [r["pushes"] for r in rows if r["success"]]
        out[name] = {"success": float(np.mean([r["success"] for r in rows])),
                     "pushes_mean": float(np.mean(ok)) if ok else None, "pushes_std": float(np.std(ok)) if ok else None,
                     "seconds_per_push": float(sum(r["seconds"] for r in rows) / max(1, sum(r["pushes"] for r in rows))),
                     "runs": rows}
        print(f"  {task} {name}: {out[name]['success']:.0%} success, "
              f"{out[name]['pushes_mean'] if ok else float('nan'):.2f} pushes", flush=True)
    return out


TASK_TEXT = {"reposition": "goal position U(-0.3, 0.3) m away in x and y, success within 5 cm",
             "reorient": "goal angle U(-90, 90) degrees away, success within 10 degrees",
             "both": "both at once, success within 5 cm and 10 degrees",
             "overhang": "from (0, U(-0.2, 0.2), U(-pi, pi)) until the footprint overhangs table edge +x by 3 cm with "
                         "the centre of mass 2 cm inside (pokeplan.worlds.pybullet:table_edge_world)"}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--objects", default=",".join(SEEN))
    ap.add_argument("--unseen", default=",".join(UNSEEN))
    ap.add_argument("--per-object", type=int, default=400)
    ap.add_argument("--restarts", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--tasks", default="reposition", help="closed-loop tasks: reposition, reorient, both, overhang")
    ap.add_argument("--evaluate-only", action="store_true", help="score the model at --out instead of training one")
    ap.add_argument("--out", default="models/omrcen.safetensors")
    ap.add_argument("--json", default=str(OUT_DIR / "train.json"))
    ap.add_argument("--rows", default=str(OUT_DIR / "README_rows.md"))
    args = ap.parse_args()
    from pokeplan.omrcen import OmrcenNetwork, fit, load_training_set
    from pokeplan.omrcen.training import draw_per_object

    t_start = time.perf_counter()
    seen = [s for s in args.objects.split(",") if s]
    unseen = [s for s in args.unseen.split(",") if s]
    tasks = [s for s in args.tasks.split(",") if s]
    paths = {n: dataset(n) for n in [*seen, *unseen]}
    ts = load_training_set([paths[n] for n in seen])
    test, pool = split(ts, args.seed + 1000)
    uts = load_training_set([paths[n] for n in unseen], max_per_object=TEST_PER_OBJECT, seed=args.seed)
    command = ("python experiments/omrcen_train.py " + " ".join(sys.argv[1:])).strip()
    fits = []
    if args.evaluate_only:
        net = OmrcenNetwork.load(args.out)
    else:
        train = ts.subset(draw_per_object(ts, min(args.per_object * len(seen), len(pool)), pool, args.seed))
        best = None
        for r in range(args.restarts):
            net, res = fit(train, seed=args.seed + r)
            fits.append({"seed": args.seed + r, **res.to_dict()})
            print(f"restart {r}: {res.to_dict()}", flush=True)
            if best is None or res.val_mse < best[1].val_mse:
                best = (net, res)
        net = best[0]
    seen_scores, unseen_scores = scores(net, ts.subset(test)), scores(net, uts)
    t_fit = time.perf_counter() - t_start
    if not args.evaluate_only:
        net.meta.update({"made_by": command, "restarts": fits,
                         "test": {"seen": seen_scores["all"], "unseen": unseen_scores["all"]}})
        net.save(args.out)
        print(f"wrote {args.out}")
    step = 0.05  # OmrcenPolicy's default push length
    loops = {task: closed_loop(net, [*seen, *unseen], args.trials, args.seed, task) for task in tasks} \
        if args.trials else {}
    results = {
        "objects": seen, "unseen": unseen, "per_object": args.per_object, "instances": net.meta.get("instances"),
        "restarts": fits, "kept_seed": net.meta.get("seed"), "model": args.out, "evaluate_only": args.evaluate_only,
        "datasets": {n: {"path": str(p), "runs": dataset_runs(p)} for n, p in paths.items()},
        "test_seen": seen_scores, "test_unseen": unseen_scores, "closed_loop": loops, "step": step,
        "seconds_training": None if args.evaluate_only else t_fit, "seconds_total": time.perf_counter() - t_start,
    }
    save(args.json, results)
    rows = []
    if not args.evaluate_only:
        rows += [
            "## omrcen (Omrčen et al. pushing rule, one network for all shapes)", "",
            f"`{command}` ({t_fit:.0f} s to explore what was missing and train; "
            f"{sum(net.meta['instances'].values())} training instances and {net.meta['validation_instances']} for "
            f"validation, best of {args.restarts} initialisations). A 300-10-3 tansig network on 20 x 15 retina images "
            "(1 cm per pixel), Levenberg-Marquardt; outputs: the displacement per meter of push in the push frame. "
            "Load with `pokeplan.omrcen.OmrcenNetwork.load(\"models/omrcen.safetensors\")`.", "",
            "| objects | mean direction error (rad) | median | object moves along the push | translation error (mm) "
            "| shipped per-object Kayser model, direction error |",
            "| --- | --- | --- | --- | --- | --- |",
        ]
        for label, sc in (("seen (300 held-out pushes each)", seen_scores),
                          ("unseen prisms (300 pushes each)", unseen_scores)):
            for name, s in sc.items():
                k = s["kayser_direction_error_mean"]
                rows.append(f"| {label if name == 'all' else name} | {s['direction_error_mean']:.3f} | "
                            f"{s['direction_error_median']:.3f} | {s['along_push_mean']:.3f} | "
                            f"{s['translation_error_mm']:.2f} | {'—' if k is None else f'{k:.3f}'} |")
        rows += ["", "(The shipped box_uniform Kayser model was trained on data/box_uniform.sqlite itself, so some of "
                 "these test pushes were in its training split; the other shipped models were trained on other "
                 "explorations.)"]
    for task, loop in loops.items():
        rows += ["", f"Closed loop, task {task} (`OmrcenPolicy`, {step * 100:g} cm pushes, {args.trials} seeded trials "
                 f"per object, {TASK_TEXT[task]}, at most 25 pushes; `{command}`):", "",
                 "| object | success | pushes (successful runs) |", "| --- | --- | --- |"]
        for name, s in loop.items():
            p = "—" if s["pushes_mean"] is None else f"{s['pushes_mean']:.2f} ± {s['pushes_std']:.2f}"
            rows.append(f"| {name}{' (unseen)' if name in unseen else ''} | {s['success']:.0%} | {p} |")
        ok = [r["pushes"] for s in loop.values() for r in s["runs"] if r["success"]]
        n_runs = sum(len(s["runs"]) for s in loop.values())
        rows.append(f"| all | {len(ok) / max(1, n_runs):.0%} | {np.mean(ok) if ok else float('nan'):.2f} ± "
                    f"{np.std(ok) if ok else float('nan'):.2f} |")
    rows.append("")
    Path(args.rows).parent.mkdir(parents=True, exist_ok=True)
    with open(args.rows, "a") as fh:
        fh.write("\n".join(rows) + "\n")
    print("\n".join(rows))
    print(f"total {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    sys.exit(main())
