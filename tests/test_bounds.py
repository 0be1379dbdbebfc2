"""Lower bounds on the pushes a plan needs (pokeplan.bounds), with real scenes, model and planner."""

import math
import time

import numpy as np
import pytest
import shapely

from pokeplan.bounds import (GRID_OVERESTIMATE, DistanceField, PushReach, free_region, geodesic_length,
                             inscribed_radius, push_lower_bound)
from pokeplan.errors import InvalidArgument, InvalidArgumentType
from pokeplan.model import load_model
from pokeplan.objects import Contour, ObjectSpec, PushBounds
from pokeplan.scene import Obstacle, Scene, load_scene

R = 0.02  # disc radius of the geometric tests (m)


@pytest.fixture(scope="module")
def reach(model, spec):
    return PushReach.of_model(model, spec, PushBounds())


def wall_scene(length=0.6):
    """A 2 cm thick wall at x = 0 from y = -length/2 to length/2 on the default 1.0 x 0.8 m table."""
    return Scene(obstacles=(Obstacle.box((0.0, 0.0), (0.02, length), name="wall"),))


def free_points(region, n, seed):
    rng = np.random.default_rng(seed)
    p = rng.uniform([-0.5, -0.4], [0.5, 0.4], (20 * n, 2))
    return p[shapely.contains_xy(region, p[:, 0], p[:, 1])][:n]


# --- geometry --------------------------------------------------------------------------------------
def test_inscribed_radius_of_box_and_triangle(spec):
    assert inscribed_radius(spec) == pytest.approx(0.03)  # 10 x 6 cm box: half the short side
    assert inscribed_radius(spec.contour) == pytest.approx(0.03)
    tri = Contour([[0.0, 0.0], [0.06, 0.0], [0.0, 0.06]])
    centred = Contour(tri.vertices - tri.vertices.mean(axis=0))  # a triangle's centroid is its vertex mean
    # the incentre is not the centroid: the distance to the hypotenuse is the smallest
    assert inscribed_radius(centred) == pytest.approx(0.02 / math.sqrt(2), rel=1e-9)


def test_geodesic_on_the_empty_table_is_straight():
    rng = np.random.default_rng(0)
    for _ in range(20):
        a, b = rng.uniform([-0.45, -0.35], [0.45, 0.35], (2, 2))
        assert geodesic_length(Scene(), a, b, R) == pytest.approx(math.dist(a, b), abs=1e-12)


def test_geodesic_around_a_wall_matches_the_hand_computed_path():
    a, b = np.array([-0.2, 0.0]), np.array([0.2, 0.0])
    got = geodesic_length(wall_scene(), a, b, R)
    # over the top: tangent from a to the circle of radius R round the wall's corner (-0.01, 0.3),
    # along that circle to its top, across the 2 cm top, and the mirror image down to b
    c = np.array([-0.01, 0.3])
    dist = math.dist(a, c)
    tangent = math.sqrt(dist ** 2 - R ** 2)
    towards_a = math.atan2(*(a - c)[::-1])
    touch = towards_a - math.acos(R / dist) + 2 * math.pi  # tangent point angle on the upper left
    arc = R * (touch - math.pi / 2)
    hand = 2 * (tangent + arc) + 0.02
    assert got > math.dist(a, b) + 0.3
    assert abs(got - hand) < 1e-3
    assert got <= hand + 1e-12  # the 16-gon buffer lies inside the circle: never longer


def test_geodesic_through_a_wall_across_the_table_is_inf():
    assert geodesic_length(wall_scene(0.8), (-0.2, 0.0), (0.2, 0.0), R) == math.inf
    # a point outside the free region falls back to the straight distance
    assert geodesic_length(wall_scene(0.8), (0.0, 0.0), (0.2, 0.0), R) == pytest.approx(0.2)


def test_free_region_buffers_round_and_inside_the_minkowski_sum():
    region = free_region(wall_scene(), R)
    top = shapely.Point(0.0, 0.3 + R * 0.999)  # just inside the buffered top edge
    phi = math.radians(45 + 11.25)  # half-way between two 16-gon vertices round the corner (0.01, 0.3)
    between = shapely.Point(0.01 + 0.999 * R * math.cos(phi), 0.3 + 0.999 * R * math.sin(phi))
    assert not region.covers(top)
    assert region.covers(between)  # inside the true Minkowski sum, outside the buffer: obstacles come out small
    assert region.covers(shapely.Point(0.0, 0.3 + R * 1.001))
    assert not region.covers(shapely.Point(0.3, 0.4 - R * 0.999))  # the walls shrink by R


