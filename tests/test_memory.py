"""An object's memory: the pushes of earlier runs, replayed into the next run's adaptation."""

import json
import re

import numpy as np
import pytest
from click.testing import CliRunner

from pokeplan.adapt import AdaptOptions, OnlineAdapter
from pokeplan.bench import simulate_run
from pokeplan.cli import main
from pokeplan.errors import InvalidArgument, InvalidArgumentType
from pokeplan.execute import ExecutionOptions
from pokeplan.memory import ObjectMemory, ObjectMemoryError
from pokeplan.model import load_model
from pokeplan.objects import load_object


def _pushes(n, seed=0):
    spec = load_object("box_uniform")
    rng = np.random.default_rng(seed)
    controls = np.column_stack([rng.uniform(0, 1, n), rng.uniform(-0.4, 0.4, n), rng.uniform(0.02, 0.06, n)])
    f = spec.features(controls)
    y = load_model("box_com").predict_at(f, np.tile((-0.02, -0.01), (n, 1)))
    return spec, f, y


def test_a_memory_round_trips_and_skips_lost_tracks(tmp_path):
    spec, f, y = _pushes(5)
    mem = ObjectMemory(spec, "box_corner")
    for i in range(3):
        assert mem.add(f[i], y[i], run=0)
    assert not mem.add(f[3], [np.nan, 0.0, 0.0])  # a lost track is not remembered
    assert mem.add(f[4], y[4])  # a new run after the last
    assert len(mem) == 4 and mem.runs == 2
    back = ObjectMemory.load(mem.save(tmp_path / "m.json"), spec, label="box_corner")
    assert back.label == "box_corner" and back.runs == 2
    assert np.array_equal(back.features, mem.features) and np.array_equal(back.displacements, mem.displacements)


@pytest.mark.parametrize("content,message", [
    ("not json", "is not JSON"),
    (json.dumps({"pushes": []}), "not a pokeplan memory file"),
    (json.dumps({"format": 9, "footprint": [], "pushes": []}), "has format 9"),
    (json.dumps({"format": 1, "footprint": [[0, 0], [1, 0], [0, 1]], "pushes": []}), "footprint other than"),
    (json.dumps({"format": 1, "footprint": "x", "pushes": []}), "footprint"),
    ("FOOTPRINT", "push 0 needs run, features"),
    ("NAN", "non-finite"),
    ('RUN:1e999', "whole number"),
    ("RUN:0.5", "whole number"),
    ('RUN:"0"', "whole number"),
    ("LABEL", "label must be a string"),
])
def test_a_damaged_memory_is_a_one_line_error(tmp_path, content, message):
    spec, f, y = _pushes(1)
    good = ObjectMemory(spec).to_dict()
    if content == "FOOTPRINT":
        content = json.dumps(good | {"pushes": [{"run": 0, "features": [1, 2]}]})
    elif content == "NAN":
        content = json.dumps(good | {"pushes": [{"run": 0, "features": [0.0] * 5, "displacement": [0.0, 0.0, 1e999]}]})
    elif content.startswith("RUN:"):
        push = '{"run": %s, "features": [0, 0, 0, 0, 0.02], "displacement": [0, 0, 0]}' % content[4:]
        content = json.dumps(good | {"pushes": []})[:-3] + "[" + push + "]}"
    elif content == "LABEL":
        content = json.dumps(good | {"label": 7})
    path = tmp_path / "m.json"
    path.write_text(content)
    with pytest.raises(ObjectMemoryError, match=message) as exc:
        ObjectMemory.load(path, spec)
    assert "\n" not in str(exc.value)


def test_another_objects_memory_is_refused(tmp_path):
    spec, f, y = _pushes(1)
    mem = ObjectMemory(spec, "box_corner")
    mem.add(f[0], y[0])
    path = mem.save(tmp_path / "m.json")
    with pytest.raises(ObjectMemoryError, match="holds pushes of 'box_corner', not 'box_biased'"):
        ObjectMemory.load(path, spec, label="box_biased")
    with pytest.raises(ObjectMemoryError, match="footprint other than"):
        ObjectMemory.load(path, load_object("triangle"))


