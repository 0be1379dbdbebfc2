"""The world interface: exploration, execution and the benchmark on a world that is not PyBullet."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import kinematic_world as kw
from pokeplan import se2
from pokeplan.cli import main
from pokeplan.dataset import Dataset
from pokeplan.errors import ExplorationStopped, InvalidArgument, InvalidArgumentType
from pokeplan.explore import explore
from pokeplan.objects import load_object
from pokeplan.worlds import PushWorld, World, load_factory, make_world

WORLD = f"{Path(__file__).with_name('kinematic_world.py')}:make_world"
ROBOT = f"{Path(__file__).with_name('kinematic_world.py')}:make_robot"


def _check_kinematic_samples(path):
    """Every sample moved the object GAIN x the pusher's travel: it came from the kinematic world."""
    with Dataset.open(path) as ds:
        a = ds.arrays()
    d = a["features"][:, 4]
    moved = np.hypot(a["displacement"][:, 0], a["displacement"][:, 1])
    assert np.allclose(moved, kw.GAIN * d, atol=1e-9)
    assert np.allclose(se2.relative(a["pose_before"], a["pose_after"]), a["displacement"], atol=1e-9)
    return len(d)


def test_both_worlds_implement_the_protocol():
    spec = load_object("box_uniform")
    assert isinstance(kw.make_world(spec), World)
    with make_world(spec) as w:
        assert isinstance(w, World) and isinstance(w, PushWorld)
    assert load_factory(None) is make_world and load_factory(WORLD).__name__ == "make_world"
    for bad, match in (("nomodule_xyz:f", "cannot import nomodule_xyz"), ("pokeplan.se2:nothing", "no function"),
                       ("just-a-name", "MODULE:FUNCTION"), ("missing/file.py:f", "does not exist")):
        with pytest.raises(InvalidArgument, match=match):
            load_factory(bad)


def test_explore_on_another_world_through_the_cli_is_valid_and_resumable(tmp_path):
    out = tmp_path / "k.sqlite"
    res = CliRunner().invoke(main, ["explore", "--world", WORLD, "--samples", 40, "--workers", 2, "--out", out,
                                    "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout.splitlines()[-1])["written"] == 40
    assert _check_kinematic_samples(out) == 40
    res = CliRunner().invoke(main, ["explore", "--world", WORLD, "--samples", 60, "--workers", 1, "--out", out])
    assert res.exit_code == 0, res.output
    assert _check_kinematic_samples(out) == 60


def test_explore_takes_a_factory_in_python(tmp_path):
    summary = explore(load_object("box_uniform"), 25, tmp_path / "k.sqlite", seed=1, world=kw.make_world)
    assert summary.status == "complete" and _check_kinematic_samples(tmp_path / "k.sqlite") == 25
    with pytest.raises(InvalidArgumentType, match="has no observe, execute, reset, close"):
        explore(load_object("box_uniform"), 5, tmp_path / "x.sqlite", world=lambda *a: object())


def test_a_robot_without_reset_stops_cleanly_when_the_object_is_lost(tmp_path):
    out = tmp_path / "r.sqlite"
    with pytest.raises(InvalidArgument, match="workers must be 1 for this world"):
        explore(load_object("box_uniform"), 50, out, workers=2, world=ROBOT)
    assert not out.exists()
    with pytest.raises(ExplorationStopped, match="put the object back flat inside the safe zone") as info:
        explore(load_object("box_uniform"), 50, out, workers=1, world=ROBOT)
    written = info.value.summary.written
    assert 0 < written < 50 and info.value.summary.status == "stopped"
    assert _check_kinematic_samples(out) == written  # what was written before the loss is kept
    res = CliRunner().invoke(main, ["explore", "--world", ROBOT, "--samples", 50, "--workers", 2, "--out", out])
    assert res.exit_code == 2 and "--workers must be 1 for this world" in res.stderr


@pytest.fixture(scope="module")
def kinematic_model(tmp_path_factory):
    """A forward model of the kinematic world, made by its own pipeline (explore, fit)."""
    d = tmp_path_factory.mktemp("kinematic")
    explore(load_object("box_uniform"), 300, d / "k.sqlite", seed=0, world=kw.make_world)
    res = CliRunner().invoke(main, ["fit", str(d / "k.sqlite"), "--out", str(d / "k.safetensors"), "--epochs", 300])
    assert res.exit_code == 0, res.output
    return d / "k.safetensors"


def test_run_executes_plans_on_another_world(kinematic_model):
    res = CliRunner().invoke(main, ["run", "--world", WORLD, "--model", str(kinematic_model), "--goal",
                                    "0.15,0.05,0.3", "--json"])
    assert res.exit_code == 0, res.output
    rec = json.loads(res.stdout)
    assert rec["success"] and rec["reason"] == "goal_reached"
    goal = np.array([0.15, 0.05, 0.3])
    final = np.array(rec["final_pose"])
    assert math.hypot(*(final - goal)[:2]) <= 0.02 and abs(se2.angle_difference(final[2], goal[2])) <= 0.1


def test_bench_runs_on_another_world(tmp_path):
    res = CliRunner().invoke(main, ["bench", "--world", WORLD, "--objects", "box_uniform", "--tasks", "reposition",
                                    "--policies", "grp", "--trials", 2, "--workers", 1, "--out", tmp_path, "--json"])
    assert res.exit_code == 0, res.output
    rows = json.loads(res.stdout)
    assert len(rows) == 2 and all(r["reason"] in ("goal_reached", "budget") for r in rows)
    assert any(r["success"] for r in rows)


def test_pushnet_collects_on_another_world(tmp_path):
    from pokeplan.pushnet.training import _load_data

    res = CliRunner().invoke(main, ["pushnet", "collect", "--sequences", 2, "--steps", 3, "--world", WORLD,
                                    "--out", tmp_path / "s.npz"])
    assert res.exit_code == 0, res.output
    d = _load_data(tmp_path / "s.npz")
    assert d["poses"].shape == (2, 4, 3) and d["actions"].shape == (2, 3, 4)
    moved = np.hypot(*np.diff(d["poses"][:, :, :2], axis=1).transpose(2, 0, 1))
    assert np.all(moved > 0)  # the kinematic world moved every object at every push


def test_the_executor_runs_on_a_world_object(kinematic_model):
    from pokeplan.execute import ExecutionOptions, Executor
    from pokeplan.planner import Planner

    world = kw.make_world(load_object("box_uniform"))
    rec = Executor.for_world(Planner(str(kinematic_model)), world, ExecutionOptions(max_pushes=25)).run(
        (-0.1, 0.12, -0.4), seed=3)
    assert rec.success and world.pushes == rec.num_pushes
    with pytest.raises(InvalidArgumentType, match="has no observe, execute, reset, close"):
        Executor.for_world(Planner(str(kinematic_model)), object())