# --- the distance field ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("name,goal", [("u_trap", (0.3, 0.0)), ("wall_gap", (0.25, 0.0))])
def test_distance_field_is_admissible_and_close(name, goal):
    scene = load_scene(name)
    r, orad = 0.03, 0.033
    region = free_region(scene, r, orad)
    t0 = time.perf_counter()
    field = DistanceField(scene, goal, r, obstacle_radius=orad)
    assert time.perf_counter() - t0 < 0.3
    pts = free_points(region, 150, seed=1)
    exact = np.array([geodesic_length(scene, p, goal, r, orad) for p in pts])
    got = field(pts)
    assert np.all(np.isfinite(exact)) and np.all(got <= exact + 1e-12)
    assert np.mean(got / exact) > 0.97
    bent = exact > 1.05 * np.hypot(*(pts - goal).T)  # paths round the obstacles
    assert bent.sum() > 20 and np.median(got[bent] / exact[bent]) > 0.9


def test_distance_field_outside_blocked_and_timing():
    scene = wall_scene(0.8)  # two rooms
    field = DistanceField(scene, (0.2, 0.0), R)
    inside_wall, off_table, other_room = (0.0, 0.1), (0.7, 0.0), (-0.2, 0.1)
    got = field(np.array([inside_wall, off_table, other_room, (0.3, 0.1)]))
    assert got[0] == pytest.approx(math.dist(inside_wall, (0.2, 0.0)))
    assert got[1] == pytest.approx(0.5)
    assert got[2] == math.inf
    assert got[3] == pytest.approx(math.hypot(0.1, 0.1), abs=0.02) and got[3] <= math.hypot(0.1, 0.1)
    # a goal inside the wall: the straight distance everywhere, like geodesic_length
    assert DistanceField(scene, (0.0, 0.0), R)(np.array([(-0.2, 0.0)]))[0] == pytest.approx(0.2)
    assert 1.027 < GRID_OVERESTIMATE < 1.028
    pts = np.random.default_rng(0).uniform([-0.5, -0.4], [0.5, 0.4], (1000, 2))
    field = DistanceField(load_scene("u_trap"), (0.3, 0.0), 0.03)
    best = min(_timed(field, pts) for _ in range(5))
    assert best < 2e-3  # about 0.5 ms on the 2-core CI machine; loose for a loaded one


def _timed(f, x):
    t0 = time.perf_counter()
    f(x)
    return time.perf_counter() - t0


# --- the push bound --------------------------------------------------------------------------------
def test_push_bound_on_the_empty_table(spec):
    reach = PushReach(0.05, 0.5)
    b = push_lower_bound(None, spec, (0, 0, 0), (0.3, 0.1, 0.0), reach)
    assert b["path_length_m"] == pytest.approx(math.hypot(0.3, 0.1))
    assert b["translation_pushes"] == math.ceil((math.hypot(0.3, 0.1) - 0.02) / 0.05) == 6
    assert b["rotation_pushes"] == 0 and b["bound"] == 6 and b["path_metric"] == "geodesic"
    assert push_lower_bound(None, spec, (0, 0, 0), (0.22, 0.0, 0.0), reach)["bound"] == 4  # exactly 4 reaches
    assert push_lower_bound(None, spec, (0, 0, 0), (0.01, 0.0, 0.0), reach)["bound"] == 0  # already there
    rot = push_lower_bound(None, spec, (0.1, 0.1, 0.0), (0.1, 0.1, 2.0), reach)
    assert rot["translation_pushes"] == 0 and rot["rotation_pushes"] == rot["bound"] == math.ceil(1.9 / 0.5) == 4
    wrap = push_lower_bound(None, spec, (0, 0, 3.0), (0, 0, -3.0), reach)  # 0.28 rad the short way
    assert wrap["rotation_rad"] == pytest.approx(2 * math.pi - 6.0) and wrap["bound"] == 1


def test_push_bound_disconnected_and_touching_start(spec):
    reach = PushReach(0.05, 0.5)
    b = push_lower_bound(wall_scene(0.8), spec, (-0.2, 0, 0), (0.2, 0, 0), reach)
    assert b["bound"] == math.inf and b["path_length_m"] == math.inf
    # a start whose inscribed disc overlaps the wall: the straight distance, still a bound
    near = push_lower_bound(wall_scene(), spec, (-0.025, 0, 0), (0.2, 0, 0), reach)
    assert near["path_metric"] == "euclidean" and near["path_length_m"] == pytest.approx(0.225)


def test_reach_of_the_shipped_model_bounds_fresh_pushes(model, spec, reach):
    assert reach.translation > 0 and reach.rotation > 0
    controls = PushBounds().sample(np.random.default_rng(12345), 2000)
    d = model.predict(spec.features(controls))
    assert reach.translation >= np.hypot(d[:, 0], d[:, 1]).max()
    assert reach.rotation >= np.abs(d[:, 2]).max()
    assert reach.translation < 0.2  # the pusher travels at most 8 cm