def test_replay_is_the_same_as_learning_push_by_push():
    """An adapter that replays remembered pushes is the adapter that learned them one by one (the
    latent centre of box_com and the physics and last-layer choice of the uniform box's network);
    only the last ``window`` pushes are replayed."""
    spec, f, y = _pushes(12, seed=1)
    full = {}
    for name in ("box_com", "box_uniform"):
        model = load_model(name)
        one = full[name] = OnlineAdapter(model)
        for fi, yi in zip(f, y):
            one.update(fi, yi)
        two = OnlineAdapter(model)
        two.replay(f, y)
        assert two.replayed == 12 and two.updates == 12
        assert np.allclose(one.model.predict(f), two.model.predict(f), atol=1e-12)
    for name in ("box_com", "box_uniform"):  # a window shorter than the memory: the last pushes only
        short = OnlineAdapter(load_model(name), AdaptOptions(window=4))
        short.replay(f, y)
        last = OnlineAdapter(load_model(name), AdaptOptions(window=4))
        for fi, yi in zip(f[-4:], y[-4:]):
            last.update(fi, yi)
        assert short.replayed == 4 and short.pushes == 4
        assert np.allclose(short.model.predict(f), last.model.predict(f), atol=1e-12)
    # the latent centre from 4 pushes is not the one from 12
    assert not np.allclose(short.model.predict(f), full["box_com"].model.predict(f), atol=1e-6)
    bad = OnlineAdapter(load_model("box_com"))
    with pytest.raises(InvalidArgument, match="as many displacements"):
        bad.replay(f, y[:5])
    with pytest.raises(InvalidArgument, match=r"features \(n, 5\)"):
        bad.replay(f.reshape(-1), y)
    y_lost = y.copy()
    y_lost[3] = np.nan  # a lost track is skipped, as in update
    assert bad.replay(f, y_lost) is bad.model and bad.replayed == 11


def test_the_next_run_starts_from_what_the_last_one_learned_in_pybullet():
    """Two runs of box_corner (centre of mass 2.8 cm off) with box_com in real PyBullet, one memory:
    the second run's adapter learns first from the first run's pushes, and the centre they give is
    closer to box_corner's than box_com's start centre; the memory then holds both runs' pushes."""
    opts = ExecutionOptions(adapt=True, replan="prediction")
    spec = load_object("box_corner")
    mem = ObjectMemory(spec, "box_corner")
    r1 = simulate_run((0.15, 0.05, 0.8), (0, 0, 0), "box_corner", "box_com", seed=0, options=opts, memory=mem)
    n1 = len(mem)
    assert n1 == r1.num_pushes >= 2 and mem.runs == 1 and r1.adaptation["replayed"] == 0
    learned = OnlineAdapter(load_model("box_com"))
    learned.replay(mem.features, mem.displacements)
    true = np.asarray(spec.com_offset)
    assert np.linalg.norm(np.asarray(learned.summary()["com"]) - true) < 0.5 * np.linalg.norm(true)
    r2 = simulate_run((-0.04, 0.05, -0.15), (0, 0, 0), "box_corner", "box_com", seed=1, options=opts, memory=mem)
    assert r2.adaptation["replayed"] == n1 and r2.adaptation["updates"] == n1 + r2.num_pushes
    assert len(mem) == n1 + r2.num_pushes and mem.runs == (2 if r2.num_pushes else 1)


def test_the_executor_refuses_a_memory_it_cannot_use():
    spec = load_object("box_corner")
    with pytest.raises(InvalidArgument, match="adapt=True"):
        simulate_run((0.05, 0, 0), (0, 0, 0), "box_corner", "box_com", options=ExecutionOptions(),
                     memory=ObjectMemory(spec))
    with pytest.raises(InvalidArgument, match="other than that of"):
        simulate_run((0.05, 0, 0), (0, 0, 0), "box_corner", "box_com", options=ExecutionOptions(adapt=True),
                     memory=ObjectMemory(load_object("triangle")))
    with pytest.raises(InvalidArgumentType, match="ObjectMemory"):
        simulate_run((0.05, 0, 0), (0, 0, 0), "box_corner", "box_com", options=ExecutionOptions(adapt=True),
                     memory={"pushes": []})
    with pytest.raises(InvalidArgument, match="planning policies"):
        simulate_run((0.05, 0, 0), (0, 0, 0), "box_corner", "box_com", policy="grp", memory=ObjectMemory(spec))


def _run(*args):
    res = CliRunner().invoke(main, [str(a) for a in args])
    assert "Traceback" not in res.output
    return res


