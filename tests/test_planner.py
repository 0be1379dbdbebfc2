"""Real OMPL planning with the shipped forward model and real FCL checks."""

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from pokeplan import se2
from pokeplan.cli import main
from pokeplan.errors import InvalidArgument, InvalidArgumentType
from pokeplan.planner import GoalRegion, Planner, PlanningError
from pokeplan.scene import Obstacle, Scene, load_scene


def replay(model, spec, plan):
    """The plan's controls pushed through the model from its start."""
    pose = plan.poses[0]
    out = [pose]
    for u in plan.controls:
        pose = se2.compose(pose, model.predict(spec.features(u[None]))[0])
        out.append(pose)
    return np.array(out)


@pytest.mark.parametrize("goal", [(0.2, 0.1, 0.5), (-0.15, 0.2, -1.2), (0.05, -0.3, math.pi)])
def test_free_table_plans_reach_the_goal_by_the_model(model, spec, goal):
    plan = Planner(model).plan((0, 0, 0), goal, time_limit=20, seed=1)
    assert plan.status == "exact" and plan.num_pushes >= 1
    poses = replay(model, spec, plan)
    assert np.allclose(poses, plan.poses, atol=1e-6)
    assert GoalRegion(goal).contains(poses[-1:])[0]
    assert plan.poses.shape == (plan.num_pushes + 1, 3)
    # the pushes are well formed: unit directions, bounds, pre-push behind the contact
    assert np.allclose(np.linalg.norm(plan.direction_world, axis=1), 1.0)
    assert np.all(np.abs(plan.controls[:, 1]) <= 0.5) and np.all(plan.controls[:, 2] <= 0.08)
    assert len(plan.tree_states) == plan.tree_size and plan.tree_parents[0] == -1
    assert np.all(plan.tree_parents[1:] < np.arange(1, plan.tree_size))


def _fcl_world(scene):
    import fcl

    objs = []
    for o in scene.obstacles:
        if o.kind == "box":
            c, s = math.cos(o.yaw), math.sin(o.yaw)
            tf = fcl.Transform(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]), np.array([*o.center, 0.05]))
            objs.append(fcl.CollisionObject(fcl.Box(o.size[0], o.size[1], 0.1), tf))
        elif o.kind == "cylinder":
            objs.append(fcl.CollisionObject(fcl.Cylinder(o.radius, 0.1), fcl.Transform(np.array([*o.center, 0.05]))))
        else:  # a convex prism, built here independently of pokeplan.collision
            fp = o.footprint
            n = len(fp)
            verts = np.vstack([np.column_stack([fp, np.zeros(n)]), np.column_stack([fp, np.full(n, 0.1)])])
            faces = [n, *reversed(range(n)), n, *range(n, 2 * n)]
            for i in range(n):
                faces += [4, i, (i + 1) % n, n + (i + 1) % n, n + i]
            objs.append(fcl.CollisionObject(fcl.Convex(verts, n + 2, np.array(faces)), fcl.Transform()))
    return objs


def _object_at(spec, pose):
    """The object as an FCL box at ``pose`` (an independent model: box_uniform is a box)."""
    import fcl

    lo, hi = spec.contour.vertices.min(axis=0), spec.contour.vertices.max(axis=0)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    tf = fcl.Transform(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]), np.array([pose[0], pose[1], 0.02]))
    return fcl.CollisionObject(fcl.Box(*(hi - lo), 0.04), tf)