def test_bound_is_below_a_real_plan(spec, reach):
    from pokeplan.planner import Planner, PlannerOptions

    scene = load_scene("u_trap")
    opts = PlannerOptions()
    plan = Planner("box_uniform", scene).plan((0, 0, 0), (0.3, 0, 0), time_limit=20, seed=0)
    assert plan.success
    b = push_lower_bound(scene, spec, (0, 0, 0), (0.3, 0, 0), reach, opts.position_tolerance,
                         opts.orientation_tolerance, margin=opts.obstacle_margin)
    assert b["path_metric"] == "geodesic" and b["path_length_m"] > 0.6  # out of the trap and round it
    assert b["bound"] >= 5
    assert plan.num_pushes >= b["bound"]
    steps = np.hypot(*np.diff(plan.poses[:, :2], axis=0).T)
    assert steps.max() <= reach.translation and steps.sum() >= b["path_length_m"] - opts.position_tolerance


# --- bad input --------------------------------------------------------------------------------------
def test_bad_input():
    with pytest.raises(InvalidArgument, match="translation"):
        PushReach(-0.01, 0.5)
    with pytest.raises(InvalidArgument, match="rotation"):
        PushReach(0.05, float("nan"))
    with pytest.raises(InvalidArgument):
        PushReach(0.05, 0.0)
    with pytest.raises(InvalidArgumentType):
        PushReach("0.05", 0.5)
    with pytest.raises(InvalidArgument, match="radius"):
        free_region(None, -0.01)
    with pytest.raises(InvalidArgument, match="radius"):
        geodesic_length(None, (0, 0), (0.1, 0), -1.0)
    with pytest.raises(InvalidArgument, match="radius"):
        DistanceField(None, (0, 0), float("inf"))
    with pytest.raises(InvalidArgument, match="resolution"):
        DistanceField(None, (0, 0), 0.02, resolution=0.0)
    with pytest.raises(InvalidArgument, match="margin"):
        push_lower_bound(None, Contour([[-0.05, -0.03], [0.05, -0.03], [0.05, 0.03], [-0.05, 0.03]]),
                         (0, 0, 0), (0.1, 0, 0), PushReach(0.05, 0.5), margin=-0.001)
    with pytest.raises(InvalidArgument, match="origin"):
        inscribed_radius(Contour([[0.01, 0.01], [0.05, 0.01], [0.01, 0.05]]))
    with pytest.raises(InvalidArgumentType):
        push_lower_bound(None, Contour([[-0.05, -0.03], [0.05, -0.03], [0.05, 0.03], [-0.05, 0.03]]),
                         (0, 0, 0), (0.1, 0, 0), (0.05, 0.5))


def test_the_joint_bound_uses_the_reach_hull():
    """A push that moves far turns little: demanding both needs more pushes than either ceiling."""
    from pokeplan.bounds import PushReach

    reach = PushReach(0.08, 1.0, frontier=np.array([[0.0, 1.0], [0.05, 0.5], [0.08, 0.0]]))
    assert reach.pushes(0.16, 0.0) == 2 and reach.pushes(0.0, 1.0) == 1
    assert reach.pushes(0.16, 1.0) == 3  # K = 2 would need 0.08 m and 0.5 rad each: beyond the hull
    assert reach.pushes(0.0, 0.0) == 0 and reach.pushes(float("inf"), 0.0) == float("inf")
    rect = PushReach(0.08, 1.0)  # no frontier: the rectangle, the larger ceiling
    assert rect.pushes(0.16, 1.0) == 2


def test_the_reach_hull_covers_every_sampled_push():
    from pokeplan.bounds import PushReach

    m = load_model("box_uniform")
    spec = ObjectSpec.from_dict(m.object_spec)
    reach = PushReach.of_model(m, spec, PushBounds(), samples=3000, seed=0, refine=0, margin=1.0)
    u = PushBounds().sample(np.random.default_rng(7), 3000)
    d = m.predict(spec.features(u))
    t, r = np.hypot(d[:, 0], d[:, 1]), np.abs(d[:, 2])
    inside = t <= reach.translation * (1 + 1e-9)
    assert inside.mean() > 0.99  # fresh pushes: a sampled maximum may be passed rarely and barely
    assert np.all(reach.rotation_at(t[inside]) >= r[inside] - 0.02)
    f = reach.frontier
    assert np.all(np.diff(f[:, 0]) > 0) and np.all(np.diff(f[:, 1]) <= 0)