def test_run_memory_on_the_command_line(tmp_path):
    """``pokeplan run --memory F`` makes the file, adds each run's pushes, and refuses another
    object's memory or a run without adaptation with a one-line error that leaves the file as it was;
    ``pokeplan memory F`` says what it holds and what box_com's adaptation learns from it."""
    path = tmp_path / "corner.json"
    base = ["run", "--goal", "0.05,0.03,10deg", "--object", "box_corner", "--model", "box_com", "--memory", path]
    res = _run(*base, "--json")
    assert res.exit_code in (0, 3), res.output
    first = json.loads(res.output)
    assert first["memory"]["pushes"] == first["num_pushes"] and first["memory"]["runs"] == 1
    res = _run(*base[:2], "-0.03,0.04,-5deg", *base[3:])
    assert res.exit_code in (0, 3), res.output
    assert f"this run learned first from {first['num_pushes']})" in res.output
    kept = path.read_bytes()
    res = _run("memory", path, "--model", "box_com", "--json")  # what the memory holds and teaches box_com
    assert res.exit_code == 0, res.output
    info = json.loads(res.output)
    n = len(json.loads(kept)["pushes"])
    assert info["pushes"] == n and info["runs"] == 2 and info["label"] == "box_corner"
    assert info["adaptation"]["method"] == "latent" and info["adaptation"]["replayed"] == min(n, 30)
    res = _run("memory", path, "--model", "box_com")
    assert res.exit_code == 0 and "centre of mass" in res.output
    res = _run("memory", path)  # box_uniform's network: the physics estimate and the correction a run would use
    assert res.exit_code == 0 and "physics estimate" in res.output and "a run would plan with" in res.output
    res = _run("memory", tmp_path / "none.json")
    assert res.exit_code == 2 and "does not exist" in res.output and len(res.output.strip().splitlines()) == 1
    for extra, message in ((["--object", "box_biased"], "not 'box_biased'"), (["--no-adapt"], "--adapt")):
        args = base + extra if extra[0] != "--object" else base[:4] + ["box_biased"] + base[5:]
        res = _run(*args)
        assert res.exit_code == 2 and message in res.output and len(res.output.strip().splitlines()) == 1
        assert path.read_bytes() == kept


def test_run_memory_keeps_a_failed_runs_pushes_and_claims_an_unlabelled_file(tmp_path):
    """A run whose tracker loses the object after two pushes is a one-line error, and the memory
    keeps the push observed before; an unlabelled memory made in Python becomes the run's object's;
    the memory cannot be the plot's file."""
    from pathlib import Path

    world = str(Path(__file__).with_name("kinematic_world.py")) + ":make_losing_tracker"
    path = tmp_path / "box.json"
    ObjectMemory(load_object("box_uniform")).save(path)  # no label
    res = _run("run", "--goal", "0.3,0.1,90deg", "--world", world, "--memory", path)
    assert res.exit_code == 2 and len(res.output.strip().splitlines()) == 1, res.output
    back = ObjectMemory.load(path, load_object("box_uniform"))
    assert len(back) == 1 and back.label == "box_uniform" and back.runs == 1
    empty = ObjectMemory(load_object("box_uniform")).save(tmp_path / "empty.json")
    res = _run("memory", empty)
    assert res.exit_code == 0 and "0 pushes" in res.output and "plans as it is" in res.output
    (tmp_path / "bad.json").write_text("{")
    res = _run("memory", tmp_path / "bad.json")
    assert res.exit_code == 2 and "not JSON" in res.output and len(res.output.strip().splitlines()) == 1
    same = tmp_path / "run.png"
    res = _run("run", "--goal", "0.3,0.1,90deg", "--memory", same, "--plot", same)
    assert res.exit_code == 2 and "--memory" in res.output and not same.exists()
    assert len(ObjectMemory.load(path, load_object("box_uniform"))) == 1


def test_memory_command_says_which_model_a_run_would_plan_with(tmp_path):
    """A push turned far more than the start model says: the command says a run would plan with most
    of the physics correction; after pushes the start model predicts exactly, with less than half."""
    spec, model = load_object("box_uniform"), load_model("box_uniform")
    f = spec.features(np.array([[0.3, 0.2, 0.05], [0.5, -0.2, 0.04], [0.1, 0.1, 0.06], [0.7, 0.0, 0.05]]))
    memory = ObjectMemory(spec, "box")
    memory.add(f[0], model.predict(f[:1])[0] + (0.0, 0.0, 0.3), 0)
    one = memory.save(tmp_path / "one.json")
    res = _run("memory", one)
    weight = re.search(r"start model plus ([0-9.]+) of the physics correction", res.output)
    assert res.exit_code == 0 and weight and float(weight.group(1)) > 0.5, res.output
    for k in (1, 2, 3):
        memory.add(f[k], model.predict(f[k:k + 1])[0], 0)
    res = _run("memory", memory.save(tmp_path / "four.json"))
    later = re.search(r"start model plus ([0-9.]+) of the physics correction", res.output)
    assert res.exit_code == 0 and later and float(later.group(1)) < 0.5, res.output
