"""Planning time per call with an adapted model against the unadapted network, on the same plan calls.

Usage (from the repository root):
    python experiments/adapt_call_time.py [--trials 100] [--seed 5] [--workers 2] [--sequence 5]
        [--objects box_biased,box_corner] [--methods auto+predict+track,auto+predict+track@box_com]
        [--model box_uniform] [--out experiments/results/adapt_call_time.json]

A bench_adapt.py result's mean time per plan call compares different calls: a method that replans
less keeps mostly its runs' first plans, which are longer than the short replans near the goal that
make up ``none``'s mean. Here every run of ``--methods`` is rerun (the queries, seeds and options of
``bench_adapt.py`` with the same arguments; planning is seeded, so the runs are those of its result)
and every plan call it made is planned again after the run, from the same start to the same goal
with the same seed and options, twice: with the model the run planned with at that call (adapted,
or box_com at its estimate) and with ``--model`` unadapted (what ``none`` plans with), each in its
own planner as in a run of its own. Both are timed in the same worker one after the other, so
machine load falls on both. Reported per object and method, over all calls, the runs' first calls
and the later calls: the mean planning time of each (``Plan.planning_time_s``, what bench_adapt.py
reports; ``*_wall``: the plan() call's wall time, with the search problem's setup), their ratio (the issue's target: at most 1.3) with a 95 %
bootstrap interval (runs resampled, 2000 times, seed 0), the median of the per-call ratios, and how
many calls of each found no exact solution in the time limit (status "approximate" or "failed"); the
runs' seeds, pushes and replans are kept, to compare with the bench result. The two plans of a call
are timed in alternating order. A call that raised (an unplannable pose) is not replanned.
"""

from __future__ import annotations

import argparse
import copy
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import save  # noqa: E402


def _timed(planner, model, start, goal, kw):
    planner.model = model
    t0 = time.perf_counter()
    p = planner.plan(start, goal, **kw)
    return p.planning_time_s, time.perf_counter() - t0, p.status


def rerun_and_time(job):
    """Rerun one bench_adapt.py job (a sequence of queries of one object and method), then time each
    of its plan calls with the run's model and with the base model; a list of per-call dicts."""
    from bench_adapt import run_sequence

    from pokeplan import planner as P
    from pokeplan.model import load_model

    base_name = job[1]
    calls: list = []
    plan = P.Planner.plan

    def recording_plan(self, start, goal, **kw):
        model = self.model
        p = plan(self, start, goal, **kw)  # a call that raises (an unplannable pose) is not recorded
        calls.append((self, model, np.array(start, float), goal, dict(kw)))
        return p

    P.Planner.plan = recording_plan
    try:
        rows = run_sequence(job)
    finally:
        P.Planner.plan = plan
    base = load_model(base_name)
    out, run, copies = [], -1, {}
    for k, (planner, model, start, goal, kw) in enumerate(calls):
        first = planner not in copies
        if first:  # a new run: fresh planners with empty caches, as in a run of their own
            run += 1
            copies[planner] = tuple(_fresh_copy(planner) for _ in range(2))
        adapted_planner, base_planner = copies[planner]
        if k % 2:  # alternate which goes first
            t_base, wall_base, s_base = _timed(base_planner, base, start, goal, kw)
            t_adapted, wall_adapted, s_adapted = _timed(adapted_planner, model, start, goal, kw)
        else:
            t_adapted, wall_adapted, s_adapted = _timed(adapted_planner, model, start, goal, kw)
            t_base, wall_base, s_base = _timed(base_planner, base, start, goal, kw)
        out.append({"run": run, "seed": rows[run]["seed"], "first": first, "adapted_s": t_adapted,
                    "base_s": t_base, "adapted_wall_s": wall_adapted, "base_wall_s": wall_base,
                    "adapted_status": s_adapted, "base_status": s_base})
    if run + 1 != len(rows):
        raise RuntimeError(f"recorded {run + 1} runs' calls for {len(rows)} runs")
    return {"object": rows[0]["object"], "method": rows[0]["method"], "calls": out,
            "runs": [{k: r[k] for k in ("seed", "success", "pushes", "replans", "plan_calls")} for r in rows]}


def _fresh_copy(planner):
    c = copy.copy(planner)
    c._bounds_cache, c._edge_checkers = {}, {}
    return c