@pytest.mark.parametrize("name,start,goal", [
    ("wall_gap", (-0.25, 0.0, 0.0), (0.25, 0.0, 0.0)),
    ("clutter", (-0.3, -0.2, 0.0), (0.3, 0.2, math.pi / 2)),
])
def test_obstacle_plans_are_collision_free(model, spec, name, start, goal):
    import fcl

    scene = load_scene(name)
    planner = Planner(model, scene)
    plan = planner.plan(start, goal, time_limit=30, seed=0)
    assert plan.status == "exact"
    world = _fcl_world(scene)
    x0, x1, y0, y1 = scene.workspace
    for a, b in zip(plan.poses[:-1], plan.poses[1:]):
        for t in np.linspace(0, 1, 11):
            pose = np.array([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]),
                             a[2] + t * se2.angle_difference(b[2], a[2])])
            body = _object_at(spec, pose)
            for ob in world:
                assert not fcl.collide(body, ob, fcl.CollisionRequest(), fcl.CollisionResult())
            corners = se2.transform_points(pose, spec.contour.vertices)
            assert np.all((corners[:, 0] >= x0) & (corners[:, 0] <= x1) & (corners[:, 1] >= y0) & (corners[:, 1] <= y1))
    for p in plan.prepush_world:  # the pusher's approach point is free too
        pusher = fcl.CollisionObject(fcl.Cylinder(0.01, 0.05), fcl.Transform(np.array([p[0], p[1], 0.025])))
        for ob in world:
            assert not fcl.collide(pusher, ob, fcl.CollisionRequest(), fcl.CollisionResult())
    if name == "wall_gap":  # the object crosses x = 0 through the gap (y in [0.10, 0.26])
        i = int(np.flatnonzero((plan.poses[:-1, 0] < 0) & (plan.poses[1:, 0] >= 0))[0])
        a, b = plan.poses[i], plan.poses[i + 1]
        y = a[1] + (0 - a[0]) / (b[0] - a[0]) * (b[1] - a[1])
        assert 0.10 < y < 0.26


def test_same_seed_same_plan(model):
    planner = Planner(model, load_scene("wall_gap"), max_iterations=2000)
    a = planner.plan((-0.25, 0, 0), (0.25, 0, 0), time_limit=60, seed=5)
    b = planner.plan((-0.25, 0, 0), (0.25, 0, 0), time_limit=60, seed=5)
    c = planner.plan((-0.25, 0, 0), (0.25, 0, 0), time_limit=60, seed=6)
    assert np.array_equal(a.poses, b.poses) and np.array_equal(a.controls, b.controls)
    assert a.tree_size == b.tree_size
    assert not (len(a.poses) == len(c.poses) and np.array_equal(a.poses, c.poses))


def test_stock_rrt_solves_an_easy_query(model, spec):
    """OMPL's RRT extends with one random push at a time: give it a roomy goal region."""
    planner = Planner(model, planner="rrt", position_tolerance=0.04, orientation_tolerance=0.4)
    plan = planner.plan((0, 0, 0), (0.1, 0.0, 0.0), time_limit=30, seed=0)
    assert plan.status == "exact" and plan.planner == "rrt"
    assert GoalRegion((0.1, 0.0, 0.0), 0.04, 0.4).contains(replay(model, spec, plan)[-1:])[0]
    assert plan.tree_size > 1


RING = (Obstacle.box((0.3, 0.12), (0.24, 0.02)), Obstacle.box((0.3, -0.12), (0.24, 0.02)),
        Obstacle.box((0.19, 0.0), (0.02, 0.26)), Obstacle.box((0.41, 0.0), (0.02, 0.26)))


@pytest.mark.parametrize("budget", [{"max_nodes": 120}, {"max_iterations": 150}])
def test_unreachable_goal_is_approximate_within_the_budget(model, budget):
    """A goal inside a closed ring: the search uses up its node or iteration budget, never enters the
    ring, and returns the tree node closest to the goal (status approximate)."""
    plan = Planner(model, Scene(obstacles=RING), **budget).plan((0, 0, 0), (0.3, 0.0, 0.0), time_limit=60,
                                                                  seed=0)
    assert plan.status == "approximate" and not plan.success and plan.goal_distance > 0.05
    if "max_nodes" in budget:
        assert plan.tree_size == budget["max_nodes"]
    else:  # one extension per iteration, at most one node each
        assert 0.5 * budget["max_iterations"] < plan.tree_size <= budget["max_iterations"] + 1
    inside = (np.abs(plan.tree_states[:, 0] - 0.3) < 0.1) & (np.abs(plan.tree_states[:, 1]) < 0.11)
    assert not inside.any()
    d = GoalRegion((0.3, 0.0, 0.0)).distance(plan.tree_states, 0.1)  # the default orientation_weight
    assert np.allclose(plan.poses[-1], plan.tree_states[int(np.argmin(d))])
    assert plan.goal_distance == pytest.approx(float(d.min()))


