"""The plots draw what they claim: read back the figure's artists (matplotlib Agg, not a file)."""

import math

import numpy as np
import pytest

import pokeplan.plots as plots
from pokeplan.bench import _planner_tolerance, _success_tolerance
from pokeplan.planner import Planner
from pokeplan.scene import load_scene


@pytest.fixture
def captured(monkeypatch):
    """Figures handed to plots._save, kept open instead of written."""
    figs = []
    monkeypatch.setattr(plots, "_save", lambda fig, path, inputs=(): figs.append(fig))
    yield figs
    for f in figs:
        plots._pyplot().close(f)


def _closed(fp):
    return np.vstack([fp, fp[:1]])


def test_a_plan_plot_draws_every_pose_every_push_the_tree_and_the_obstacles(captured, tmp_path):
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Polygon

    scene = load_scene("wall_gap")
    planner = Planner("box_uniform", scene, max_iterations=2000)
    plan = planner.plan((-0.25, 0.0, 0.0), (0.25, 0.0, 0.0), time_limit=60, seed=0)
    assert plan.success
    plots.plot_plan(plan, scene, planner.spec, tmp_path / "p.png")
    (ax,) = captured[0].axes
    lines = [np.asarray(ln.get_xydata()) for ln in ax.lines]
    for pose in plan.poses:  # the footprint at every pose of the plan
        fp = _closed(planner.spec.footprint_world(pose))
        assert any(ln.shape == fp.shape and np.allclose(ln, fp) for ln in lines), pose
    assert sum(ln.shape == (5, 2) for ln in lines) >= len(plan.poses)
    # the centre path through all poses
    assert any(ln.shape == (len(plan.poses), 2) and np.allclose(ln, plan.poses[:, :2]) for ln in lines)
    # one arrow per push, from the pre-push point
    arrows = [t for t in ax.texts if hasattr(t, "arrow_patch") and t.arrow_patch is not None]
    assert len(arrows) == plan.num_pushes
    starts = np.array([a.xyann for a in arrows])
    assert np.allclose(np.sort(starts, axis=0), np.sort(plan.prepush_world, axis=0))
    # every obstacle filled, and the goal
    polys = [np.asarray(p.get_xy()) for p in ax.patches if isinstance(p, Polygon)]
    for o in scene.obstacles:
        fp = _closed(o.footprint)
        assert any(p.shape == fp.shape and np.allclose(p, fp) for p in polys), o.name
    g = _closed(planner.spec.footprint_world(plan.goal))
    assert any(p.shape == g.shape and np.allclose(p, g) for p in polys)
    # the tree: one segment per non-root node
    (tree,) = [c for c in ax.collections if isinstance(c, LineCollection)]
    assert len(tree.get_segments()) == plan.tree_size - 1


def test_the_bench_success_and_planning_regions():
    tol = (0.05, math.radians(10))
    assert _success_tolerance("both", tol) == tol
    assert _success_tolerance("reposition", tol) == (0.05, math.pi)  # any angle
    assert _success_tolerance("reorient", tol) == (1.0, tol[1])     # any position on the table
    # the planner aims inside the success region: at most 60 % of it, capped at 2 cm / 0.1 rad
    assert _planner_tolerance("both", tol) == pytest.approx((0.02, 0.1))
    assert _planner_tolerance("both", (0.01, 0.05)) == pytest.approx((0.006, 0.03))
    assert _planner_tolerance("reposition", (0.01, 0.05)) == pytest.approx((0.006, math.pi))
    assert _planner_tolerance("reorient", (0.01, 0.05)) == pytest.approx((0.25, 0.03))
    for task in ("both", "reposition", "reorient"):
        for t in (tol, (0.01, 0.05), (0.1, 0.5)):
            p, s = _planner_tolerance(task, t), _success_tolerance(task, t)
            if task != "reorient":
                assert p[0] < s[0]
            if task != "reposition":
                assert p[1] < s[1]


def test_a_run_plot_draws_every_executed_pose_every_push_and_each_plan(captured, tmp_path, model, spec):
    from pokeplan.execute import Executor
    from pokeplan.objects import ObjectSpec
    from pokeplan import se2

    class Shoved:
        """Moves as the model predicts, but the first push is shoved 3 cm: one replan."""

        def __init__(self):
            self.pose, self.n = np.zeros(3), 0

        def observe(self):
            return self.pose.copy()

        def execute(self, push):
            self.pose = se2.compose(self.pose, model.predict(ObjectSpec.from_dict(model.object_spec).features(
                push.control[None]))[0])
            self.n += 1
            if self.n == 1:
                self.pose = self.pose + np.array([0.0, 0.03, 0.0])

    robot = Shoved()
    rec = Executor(Planner(model), robot.observe, robot.execute).run((0.25, 0.1, 0.5), seed=2)
    assert rec.success and rec.num_replans >= 1
    plots.plot_run(rec, load_scene(None), spec, tmp_path / "r.png")
    (ax,) = captured[0].axes
    lines = [np.asarray(ln.get_xydata()) for ln in ax.lines]
    observed = [rec.start] + [s.observed_pose for s in rec.steps]
    for pose in observed:  # the footprint at every observed pose
        fp = _closed(spec.footprint_world(pose))
        assert any(ln.shape == fp.shape and np.allclose(ln, fp) for ln in lines)
    for plan in rec.plans:  # every plan's poses, dashed
        assert any(ln.shape == plan.poses[:, :2].shape and np.allclose(ln, plan.poses[:, :2]) for ln in lines)
    arrows = [a for a in ax.texts if hasattr(a, "arrow_patch") and a.arrow_patch is not None]
    assert len(arrows) == rec.num_pushes  # one arrow per executed push
    replan_marks = [ln for ln in lines if ln.shape == (1, 2)]
    assert len(replan_marks) == rec.num_replans
