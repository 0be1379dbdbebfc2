"""The Python API fails like a library: wrong types and values raise pokeplan's own errors
(TypeError / ValueError subclasses) naming the argument as Python calls it, and a failed call
leaves no half-made file."""

import math

import numpy as np
import pytest

from pokeplan.bench import make_trials, policy_name, run_bench, simulate_run, simulated_object
from pokeplan.errors import InvalidArgument, InvalidArgumentType, PokeplanError
from pokeplan.execute import ExecutionOptions, Executor
from pokeplan.model import ModelConfig, ModelError, check_same_object, fit
from pokeplan.objects import load_object
from pokeplan.planner import GoalRegion, Planner
from pokeplan.scene import Scene, SceneError


@pytest.mark.parametrize("call,exc,match", [
    (lambda m: Planner(m, scene=3), InvalidArgumentType, "scene must be a Scene"),
    (lambda m: Planner(m, scene="no_such_scene"), SceneError, "does not exist"),
    (lambda m: Planner(3), InvalidArgumentType, "a model must be a ForwardModel"),
    (lambda m: Planner(m, k=2.5), InvalidArgumentType, "k must be an integer"),
    (lambda m: Planner(m, k=True), InvalidArgumentType, "k must be an integer"),
    (lambda m: Planner(m, goal_bias=2), InvalidArgument, "goal_bias must be <= 1"),
    (lambda m: Planner(m, no_such_option=1), InvalidArgumentType, "no_such_option"),
    (lambda m: Planner(m, scorer=object()), InvalidArgumentType, "scorer must have a method rank"),
    (lambda m: Planner(m).plan("0,0,0", (0.2, 0, 0)), InvalidArgumentType, "start must be a pose"),
    (lambda m: Planner(m).plan((0, 0), (0.2, 0, 0)), InvalidArgument, "start must be a pose"),
    (lambda m: Planner(m).plan((0, 0, 0), (0.2, 0, math.nan)), InvalidArgument, "goal must be finite"),
    (lambda m: Planner(m).plan((0, 0, 0), (0.2, 0, 0), time_limit="5"), InvalidArgumentType, "time_limit"),
    (lambda m: Planner(m).plan((0, 0, 0), (0.2, 0, 0), seed=1.5), InvalidArgumentType, "seed"),
    (lambda m: Planner(m).plan((0, 0, 0), (0.2, 0, 0), seed=-3), InvalidArgument, "seed"),
    (lambda m: GoalRegion((0, 0, 0), position_tolerance=math.nan), InvalidArgument, "position_tolerance"),
    (lambda m: ExecutionOptions(max_pushes=2.5), InvalidArgumentType, "max_pushes must be an integer"),
    (lambda m: ExecutionOptions(success_tolerance=0.1), InvalidArgumentType, "success_tolerance"),
    (lambda m: Executor("planner", lambda: (0, 0, 0), print), InvalidArgumentType, "planner must be a Planner"),
    (lambda m: Executor(Planner(m), (0, 0, 0), print), InvalidArgumentType, "observe and execute"),
    (lambda m: simulate_run("0.2,0,0"), InvalidArgumentType, "goal must be a pose"),
    (lambda m: simulate_run((0.2, 0, 0), task="fly"), InvalidArgument, "task must be one of"),
    (lambda m: simulate_run((0.2, 0, 0), object_name="triangle"), PokeplanError, "footprint"),
    (lambda m: make_trials(["reposition"], ["box_uniform"], 2.0), InvalidArgumentType, "n_trials"),
    (lambda m: make_trials("reposition", ["box_uniform"], 2), InvalidArgumentType, "tasks must be a list"),
    (lambda m: make_trials(["reposition"], ["box_uniform:nope"], 2), ModelError, "unknown model"),
    (lambda m: run_bench([], ["kayser"], workers=0), InvalidArgument, "workers must be at least 1"),
    (lambda m: run_bench([], ["pushnet"]), InvalidArgument, "needs Push-Net weights"),
    (lambda m: policy_name("grp", "pushnet"), InvalidArgument, "no planner to rank for"),
    (lambda m: load_object(3), InvalidArgumentType, "an object must be an ObjectSpec"),
    (lambda m: Scene(workspace="table"), SceneError, "workspace must be four finite numbers"),
    (lambda m: Scene(obstacles="wall"), SceneError, "obstacles must be a sequence"),
    (lambda m: ModelConfig(hidden="100"), InvalidArgumentType, "hidden must be a tuple"),
    (lambda m: ModelConfig(learning_rate=math.nan), InvalidArgument, "learning_rate must be a finite number"),
    (lambda m: fit(np.zeros((60, 5)), np.zeros((60, 3)), seed=-1), InvalidArgument, "seed"),
    (lambda m: fit("features", "targets"), InvalidArgumentType, "features and targets must be arrays"),
    (lambda m: m.predict([[0.05, 0.0, math.nan, 0.1, 0.03]]), InvalidArgument, "row 0"),
    (lambda m: m.predict(np.zeros((3, 4))), InvalidArgument, r"shape \(N, 5\)"),
    (lambda m: m.predict_torch([[0.05, 0.0, math.inf, 0.1, 0.03]]), InvalidArgument, "NaN or infinite"),
    (lambda m: check_same_object(m, load_object("triangle")), ModelError, "trained for 'box_uniform'"),
])
def test_wrong_arguments_raise_the_library_errors(model, call, exc, match):
    with pytest.raises(exc, match=match) as info:
        call(model)
    assert isinstance(info.value, PokeplanError)
    if isinstance(info.value, InvalidArgumentType):
        assert isinstance(info.value, TypeError)
    if isinstance(info.value, InvalidArgument):
        assert isinstance(info.value, ValueError)


