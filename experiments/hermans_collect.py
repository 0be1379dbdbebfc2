"""Exploration trials for the Hermans et al. baseline: straight and rotate trials at random contacts.

For each object and each controller, ``--contacts`` trials (the paper: 19-87 per object): the
object at the table centre with a random yaw, the pusher before a contact drawn uniformly along
the perimeter, 5 s under the controller (pokeplan.hermans.controllers). One JSON line per trial
goes to ``--out`` as it finishes; a rerun skips the trials already there (resumable). Trial i of
(object, kind) draws its contact and yaw from its own seed, so the rows do not depend on the order
or on interruptions.

    python experiments/hermans_collect.py [--objects box_uniform,box_biased,triangle,hexagon,pentagon_biased]
        [--contacts 40] [--seed 0] [--out experiments/results/hermans/trials.jsonl]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import zlib
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import RESULTS, save  # noqa: E402

from pokeplan.errors import PokeplanError  # noqa: E402
from pokeplan.hermans.controllers import rotate_trial, straight_trial  # noqa: E402
from pokeplan.objects import load_object  # noqa: E402
from pokeplan.worlds import PushWorld  # noqa: E402

OBJECTS = "box_uniform,box_biased,triangle,hexagon,pentagon_biased"
KINDS = ("straight", "rotate")


def trial_rng(seed: int, name: str, kind: str, i: int) -> np.random.Generator:
    return np.random.default_rng([seed, zlib.crc32(name.encode()), KINDS.index(kind), i])


def read_rows(path: Path) -> list[dict]:
    rows = []
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except ValueError:
                pass  # a line cut by an interrupted run: redone
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--objects", default=OBJECTS)
    ap.add_argument("--contacts", type=int, default=40, help="trials per object and controller")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=5.0, help="s per trial")
    ap.add_argument("--out", type=Path, default=RESULTS / "hermans" / "trials.jsonl")
    args = ap.parse_args(argv)
    if not 1 <= args.contacts <= 10_000:
        raise SystemExit("--contacts must be in [1, 10000]")
    names = [n for n in args.objects.split(",") if n]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    rows = read_rows(args.out)
    done = {(r["object"], r["kind"], r["i"], r["seed"]) for r in rows}
    t0 = time.perf_counter()
    new = 0
    with args.out.open("a") as fh:
        for name in names:
            spec = load_object(name)
            with PushWorld(spec) as world:
                for kind in KINDS:
                    for i in range(args.contacts):
                        if (name, kind, i, args.seed) in done:
                            continue
                        rng = trial_rng(args.seed, name, kind, i)
                        s, yaw = float(rng.random()), float(rng.uniform(-math.pi, math.pi))
                        trial = straight_trial if kind == "straight" else rotate_trial
                        res = trial(world, spec, s, (0.0, 0.0, yaw), duration=args.duration)
                        row = {"object": name, "kind": kind, "i": i, "seed": args.seed, "yaw": yaw,
                               "duration": args.duration, **res.to_dict()}
                        fh.write(json.dumps(row) + "\n")
                        fh.flush()
                        rows.append(row)
                        new += 1
            print(f"{name}: done ({time.perf_counter() - t0:.0f} s so far)", flush=True)
    summary = {}
    for name in names:
        for kind in KINDS:
            sel = [r for r in rows if r["object"] == name and r["kind"] == kind and r["seed"] == args.seed]
            sc = np.array([r["score"] for r in sel])
            summary[f"{name}/{kind}"] = {
                "trials": len(sel), "lost": sum(bool(r["tipped"] or r["off_table"]) for r in sel),
                "no_contact": sum(r["contact_steps"] == 0 for r in sel),
                "score_median": float(np.median(sc)) if len(sc) else None,
                "score_min": float(sc.min()) if len(sc) else None, "score_max": float(sc.max()) if len(sc) else None,
                "unit": "m (s_s)" if kind == "straight" else "rad (s_r)"}
    save(args.out.with_name("collect.json"), {"objects": names, "contacts": args.contacts, "seed": args.seed,
                                             "duration_s": args.duration, "new_trials": new,
                                             "time_s": round(time.perf_counter() - t0, 1), "rows": str(args.out),
                                             "summary": summary})
    for key, v in summary.items():
        print(f"{key:28s} n={v['trials']:3d} lost={v['lost']} median={v['score_median']:.4f} "
              f"[{v['score_min']:.4f}, {v['score_max']:.4f}] {v['unit']}")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except PokeplanError as exc:
        print(f"hermans_collect: error: {exc}", file=sys.stderr)
        sys.exit(2)
