"""Pushing an object over the table edge to grasp it: the overhang goal, the open edge, plans and runs."""

import math

import numpy as np
import pytest
from click.testing import CliRunner

from pokeplan.bench import simulate_run
from pokeplan.cli import main
from pokeplan.collision import CollisionChecker
from pokeplan.errors import InvalidArgument
from pokeplan.planner import Planner, PlanningError
from pokeplan.scene import Scene
from pokeplan.search.goal import OverhangGoal

WS = (-0.5, 0.5, -0.4, 0.4)


def test_the_overhang_goal_measures_the_footprint_past_the_edge(spec):
    g = OverhangGoal.for_object(spec, "+x", 0.03, WS)
    hx = spec.contour.vertices[:, 0].max()  # the box's half length (m)
    assert g.overhangs([(0.5, 0.0, 0.0)])[0] == pytest.approx(hx)
    assert g.overhangs([(0.48 - hx, 0.0, 0.0)])[0] == pytest.approx(-0.02)
    assert g.com_inside([(0.47, 0.0, 0.0)])[0] == pytest.approx(0.03)
    assert not g.contains([(0.479, 0.0, 0.0)])[0]  # side on: 2.9 cm over, not 3
    assert not g.contains([(0.485, 0.0, 0.0)])[0]  # 3.5 cm over, but the centre 1.5 cm from the edge
    v = spec.contour.vertices[np.argmax(np.hypot(*spec.contour.vertices.T))]
    corner_out = (0.475, 0.0, -math.atan2(v[1], v[0]))  # a corner pointed over the edge reaches farther
    assert g.overhangs([corner_out])[0] == pytest.approx(np.hypot(*v) - 0.025) and g.contains([corner_out])[0]
    assert g.contains([g.pose])[0] and g.distance([g.pose], 0.1)[0] == 0.0
    assert not g.contains([(0.0, 0.0, 0.0)])[0] and g.distance([(0.0, 0.0, 0.0)], 0.1)[0] > 0.4
    for edge in ("-x", "+y", "-y"):  # every side works the same way
        h = OverhangGoal.for_object(spec, edge, 0.02, WS)
        assert h.contains([h.pose])[0]
    # the lower bound on the position still missing never exceeds the true shortfall
    rng = np.random.default_rng(0)
    poses = np.column_stack([rng.uniform(-0.4, 0.45, 500), rng.uniform(-0.3, 0.3, 500), rng.uniform(-3, 3, 500)])
    short, _ = g.shortfall(poses)
    assert np.all(short <= np.maximum(0.03 - g.overhangs(poses), 0) + 1e-12)


def test_bad_overhang_goals(spec):
    with pytest.raises(InvalidArgument, match="edge must be one of"):
        OverhangGoal.for_object(spec, "up", 0.03, WS)
    with pytest.raises(InvalidArgument, match="out of reach for this footprint"):
        OverhangGoal.for_object(spec, "+x", 0.05, WS)  # the corner reaches 5.8 cm, less the 2 cm margin
    with pytest.raises(InvalidArgument, match="overhang must be"):
        OverhangGoal.for_object(spec, "+x", -0.01, WS)


def test_an_open_edge_lets_the_footprint_out_but_not_the_centre_of_mass_or_the_pusher(spec):
    closed = CollisionChecker(Scene(), spec)
    open_ = CollisionChecker(Scene(), spec, open_edge="+x", com_margin=0.02)
    over = (0.47, 0.0, 0.0)  # 2 cm of the box past x = 0.5, its centre 3 cm inside
    assert not closed.pose_valid(over) and open_.pose_valid(over)
    assert not open_.pose_valid((0.49, 0.0, 0.0))  # the centre of mass 1 cm from the edge: too close
    assert not open_.pose_valid((-0.47, 0.0, 0.0)) and not open_.pose_valid((0.0, 0.39, 0.0))  # other walls
    assert not open_.sweep_valid((0.45, 0.0), (0.52, 0.0))  # the pusher stays on the table
    with pytest.raises(InvalidArgument, match="open_edge must be one of"):
        CollisionChecker(Scene(), spec, open_edge="x")


