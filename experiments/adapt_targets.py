"""Issue 11's closed-loop targets, checked on a bench_adapt.py result with standard errors.

Usage (from the repository root):
    python experiments/adapt_targets.py experiments/results/bench_adapt_com_fresh.json
        [--method auto+predict@box_com] [--baseline none] [--own box_uniform] [--from-index K] [--out FILE.json]

For every simulated object but ``--own``, with ``--method`` against ``--baseline`` (both in the file):

- replans per run, their ratio to the baseline's (target: at most 0.5), and a 95 % bootstrap interval of
  the ratio (trials resampled, 2000 times, seed 0);
- pushes per run against ``--own``'s (the uniform box with its own model) with the baseline's rule and
  with ``--method``'s rules (``none`` with its ``+predict`` and ``+track``, where the result has it): the mean difference and its standard error, paired by trial (every object
  runs the same seeded goals, so trial i of two objects is the same query);
- the first plan's time (the same query for every method), the mean time per plan call (target: at
  most 1.3 times the baseline's), the mean time of the calls after a run's first (its replans) and
  the planning time per run, as ratios to the baseline's; the median run's mean time per call as a
  ratio too, and the share of the planning time that the three slowest runs took (baseline, method),
  which tell a few calls at the time limit from a slower planner; and the time per push spent outside
  planning and the world (adapting, tracking), for the baseline and the method.

``--from-index K`` (a ``bench_adapt.py --sequence`` result) keeps only the runs at place K or later in
their sequence: with a ``+memory`` method, the runs that start from what K earlier runs learned.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import load_results, save  # noqa: E402


def by_seed(rows, obj, method):
    return {r["seed"]: r for r in rows if r["object"] == obj and r["method"] == method}


def own_rule_of(method: str, methods, baseline: str) -> str:
    """The method without adaptation but with its execution rules (``none+predict+track`` for
    ``auto+predict+track@box_com``; else the longest prefix of them the result has, ``none+predict``);
    else the baseline."""
    rules = [x for x in ("predict", "track") if f"+{x}" in method.partition("@")[0]]
    for k in range(len(rules), 0, -1):
        candidate = "+".join(["none", *rules[:k]])
        if candidate in methods:
            return candidate
    return baseline


def replan_call_time(runs) -> float:
    """The mean time of the plan calls after each run's first (its replans), pooled over the runs."""
    total = sum(r["plan_time_per_call_s"] * r["plan_calls"] - (r.get("first_plan_time_s") or 0.0) for r in runs
                if r["plan_calls"] > 1)
    calls = sum(r["plan_calls"] - 1 for r in runs if r["plan_calls"] > 1)
    return total / calls if calls else float("nan")


