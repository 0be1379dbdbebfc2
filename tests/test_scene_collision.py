"""Scenes from TOML and FCL validity checks."""

import math

import numpy as np
import pytest

from pokeplan.collision import CollisionChecker
from pokeplan.objects import load_object
from pokeplan.scene import Obstacle, Scene, SceneError, builtin_scene_names, load_scene, scene_from_toml

SCENE = """
[workspace]
x = [-0.5, 0.5]
y = [-0.4, 0.4]

[[obstacles]]
type = "box"
center = [0.2, 0.0]
size = [0.05, 0.30]
name = "wall"

[[obstacles]]
type = "cylinder"
center = [-0.2, 0.1]
radius = 0.03

[[obstacles]]
type = "polygon"
points = [[0.1, -0.3], [0.2, -0.3], [0.15, -0.2]]
"""


def test_scene_parses_every_obstacle_type(tmp_path):
    import trimesh

    trimesh.creation.box(extents=(0.04, 0.04, 0.05)).export(tmp_path / "cube.stl")
    text = SCENE + '\n[[obstacles]]\ntype = "mesh"\nfile = "cube.stl"\ncenter = [0.0, 0.3]\nyaw = 0.785\n'
    (tmp_path / "s.toml").write_text(text)
    sc = load_scene(tmp_path / "s.toml")
    assert sc.workspace == (-0.5, 0.5, -0.4, 0.4)
    assert [o.kind for o in sc.obstacles] == ["box", "cylinder", "polygon", "mesh"]
    assert sc.obstacles[0].name == "wall" and sc.obstacles[1].name == "cylinder 2"
    mesh = sc.obstacles[3]
    assert np.allclose(mesh.footprint.mean(axis=0), [0.0, 0.3], atol=1e-9)
    assert np.max(np.hypot(*(mesh.footprint - [0.0, 0.3]).T)) == pytest.approx(0.02 * math.sqrt(2))


def test_default_and_builtin_scenes():
    assert load_scene(None).obstacles == ()
    assert {"wall_gap", "u_trap", "clutter"} <= set(builtin_scene_names())
    assert len(load_scene("clutter").obstacles) >= 5


@pytest.mark.parametrize("text,msg", [
    ('[workspace]\nx = [0.5, -0.5]\n', r"<scene>:2: workspace: field 'x'"),
    (SCENE + '\n[[obstacles]]\ntype = "box"\ncenter = [0.0, 0.0]\nsize = [0.1, -0.1]\n', r"<scene>:24: obstacle 4: field 'size'"),
    (SCENE + '\n[[obstacles]]\ntype = "cylinder"\ncenter = [0, 0]\nradius = 0.1\ncolour = "red"\n',
     r":25: obstacle 4: field 'colour' is not a cylinder field"),
    (SCENE + '\n[[obstacles]]\ntype = "blob"\n', r":22: obstacle 4: field 'type'"),
    (SCENE + '\n[[obstacles]]\ntype = "polygon"\npoints = [[0, 0], [0.1, 0], [0.02, 0.02], [0, 0.1]]\n',
     r":23: obstacle 4: field 'points' is not a convex polygon"),
    (SCENE + '\n[[obstacles]]\ntype = "box"\ncenter = [0, 0]\n', r"missing field 'size'"),
    ('[workspace\n', "malformed TOML"),
])
def test_scene_errors_name_field_and_line(text, msg):
    with pytest.raises(SceneError, match=msg):
        scene_from_toml(text)


@pytest.fixture(scope="module")
def checker():
    return CollisionChecker(scene_from_toml(SCENE), load_object("box_uniform"))


def test_pose_validity(checker):
    assert checker.pose_valid([0, 0, 0])
    assert checker.pose_obstacle([0.2, 0.0, 0.0]) == "wall"
    assert checker.pose_obstacle([0.16, 0.0, 0.0]) == "wall"  # the box's edge reaches x = 0.21
    assert checker.pose_valid([0.12, 0.0, 0.0])  # its edge at x = 0.17, the wall starts at 0.175
    assert checker.pose_valid([0.12, 0.0, math.pi / 2])  # turned: its half width 0.03 m faces the wall
    assert checker.pose_obstacle([-0.2, 0.1, 1.0]) == "cylinder 2"
    assert checker.pose_obstacle([0.15, -0.25, 0.0]) == "polygon 3"
    assert not checker.pose_valid([0.47, 0.0, 0.0])  # crosses the workspace edge
    assert "outside the workspace" in checker.why_invalid([0.47, 0.0, 0.0])
    poses = np.array([[0, 0, 0], [0.2, 0, 0], [0.47, 0, 0], [-0.3, -0.3, 0.3]])
    assert list(checker.poses_valid(poses)) == [True, False, False, True]


