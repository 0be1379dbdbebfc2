"""Two methods of bench_adapt.py results compared query by query, from one result file or two.

Usage (from the repository root):
    python experiments/adapt_pairs.py BASELINE.json:METHOD OTHER.json:METHOD [--objects box_biased,box_corner]
        [--baseline-object box_uniform] [--from-index K] [--out experiments/results/adapt_pairs.json]

Each side is a ``bench_adapt.py`` result and one of its methods (the same file may be named twice, with
two methods). Runs are paired by object and query index: both results must come from the same
``--seed`` and ``--scene`` (checked from the commands their provenance records), and with fewer
``--trials`` on one side the pairs are fewer (the JSON says how many); an object runs the same
seeded goals whatever the method. With ``--baseline-object`` every object of the other side is paired
with that object's runs on the baseline side instead (the issue's "pushes no more than box_uniform's
own": ``none`` on box_uniform against an adapting method on box_corner). Per object: the pushes and replans per run of each side, the mean
difference (other minus baseline) with its standard error, and how many queries changed their pushes.
``--from-index K`` (``bench_adapt.py --sequence`` results) keeps the runs at place K or later of their
sequence on both sides, as ``adapt_targets.py --from-index`` does.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import save  # noqa: E402


def query_options(command: str | None) -> dict:
    """The --seed and --scene of a bench_adapt.py ``command`` (its defaults where it does not give them;
    {} without a command)."""
    if not command:
        return {}
    seed = re.search(r"--seed[ =](\S+)", command)
    scene = re.search(r"--scene[ =](\S+)", command)
    return {"seed": seed.group(1) if seed else "0", "scene": scene.group(1) if scene else None}


def side(spec: str, from_index: int = 0) -> tuple[str, str, dict, dict]:
    """(file, method, {(object, seed): row}, its query options) of ``FILE.json:METHOD``; only the runs at
    place ``from_index`` or later of their ``--sequence``."""
    path, sep, method = spec.rpartition(":")
    if not sep or not path or not method:
        raise SystemExit(f"error: {spec!r} is not FILE.json:METHOD")
    if not Path(path).is_file():
        raise SystemExit(f"error: {path} does not exist")
    try:
        data = json.loads(Path(path).read_text())
        rows = data["results"].get("rows")
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise SystemExit(f"error: cannot read {path}: {exc}") from None
    if not rows:
        raise SystemExit(f"error: {path} has no runs (is it a bench_adapt.py result?)")
    runs = {(r["object"], r["seed"]): r for r in rows
            if r["method"] == method and r.get("sequence_index", 0) >= from_index}
    if not runs:
        methods = sorted({r["method"] for r in rows})
        raise SystemExit(f"error: {path} has no method {method!r} (it has {', '.join(methods)})")
    return path, method, runs, query_options((data.get("provenance") or {}).get("command"))


def compare(a: dict, b: dict, objects, baseline_object: str | None = None) -> dict:
    out = {}
    for o in objects:
        keys = sorted(k for k in b if k[0] == o and ((baseline_object or o), k[1]) in a)
        if len(keys) < 2:
            continue
        base = {k: a[(baseline_object or o, k[1])] for k in keys}
        entry = {"pairs": len(keys)}
        for field in ("pushes", "replans"):
            x = np.array([base[k][field] for k in keys], float)
            y = np.array([b[k][field] for k in keys], float)
            d = y - x
            entry[field] = {"baseline": float(x.mean()), "other": float(y.mean()), "difference": float(d.mean()),
                            "standard_error": float(d.std(ddof=1) / np.sqrt(len(d)))}
        entry["queries_changed"] = int(sum(base[k]["pushes"] != b[k]["pushes"] for k in keys))
        out[o] = entry
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("baseline", help="FILE.json:METHOD")
    ap.add_argument("other", help="FILE.json:METHOD")
    ap.add_argument("--objects", default=None, help="comma-separated; default: every object both sides ran")
    ap.add_argument("--baseline-object", default=None,
                    help="pair every object of the other side with this object's runs on the baseline side")
    ap.add_argument("--from-index", type=int, default=0,
                    help="only the runs at this place or later of their --sequence (with +memory: the runs that "
                         "start from what that many earlier runs learned)")
    ap.add_argument("--out", default="experiments/results/adapt_pairs.json")
    args = ap.parse_args()
    if args.from_index < 0:
        raise SystemExit("error: --from-index must be at least 0")
    (fa, ma, a, qa), (fb, mb, b, qb) = side(args.baseline, args.from_index), side(args.other, args.from_index)
    if (fa, ma) == (fb, mb):
        raise SystemExit("error: both sides are the same method of the same file")
    if qa and qb and qa != qb:
        raise SystemExit(f"error: {fa} and {fb} ran different queries (--seed {qa['seed']} and {qb['seed']}, "
                         f"--scene {qa['scene']} and {qb['scene']}): their runs do not pair")
    if args.baseline_object and args.baseline_object not in {k[0] for k in a}:
        raise SystemExit(f"error: {fa} has no runs of {args.baseline_object} with {ma}")
    both = sorted({k[0] for k in b} if args.baseline_object else {k[0] for k in a} & {k[0] for k in b})
    objects = args.objects.split(",") if args.objects else both
    missing = [o for o in objects if o not in both]
    if missing:
        who = "the other side" if args.baseline_object else "both sides"
        raise SystemExit(f"error: {', '.join(missing)} not run by {who} (it ran {', '.join(both) or 'none'})")
    result = compare(a, b, objects, args.baseline_object)
    few = [o for o in objects if o not in result]
    if few:
        raise SystemExit(f"error: {', '.join(few)}: fewer than two queries run by both sides")
    against = f" on {args.baseline_object}" if args.baseline_object else ""
    print(f"{mb} ({fb}) minus {ma}{against} ({fa}), paired by query:")
    for o, e in result.items():
        p, r = e["pushes"], e["replans"]
        print(f"  {o:15s} {e['pairs']:4d} pairs  pushes {p['baseline']:.2f} -> {p['other']:.2f} "
              f"({p['difference']:+.2f} ± {p['standard_error']:.2f})  replans {r['baseline']:.2f} -> {r['other']:.2f} "
              f"({r['difference']:+.2f} ± {r['standard_error']:.2f})  {e['queries_changed']} queries changed")
    save(args.out, {"baseline": {"file": fa, "method": ma, "object": args.baseline_object},
                    "other": {"file": fb, "method": mb}, "from_index": args.from_index, "objects": result})


if __name__ == "__main__":
    main()