def test_a_plan_ends_over_the_edge_by_the_model(model, spec):
    planner = Planner(model)
    goal = planner.overhang_goal("+x", 0.03)
    plan = planner.plan((0.0, 0.1, 0.4), goal, seed=1)
    assert plan.success and goal.contains(plan.poses[-1:])[0]
    assert plan.goal_spec["edge"] == "+x" and plan.to_dict()["goal_spec"]["type"] == "overhang"
    open_ = CollisionChecker(Scene(), spec, open_edge="+x", com_margin=0.02)
    assert np.all(open_.in_workspace(plan.poses[1:]))
    assert np.all(plan.prepush_world[:, 0] <= 0.5)  # the pusher approaches from the table side
    with pytest.raises(PlanningError, match="another footprint"):
        from pokeplan.objects import load_object

        tri = load_object("triangle")
        planner.plan((0, 0, 0), OverhangGoal.for_object(tri, "+x", 0.02, WS))


def test_pushing_over_the_edge_in_pybullet_keeps_the_centre_of_mass_on_the_table(spec):
    goal = OverhangGoal.for_object(spec, "+x", 0.03, WS)
    rec = simulate_run(goal, (0.1, -0.05, 0.3), seed=0)
    assert rec.success and rec.reason == "goal_reached"
    final = rec.final_pose[None]
    assert goal.overhangs(final)[0] >= 0.03 and goal.com_inside(final)[0] >= 0.02
    assert rec.to_dict()["goal"] == pytest.approx(list(goal.pose))


def test_cli_overhang():
    res = CliRunner().invoke(main, ["plan", "--overhang", "+x,0.03", "--json"])
    assert res.exit_code == 0, res.output
    import json

    out = json.loads(res.output)
    assert out["status"] == "exact" and out["goal_spec"] == {"type": "overhang", "edge": "+x", "overhang": 0.03,
                                                             "com_margin": 0.02, "pose": out["goal"]}
    for args, msg in ((["--overhang", "up,0.03"], "EDGE,o"), (["--overhang", "+x,far"], "a number of meters"),
                      (["--overhang", "+x,0.03", "--goal", "0.1,0,0"], "exactly one of"), ([], "exactly one of")):
        res = CliRunner().invoke(main, ["plan", *args])
        assert res.exit_code == 2 and msg in res.output and "Traceback" not in res.output
    assert math.isfinite(out["goal"][0])


def test_on_a_table_with_edges_an_object_pushed_past_its_centre_of_mass_falls(spec):
    from pokeplan.worlds import ObjectLost, WorldConfig
    from pokeplan.worlds.pybullet import PushWorld

    back = float(spec.contour.project(np.array([[-0.05, 0.0]]))[0])  # the face whose normal points +x
    with PushWorld(spec, WorldConfig(table_edge=True)) as world:
        world.reset((0.40, 0.0, 0.0))
        world.execute(spec.push_at((0.40, 0.0, 0.0), (back, 0.0, 0.05), 0.01, 0.005))  # 1.5 cm over: it rests
        p = world.observe()
        assert 0.43 < p[0] < 0.47 and abs(p[1]) < 0.01
        with pytest.raises(ObjectLost):  # its centre of mass past the edge: it falls
            world.execute(spec.push_at(p, (back, 0.0, 0.08), 0.01, 0.005))
    with PushWorld(spec) as world:  # the default table is an infinite plane: the same push keeps it
        world.reset((0.45, 0.0, 0.0))
        world.execute(spec.push_at((0.45, 0.0, 0.0), (back, 0.0, 0.04), 0.01, 0.005))
    # the overhang trial of the benchmark runs on a table with edges and keeps the object on it
    goal = OverhangGoal.for_object(spec, "+x", 0.03, WS)
    rec = simulate_run(goal, (0.1, -0.05, 0.3), seed=0, world="pokeplan.worlds.pybullet:table_edge_world")
    assert rec.success and goal.com_inside(rec.final_pose[None])[0] >= 0.02