def test_the_workspace_margin_keeps_the_footprint_inside_the_walls_but_not_past_an_open_edge():
    spec = load_object("box_uniform")  # 10 x 6 cm: at theta 0 its +x face is 5 cm from the centre
    exact, kept = CollisionChecker(Scene(), spec), CollisionChecker(Scene(), spec, workspace_margin=0.005)
    near = [0.447, 0.0, 0.0]  # the face 3 mm from the wall at x = 0.5
    assert exact.pose_valid(near) and not kept.pose_valid(near)
    assert kept.why_invalid(near) == "it is within 5 mm of the workspace's edge"
    assert kept.pose_valid([0.444, 0.0, 0.0]) and kept.pose_valid([0.0, -0.364, 0.0])
    assert not kept.pose_valid([0.0, -0.366, 0.0])  # the -y face 4 mm from the wall at y = -0.4
    assert "outside the workspace" in kept.why_invalid([0.47, 0.0, 0.0])
    # an open edge (pushing over the table's edge): its side has no margin, the com margin counts
    # from the table's edge itself, and the other walls keep theirs
    edge = CollisionChecker(Scene(), spec, open_edge="+x", com_margin=0.02, workspace_margin=0.005)
    assert edge.pose_valid([0.47, 0.0, 0.0])  # overhangs x = 0.5 by 2 cm, its centre 3 cm inside
    assert not edge.pose_valid([0.485, 0.0, 0.0])  # the centre 1.5 cm inside: less than the com margin
    assert CollisionChecker(Scene(), spec, open_edge="+x", com_margin=0.02).pose_valid([0.0, -0.366, 0.0])
    assert not edge.pose_valid([0.0, -0.366, 0.0])
    assert edge.why_invalid([0.0, -0.366, 0.0]) == "it is within 5 mm of the workspace's edge"
    # a push from within the margin (where an executed push left the object) may leave it: only
    # its end pose and the pusher's path count, as for a plan's first push
    start = np.array([0.447, 0.0, 0.0])
    away = np.array([0.15625, 0.45, 0.04])  # the middle of the -y face, pushed up and away from the wall
    leave, stay = start + (-0.004, 0.03, 0.0), start + (0.0, 0.03, 0.0)  # the first 5 mm still within it
    assert not kept.push_valid(start, away, leave) and kept.push_valid_from(start, away, leave)
    assert not kept.push_valid_from(start, away, stay)  # it ends within the margin too
    assert not kept.push_valid_from(start, [0.40625, 0.0, 0.04], leave)  # from the +x face: the pusher is outside
    free = np.array([0.0, 0.0, 0.0])
    assert kept.push_valid_from(free, away, free + (-0.02, 0.03, 0.0))


def test_broad_phase_agrees_with_fcl(checker, rng):
    """The 2-D clearance shortcut never calls a colliding pose free."""
    poses = np.column_stack([rng.uniform(-0.45, 0.45, 400), rng.uniform(-0.35, 0.35, 400),
                             rng.uniform(-np.pi, np.pi, 400)])
    fast = checker.poses_valid(poses)
    slow = np.array([bool(checker.in_workspace(p)[0]) and checker.pose_obstacle(p) is None for p in poses])
    assert np.array_equal(fast, slow)
    assert 50 < fast.sum() < 400


def test_push_validity(checker):
    spec = checker.spec
    # s at the middle of the left edge (x = -0.05): pushes towards +x
    s_left = (0.1 + 0.06 + 0.1 + 0.03) / 0.32
    assert checker.push_valid([0, 0, 0], [s_left, 0.0, 0.05], [0.05, 0.0, 0.0])
    # the same push ending inside the wall is invalid, and so is one whose swept path crosses it
    assert not checker.push_valid([0.1, 0, 0], [s_left, 0.0, 0.05], [0.2, 0.0, 0.0])
    assert not checker.push_valid([0.1, 0, 0], [s_left, 0.0, 0.05], [0.26, 0.0, 0.0])
    # a pusher whose pre-push point lies in an obstacle: the object right of the wall, pushed from the left
    assert not checker.push_valid([0.27, 0.0, 0.0], [s_left, 0.0, 0.02], [0.29, 0.0, 0.0])
    st = spec.stroke([0.27, 0.0, 0.0], [[s_left, 0.0, 0.02]], 0.01, 0.005)
    assert not checker.pusher_free(st.prepush[0])


def test_interpolation_resolution(checker):
    poses = checker.interpolate([0, 0, 3.0], [0.05, 0.0, -3.0])
    steps = np.diff(poses, axis=0)
    assert np.all(np.hypot(steps[:, 0], steps[:, 1]) <= 0.005 + 1e-12)
    from pokeplan import se2

    assert np.all(np.abs(se2.wrap_angle(steps[:, 2])) <= 0.05 + 1e-12)
    assert np.allclose(poses[0], [0, 0, 3.0]) and np.allclose(poses[-1, :2], [0.05, 0.0])


def test_many_obstacles_use_the_broad_phase_manager():
    obs = tuple(Obstacle.cylinder((x, 0.25), 0.02, name=f"c{i}") for i, x in enumerate(np.linspace(-0.4, 0.4, 9)))
    cc = CollisionChecker(Scene(obstacles=obs), load_object("hexagon"))
    assert cc._manager is not None
    assert not cc.pose_valid([0.0, 0.25, 0.0]) and cc.pose_valid([0.0, 0.0, 0.0])
    assert cc.pose_obstacle([0.1, 0.25, 0.0]) == "c5"
