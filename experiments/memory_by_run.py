"""Replans and pushes by a run's place in its sequence, from a ``bench_adapt.py --sequence`` result.

Usage (from the repository root):
    python experiments/memory_by_run.py experiments/results/bench_adapt_memory.json [--merge OTHER.json ...]
        [--out experiments/results/bench_adapt_memory_by_run.json] [--plot experiments/results/bench_adapt_memory_by_run.png]

For every object and method: replans and pushes per run at each place in the sequences (run 1 is
every method's first run of the object; a ``+memory`` method's later runs start from what the
earlier runs of their sequence learned), and over runs 2 and later. The plot draws the replans per
run against the place, one panel per object, with the standard error over the sequences.

``--merge`` adds the rows of other ``bench_adapt.py`` results made on the same queries (the same
``--seed`` and ``--trials``, any ``--sequence``; e.g. objects planned with networks of their own): each
of their runs takes the place that the run of the same query has in the main result.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import load_results, save  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("result")
    ap.add_argument("--merge", nargs="*", default=[], help="more bench_adapt.py results on the same queries")
    ap.add_argument("--out", default=None, help="default: the result's name with _by_run.json")
    ap.add_argument("--plot", default=None, help="default: the result's name with _by_run.png")
    args = ap.parse_args()
    rows = load_results(args.result)["rows"]
    if not any(r.get("sequence_index", 0) > 0 for r in rows):
        raise SystemExit(f"error: {args.result} has no sequences (run bench_adapt.py with --sequence 2 or more)")
    place = {r["seed"]: r.get("sequence_index", 0) for r in rows}  # a query's place: the same for every object
    for other in args.merge:
        more = load_results(other)["rows"]
        if any(r["seed"] not in place for r in more):
            raise SystemExit(f"error: {other} has queries that {args.result} does not (another --seed or --trials)")
        rows += [r | {"sequence_index": place[r["seed"]]} for r in more]
    objects = list(dict.fromkeys(r["object"] for r in rows))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    places = sorted({r.get("sequence_index", 0) for r in rows})
    out = {}
    for o in objects:
        for m in methods:
            rs = [r for r in rows if r["object"] == o and r["method"] == m]
            if not rs:  # a merged method of another object
                continue
            entry = {"by_place": []}
            for k in places:
                ri = [r for r in rs if r.get("sequence_index", 0) == k]
                rep = np.array([r["replans"] for r in ri], float)
                entry["by_place"].append({"place": k + 1, "runs": len(ri), "replans_per_run": float(rep.mean()),
                                          "replans_standard_error": float(rep.std(ddof=1) / np.sqrt(len(rep))),
                                          "pushes_per_run": float(np.mean([r["pushes"] for r in ri]))})
            later = [r for r in rs if r.get("sequence_index", 0) >= 1]
            entry["runs_2_and_later"] = {"runs": len(later),
                                         "replans_per_run": float(np.mean([r["replans"] for r in later])),
                                         "pushes_per_run": float(np.mean([r["pushes"] for r in later]))}
            out[f"{o}|{m}"] = entry
            print(f"{o:12s} {m:28s} " + "  ".join(f"{p['replans_per_run']:.2f} ({p['pushes_per_run']:.2f})"
                                                  for p in entry["by_place"]))
    stem = Path(args.result).with_suffix("")
    dest = args.out or f"{stem}_by_run.json"
    save(dest, {"source": args.result, "merged": args.merge, "by_object_and_method": out})
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = min(3, len(objects))
    fig, axes = plt.subplots((len(objects) + cols - 1) // cols, cols, figsize=(4.2 * cols, 3.2 * ((len(objects) + cols - 1) // cols)),
                             squeeze=False, sharex=True)
    x = np.array(places) + 1
    for ax, o in zip(axes.flat, objects):
        for m in (m for m in methods if f"{o}|{m}" in out):
            bp = out[f"{o}|{m}"]["by_place"]
            y = np.array([p["replans_per_run"] for p in bp])
            e = np.array([p["replans_standard_error"] for p in bp])
            label = m.replace("data/own_models/", "").replace(".safetensors", "")  # a merged model's path
            line, = ax.plot(x, y, marker="o", ms=3, label=label, ls="-" if "memory" in m else "--")
            ax.fill_between(x, y - e, y + e, color=line.get_color(), alpha=0.12)
        ax.set_title(o, fontsize=10)
        ax.set_xticks(x)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("run of the object in its sequence")
    for ax in axes[:, 0]:
        ax.set_ylabel("replans per run")
    for ax in list(axes.flat)[len(objects):]:
        ax.axis("off")
    handles = {}
    for ax in axes.flat:  # every method once, also those only some panels have (merged own networks)
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    fig.legend(handles.values(), handles.keys(), fontsize=7, loc="lower center", ncol=min(5, len(handles)))
    fig.tight_layout(rect=(0, 0.04 * ((len(handles) + 4) // 5), 1, 1))
    plot = args.plot or f"{stem}_by_run.png"
    fig.savefig(plot, dpi=110)
    print(f"wrote {plot}")


if __name__ == "__main__":
    main()