def test_bad_queries(model):
    planner = Planner(model, load_scene("wall_gap"))
    with pytest.raises(PlanningError, match="goal pose .* collides with obstacle 'wall south'"):
        planner.plan((-0.25, 0, 0), (0.0, -0.2, 0.0))
    with pytest.raises(PlanningError, match="start pose .* outside the workspace"):
        planner.plan((0.9, 0, 0), (0.25, 0, 0))
    with pytest.raises(InvalidArgument, match="time_limit must be > 0"):
        planner.plan((-0.25, 0, 0), (0.25, 0, 0), time_limit=0)
    with pytest.raises(InvalidArgumentType, match="time_limit must be a number"):
        planner.plan((-0.25, 0, 0), (0.25, 0, 0), time_limit="5")
    with pytest.raises(InvalidArgumentType, match="start must be a pose"):
        planner.plan("0,0,0", (0.25, 0, 0))
    with pytest.raises(InvalidArgument, match="goal must be a pose"):
        planner.plan((-0.25, 0, 0), (0.25, 0))
    with pytest.raises(InvalidArgument, match="seed must be a non-negative integer"):
        planner.plan((-0.25, 0, 0), (0.25, 0, 0), seed=-1)
    with pytest.raises(InvalidArgument, match="position_tolerance must be a finite number"):
        Planner(model, position_tolerance=float("nan"))
    with pytest.raises(InvalidArgument, match="k must be at most 4096"):
        Planner(model, k=100_000_000)
    with pytest.raises(InvalidArgumentType, match="scene must be a Scene"):
        Planner(model, scene=3)
    with pytest.raises(PlanningError, match="unknown planner"):
        Planner(model, planner="astar")
    with pytest.raises(PlanningError, match="SST cannot be built from Python"):
        Planner(model, planner="sst")


PLAN_SCHEMA = {
    "type": "object",
    "required": ["status", "planning_time_s", "seed", "start", "goal", "poses", "pushes", "tree_size", "cost",
                 "first_solution", "optimized"],
    "properties": {
        "status": {"enum": ["exact", "approximate", "failed"]},
        "planning_time_s": {"type": "number", "minimum": 0},
        "seed": {"type": "integer"},
        "start": {"$ref": "#/$defs/pose"}, "goal": {"$ref": "#/$defs/pose"},
        "poses": {"type": "array", "items": {"$ref": "#/$defs/pose"}, "minItems": 1},
        "pushes": {"type": "array", "items": {
            "type": "object",
            "required": ["contact_object", "contact_world", "direction_world", "beta", "distance", "prepush_world"],
            "properties": {k: {"$ref": "#/$defs/xy"} for k in
                           ("contact_object", "contact_world", "direction_world", "prepush_world")}
            | {"beta": {"type": "number"}, "distance": {"type": "number", "exclusiveMinimum": 0}}}},
        "tree_size": {"type": "integer", "minimum": 1},
        "optimized": {"type": "boolean"},
        "cost": {"type": "object", "required": ["total", "pushes", "travel_m", "travel_weight", "clearance",
                                                 "clearance_weight"],
                 "properties": {k: {"type": "number", "minimum": 0} for k in
                                ("total", "travel_m", "travel_weight", "clearance", "clearance_weight")}
                 | {"pushes": {"type": "integer", "minimum": 0}}},
        "first_solution": {"type": "object", "required": ["pushes", "time_s"],
                           "properties": {"pushes": {"type": "integer"}, "time_s": {"type": ["number", "null"]}}},
    },
    "$defs": {"pose": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
              "xy": {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2}},
}


def test_cli_json_validates_against_the_schema(tmp_path):
    import jsonschema

    res = CliRunner().invoke(main, ["plan", "--goal", "0.2,0.1,30deg", "--json", "--plot", str(tmp_path / "p.png")])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    jsonschema.validate(out, PLAN_SCHEMA)
    assert len(out["pushes"]) == len(out["poses"]) - 1
    assert out["goal"][2] == pytest.approx(math.radians(30))
    assert (tmp_path / "p.png").stat().st_size > 10_000
    res = CliRunner().invoke(main, ["plan", "--goal", "0.2,0.1,0.3"])
    assert res.exit_code == 0 and res.output.startswith("exact:")