def summarise(calls, rng, wall: bool = False) -> dict:
    """Mean times (ms), their ratio with its bootstrap interval, the median per-call ratio; ``wall``:
    the plan() call's wall time (with the search problem's setup) instead of the plan's planning time."""
    if not calls:
        return {"calls": 0}
    key = "_wall_s" if wall else "_s"
    a = np.array([c["adapted" + key] for c in calls])
    b = np.array([c["base" + key] for c in calls])
    runs = np.array([c["seed"] for c in calls])
    keys = np.unique(runs)
    idx = [np.flatnonzero(runs == k) for k in keys]
    boot = []
    for _ in range(2000):
        pick = np.concatenate([idx[i] for i in rng.integers(0, len(idx), len(idx))])
        boot.append(a[pick].sum() / b[pick].sum())
    return {"calls": int(len(a)), "adapted_mean_ms": round(1000 * a.mean(), 2), "base_mean_ms": round(1000 * b.mean(), 2),
            "ratio": round(float(a.sum() / b.sum()), 3),
            "ratio_95": [round(float(v), 3) for v in np.quantile(boot, [0.025, 0.975])],
            "median_call_ratio": round(float(np.median(a / b)), 3),
            # plans that found no exact solution before the time limit (approximate or failed)
            "adapted_not_exact": int(sum(c["adapted_status"] != "exact" for c in calls)),
            "base_not_exact": int(sum(c["base_status"] != "exact" for c in calls))}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sequence", type=int, default=5)
    ap.add_argument("--objects", default="box_biased,box_corner")
    ap.add_argument("--methods", default="auto+predict+track,auto+predict+track@box_com")
    ap.add_argument("--model", default="box_uniform", help="the unadapted network (what none plans with)")
    ap.add_argument("--out", default="experiments/results/adapt_call_time.json")
    args = ap.parse_args()
    from bench_adapt import parse_variant

    from pokeplan.adapt import ADAPT_METHODS
    from pokeplan.backends import one_blas_thread_per_worker
    from pokeplan.bench import make_trials

    methods = args.methods.split(",")
    for m in methods:
        base, suffixes, _ = parse_variant(m)
        if base not in ADAPT_METHODS or "memory" in suffixes or not suffixes <= {"predict", "track"}:
            raise SystemExit(f"--methods: {m!r} is not an adapting method ({', '.join(ADAPT_METHODS)}) with "
                             "optional +predict, +track and @MODEL")
    if args.trials < 1 or args.sequence < 1:
        raise SystemExit("--trials and --sequence must be at least 1")
    trials = make_trials(["both"], ["box_uniform"], args.trials, seed=args.seed)  # as bench_adapt.py
    queries = [(t.goal, t.start, t.index) for t in trials]
    chunks = [queries[i:i + args.sequence] for i in range(0, len(queries), args.sequence)]
    jobs = [(o, args.model, m, chunk, None, 0.0, None, None)
            for o in args.objects.split(",") for m in methods for chunk in chunks]
    t0 = time.perf_counter()
    with one_blas_thread_per_worker(), mp.get_context("spawn").Pool(args.workers) as pool:
        parts = pool.map(rerun_and_time, jobs, chunksize=1)
    results = {}
    for o in args.objects.split(","):
        for m in methods:
            ps = [p for p in parts if p["object"] == o and p["method"] == m]
            calls = [c for p in ps for c in p["calls"]]
            rng = np.random.default_rng(0)
            runs = [x for p in ps for x in p["runs"]]
            r = {"runs": len(runs), "pushes_per_run": round(float(np.mean([x["pushes"] for x in runs])), 2),
                 "replans_per_run": round(float(np.mean([x["replans"] for x in runs])), 2), "rows": runs}
            for part, sel in (("all", calls), ("first", [c for c in calls if c["first"]]),
                              ("later", [c for c in calls if not c["first"]])):
                r[part] = summarise(sel, rng)
                r[part + "_wall"] = summarise(sel, rng, wall=True)
            results[f"{o}|{m}"] = r
            a = r["all"]
            print(f"{o:11s} {m:28s} {r['runs']} runs {r['pushes_per_run']:.2f} pushes {r['replans_per_run']:.2f} "
                  f"replans | {a['calls']} calls: {a['adapted_mean_ms']:.1f} vs {a['base_mean_ms']:.1f} ms, "
                  f"x{a['ratio']:.2f} ({a['ratio_95'][0]:.2f}-{a['ratio_95'][1]:.2f}), median x{a['median_call_ratio']:.2f}; "
                  f"later calls x{r['later'].get('ratio', float('nan')):.2f}", flush=True)
    save(args.out, {"methods": results, "seconds": round(time.perf_counter() - t0, 1)})


if __name__ == "__main__":
    main()
