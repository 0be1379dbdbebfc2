"""Omrčen et al.'s Fig. 10: mean error of the predicted motion direction against training instances.

Usage (from the repository root):
    python experiments/omrcen_learning_curve.py [--sizes 10,25,50,100,200,400,867,1600] [--seeds 0,1,2,3,4]
        [--objects box_uniform,box_biased,triangle,hexagon,pentagon_biased]
        [--unseen pn_polygon_02,pn_polygon_07,pn_polygon_12,pn_ellipse_03,pn_ellipse_07,pn_ellipse_10]
        [--out experiments/results/omrcen/learning_curve.json] [--plot experiments/results/omrcen/learning_curve.png]

Data: the datasets of ``experiments/omrcen_train.py`` (see its docstring for the commands that make
them; a missing one is explored). Seen objects: 300 pushes of each are held out (a fixed seeded
draw) and never trained on; a network is trained on N instances drawn from the rest, spread evenly
over the seen objects (the paper: 867 instances of five objects), for every N and seed (the seed
draws the instances, the validation split and the initial weights). Each network is scored on the
held-out pushes of the seen objects and on 300 pushes of each unseen object (Push-Net's protocol
prisms, shapes no network saw). Error: the angle between the predicted and the observed direction
of the object centre's motion, averaged over the pushes (the paper's "error in velocity direction
prediction"). Reference: "the object moves along the push direction", which needs no learning.

The paper gives one number in its text: "up to 50 instances, the mean error is about 0.5 rad",
falling further from 200 instances on (Fig. 10 itself is not in our copy of the paper). Its data
are 867 instances of five real objects seen by a stereo camera; ours are PyBullet pushes.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import RESULTS, save  # noqa: E402
from omrcen_train import SEEN, dataset, dataset_runs, split  # noqa: E402

UNSEEN = ("pn_polygon_02", "pn_polygon_07", "pn_polygon_12", "pn_ellipse_03", "pn_ellipse_07", "pn_ellipse_10")
PAPER = {"instances": 50, "direction_error": 0.5, "note": "text of section VI: 'up to 50 instances, the mean error "
         "is about 0.5 rad'; lower from 200 instances on"}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="10,25,50,100,200,400,867,1600")
    ap.add_argument("--seeds", default="0,1,2,3,4")
    ap.add_argument("--objects", default=",".join(SEEN))
    ap.add_argument("--unseen", default=",".join(UNSEEN))
    ap.add_argument("--out", default=str(RESULTS / "omrcen" / "learning_curve.json"))
    ap.add_argument("--plot", default=str(RESULTS / "omrcen" / "learning_curve.png"))
    args = ap.parse_args()
    from pokeplan.omrcen import direction_errors, fit, load_training_set
    from pokeplan.omrcen.training import draw_per_object

    t0 = time.perf_counter()
    sizes = [int(s) for s in args.sizes.split(",")]
    seeds = [int(s) for s in args.seeds.split(",")]
    seen = [s for s in args.objects.split(",") if s]
    unseen = [s for s in args.unseen.split(",") if s]
    paths = {n: dataset(n) for n in [*seen, *unseen]}
    ts = load_training_set([paths[n] for n in seen])
    test_idx, pool = split(ts, 1000)
    test = ts.subset(test_idx)
    uts = load_training_set([paths[n] for n in unseen], max_per_object=300, seed=0)
    along = {"seen": float(np.abs(np.arctan2(test.targets[:, 1], test.targets[:, 0])).mean()),
             "unseen": float(np.abs(np.arctan2(uts.targets[:, 1], uts.targets[:, 0])).mean())}
    runs = []
    for n in sizes:
        for seed in seeds:
            idx = draw_per_object(ts, n, pool, seed)
            net, res = fit(ts.subset(idx), seed=seed)
            e_seen, e_unseen = direction_errors(net, test), direction_errors(net, uts)
            row = {"instances": n, "seed": seed, "seen": float(e_seen.mean()), "unseen": float(e_unseen.mean()),
                   "seen_median": float(np.median(e_seen)), "unseen_median": float(np.median(e_unseen)),
                   "unseen_per_object": {k: float(e_unseen[uts.objects == k].mean()) for k in uts.object_names},
                   **{k: v for k, v in res.to_dict().items() if k in ("epochs", "stop_reason", "seconds")}}
            runs.append(row)
            print(f"N={n:5d} seed {seed}: seen {row['seen']:.3f}  unseen {row['unseen']:.3f}  "
                  f"({row['epochs']} epochs, {row['seconds']:.1f} s)", flush=True)
    summary = []
    for n in sizes:
        rs = [r for r in runs if r["instances"] == n]
        summary.append({"instances": n, **{f"{k}_{stat}": float(f(np.array([r[k] for r in rs])))
                                           for k in ("seen", "unseen") for stat, f in (("mean", np.mean),
                                                                                      ("std", np.std))},
                        "seconds_mean": float(np.mean([r["seconds"] for r in rs]))})
    lines = ["| training instances | paper (rad) | seen objects, held-out pushes (rad) | unseen objects (rad) | "
             "LM seconds |", "| --- | --- | --- | --- | --- |"]
    for s in summary:
        paper = f"about {PAPER['direction_error']}" if s["instances"] <= PAPER["instances"] else ""
        lines.append(f"| {s['instances']} | {paper} | {s['seen_mean']:.3f} ± {s['seen_std']:.3f} | "
                     f"{s['unseen_mean']:.3f} ± {s['unseen_std']:.3f} | {s['seconds_mean']:.1f} |")
    lines.append(f"| object moves along the push (no learning) | | {along['seen']:.3f} | {along['unseen']:.3f} | |")
    table = "\n".join(lines)
    print(table)
    results = {"sizes": sizes, "seeds": seeds, "objects": seen, "unseen": unseen, "paper": PAPER,
               "test_instances": {"seen": len(test), "unseen": len(uts)}, "along_push": along,
               "summary": summary, "runs": runs, "table": table,
               "datasets": {n: {"path": str(p), "runs": dataset_runs(p)} for n, p in paths.items()},
               "seconds": time.perf_counter() - t0}
    save(args.out, results)
    plot(summary, along, args.plot, len(seeds))


def plot(summary, along, path, n_seeds):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = np.array([s["instances"] for s in summary])
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for key, colour, label in (("seen", "C0", "seen objects (held-out pushes)"), ("unseen", "C1", "unseen objects")):
        m = np.array([s[f"{key}_mean"] for s in summary])
        sd = np.array([s[f"{key}_std"] for s in summary])
        ax.plot(x, m, "o-", color=colour, label=f"{label}, mean of {n_seeds} seeds")
        ax.fill_between(x, m - sd, m + sd, color=colour, alpha=0.2)
        ax.axhline(along[key], color=colour, ls=":", lw=1, label=f"moves along the push ({key})")
    ax.plot([PAPER["instances"]], [PAPER["direction_error"]], "k*", ms=12, label="Omrčen et al.: about 0.5 rad at 50")
    ax.set_xscale("log")
    ax.set_xlabel("training instances")
    ax.set_ylabel("mean direction error (rad)")
    ax.set_ylim(0, 0.6)
    ax.set_title("Fig. 10: error of the predicted motion direction")
    ax.legend(fontsize=7)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")


if __name__ == "__main__":
    sys.exit(main())