def overhead_per_push(runs) -> float:
    """Seconds per push a run spends outside planning and the world's pushes (adapting, tracking,
    observing, and a plan call's setup beyond its planning time), pooled; NaN for rows without run
    times."""
    if not all("run_time_s" in r for r in runs):
        return float("nan")
    rest = sum(r["run_time_s"] - r["execute_time_s"] - r["plan_time_per_call_s"] * r["plan_calls"] for r in runs)
    return rest / max(sum(r["pushes"] for r in runs), 1)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("result")
    ap.add_argument("--method", default="auto+predict@box_com")
    ap.add_argument("--baseline", default="none")
    ap.add_argument("--own", default="box_uniform")
    ap.add_argument("--from-index", type=int, default=0,
                    help="only runs at this place or later in their sequence (bench_adapt.py --sequence)")
    ap.add_argument("--out", default=None, help="default: the result's name with _targets")
    args = ap.parse_args()
    data = load_results(args.result)
    if args.from_index < 0:
        raise SystemExit("error: --from-index must be 0 or more")
    rows = [r for r in data["rows"] if r.get("sequence_index", 0) >= args.from_index]
    if not rows:
        raise SystemExit(f"error: {args.result} has no runs at place {args.from_index} or later in a sequence")
    objects = sorted({r["object"] for r in rows} - {args.own})
    methods = {r["method"] for r in rows}
    for m in (args.method, args.baseline):
        if m not in methods:
            raise SystemExit(f"error: {args.result} has no method {m!r} (it has {', '.join(sorted(methods))})")
    # the own object's pushes under the baseline's rule (the same rule, no adaptation) and the method's rule
    own_rule = own_rule_of(args.method, methods, args.baseline)
    own = {"baseline_rule": by_seed(rows, args.own, args.baseline), "method_rule": by_seed(rows, args.own, own_rule)}
    rng = np.random.default_rng(0)
    out = {}
    for o in objects:
        base, meth = by_seed(rows, o, args.baseline), by_seed(rows, o, args.method)
        seeds = sorted(set(base) & set(meth))
        rb = np.array([base[s]["replans"] for s in seeds], float)
        rm = np.array([meth[s]["replans"] for s in seeds], float)
        idx = rng.integers(0, len(seeds), (2000, len(seeds)))
        ratios = rm[idx].mean(axis=1) / np.maximum(rb[idx].mean(axis=1), 1e-9)
        pm = np.array([meth[s]["pushes"] for s in seeds], float)
        entry = {"trials": len(seeds), "replans_baseline": rb.mean(), "replans_method": rm.mean(),
                 "replans_ratio": rm.mean() / max(rb.mean(), 1e-9),
                 "replans_ratio_95": [float(np.percentile(ratios, 2.5)), float(np.percentile(ratios, 97.5))],
                 "pushes_method": pm.mean()}
        for key, ref in own.items():
            common = [s for s in seeds if s in ref]
            d = np.array([meth[s]["pushes"] - ref[s]["pushes"] for s in common], float)
            entry[f"pushes_minus_own_{key}"] = {"own_rule": args.baseline if key == "baseline_rule" else own_rule,
                                                "own_pushes": float(np.mean([ref[s]["pushes"] for s in common])),
                                                "mean": float(d.mean()),
                                                "standard_error": float(d.std(ddof=1) / np.sqrt(len(d)))}
        first = [np.mean([x[s].get("first_plan_time_s") or np.nan for s in seeds]) for x in (base, meth)]
        per_call = [np.mean([x[s]["plan_time_per_call_s"] for s in seeds]) for x in (base, meth)]
        per_run = [np.mean([x[s]["plan_time_per_call_s"] * x[s]["plan_calls"] for s in seeds]) for x in (base, meth)]
        entry["first_plan_time_ratio"] = first[1] / first[0]
        entry["plan_time_per_run_ratio"] = per_run[1] / per_run[0]
        entry["plan_time_per_call_ratio"] = per_call[1] / per_call[0]
        # robust to a few calls that run into the time limit: the median run's mean per call, and the
        # share of the method's planning time its three slowest runs took
        med = [np.median([x[s]["plan_time_per_call_s"] for s in seeds]) for x in (base, meth)]
        entry["plan_time_per_call_median_ratio"] = med[1] / med[0]
        shares = []
        for x in (base, meth):
            totals = np.sort([x[s]["plan_time_per_call_s"] * x[s]["plan_calls"] for s in seeds])[::-1]
            shares.append(float(totals[:3].sum() / max(totals.sum(), 1e-12)))
        entry["plan_time_share_of_slowest_3_runs"] = shares
        # the replans alone: the per-call mean also depends on how many short replans a method makes
        replan_calls = [replan_call_time([x[s] for s in seeds]) for x in (base, meth)]
        entry["replan_call_time_ratio"] = replan_calls[1] / replan_calls[0]
        entry["overhead_per_push_ms"] = [1000 * overhead_per_push([x[s] for s in seeds]) for x in (base, meth)]
        out[o] = {k: (float(v) if isinstance(v, (np.floating, float)) else v) for k, v in entry.items()}
        e = out[o]
        po, pb = e["pushes_minus_own_method_rule"], e["pushes_minus_own_baseline_rule"]
        print(f"{o:12s} replans {e['replans_baseline']:.2f} -> {e['replans_method']:.2f} (x{e['replans_ratio']:.2f}, "
              f"95 % {e['replans_ratio_95'][0]:.2f}..{e['replans_ratio_95'][1]:.2f}); pushes {e['pushes_method']:.2f}, "
              f"own {po['own_pushes']:.2f} ({po['own_rule']}): {po['mean']:+.2f} ± {po['standard_error']:.2f}, "
              f"own {pb['own_pushes']:.2f} ({pb['own_rule']}): {pb['mean']:+.2f} ± {pb['standard_error']:.2f}; "
              f"first plan x{e['first_plan_time_ratio']:.2f}, per call x{e['plan_time_per_call_ratio']:.2f}, per replan "
              f"x{e['replan_call_time_ratio']:.2f}, per run x{e['plan_time_per_run_ratio']:.2f}")
    dest = args.out or str(Path(args.result).with_name(Path(args.result).stem + "_targets.json"))
    save(dest, {"source": args.result, "method": args.method, "baseline": args.baseline, "own": args.own,
                "from_index": args.from_index, "objects": out})


if __name__ == "__main__":
    main()
