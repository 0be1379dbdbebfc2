"""The Ray backend (pokeplan.backends): exploration, search, bench and its absence.

One local Ray (two CPUs) serves the whole session; the tests that need Ray skip
when it is not installed (``pip install 'pokeplan[ray]'``).
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
import textwrap
from dataclasses import replace

import numpy as np
import pytest

from pokeplan.dataset import Dataset
from pokeplan.explore import explore
from pokeplan.objects import load_object

HAVE_RAY = importlib.util.find_spec("ray") is not None
needs_ray = pytest.mark.skipif(not HAVE_RAY, reason="Ray is not installed (pip install 'pokeplan[ray]')")


@pytest.fixture(scope="session")
def ray_local():
    import ray

    if not ray.is_initialized():
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def _samples(path):
    with Dataset.open(path) as ds:
        ds.check_values()
        a = ds.arrays()
    order = np.lexsort((a["seq"], a["worker"]))
    return {k: a[k][order] for k in ("worker", "seq", "seed", "features", "displacement", "pose_before",
                                     "pose_after")}


def _runs(path):
    with Dataset.open(path) as ds:
        return [(r["status"], r["requested"], r["samples"]) for r in ds.runs()]


@needs_ray
def test_two_ray_workers_write_the_local_pools_samples_and_resume(ray_local, tmp_path):
    spec = load_object("box_uniform")
    ray_path, local_path = tmp_path / "ray.sqlite", tmp_path / "local.sqlite"
    s = explore(spec, 40, ray_path, seed=5, workers=2, backend="ray")
    assert (s.status, s.written, s.total_in_file, s.backend, s.replaced) == ("complete", 40, 40, "ray", [])
    explore(spec, 40, local_path, seed=5, workers=2)  # the local pool: two processes
    a, b = _samples(ray_path), _samples(local_path)
    assert len(a["seq"]) == 40 and sorted(np.bincount(a["worker"])) == [20, 20]
    for k in a:  # the same pushes and outcomes, whichever backend ran them
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    again = explore(spec, 60, ray_path, seed=5, workers=2, backend="ray")  # resume: 20 more
    assert again.written == 20 and again.total_in_file == 60
    assert _runs(ray_path) == [("complete", 40, 40), ("complete", 20, 20)]
    assert explore(spec, 60, ray_path, workers=2, backend="ray").run_id is None  # nothing to add


@needs_ray
def test_a_killed_ray_worker_is_replaced_and_loses_at_most_its_push(ray_local, tmp_path):
    spec, path = load_object("box_uniform"), tmp_path / "kill.sqlite"
    killed = []

    def progress(sample, counts):
        if sample is not None and sample.worker == 0 and not killed and counts["written"] >= 20:
            names = [n for n in ray_local.util.list_named_actors() if n.startswith("pokeplan:explore:w0:g0:")]
            assert len(names) == 1
            ray_local.kill(ray_local.get_actor(names[0]))
            killed.append(names[0])

    s = explore(spec, 120, path, seed=1, workers=2, backend="ray", progress=progress)
    assert killed and s.status == "complete" and s.written == 120
    assert len(s.replaced) == 1 and s.replaced[0]["worker"] == 0
    assert "worker 0 was lost" in s.message and "replaced" in s.message
    a = _samples(path)
    assert len(a["seq"]) == 120
    for w in (0, 1):  # every worker's samples are numbered 0..n-1: none twice, none missing
        seq = a["seq"][a["worker"] == w]
        np.testing.assert_array_equal(seq, np.arange(len(seq)))
    seeds0 = np.unique(a["seed"][a["worker"] == 0])
    assert len(seeds0) == 2  # the replacement explored from a seed stream of its own
    assert _runs(path) == [("complete", 120, 120)]
    with Dataset.open(path) as ds:  # the run's record in the file says so too
        (run,) = ds.runs()
    assert "worker 0 was lost" in run["note"] and "replaced" in run["note"]


def _training_data(n=200):
    rng = np.random.default_rng(0)
    f = rng.uniform(-1, 1, (n, 5))
    f[:, 4] = rng.uniform(0.01, 0.08, n)
    y = np.column_stack([f[:, 4] * np.cos(f[:, 3]), 0.5 * f[:, 4] * np.sin(f[:, 3]), 0.3 * f[:, 1] * f[:, 4]])
    return f, y


@needs_ray
def test_a_search_on_ray_gives_the_same_best_trial_for_a_seed(ray_local):
    from pokeplan.model import ModelConfig, search

    f, y = _training_data()
    base = replace(ModelConfig(), max_epochs=15, patience=5)
    r1, t1 = search(f, y, 4, seed=2, base=base, backend="ray", workers=2)
    r2, t2 = search(f, y, 4, seed=2, base=base, backend="ray", workers=2)
    assert len(t1) == 4
    assert [t.config for t in t1] == [t.config for t in t2]
    assert [t.val_loss for t in t1] == [t.val_loss for t in t2]
    best = min(t1, key=lambda t: t.val_loss)
    assert r1.model.meta["search"]["best_trial"] == r2.model.meta["search"]["best_trial"] == best.number
    assert r1.model.meta["search"]["workers"] == 2
    np.testing.assert_array_equal(r1.model.predict(f[:5]), r2.model.predict(f[:5]))


@needs_ray
def test_a_bench_on_ray_gives_the_local_rows(ray_local, tmp_path):
    from pokeplan.bench import make_trials, run_bench

    trials = make_trials(["reposition"], ["box_uniform"], 2, seed=0)

    def strip(rows):
        rows = json.loads(json.dumps(rows))  # as rows.jsonl holds them (tuples become lists)
        return sorted(({k: v for k, v in r.items() if k != "time_s"} for r in rows), key=lambda r: r["key"])

    local = run_bench(trials, ["grp"], out=None, workers=1, max_pushes=4)
    on_ray = run_bench(trials, ["grp"], out=tmp_path / "rows.jsonl", workers=2, max_pushes=4, backend="ray")
    assert strip(on_ray) == strip(local) and len(local) == 2
    resumed = run_bench(trials, ["grp"], out=tmp_path / "rows.jsonl", workers=2, max_pushes=4, backend="ray")
    assert strip(resumed) == strip(local)  # read back from rows.jsonl, nothing run again
    assert len((tmp_path / "rows.jsonl").read_text().splitlines()) == 2


def test_the_ray_backend_without_ray_says_how_to_install_it(tmp_path):
    """A fresh interpreter in which ``import ray`` fails, as it does where Ray is not installed."""
    code = textwrap.dedent(f"""
        import sys
        sys.modules["ray"] = None  # `import ray` now raises ImportError
        from pokeplan.errors import MissingDependency
        from pokeplan.explore import explore
        try:
            explore("box_uniform", 10, {str(tmp_path / "x.sqlite")!r}, workers=2, backend="ray")
        except MissingDependency as exc:
            print("MISSING:", exc)
        import os
        print("FILE:", os.path.exists({str(tmp_path / "x.sqlite")!r}))
    """)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    line = next(x for x in res.stdout.splitlines() if x.startswith("MISSING:"))
    assert "pip install 'pokeplan[ray]'" in line and "\n" not in line
    assert "FILE: False" in res.stdout  # refused before the dataset was made


@needs_ray
def test_pushnet_collection_on_ray_writes_the_local_file(ray_local, tmp_path):
    from pokeplan.pushnet.training import collect

    local = collect(3, tmp_path / "local.npz", seed=4, steps=2)
    on_ray = collect(3, tmp_path / "ray.npz", seed=4, steps=2, backend="ray", workers=2)
    for k in ("contours", "coms", "poses", "actions"):
        np.testing.assert_array_equal(local[k], on_ray[k], err_msg=k)
    assert (tmp_path / "ray.npz").exists()


def test_the_pushnet_protocol_on_ray_gives_the_local_rows_in_the_trials_order(ray_local):
    from pathlib import Path

    from pokeplan.protocol import protocol_trials, run_protocol

    world = f"{Path(__file__).with_name('kinematic_world.py')}:make_world"
    trials = protocol_trials(["pn_ellipse_03"], tasks=("reposition",), repeats=1, seed=0)[:4]
    local = run_protocol(trials, "grp", world=world, max_pushes=5)
    on_ray = run_protocol(trials, "grp", world=world, max_pushes=5, workers=2, backend="ray")
    assert on_ray == local and [r["key"] for r in local] == [t.key for t in trials]


def test_pushnet_training_runs_as_one_ray_job_and_writes_on_the_driver(ray_local, tmp_path):
    from pokeplan import pushnet
    from pokeplan.errors import PokeplanError
    from pokeplan.pushnet.training import TrainConfig, collect, train_job

    collect(4, tmp_path / "seq.npz", seed=3, steps=3)
    cfg = TrainConfig(epochs=2, batch=2, pairs=1, validation=0.25)
    net, history = train_job(tmp_path / "seq.npz", tmp_path / "own.safetensors", cfg, backend="ray")
    assert [h[0] for h in history] == [0, 1] and all(np.isfinite(h[1]) and np.isfinite(h[2]) for h in history)
    assert pushnet.load(tmp_path / "own.safetensors").variant == "push_net"
    assert (tmp_path / "own.safetensors.ckpt").stat().st_size > 0
    more, hist2 = train_job(tmp_path / "seq.npz", tmp_path / "more.safetensors",
                            TrainConfig(**{**cfg.__dict__, "epochs": 3}), resume=tmp_path / "own.safetensors.ckpt",
                            backend="ray")
    assert [h[0] for h in hist2] == [0, 1, 2]  # resumed on the worker from the driver's checkpoint
    with pytest.raises(PokeplanError, match="needs 1 GPU"):  # no GPU in this cluster
        train_job(tmp_path / "seq.npz", tmp_path / "gpu.safetensors", TrainConfig(**{**cfg.__dict__, "device": "cuda"}),
                  backend="ray")