def test_cli_optimize_reports_its_costs_and_first_solution():
    res = CliRunner().invoke(main, ["plan", "--goal", "0.3,0.1,1.0", "--optimize", "--optimize-iterations", "80",
                                    "--max-iterations", "5000", "--time-limit", "30", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    jsonschema = pytest.importorskip("jsonschema")
    jsonschema.validate(out, PLAN_SCHEMA)
    assert out["optimized"] and len(out["pushes"]) <= out["first_solution"]["pushes"]
    c = out["cost"]
    assert c["total"] == pytest.approx(c["pushes"] + c["travel_weight"] * c["travel_m"])
    text = CliRunner().invoke(main, ["plan", "--goal", "0.3,0.1,1.0", "--optimize", "--optimize-iterations", "40",
                                     "--max-iterations", "5000"]).output
    assert "first solution" in text.splitlines()[1] and "pusher travel" in text.splitlines()[1]
    for args, msg in ((["--optimizer", "sst"], "need --optimize"), (["--optimize", "--optimizer", "nope"], "nope"),
                      (["--planner", "rrt", "--optimize"], "needs the Kayser planner")):
        res = CliRunner().invoke(main, ["plan", "--goal", "0.3,0.1,1.0", *args])
        assert res.exit_code == 2 and msg in res.output and "Traceback" not in res.output


@pytest.mark.parametrize("args,msg", [
    (["--goal", "1,2"], "--goal needs x,y,theta"),
    (["--goal", "a,b,c"], "--goal needs numbers"),
    (["--goal", "0.9,0,0"], "goal pose (+0.900, +0.000, +0.000) is invalid: it is (partly) outside the workspace"),
    (["--goal", "0.0,-0.2,0", "--start", "-0.25,0,0", "--scene", "wall_gap"], "collides with obstacle 'wall south'"),
    (["--goal", "0.25,0,0", "--start", "0,0,0", "--scene", "wall_gap"], "start pose"),
    (["--goal", "0.2,0,0", "--planner", "astar"], "unknown planner 'astar'"),
    (["--goal", "0.2,0,0", "--model", "no_such_model"], "unknown model 'no_such_model'"),
    (["--goal", "0.2,0,0", "--time-limit", "-1"], "--time-limit must be > 0 s, got -1"),
    (["--goal", "0.2,0,0", "--scene", "missing.toml"], "does not exist"),
])
def test_cli_errors_are_one_line(args, msg, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(main, ["plan", *args])
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 2, res.output
    assert len(lines) == 1 and msg in lines[0], lines


def test_cli_scene_with_a_bad_field_names_it(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[[obstacles]]\ntype = "box"\ncenter = [0.2, 0.0]\nsize = [0.05, "wide"]\n')
    res = CliRunner().invoke(main, ["plan", "--goal", "0.1,0,0", "--scene", str(bad)])
    assert res.exit_code == 2 and f"{bad}:4: obstacle 1: field 'size'" in res.output


def test_cli_unreachable_goal_exits_3(tmp_path):
    ring = tmp_path / "ring.toml"
    ring.write_text("".join(f'[[obstacles]]\ntype = "box"\ncenter = {c}\nsize = {s}\n' for c, s in [
        ([0.3, 0.12], [0.24, 0.02]), ([0.3, -0.12], [0.24, 0.02]), ([0.19, 0.0], [0.02, 0.26]),
        ([0.41, 0.0], [0.02, 0.26])]))
    res = CliRunner().invoke(main, ["plan", "--goal", "0.3,0,0", "--scene", str(ring), "--time-limit", "0.5"])
    assert res.exit_code == 3 and res.output.startswith("approximate:")


def test_kayser_planner_exports_its_tree_as_ompl_planner_data(model, monkeypatch):
    import pokeplan.planner as planner_module

    seen = {}
    make = planner_module._make_kayser_class

    def with_export(ob, oc):
        base = make(ob, oc)

        class Exporting(base):
            def solve(self, ptc):
                status = base.solve(self, ptc)
                data = ob.PlannerData(self.si)
                self.getPlannerData(data)
                seen["vertices"], seen["edges"] = data.numVertices(), data.numEdges()
                seen["start"] = data.numStartVertices()
                pdef = self.getProblemDefinition()  # the solution went to the problem definition
                path = pdef.getSolutionPath()
                seen["exact"] = pdef.hasExactSolution()
                seen["path"] = [(path.getState(i).getX(), path.getState(i).getY()) for i in range(path.getStateCount())]
                return status

        return Exporting

    monkeypatch.setattr(planner_module, "_make_kayser_class", with_export)
    plan = Planner(model).plan((0, 0, 0), (0.2, 0.1, 0.5), seed=0)
    path = seen.pop("path")
    assert seen == {"vertices": plan.tree_size, "edges": plan.tree_size - 1, "start": 1, "exact": True}
    assert np.allclose(path, plan.poses[:, :2])


def test_the_time_limit_holds_with_the_largest_k(model):
    """The biggest extension the options allow (k = 4096 candidates, 256 full push checks) still
    stops close to the limit: the termination condition is checked inside the extension."""
    from pokeplan.planner import MAX_K

    planner = Planner(model, load_scene("u_trap"), k=MAX_K, max_push_checks=256)
    plan = planner.plan((0.0, 0.0, 0.0), (0.3, 0.0, 0.0), time_limit=0.3, seed=1)
    assert plan.status in ("approximate", "failed")  # 0.3 s is far too short for the U-trap at this k
    assert plan.planning_time_s < 0.3 + 1.0
    # many obstacles: the broad phase over k x (obstacle edges) works in blocks and checks the limit
    rng = np.random.default_rng(0)
    centres = rng.uniform((-0.45, -0.35), (0.45, 0.35), (900, 2))
    centres = centres[(np.abs(centres) > 0.12).any(axis=1) & (np.hypot(*(centres - (0.3, 0.1)).T) > 0.12)]
    crowd = Scene(obstacles=[Obstacle.cylinder(c, 0.004) for c in centres])
    plan = Planner(model, crowd, k=MAX_K).plan((0.0, 0.0, 0.0), (0.3, 0.1, 0.0), time_limit=0.3, seed=1)
    assert plan.planning_time_s < 0.3 + 1.0
    with pytest.raises(InvalidArgument, match="k must be at most 4096"):
        Planner(model, k=MAX_K + 1)
    with pytest.raises(InvalidArgument, match="max_push_checks must be at most 256"):
        Planner(model, max_push_checks=1000)
    with pytest.raises(InvalidArgument, match="max_iterations must be at most"):
        Planner(model, max_iterations=10**12)


def test_inf_time_limit_needs_a_budget(model):
    planner = Planner(model, max_iterations=20)
    plan = planner.plan((0.0, 0.0, 0.0), (0.2, 0.1, 0.5), time_limit=math.inf, seed=0)
    assert plan.status in ("exact", "approximate")
    with pytest.raises(InvalidArgument, match="time_limit must be a finite number"):
        Planner(model).plan((0.0, 0.0, 0.0), (0.2, 0.1, 0.5), time_limit=math.inf)


def test_goal_angles_are_wrapped_and_absurd_ones_refused(model):
    planner = Planner(model, max_iterations=300)
    plan = planner.plan((0.0, 0.0, 0.0), (0.2, 0.0, 2 * math.pi + 0.3), time_limit=10, seed=0)
    assert plan.goal[2] == pytest.approx(0.3)
    with pytest.raises(InvalidArgument, match="not a plausible angle"):
        planner.plan((0.0, 0.0, 0.0), (0.2, 0.0, 1e300))


# --- shortening, margins, a start against a wall, the other stock planners ------------------------------
def _min_distance(spec, scene, poses):
    """The smallest FCL distance from the object (a box) at any of ``poses`` to any obstacle."""
    import fcl

    world = _fcl_world(scene)
    return min(fcl.distance(_object_at(spec, p), ob, fcl.DistanceRequest(), fcl.DistanceResult())
               for p in poses for ob in world)


def _interpolated(poses, n=11):
    out = []
    for a, b in zip(poses[:-1], poses[1:]):
        for t in np.linspace(0, 1, n):
            out.append([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), a[2] + t * se2.angle_difference(b[2], a[2])])
    return np.array(out)


def test_shortening_gives_valid_plans_never_longer_than_the_first_solution(model, spec):
    scene = load_scene("clutter")
    start, goal = (-0.3, -0.2, 0.0), (0.3, 0.2, math.pi / 2)
    on, off = Planner(model, scene, max_iterations=3000), Planner(model, scene, max_iterations=3000, shortcut=False)
    shorter = 0
    for seed in (0, 2, 3):
        a, b = on.plan(start, goal, time_limit=60, seed=seed), off.plan(start, goal, time_limit=60, seed=seed)
        assert a.status == b.status == "exact"
        # the same search up to the first solution; without shortcut that is the plan
        assert a.first_solution_pushes == b.first_solution_pushes == b.num_pushes
        assert 1 <= a.num_pushes <= a.first_solution_pushes
        shorter += a.num_pushes < a.first_solution_pushes
        # the shortened plan is the model's own prediction of its pushes and reaches the goal region
        poses = replay(model, spec, a)
        assert np.allclose(poses, a.poses, atol=1e-6) and GoalRegion(goal).contains(poses[-1:])[0]
        # and it is collision-free (independent FCL boxes) all along
        assert _min_distance(spec, scene, _interpolated(a.poses)) > 0
    assert shorter >= 2  # the shortening does shorten the wandering first solutions


def test_plans_keep_the_obstacle_margin_but_start_and_goal_may_lie_within_it(model, spec):
    import fcl

    scene = load_scene("wall_gap")
    margin = 0.02
    # start and goal 1 cm from the walls: inside the margin, but free of the real obstacles
    start, goal = (-0.08, 0.0, 0.0), (0.08, -0.05, 0.0)
    assert 0.005 < _min_distance(spec, scene, [start]) < margin and 0.005 < _min_distance(spec, scene, [goal]) < margin
    planner = Planner(model, scene, obstacle_margin=margin, max_iterations=4000)
    plan = planner.plan(start, goal, time_limit=60, seed=0)
    assert plan.status == "exact" and plan.num_pushes >= 2
    # every pose between the first and the last keeps the margin (tested at the nodes; the planner
    # interpolates every 5 mm, so in between a millimetre less)
    assert _min_distance(spec, scene, plan.poses[1:-1]) >= margin - 1e-4
    assert _min_distance(spec, scene, _interpolated(plan.poses[1:-1])) >= margin - 0.003
    world = _fcl_world(scene)
    for p in plan.prepush_world:  # the pusher's approach point keeps it too
        pusher = fcl.CollisionObject(fcl.Cylinder(0.01, 0.05), fcl.Transform(np.array([p[0], p[1], 0.025])))
        assert min(fcl.distance(pusher, ob, fcl.DistanceRequest(), fcl.DistanceResult()) for ob in world) >= margin - 1e-4
    # without a margin the same query's plans come closer to the walls
    near = Planner(model, scene, obstacle_margin=0.0, max_iterations=4000)
    closest = [_min_distance(spec, scene, near.plan(start, goal, time_limit=60, seed=s).poses[1:-1]) for s in range(3)]
    assert min(closest) < margin - 0.002
    # the default 5 mm margin: a start 3 mm from the wall (an executed push ended a little off its
    # prediction) is accepted, and the plan's first push leaves it
    plan = Planner(model, scene, max_iterations=2000).plan((-0.073, 0.0, 0.0), (-0.25, 0.0, 0.0), time_limit=60, seed=0)
    assert plan.status == "exact" and _min_distance(spec, scene, plan.poses[1:]) >= 0.005 - 1e-4
    # a start touching the real wall is still refused
    with pytest.raises(PlanningError, match="start pose .* collides with obstacle 'wall south'"):
        planner.plan((-0.065, 0.0, 0.0), goal)


@pytest.mark.parametrize("planner_name", ["kayser", "rrt"])
def test_plans_keep_the_workspace_margin_and_a_start_within_it_is_left(model, spec, planner_name):
    from pokeplan.collision import CollisionChecker

    # the box's -y face 3 mm from the workspace's wall at y = -0.4 (a push ended a little off)
    start, goal = (0.0, -0.367, 0.0), (0.0, -0.2, 0.0)
    exact, kept = CollisionChecker(Scene(), spec), CollisionChecker(Scene(), spec, workspace_margin=0.005)
    assert exact.pose_valid(start) and not kept.pose_valid(start)
    plan = Planner(model, Scene(), planner=planner_name, max_iterations=3000).plan(start, goal, time_limit=60, seed=0)
    assert plan.num_pushes >= 1 and (plan.status == "exact" or planner_name == "rrt")  # OMPL's RRT may end short
    assert kept.poses_valid(plan.poses[1:]).all()  # the first push leaves the margin, the rest keeps it
    # without the margin a plan along the wall comes nearer than it
    along = (0.25, -0.365, 0.0)
    near = [Planner(model, Scene(), workspace_margin=0.0, max_iterations=3000).plan(start, along, time_limit=60, seed=s)
            for s in range(3)]
    assert not all(kept.poses_valid(p.poses[1:]).all() for p in near)
    # 1 mm past the wall: refused as a query, accepted after a push (start_may_touch), and left
    past = (0.0, -0.371, 0.0)
    with pytest.raises(PlanningError, match="start pose .* outside the workspace"):
        Planner(model, Scene(), planner=planner_name).plan(past, goal)
    plan = Planner(model, Scene(), planner=planner_name, max_iterations=3000).plan(past, goal, time_limit=60, seed=0,
                                                                                  start_may_touch=True)
    assert plan.num_pushes >= 1 and kept.poses_valid(plan.poses[1:]).all()
    assert Scene().contains(plan.prepush_world).all()  # the pusher stays inside the workspace
    with pytest.raises(PlanningError, match="start pose .* outside the workspace"):  # its centre outside
        Planner(model, Scene(), planner=planner_name).plan((0.0, -0.401, 0.0), goal, start_may_touch=True)


def test_a_replan_from_against_a_wall_starts_with_a_push_that_leaves_it(model, spec):
    scene = load_scene("wall_gap")
    start, goal = (-0.069, -0.1, 0.0), (-0.25, 0.0, 0.0)  # the box's +x face 1 mm into the south wall
    assert _min_distance(spec, scene, [start]) <= 0
    planner = Planner(model, scene, max_iterations=3000)
    with pytest.raises(PlanningError, match="start pose .* collides with obstacle 'wall south'"):
        planner.plan(start, goal, seed=0)
    for seed in range(3):
        plan = planner.plan(start, goal, time_limit=60, seed=seed, start_may_touch=True)
        assert plan.status == "exact" and np.allclose(plan.poses[0], start)
        # the first push ends off the wall, and everything after it is free
        assert _min_distance(spec, scene, plan.poses[1:]) > 0
        assert planner.exact_checker.poses_valid(plan.poses[1:]).all()
        assert _min_distance(spec, scene, _interpolated(plan.poses[1:])) > 0


@pytest.mark.parametrize("name", ["kpiece", "est"])
def test_stock_kpiece_and_est_solve_an_easy_query(model, spec, name):
    planner = Planner(model, planner=name, position_tolerance=0.04, orientation_tolerance=0.4)
    plan = planner.plan((0, 0, 0), (0.1, 0.0, 0.0), time_limit=30, seed=0)
    assert plan.status == "exact" and plan.planner == name and plan.num_pushes >= 1
    assert plan.first_solution_pushes == -1  # the Kayser search's fields stay empty
    poses = replay(model, spec, plan)
    assert np.allclose(poses, plan.poses, atol=1e-6)
    assert GoalRegion((0.1, 0.0, 0.0), 0.04, 0.4).contains(poses[-1:])[0]
    assert plan.tree_size > 1
