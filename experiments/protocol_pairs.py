"""Two runs of Push-Net's protocol on the same trials, compared trial by trial.

Usage (from the repository root):
    python experiments/protocol_pairs.py BASELINE_FOLDER OTHER_FOLDER [--policy kayser_opt_all] \
        [--out experiments/results/protocol_pairs.json]

Each folder is the ``--out`` of a ``pokeplan bench --protocol pushnet`` run (``protocol_rows.jsonl`` or its
gzipped copy) with the same seed and repeats, e.g. one with Kayser's rule and one with
``--replan prediction --track``. Per task and overall: success %, pushes per successful run and replans
per run of each, how many trials changed (success, pushes or replans), the ratio of the replans (95 % bootstrap interval over trials, seeded), the paired
difference of the pushes on the trials both succeed (mean and standard error), and the failed trials.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import save  # noqa: E402
from protocol_tables import _rows  # noqa: E402


def compare(a: list[dict], b: list[dict], seed: int = 0) -> dict:
    """The comparison of rows ``a`` (baseline) and ``b`` on the same trials (paired by key)."""
    rng = np.random.default_rng(seed)
    ra, rb = np.array([r.get("replans", 0) for r in a], float), np.array([r.get("replans", 0) for r in b], float)
    boot = rng.integers(0, len(a), (2000, len(a)))
    ratios = rb[boot].sum(axis=1) / np.maximum(ra[boot].sum(axis=1), 1e-12)
    both = [(x["pushes"], y["pushes"]) for x, y in zip(a, b) if x["success"] and y["success"]]
    d = np.array([y - x for x, y in both], float)

    def side(rows):
        return {"success_pct": 100.0 * float(np.mean([r["success"] for r in rows])),
                "pushes_per_success": float(np.mean([r["pushes"] for r in rows if r["success"]])),
                "replans_per_run": float(np.mean([r.get("replans", 0) for r in rows]))}

    changed = sum((x["success"], x["pushes"], x.get("replans")) != (y["success"], y["pushes"], y.get("replans"))
                  for x, y in zip(a, b))
    return {"trials": len(a), "changed": int(changed), "baseline": side(a), "other": side(b),
            "replans_ratio": float(rb.sum() / max(ra.sum(), 1e-12)),
            "replans_ratio_95": [float(v) for v in np.percentile(ratios, [2.5, 97.5])],
            "pushes_difference_both_succeed": {"trials": len(d), "mean": float(d.mean()),
                                               "standard_error": float(d.std(ddof=1) / np.sqrt(len(d)))},
            "failed": {"baseline": [(r["key"], r["reason"]) for r in a if not r["success"]],
                       "other": [(r["key"], r["reason"]) for r in b if not r["success"]]}}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("baseline")
    ap.add_argument("other")
    ap.add_argument("--policy", default="kayser_opt_all")
    ap.add_argument("--out", default="experiments/results/protocol_pairs.json")
    args = ap.parse_args()
    a = {r["key"]: r for r in _rows(Path(args.baseline)) if r["policy"] == args.policy}
    b = {r["key"]: r for r in _rows(Path(args.other)) if r["policy"] == args.policy}
    keys = sorted(a.keys() & b.keys())
    if not keys:
        raise SystemExit(f"no trial of policy {args.policy} in both folders")
    if len(keys) < max(len(a), len(b)):
        print(f"note: {max(len(a), len(b)) - len(keys)} trials are in one folder only and are left out")
    out = {"baseline": args.baseline, "other": args.other, "policy": args.policy, "tasks": {}}
    for task in ("reposition", "reorient", "both", "all"):
        ks = [k for k in keys if task == "all" or a[k]["task"] == task]
        c = compare([a[k] for k in ks], [b[k] for k in ks])
        out["tasks"][task] = c
        p = c["pushes_difference_both_succeed"]
        print(f"{task:10s} {c['trials']:5d} trials ({c['changed']} changed)  success {c['baseline']['success_pct']:.2f} -> "
              f"{c['other']['success_pct']:.2f} %  pushes {c['baseline']['pushes_per_success']:.2f} -> "
              f"{c['other']['pushes_per_success']:.2f} (paired {p['mean']:+.3f} +- {p['standard_error']:.3f})  "
              f"replans {c['baseline']['replans_per_run']:.2f} -> {c['other']['replans_per_run']:.2f} "
              f"(x{c['replans_ratio']:.2f}, 95 % {c['replans_ratio_95'][0]:.2f}-{c['replans_ratio_95'][1]:.2f})")
    save(args.out, out)


if __name__ == "__main__":
    main()
