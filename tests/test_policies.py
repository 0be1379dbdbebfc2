"""GRP, the Push-Net paper's greedy reactive baseline: its re-orientation branch."""

import math

import numpy as np

from pokeplan import se2
from pokeplan.objects import load_object
from pokeplan.policies import GreedyReactivePolicy, run_policy
from pokeplan.worlds import PushWorld


def test_grp_reorients_by_five_degree_steps_at_the_longest_lever_arm():
    spec = load_object("box_uniform")
    grp = GreedyReactivePolicy(spec, "reorient")
    pose = np.array([0.05, -0.02, 0.3])
    for sign in (1.0, -1.0):
        goal = np.array([0.05, -0.02, 0.3 + sign * 0.6])
        push, target = grp.next_push(pose, goal)
        assert np.allclose(target[:2], pose[:2])  # re-orientation does not move the goal position
        assert math.isclose(float(se2.angle_difference(target[2], pose[2])), sign * math.radians(5), abs_tol=1e-9)
        # the push turns the object the right way about its centre, at the largest lever arm there is
        r = push.contact_world - pose[:2]
        torque = r[0] * push.direction_world[1] - r[1] * push.direction_world[0]
        assert np.sign(torque) == sign
        s = np.linspace(0, 1, 400, endpoint=False)
        pts, alpha = spec.contour.point_at(s)
        levers = np.abs(pts[:, 0] * np.sin(alpha) - pts[:, 1] * np.cos(alpha))  # |p x n| for unit inward normals
        assert abs(torque) >= levers.max() - 1e-3
    # a small error asks for a smaller turn and a shorter push than the 5 degree step
    push_small, target_small = grp.next_push(pose, np.array([0.05, -0.02, 0.3 + math.radians(1)]))
    assert math.isclose(float(se2.angle_difference(target_small[2], pose[2])), math.radians(1), abs_tol=1e-9)
    assert push_small.distance < grp.next_push(pose, np.array([0.05, -0.02, 0.9]))[0].distance


def test_grp_reorientation_turns_the_object_towards_the_goal_in_pybullet():
    spec = load_object("box_uniform")
    goal = np.array([0.0, 0.0, 0.5])
    with PushWorld(spec) as world:
        world.reset((0.0, 0.0, 0.0))
        rec = run_policy(GreedyReactivePolicy(spec, "reorient"), world.observe, world.execute, goal,
                         lambda p: abs(float(se2.angle_difference(p[2], goal[2]))) <= math.radians(10), max_pushes=10)
    errors = [abs(float(se2.angle_difference(p[2], goal[2]))) for p in [rec.start] + [s.observed_pose for s in rec.steps]]
    assert errors[-1] < 0.5 * errors[0]  # most of the turn is done within 10 pushes
    assert sum(b < a for a, b in zip(errors, errors[1:])) >= 0.7 * (len(errors) - 1)  # nearly every push helps
