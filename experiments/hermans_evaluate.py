"""Leave-one-object-out evaluation of the Hermans et al. baseline (the paper's section V).

For each object: fit both regressors on the other objects' exploration trials
(``hermans_collect.py``), predict the scores on ``--candidates`` contacts of the held-out object,
and run ``--trials`` straight-line trials from the best predicted contact (lowest s_s) and as
many from random contacts, and the same for rotate trials (highest s_r), 5 s each as in
training. PyBullet is deterministic, so each test trial draws the object's yaw and a placement
error of the contact (N(0, ``--placement`` m) along the perimeter, a robot's) from its own seed;
the random trials draw their contact uniformly. Writes box plots like the paper's Fig. 8 (final
position error) and Fig. 9 (final heading error), one of push stability s_s, and a JSON with the
medians; prints them beside what the paper's text reports.

``--policy-runs N`` (default 5) also runs the HermansPolicy (with the held-out object's
leave-one-out model) and GRP through ``pokeplan.policies.run_policy`` on the benchmark's first N
seeded goals of each task (``pokeplan.bench.make_trials`` with ``--bench-seed``, the benchmark's
seed 0 by default; +-5 cm, +-10 degrees, 25 pushes).

    python experiments/hermans_evaluate.py [--rows experiments/results/hermans/trials.jsonl] [--trials 15]
        [--seed 0] [--policy-runs 5]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import zlib
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import RESULTS, save  # noqa: E402
from hermans_train import fit_groups, load_rows, spearman, with_features  # noqa: E402

from pokeplan import se2  # noqa: E402
from pokeplan.errors import PokeplanError  # noqa: E402
from pokeplan.hermans.controllers import rotate_trial, straight_trial  # noqa: E402
from pokeplan.hermans.learner import log_score  # noqa: E402
from pokeplan.hermans.policy import HermansPolicy  # noqa: E402
from pokeplan.objects import load_object  # noqa: E402
from pokeplan.worlds import PushWorld  # noqa: E402

OUT = RESULTS / "hermans"

# What the paper's text says of its Fig. 8 and Fig. 9 (PR2, 15 trials per object and mode; the
# figures' values are not in the text).
PAPER = {
    "straight": "median final position error of the learned contact below random for all 6 objects; "
                "small brush and toothpaste lower at every quartile; food box and large brush marginally "
                "better; camcorder and soap box about equal",
    "rotate": "learned better than random on toothpaste, food box, small brush, soap box; about equal on "
              "large brush, camcorder; toothpaste: best (minimum) heading error 0.80 rad learned vs 1.38 rad "
              "random (42% lower); food box never below 2 rad; small brush below 2 rad in just under half",
    "toothpaste_min_heading_error": {"learned": 0.80, "random": 1.38},
}


def stats(v) -> dict:
    v = np.asarray(v, float)
    q = np.percentile(v, [0, 25, 50, 75, 100])
    return {"min": float(q[0]), "q1": float(q[1]), "median": float(q[2]), "q3": float(q[3]), "max": float(q[4]),
            "mean": float(v.mean()),
            "values": v.round(5).tolist()}


def run_trials(spec, name: str, best: dict, n: int, seed: int, placement: float) -> dict:
    out = {}
    with PushWorld(spec) as world:
        for kind in ("straight", "rotate"):
            trial = straight_trial if kind == "straight" else rotate_trial
            for mode in ("learned", "random"):
                rows = []
                for j in range(n):
                    rng = np.random.default_rng([seed, zlib.crc32(name.encode()), ("straight", "rotate").index(kind), j])
                    yaw = float(rng.uniform(-math.pi, math.pi))
                    jitter = float(rng.normal(0.0, placement)) / spec.contour.perimeter
                    s_random = float(rng.random())
                    s = float(np.mod(best[kind] + jitter, 1.0)) if mode == "learned" else s_random
                    res = trial(world, spec, s, (0.0, 0.0, yaw))
                    rows.append(res.to_dict())
                out[f"{kind}/{mode}"] = rows
    return out


def policy_runs(name: str, model, n: int, seed: int) -> dict:
    from pokeplan.bench import make_trials
    from pokeplan.policies import GreedyReactivePolicy, run_policy

    spec = load_object(name)
    tol = (0.05, math.radians(10))
    out = {}
    trials = make_trials(("reposition", "reorient", "both"), (name,), n, seed)
    with PushWorld(spec) as world:
        for policy in ("hermans", "grp"):
            for t in trials:
                goal = np.array(t.goal)
                if policy == "hermans":
                    reactive = HermansPolicy(spec, t.task, model=model, position_tolerance=tol[0])
                else:
                    reactive = GreedyReactivePolicy(spec, t.task, position_tolerance=tol[0])
                world.reset(t.start)

                def success(p, task=t.task, goal=goal):
                    ok_p = math.hypot(p[0] - goal[0], p[1] - goal[1]) <= tol[0]
                    ok_r = abs(float(se2.angle_difference(p[2], goal[2]))) <= tol[1]
                    return {"reposition": ok_p, "reorient": ok_r, "both": ok_p and ok_r}[task]

                rec = run_policy(reactive, world.observe, world.execute, goal, success, 25, seed)
                out.setdefault(f"{policy}/{t.task}", []).append({"success": rec.success, "pushes": rec.num_pushes,
                                                                 "reason": rec.reason})
    return out


def box_plot(results: dict, objects: list[str], key: str, kind: str, ylabel: str, title: str, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(1.6 * len(objects) + 3.0, 3.6))
    for i, name in enumerate(objects):
        for k, mode in enumerate(("learned", "random")):
            v = [r[key] for r in results[name]["trials"][f"{kind}/{mode}"]]
            ax.boxplot([v], positions=[3 * i + k], widths=0.7, whis=(0, 100), patch_artist=True,
                       boxprops={"facecolor": "0.6" if mode == "learned" else "white"},
                       medianprops={"color": "k"})
    ax.set_xticks([3 * i + 0.5 for i in range(len(objects))], objects, rotation=15)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.plot([], [], "s", color="0.6", label="learned contact")
    ax.plot([], [], "s", mfc="white", mec="k", label="random contact")
    if kind == "rotate":
        ax.set_ylim(0.0, math.pi)  # the paper's Fig. 9 axis
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    print(f"wrote {path}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rows", type=Path, default=OUT / "trials.jsonl")
    ap.add_argument("--trials", type=int, default=15, help="test trials per object, controller and mode")
    ap.add_argument("--candidates", type=int, default=256)
    ap.add_argument("--placement", type=float, default=0.002, help="m, std of the contact's placement error")
    ap.add_argument("--policy-runs", type=int, default=5, help="benchmark goals per task for the policy check")
    ap.add_argument("--seed", type=int, default=1, help="test trials' seed (exploration used 0)")
    ap.add_argument("--bench-seed", type=int, default=0, help="seed of the benchmark goals of the policy check")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    rows = load_rows(args.rows)
    data = with_features(rows)
    objects = sorted({r["object"] for r in rows})
    grid = (np.arange(args.candidates) + 0.5) / args.candidates
    results = {}
    for name in objects:
        spec = load_object(name)
        model = fit_groups(data, [o for o in objects if o != name])
        pred = model.predict_contacts(spec, grid)
        best = {"straight": float(grid[np.argmin(pred["straight"])]), "rotate": float(grid[np.argmax(pred["rotate"])])}
        rho = {}
        for kind in ("straight", "rotate"):
            z, sc, names = data[kind]
            sel = names == name
            rho[kind] = spearman(getattr(model, kind).predict(z[sel]), log_score(sc[sel], kind))
        trials = run_trials(spec, name, best, args.trials, args.seed, args.placement)
        entry = {"best_s": best, "rho_held_out": rho, "trials": trials, "summary": {}}
        for kind, key in (("straight", "position_error"), ("straight", "score"), ("rotate", "heading_error"),
                          ("rotate", "score")):
            for mode in ("learned", "random"):
                entry["summary"][f"{kind}/{mode}/{key}"] = stats([r[key] for r in trials[f"{kind}/{mode}"]])
        if args.policy_runs > 0:
            runs = policy_runs(name, model, args.policy_runs, args.bench_seed)
            entry["policy"] = {k: {"success_rate": float(np.mean([r["success"] for r in v])),
                                   "mean_pushes_success": (float(np.mean([r["pushes"] for r in v if r["success"]]))
                                                           if any(r["success"] for r in v) else None),
                                   "runs": v} for k, v in runs.items()}
        results[name] = entry
        print(f"{name}: done ({time.perf_counter() - t0:.0f} s)", flush=True)
    box_plot(results, objects, "position_error", "straight", "final position error (m)",
             "straight-line pushes, 5 s (cf. Hermans et al. Fig. 8): learned (shaded) vs random (open)",
             OUT / "fig8_position_error.png")
    box_plot(results, objects, "heading_error", "rotate", "final heading error (rad)",
             "rotate pushes to 180 deg, 5 s (cf. Fig. 9): learned (shaded) vs random (open)",
             OUT / "fig9_heading_error.png")
    box_plot(results, objects, "score", "straight", "push stability s_s (m)",
             "straight-line pushes: mean distance from the straight line (eq. 1)", OUT / "push_stability.png")
    med = {name: {k: v["median"] for k, v in r["summary"].items()} for name, r in results.items()}
    mins = {name: {k: v["min"] for k, v in r["summary"].items()} for name, r in results.items()}
    pooled = {}
    for kind, key in (("straight", "position_error"), ("straight", "score"), ("rotate", "heading_error")):
        for mode in ("learned", "random"):
            pooled[f"{kind}/{mode}/{key}"] = stats([r[key] for n in objects
                                                   for r in results[n]["trials"][f"{kind}/{mode}"]])
        pooled[f"{kind}/{key}/objects_learned_median_better"] = int(sum(
            bool(med[n][f"{kind}/learned/{key}"] < med[n][f"{kind}/random/{key}"]) for n in objects))
    summary = {"objects": objects, "trials": args.trials, "placement_m": args.placement, "seed": args.seed,
               "bench_seed": args.bench_seed, "policy_runs": args.policy_runs,
               "medians": med, "minima": mins, "pooled": pooled, "paper": PAPER,
               "best_s": {n: results[n]["best_s"] for n in objects},
               "rho_held_out": {n: results[n]["rho_held_out"] for n in objects},
               "policy": {n: {k: {kk: vv for kk, vv in v.items() if kk != "runs"} for k, v in
                              results[n].get("policy", {}).items()} for n in objects},
               "time_s": round(time.perf_counter() - t0, 1)}
    save(OUT / "evaluate.json", {**summary, "per_object": results})
    print("\nfinal errors, median (min) over the trials, learned vs random contact:")
    print(f"{'object':16s} | {'position error m (Fig. 8)':>28s} | {'s_s mm':>14s} | {'heading error rad (Fig. 9)':>28s}"
          " | rho s_s, s_r")
    for n in objects:
        m, mi = med[n], mins[n]
        print(f"{n:16s} | {m['straight/learned/position_error']:.3f} ({mi['straight/learned/position_error']:.3f}) vs "
              f"{m['straight/random/position_error']:.3f} ({mi['straight/random/position_error']:.3f}) | "
              f"{1000 * m['straight/learned/score']:5.1f} vs {1000 * m['straight/random/score']:5.1f} | "
              f"{m['rotate/learned/heading_error']:.2f} ({mi['rotate/learned/heading_error']:.2f}) vs "
              f"{m['rotate/random/heading_error']:.2f} ({mi['rotate/random/heading_error']:.2f})      | "
              f"{results[n]['rho_held_out']['straight']:+.2f}, {results[n]['rho_held_out']['rotate']:+.2f}")
    print(f"objects where the learned median is lower: position error "
          f"{pooled['straight/position_error/objects_learned_median_better']}/{len(objects)}, s_s "
          f"{pooled['straight/score/objects_learned_median_better']}/{len(objects)}, heading error "
          f"{pooled['rotate/heading_error/objects_learned_median_better']}/{len(objects)}")
    print(f"paper, straight (Fig. 8): {PAPER['straight']}")
    print(f"paper, rotate (Fig. 9): {PAPER['rotate']}")
    if args.policy_runs > 0:
        print(f"\npolicy check (run_policy, PushWorld, {args.policy_runs} bench goals per task, +-5 cm / +-10 deg, "
              "25 pushes): success rate, mean pushes of the successes")
        for n in objects:
            print(f"{n:16s} " + "; ".join(f"{pol} {task} {cell}" for (task, pol), cell in policy_cells(summary, n)))
    print(f"time {summary['time_s']} s")
    write_markdown(summary, results, objects, OUT / "evaluate.md")
    return 0


def policy_cells(summary: dict, name: str) -> list[tuple[tuple[str, str], str]]:
    """((task, policy), "success % / mean pushes of the successes") of the policy check for one object."""
    out = []
    for task in ("reposition", "reorient", "both"):
        for pol in ("hermans", "grp"):
            v = summary["policy"][name][f"{pol}/{task}"]
            mp = v["mean_pushes_success"]
            out.append(((task, pol), f"{100 * v['success_rate']:.0f}% / {mp:.1f}" if mp is not None else "0%"))
    return out


def write_markdown(summary: dict, results: dict, objects: list[str], path: Path):
    """The tables of this run as markdown, for the README."""
    from _results import provenance

    med, mins = summary["medians"], summary["minima"]
    lines = [f"Made by `{provenance()['command']}` ({summary['time_s']} s); leave one object out, "
             f"{summary['trials']} test trials per object, controller and mode, 5 s each.", "",
             "| object | position error (m), learned / random: median (min) | s_s (mm), learned / random: median | "
             "heading error (rad), learned / random: median (min) | Spearman rho, held-out trials: s_s, s_r |",
             "| --- | --- | --- | --- | --- |"]
    for n in objects:
        m, mi = med[n], mins[n]
        lines.append(
            f"| {n} | {m['straight/learned/position_error']:.3f} ({mi['straight/learned/position_error']:.3f}) / "
            f"{m['straight/random/position_error']:.3f} ({mi['straight/random/position_error']:.3f}) | "
            f"{1000 * m['straight/learned/score']:.1f} / {1000 * m['straight/random/score']:.1f} | "
            f"{m['rotate/learned/heading_error']:.2f} ({mi['rotate/learned/heading_error']:.2f}) / "
            f"{m['rotate/random/heading_error']:.2f} ({mi['rotate/random/heading_error']:.2f}) | "
            f"{results[n]['rho_held_out']['straight']:+.2f}, {results[n]['rho_held_out']['rotate']:+.2f} |")
    p = summary["pooled"]
    lines += ["", f"Objects where the learned contact's median is lower: final position error "
              f"{p['straight/position_error/objects_learned_median_better']}/{len(objects)}, s_s "
              f"{p['straight/score/objects_learned_median_better']}/{len(objects)}, final heading error "
              f"{p['rotate/heading_error/objects_learned_median_better']}/{len(objects)}.", "",
              f"The paper (PR2, six household objects, 15 trials each): straight, {PAPER['straight']}; rotate, "
              f"{PAPER['rotate']}."]
    if summary.get("policy_runs"):
        lines += ["", f"Policy check: `run_policy` in PyBullet, the benchmark's first {summary['policy_runs']} goals of "
                  f"each task (seed {summary['bench_seed']}), +-5 cm / +-10 deg, 25 pushes; success rate / mean pushes "
                  "of the successes; the Hermans policy with each object's leave-one-out model.", "",
                  "| object | hermans reposition | grp reposition | hermans reorient | grp reorient | hermans both | "
                  "grp both |", "| --- | --- | --- | --- | --- | --- | --- |"]
        for n in objects:
            lines.append(f"| {n} | " + " | ".join(cell for _, cell in policy_cells(summary, n)) + " |")
    path.write_text("\n".join(lines) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    try:
        sys.exit(main())
    except PokeplanError as exc:
        print(f"hermans_evaluate: error: {exc}", file=sys.stderr)
        sys.exit(2)
