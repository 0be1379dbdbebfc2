"""Exploration on the local pool and on Ray: throughput, overhead, the same samples, a changing cluster.

Usage:
    nice -n 10 python experiments/bench_scale.py [--object box_uniform] [--samples 400] [--cluster-samples 300]

1. ``explore`` end to end with 1 and 2 local workers and 1 and 2 Ray workers (a local Ray
   with 2 CPUs), ``--samples`` per worker into a temporary SQLite file each. Two rates: end
   to end (``summary.pushes_per_second``: worker start-up included) and steady (pushes
   between the first and the last sample written). The Ray path's overhead per sample is
   the steady time per push with one Ray worker minus that with one local worker (which
   runs in this process, no pipe at all), and the same against 2 local processes.
   The 2-worker datasets of both backends are compared sample by sample.
2. A simulated cluster (``ray.cluster_utils.Cluster``: a head with no CPUs, where the
   driver writes the dataset, and worker nodes of one CPU each, on this machine): two
   Ray workers explore ``--cluster-samples`` samples while nodes leave and join (when
   worker 0 has written a quarter of its samples its node leaves and a new one joins;
   when worker 1 has written half of its own, the same for worker 1). A worker whose
   samples had all been sent before its node left needs no replacement. The dataset must hold exactly the samples asked for, each
   worker's numbered 0..n-1 without gaps or repeats, every value valid.

Writes ``experiments/results/bench_scale.json``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from pokeplan.dataset import Dataset
from pokeplan.explore import explore
from pokeplan.objects import load_object
from _results import RESULTS, save  # noqa: E402 (experiments/ is the script's folder)


def run(spec, n, path, workers, backend, seed=0, progress_extra=None):
    stamps = []

    def progress(sample, counts):
        if sample is not None:
            stamps.append(time.perf_counter())
        if progress_extra is not None:
            progress_extra(sample, counts)

    s = explore(spec, n, path, seed=seed, workers=workers, backend=backend, progress=progress)
    steady = (len(stamps) - 1) / (stamps[-1] - stamps[0]) if len(stamps) > 1 else 0.0
    # pushes (samples and skipped ones) per second between the first and the last sample
    steady *= (s.written + s.skipped) / max(s.written, 1)
    return s, steady


def samples_of(path):
    with Dataset.open(path) as ds:
        ds.check_values()
        a = ds.arrays()
    order = np.lexsort((a["seq"], a["worker"]))
    return {k: a[k][order] for k in ("worker", "seq", "seed", "features", "displacement", "pose_before",
                                     "pose_after")}


def throughput(spec, per_worker, tmp):
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    out, paths = {}, {}
    try:
        # warm Ray's worker pool once (the first actor of a fresh Ray starts a Python process)
        explore(spec, 5, tmp / "warm.sqlite", seed=99, workers=2, backend="ray")
        for backend in ("local", "ray"):
            for workers in (1, 2):
                path = paths[backend, workers] = tmp / f"{backend}{workers}.sqlite"
                s, steady = run(spec, per_worker * workers, path, workers, backend)
                out[f"{backend}_{workers}"] = {"end_to_end_pushes_per_s": s.pushes_per_second,
                                               "steady_pushes_per_s": steady, "samples": s.written,
                                               "skipped": s.skipped, "seconds": s.seconds}
                print(f"{backend:5s} {workers} worker(s): {s.pushes_per_second:6.1f} pushes/s end to end, "
                      f"{steady:6.1f} steady ({s.written} samples in {s.seconds:.1f} s)")
    finally:
        ray.shutdown()
    same = {}
    for workers in (1, 2):
        a, b = samples_of(paths["local", workers]), samples_of(paths["ray", workers])
        same[str(workers)] = all(np.array_equal(a[k], b[k]) for k in a)
    for w in (1, 2):
        r, loc = out[f"ray_{w}"], out[f"local_{w}"]
        r["ratio_to_local_end_to_end"] = r["end_to_end_pushes_per_s"] / loc["end_to_end_pushes_per_s"]
        r["ratio_to_local_steady"] = r["steady_pushes_per_s"] / loc["steady_pushes_per_s"]
    overhead = {
        "vs_in_process_ms": 1e3 * (1 / out["ray_1"]["steady_pushes_per_s"] - 1 / out["local_1"]["steady_pushes_per_s"]),
        "vs_2_processes_ms": 1e3 * 2 * (1 / out["ray_2"]["steady_pushes_per_s"]
                                        - 1 / out["local_2"]["steady_pushes_per_s"]),
    }
    print(f"Ray / local, steady: 1 worker {out['ray_1']['ratio_to_local_steady']:.3f}, 2 workers "
          f"{out['ray_2']['ratio_to_local_steady']:.3f}; end to end: {out['ray_1']['ratio_to_local_end_to_end']:.3f}, "
          f"{out['ray_2']['ratio_to_local_end_to_end']:.3f}")
    print(f"Ray overhead per push: {overhead['vs_in_process_ms']:+.2f} ms vs in process, "
          f"{overhead['vs_2_processes_ms']:+.2f} ms vs 2 processes (per worker)")
    print(f"same samples as the local pool: {same}")
    return out, overhead, same


def changing_cluster(spec, n, tmp):
    import ray
    from ray.cluster_utils import Cluster

    mem = 80 * 1024 ** 2
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0, "object_store_memory": mem})
    nodes = [cluster.add_node(num_cpus=1, object_store_memory=mem) for _ in range(2)]
    cluster.wait_for_nodes()
    ray.init(address=cluster.address, include_dashboard=False, log_to_driver=False)
    events = []
    try:
        def node_of(worker):
            """The node whose raylet runs this worker's live actor (by the actor's name)."""
            name = next(x for x in ray.util.list_named_actors() if x.startswith(f"pokeplan:explore:w{worker}:"))
            return ray.get(ray.get_actor(name).node_id.remote(), timeout=30)

        mine = [0, 0]  # samples per worker so far
        plan = [(0, n // 2 // 4), (1, n // 2 // 2)]  # (worker, its samples) when its node leaves

        def churn(sample, counts):
            if sample is None:
                return
            mine[sample.worker] += 1
            for worker, step in plan:
                if sample.worker == worker and mine[worker] == step and not any(e["worker"] == worker
                                                                                  for e in events):
                    node_id = node_of(worker)
                    leaving = next(nd for nd in nodes if nd.node_id == node_id)
                    cluster.remove_node(leaving)  # first: the worker dies now, with most of its quota left
                    nodes.remove(leaving)
                    nodes.append(cluster.add_node(num_cpus=1, object_store_memory=mem))
                    events.append({"worker": worker, "after_its_samples": step, "total_written": counts["written"],
                                   "left": node_id[:8], "joined": nodes[-1].node_id[:8]})
                    print(f"  worker {worker} after {step} of its samples ({counts['written']} in all): its node "
                          f"{node_id[:8]} left, {nodes[-1].node_id[:8]} joined")

        path = tmp / "cluster.sqlite"
        s, steady = run(spec, n, path, 2, "ray", seed=7, progress_extra=churn)
    finally:
        ray.shutdown()
        cluster.shutdown()
    a = samples_of(path)
    contiguous = all(np.array_equal(a["seq"][a["worker"] == w], np.arange(int((a["worker"] == w).sum())))
                     for w in (0, 1))
    with Dataset.open(path) as ds:
        runs = ds.runs()
    result = {"requested": n, "written": s.written, "in_file": int(len(a["seq"])), "status": s.status,
              "replaced": s.replaced, "node_events": events, "per_worker_seq_contiguous": contiguous,
              "runs": [{k: r[k] for k in ("status", "requested", "samples")} for r in runs],
              "steady_pushes_per_s": steady, "message": s.message}
    ok = s.status == "complete" and len(a["seq"]) == n and contiguous and len(s.replaced) == len(events)
    result["dataset_correct"] = bool(ok)
    print(f"cluster: {s.status}, {len(a['seq'])} of {n} samples in the file, {len(s.replaced)} workers replaced, "
          f"numbering contiguous: {contiguous}, correct: {ok}")
    return result


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--object", default="box_uniform")
    ap.add_argument("--samples", type=int, default=400, help="samples per worker in the throughput runs")
    ap.add_argument("--cluster-samples", type=int, default=400)
    ap.add_argument("--out", default=str(RESULTS / "bench_scale.json"))
    args = ap.parse_args()
    spec = load_object(args.object)
    with tempfile.TemporaryDirectory() as tmp:
        rates, overhead, same = throughput(spec, args.samples, Path(tmp))
        cluster = changing_cluster(spec, args.cluster_samples, Path(tmp))
    save(args.out, {"object": spec.name, "samples_per_worker": args.samples, "throughput": rates,
                    "ray_overhead_per_push": overhead, "same_samples_as_local": same, "cluster": cluster,
                    "note": "2-core machine shared with other jobs; run with nice -n 10"})


if __name__ == "__main__":
    main()
