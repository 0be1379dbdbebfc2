"""Push-Net in our simulator: the published network and one trained here, as the README reports them.

Usage (from the repository root; needs the published weights, e.g. ../shared/pushnet):
    python experiments/pushnet_results.py [--pushnet ../shared/pushnet/push_net.pth.tar] [--heldout 15]
        [--train-sequences 60] [--epochs 8] [--greedy-trials 10] [--own-trials 2] [--scorer-trials 5]
        [--workers 2] [--work data/pushnet] [--out experiments/results/pushnet]

Steps, each a pokeplan command (printed as it runs):
1. held-out sequences: ``pokeplan pushnet collect --sequences N --seed 1``;
2. the published network's SIM error and rank correlation on them (``pokeplan pushnet evaluate``);
3. our own small configuration: collect ``--train-sequences`` (seed 0), train ``--epochs``, evaluate;
4. the greedy Push-Net policy (published and own) on box_uniform and box_biased, all three tasks
   (``pokeplan bench --policies pushnet``);
5. the Kayser planner with the published Push-Net ranking its candidates, box_uniform
   (``pokeplan bench --policies kayser_pushnet``).
Sequences and trained weights go to ``--work`` (not committed); the metrics, bench rows and
tables to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
from pathlib import Path

from _results import RESULTS, save


def pokeplan(*args, capture: bool = False) -> str:
    cmd = [sys.executable, "-m", "pokeplan.cli", *map(str, args)]
    print("$ pokeplan " + " ".join(shlex.quote(str(a)) for a in args), flush=True)
    res = subprocess.run(cmd, check=True, text=True, stdout=subprocess.PIPE if capture else None)
    return res.stdout if capture else ""


def bench_summary(out_dir: Path) -> dict:
    """Success rate and mean pushes of the successful trials, per (policy, task)."""
    rows = [json.loads(line) for line in (out_dir / "rows.jsonl").read_text().splitlines() if line.strip()]
    out: dict = {}
    for r in rows:
        out.setdefault(f"{r['policy']}/{r['task']}", []).append(r)
    summary = {}
    for key, rs in sorted(out.items()):
        ok = [r["pushes"] for r in rs if r["success"]]
        summary[key] = {"n": len(rs), "success_rate": len(ok) / len(rs),
                        "mean_pushes_successful": sum(ok) / len(ok) if ok else None}
    return summary


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pushnet", default="../shared/pushnet/push_net.pth.tar")
    ap.add_argument("--heldout", type=int, default=15)
    ap.add_argument("--train-sequences", type=int, default=60)
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--greedy-trials", type=int, default=10)
    ap.add_argument("--own-trials", type=int, default=2)
    ap.add_argument("--scorer-trials", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--work", default="data/pushnet")
    ap.add_argument("--out", default=str(RESULTS / "pushnet"))
    args = ap.parse_args()
    work, out = Path(args.work), Path(args.out)
    work.mkdir(parents=True, exist_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    heldout, train_seq, own = work / "heldout.npz", work / "train.npz", work / "own.safetensors"
    results: dict = {}

    if not heldout.exists():
        pokeplan("pushnet", "collect", "--sequences", args.heldout, "--seed", 1, "--out", heldout)
    results["published_sim"] = json.loads(pokeplan("pushnet", "evaluate", args.pushnet, heldout, "--json",
                                                   capture=True))
    if not own.exists():
        if not train_seq.exists():
            pokeplan("pushnet", "collect", "--sequences", args.train_sequences, "--seed", 0, "--out", train_seq)
        pokeplan("pushnet", "train", train_seq, "--out", own, "--epochs", args.epochs, "--seed", 0)
    results["own_sim"] = json.loads(pokeplan("pushnet", "evaluate", own, heldout, "--json", capture=True))
    results["own_config"] = {"sequences": args.train_sequences, "epochs": args.epochs}

    common = ["--objects", "box_uniform,box_biased", "--tasks", "reposition,reorient,both", "--seed", 0,
              "--workers", args.workers]
    for label, weights, trials in (("greedy_published", args.pushnet, args.greedy_trials),
                                   ("greedy_own", own, args.own_trials)):
        pokeplan("bench", "--policies", "pushnet", "--pushnet", weights, "--trials", trials, *common,
                 "--out", out / label, capture=True)
        results[label] = bench_summary(out / label)
    pokeplan("bench", "--policies", "kayser_pushnet", "--pushnet", args.pushnet, "--trials", args.scorer_trials,
             "--objects", "box_uniform", "--tasks", "reposition,reorient,both", "--seed", 0,
             "--workers", args.workers, "--out", out / "scorer_published", capture=True)
    results["kayser_scorer_published"] = bench_summary(out / "scorer_published")
    save(out / "pushnet.json", results)
    print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
