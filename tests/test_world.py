"""Real PyBullet pushes: outcomes must be physically plausible."""

import math

import numpy as np
import pytest

from pokeplan import se2
from pokeplan.objects import load_object
from pokeplan.worlds import PushWorld, WorldConfig

# edge middles of the 0.10 x 0.06 box, counter-clockwise from (-0.05, -0.03)
BOTTOM_MIDDLE = 0.05 / 0.32  # contact (0, -0.03), inward normal +y


@pytest.fixture(scope="module")
def uniform_world():
    with PushWorld(load_object("box_uniform")) as w:
        yield w


def test_observe_reports_the_geometric_centre_not_the_com():
    spec = load_object("box_biased")
    with PushWorld(spec) as w:
        pose = w.reset_object((0.1, -0.05, 0.8))
        assert np.allclose(pose, [0.1, -0.05, 0.8], atol=2e-4)
        com, _ = w.p.getBasePositionAndOrientation(w.object_id, physicsClientId=w.client)
        expected = np.array([0.1, -0.05]) + se2.rotate(np.array(spec.com_offset), 0.8)
        assert np.allclose(com[:2], expected, atol=2e-4)


def test_centre_push_moves_forward_without_turning(uniform_world):
    w = uniform_world
    w.reset_object((0.0, 0.0, 0.0))
    r = w.push([BOTTOM_MIDDLE, 0.0, 0.05])
    assert r.ok and r.contact_steps > 0
    dx, dy, dg = r.displacement
    assert 0.04 < dy < 0.052  # pushed along +y by nearly the stroke (pusher lag, no slip)
    assert abs(dx) < 0.003 and abs(dg) < 0.03
    assert r.max_penetration < 0.001


def test_off_centre_push_rotates(uniform_world):
    w = uniform_world
    w.reset_object((0.0, 0.0, 0.0))
    # contact near the bottom-right corner, pushing +y: the box turns counter-clockwise
    r = w.push([0.09 / 0.32, 0.0, 0.05])
    assert r.ok
    assert r.displacement[2] > 0.1
    w.reset_object((0.0, 0.0, 0.0))
    r = w.push([0.01 / 0.32, 0.0, 0.05])  # near the bottom-left corner: clockwise
    assert r.displacement[2] < -0.1


def test_biased_box_turns_towards_its_heavy_corner():
    """A centre push on the biased box (COM at +x +y) turns it: the light side leads."""
    outs = {}
    for name in ("box_uniform", "box_biased"):
        with PushWorld(load_object(name)) as w:
            outs[name] = w.push([BOTTOM_MIDDLE, 0.0, 0.06]).displacement
    assert abs(outs["box_uniform"][2]) < 0.03
    # pushing +y through x = 0, left of the COM (x = +0.013): the box turns clockwise
    assert outs["box_biased"][2] < -0.05


def test_push_is_deterministic():
    spec = load_object("triangle")
    res = []
    for _ in range(2):
        with PushWorld(spec, start_pose=(0.05, 0.02, 1.0)) as w:
            res.append([w.push(u).pose_after for u in ([0.3, 0.2, 0.04], [0.7, -0.3, 0.03])])
    assert np.array_equal(np.array(res[0]), np.array(res[1]))


def test_two_worlds_side_by_side_do_not_interfere():
    spec = load_object("box_uniform")
    with PushWorld(spec) as a, PushWorld(spec) as b:
        ra = a.push([BOTTOM_MIDDLE, 0.0, 0.05])
        assert np.allclose(b.observe(), 0.0, atol=2e-4)
        rb = b.push([BOTTOM_MIDDLE, 0.0, 0.05])
        assert np.allclose(ra.pose_after, rb.pose_after)


def test_world_push_and_obstacle():
    spec = load_object("box_uniform")
    with PushWorld(spec) as w:
        w.add_box_obstacle(center=(0.0, 0.08), size=(0.2, 0.02))
        # push +y for 10 cm: the wall at y = 0.07..0.09 stops the box (its edge at y = +0.03 -> 0.07)
        r = w.push_world((0.0, -0.045), (0.0, 0.06))
        assert r.pose_after[1] < 0.045
        assert r.ok


def test_no_contact_and_tipping_are_reported():
    spec = load_object("box_uniform")
    with PushWorld(spec) as w:
        r = w.push_world((0.2, 0.2), (0.25, 0.2))
        assert r.no_contact and not r.ok and "no_contact" in r.problems()
    tall = WorldConfig(tip_angle=0.0)  # any tilt counts: the flag must be computed, not constant
    with PushWorld(spec, tall) as w:
        w.p.resetBasePositionAndOrientation(w.object_id, [0, 0, 0.05], w.p.getQuaternionFromEuler([0.0, math.pi / 2, 0]),
                                            physicsClientId=w.client)
        r = w.push_world((0.3, 0.3), (0.31, 0.3))
        assert r.tipped


def test_cone_friction_is_less_yaw_dependent_than_pyramid():
    """The same object-frame push at world yaw 0 and pi/4 (bullet3 issue 2590)."""
    spec = load_object("box_uniform")
    controls = [[0.2, 0.3, 0.06], [0.6, -0.4, 0.07], [0.85, 0.2, 0.05]]
    gap = {}
    for model in ("pyramid", "cone"):
        outs = []
        for yaw in (0.0, math.pi / 4):
            with PushWorld(spec, WorldConfig(friction_model=model), start_pose=(0, 0, yaw)) as w:
                outs.append(np.array([w.push(u).displacement for u in controls[:1]]
                                     + [(w.reset_object((0, 0, yaw)), w.push(u).displacement)[1]
                                        for u in controls[1:]]))
        gap[model] = float(np.mean(np.hypot(*(outs[0][:, :2] - outs[1][:, :2]).T)))
    assert gap["cone"] < gap["pyramid"]


@pytest.mark.parametrize("kind", [None, "box", "cylinder", "polygon"])
def test_add_scene_obstacles_of_every_kind_stop_the_object(kind):
    """Push the box +y for 10 cm (free, its centre ends near y = 0.10); an obstacle of each kind whose
    near side is at y = 0.07 stops it with its far edge (y + 0.03) at that side."""
    from pokeplan.scene import Obstacle, Scene

    obstacle = {"box": lambda: Obstacle.box((0.0, 0.08), (0.2, 0.02)),
                "cylinder": lambda: Obstacle.cylinder((0.0, 0.10), 0.03),
                "polygon": lambda: Obstacle.polygon([(-0.1, 0.07), (0.1, 0.07), (0.0, 0.12)])}
    with PushWorld(load_object("box_uniform")) as w:
        ids = w.add_scene(Scene(obstacles=[obstacle[kind]()] if kind else []))
        assert len(ids) == (1 if kind else 0)
        r = w.push_world((0.0, -0.045), (0.0, 0.06))
        y = r.pose_after[1]
        if kind is None:
            assert y > 0.08
        else:
            assert 0.03 < y < 0.045 and y + 0.03 < 0.07 + 0.003  # stopped at the obstacle, not through it
            assert abs(r.pose_after[0]) < 0.02
