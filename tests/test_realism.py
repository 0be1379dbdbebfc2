"""Realism knobs: the noise wrappers have the requested statistics, the same seed gives the same noise,
and centre-of-mass randomisation changes how off-centre pushes turn the object."""

import math

import numpy as np
import pytest

import kinematic_world as kw
from pokeplan import se2
from pokeplan.errors import InvalidArgument
from pokeplan.objects import load_object
from pokeplan.worlds import World
from pokeplan.worlds.realism import ExecutionNoise, ObservationNoise, Realism, parse_realism, randomized_pybullet

SPEC = load_object("box_uniform")


def test_observation_noise_statistics_and_seeds():
    sigma = (0.002, 0.003, 0.02)
    w = ObservationNoise(kw.make_world(SPEC), sigma, seed=5)
    assert isinstance(w, World)
    obs = np.array([w.observe() for _ in range(4000)])
    assert np.allclose(obs.std(axis=0), sigma, rtol=0.08)
    assert np.all(np.abs(obs.mean(axis=0)) < 4 * np.array(sigma) / math.sqrt(len(obs)))
    again = ObservationNoise(kw.make_world(SPEC), sigma, seed=5)
    assert np.array_equal(np.array([again.observe() for _ in range(50)]), obs[:50])
    other = ObservationNoise(kw.make_world(SPEC), sigma, seed=6)
    assert not np.array_equal(other.observe(), obs[0])


def test_execution_noise_statistics():
    w = ExecutionNoise(kw.make_world(SPEC), lateral=0.003, direction=0.05, scale=0.1, seed=1)
    push = SPEC.push_at((0.0, 0.0, 0.3), (0.2, 0.1, 0.04), 0.01, 0.005)
    errs = []
    for _ in range(3000):
        p = w.perturb(push)
        u = push.direction_world
        lateral = float(np.dot(p.start_world - push.start_world, [-u[1], u[0]]))
        turn = float(se2.angle_difference(math.atan2(*p.direction_world[::-1]), math.atan2(*u[::-1])))
        travel = float(np.linalg.norm(p.end_world - p.start_world))
        errs.append((lateral, turn, travel / 0.04))
        assert np.isclose(np.linalg.norm(p.start_world - p.prepush_world), 0.005)
    e = np.array(errs)
    assert np.allclose(e[:, 0].std(), 0.003, rtol=0.08) and abs(e[:, 0].mean()) < 2e-4
    assert np.allclose(e[:, 1].std(), 0.05, rtol=0.08) and abs(e[:, 1].mean()) < 4e-3
    assert np.allclose(e[:, 2].std(), 0.1, rtol=0.08) and abs(e[:, 2].mean() - 1.0) < 8e-3


def test_com_randomisation_changes_how_off_centre_pushes_turn():
    push_control = (0.1, 0.0, 0.04)  # near a corner: off the centre of mass
    turns = {}
    for label, factory, seed in (("uniform", randomized_pybullet(), 0), ("a", randomized_pybullet(com=0.03), 1),
                                 ("b", randomized_pybullet(com=0.03), 2), ("a again", randomized_pybullet(com=0.03), 1)):
        with factory(SPEC, None, seed) as w:
            w.reset((0.0, 0.0, 0.0))
            turns[label] = (float(w.push(push_control).displacement[2]), w.randomization["com_offset"])
    assert turns["a"] == turns["a again"]  # the same seed, the same object
    assert turns["a"][1] != turns["b"][1] and turns["uniform"][1] == [0.0, 0.0]
    assert abs(turns["a"][0] - turns["uniform"][0]) > 0.01 or abs(turns["b"][0] - turns["uniform"][0]) > 0.01
    for label in ("a", "b"):
        assert SPEC.contour.contains(np.array([turns[label][1]]), margin=0.002)[0]


def test_realism_from_the_command_line_words():
    r = parse_realism(["obs=0.002,0.02", "exec=0.003,0.05"], "friction=0.7:1.3,com=0.02")
    assert r == Realism(obs=(0.002, 0.002, 0.02), exec=(0.003, 0.05, 0.0), friction=(0.7, 1.3), com=0.02)
    assert "observation noise σ = 2 mm" in r.describe() and "friction × U(0.7, 1.3)" in r.describe()
    assert not parse_realism().active and parse_realism().describe() == "no noise, no randomisation"
    for noise, rand, match in ((["obs=1"], None, "is not obs="), (["exec=a,b"], None, "needs numbers"),
                               ((), "friction=1.3:0.7", "0 < lo <= hi"), ((), "colour=red", "is not friction")):
        with pytest.raises(InvalidArgument, match=match):
            parse_realism(noise, rand)
    with pytest.raises(InvalidArgument, match="needs the PyBullet world"):
        Realism(com=0.01).factory("tests/kinematic_world.py:make_world")