def test_simulated_object_defaults_to_the_models(model):
    assert simulated_object(None, model).name == "box_uniform"
    assert simulated_object("hexagon", model).name == "hexagon"


def test_a_failed_save_leaves_no_file(model, tmp_path):
    with pytest.raises(ModelError, match="does not exist"):
        model.save(tmp_path / "missing" / "m.safetensors")
    (tmp_path / "ro").mkdir()
    (tmp_path / "ro").chmod(0o500)
    try:
        import os

        if os.geteuid() != 0:  # root writes anywhere
            with pytest.raises(ModelError, match="cannot write model"):
                model.save(tmp_path / "ro" / "m.safetensors")
    finally:
        (tmp_path / "ro").chmod(0o700)
    assert not (tmp_path / "missing").exists() and list((tmp_path / "ro").iterdir()) == []


def test_data_written_before_the_new_rules_still_reads(tmp_path):
    """Names and training settings that the new checks refuse for new input stay readable in old files."""
    import json as _json

    from safetensors.numpy import load_file, save_file

    from pokeplan.model import ForwardModel, default_models_dir
    from pokeplan.objects import ObjectSpec

    spec = load_object("box_uniform").to_dict()
    spec["name"] = "my box (old)"
    assert ObjectSpec.from_dict(spec).name == "my box (old)"
    src = default_models_dir() / "box_uniform.safetensors"
    from safetensors import safe_open

    with safe_open(str(src), "np") as f:
        meta = _json.loads(f.metadata()["pokeplan_model"])
    meta["config"]["batch_size"] = 100_000
    meta["object"] = spec
    save_file(load_file(str(src)), str(tmp_path / "old.safetensors"), metadata={"pokeplan_model": _json.dumps(meta)})
    model = ForwardModel.load(tmp_path / "old.safetensors")
    assert model.config.batch_size == 100_000 and model.object_name == "my box (old)"
    with pytest.raises(InvalidArgument, match="batch_size must be at most 65536"):
        model.config.check_trainable()
    toml = tmp_path / "my box.toml"
    toml.write_text('shape = "box"\nsize = [0.1, 0.06, 0.04]\nmass = 0.4\nfriction = 0.4\n')
    assert load_object(toml).name == "my_box"  # a name from the file's stem is made a safe slug


def test_explore_and_dataset_take_names_and_refuse_non_paths(tmp_path):
    from pokeplan.dataset import Dataset
    from pokeplan.explore import explore

    summary = explore("box_uniform", 3, tmp_path / "d.sqlite", workers=1)  # a built-in name for the spec
    assert summary.written == 3
    for call, match in ((lambda: explore(load_object("box_uniform"), 3, None), "out must be a dataset path"),
                        (lambda: explore(load_object("box_uniform"), 3, tmp_path / "e.sqlite", progress=3),
                         "progress must be a callable"),
                        (lambda: Dataset.open(3), "path must be a dataset file path"),
                        (lambda: Dataset.create(tmp_path / "f.sqlite", 3), "an object must be an ObjectSpec")):
        with pytest.raises(InvalidArgumentType, match=match):
            call()
    assert sorted(p.name for p in tmp_path.iterdir() if p.suffix == ".sqlite") == ["d.sqlite"]


def test_exploration_that_cannot_progress_is_refused_or_stops(tmp_path):
    from pokeplan.explore import ExploreConfig, SafeZone
    from pokeplan.worlds import PushWorld, WorldConfig

    with pytest.raises(InvalidArgument, match="zone.centre .* lies off the table"):
        ExploreConfig(zone=SafeZone(centre=(5.0, 0.0)))
    with pytest.raises(InvalidArgument, match="d_min must be >= 0.001 m"):
        from pokeplan.objects import PushBounds

        PushBounds(d_min=1e-9, d_max=1e-9)
    with pytest.raises(InvalidArgument, match="table_x must be"):
        WorldConfig(table_x=(0.5, -0.5))
    with PushWorld("box_uniform") as w:
        with pytest.raises(InvalidArgument, match="0 < d <= 1 m"):
            w.push((0.5, 0.0, 1e9))


def test_cli_messages_stay_on_one_line_and_pipes_are_never_read(tmp_path):
    import os
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-m", "pokeplan.cli", "dataset", "info", str(tmp_path / "no\nsuch.sqlite")],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and res.stderr.count("\n") == 1 and "no\\nsuch" in res.stderr
    os.mkfifo(tmp_path / "s.npz")
    (tmp_path / "b").mkdir()
    os.mkfifo(tmp_path / "b" / "rows.jsonl")
    for args in (["pushnet", "train", str(tmp_path / "s.npz"), "--out", str(tmp_path / "o.safetensors")],
                 ["bench", "--tasks", "reposition", "--objects", "box_uniform", "--policies", "grp", "--trials", "1",
                  "--workers", "1", "--out", str(tmp_path / "b")]):
        res = subprocess.run([sys.executable, "-m", "pokeplan.cli", *args], capture_output=True, text=True, timeout=120)
        assert res.returncode == 2 and "not a regular file" in res.stderr, res.stderr
