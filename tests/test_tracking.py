"""Following a plan's poses (pokeplan.tracking) and the executor's ``track`` option."""

import numpy as np
import pytest

from pokeplan import se2
from pokeplan.errors import InvalidArgument, InvalidArgumentType
from pokeplan.execute import ExecutionOptions, Executor
from pokeplan.memory import ObjectMemory
from pokeplan.objects import ObjectSpec, PushBounds
from pokeplan.planner import Planner
from pokeplan.tracking import TrackingOptions, candidate_controls, tracking_control

from helpers import ShovedRobot

POSE = np.array([0.05, -0.02, 0.4])
CONTROL = np.array([0.3, 0.1, 0.04])
THRESHOLDS = (0.01, 0.1)


def always(*_):
    return True


def predicted(model, spec, pose, control):
    return se2.compose(pose, model.predict(spec.features(np.atleast_2d(control)))[0])


def test_the_lattice_lies_around_the_control_within_the_bounds():
    bounds = PushBounds()
    c = candidate_controls(CONTROL, 0.4, bounds, TrackingOptions())
    assert c.shape == (125, 3)
    np.testing.assert_allclose(c[62], CONTROL)
    assert np.all((c[:, 0] >= 0) & (c[:, 0] < 1))
    assert np.all(np.abs(c[:, 1]) < bounds.beta_max) and np.all((c[:, 2] >= bounds.d_min) & (c[:, 2] <= bounds.d_max))
    np.testing.assert_allclose(np.unique(np.round(c[:, 0] - CONTROL[0], 9)) * 0.4, [-0.01, -0.005, 0, 0.005, 0.01])
    edge = candidate_controls([0.995, 0.48, 0.075], 0.4, bounds, TrackingOptions())  # wraps s, clips beta and d
    np.testing.assert_allclose(np.unique(np.round(edge[:, 0], 9)), [0.0075, 0.02, 0.97, 0.9825, 0.995])
    assert edge[:, 0].max() < 1 and edge[:, 1].max() < 0.5 and edge[:, 2].max() == 0.08
    with pytest.raises(InvalidArgument, match="beta_step"):
        TrackingOptions(beta_step=-0.1)


def test_the_plans_control_is_kept_when_the_model_says_it_lands_on_the_plan(model):
    spec = ObjectSpec.from_dict(model.object_spec)
    target = predicted(model, spec, POSE, CONTROL)
    np.testing.assert_array_equal(tracking_control(model, spec, POSE, CONTROL, target, PushBounds(), THRESHOLDS,
                                                   always), CONTROL)


def test_tracking_finds_the_push_that_lands_on_the_plans_next_pose(model):
    """The target is where another control of the lattice lands: that push is chosen, and it lands
    there; with every candidate in collision the plan's own control stays."""
    spec = ObjectSpec.from_dict(model.object_spec)
    other = candidate_controls(CONTROL, spec.contour.perimeter, PushBounds(), TrackingOptions())[62 + 25 + 5 - 1]
    target = predicted(model, spec, POSE, other)
    chosen = tracking_control(model, spec, POSE, CONTROL, target, PushBounds(), THRESHOLDS, always)
    assert not np.allclose(chosen, CONTROL)
    np.testing.assert_allclose(predicted(model, spec, POSE, chosen), target, atol=1e-9)
    seen = []
    assert np.array_equal(tracking_control(model, spec, POSE, CONTROL, target, PushBounds(), THRESHOLDS,
                                           lambda *a: seen.append(a) or False), CONTROL)
    assert len(seen) > 0
    # the best candidate in collision: the next best collision-free one, still nearer than the plan's
    second = tracking_control(model, spec, POSE, CONTROL, target, PushBounds(), THRESHOLDS,
                              lambda pose, c, end: not np.allclose(c, chosen))
    assert not np.allclose(second, chosen) and not np.allclose(second, CONTROL)

    def miss(c):
        end = predicted(model, spec, POSE, c)
        return np.hypot(*(end[:2] - target[:2])) / 0.01, abs(se2.angle_difference(end[2], target[2])) / 0.1

    assert sum(v ** 2 for v in miss(second)) < sum(v ** 2 for v in miss(CONTROL))


def test_tracking_steers_a_shoved_object_back_towards_the_plan(model):
    """Shoved 3 cm after the first push, with thresholds loose enough not to replan: the tracked
    second push lands nearer the plan's pose than the plan's own push, and it is a different push."""
    planner = Planner(model, max_iterations=5000)

    def run(track):
        robot = ShovedRobot(model, (0, 0, 0))
        options = ExecutionOptions(position_threshold=0.1, orientation_threshold=1.0, track=track, max_pushes=2)
        rec = Executor(planner, robot.observe, robot.execute, options).run((0.25, 0.1, 0.5), seed=2)
        return rec, robot

    (plain, plain_robot), (tracked, tracked_robot) = run(False), run(True)
    assert plain.plans[0].num_pushes >= 2 and len(tracked.plans) == 1
    np.testing.assert_allclose(plain.plans[0].poses, tracked.plans[0].poses)
    np.testing.assert_allclose(tracked_robot.pushes[0].control, tracked.plans[0].controls[0])  # not shoved yet
    assert not np.allclose(tracked_robot.pushes[1].control, tracked.plans[0].controls[1])
    np.testing.assert_allclose(plain_robot.pushes[1].control, plain.plans[0].controls[1])
    target = plain.plans[0].poses[2]

    def off(rec):
        return np.hypot(*(rec.steps[1].observed_pose[:2] - target[:2]))

    assert off(tracked) < off(plain) - 0.003


def test_tracking_options_are_checked():
    with pytest.raises(InvalidArgumentType, match="track must be True or False"):
        ExecutionOptions(track="yes")
    with pytest.raises(InvalidArgumentType, match="tracking must be TrackingOptions"):
        ExecutionOptions(track=True, tracking={"beta_step": 0.1})


def test_a_lattice_of_one_push_tracks_nothing(model):
    """TrackingOptions reach the executor: with every step 0 the lattice is the plan's push alone,
    so a tracked run is the untracked one."""
    planner = Planner(model, max_iterations=5000)

    def pushes(**kw):
        robot = ShovedRobot(model, (0, 0, 0))
        options = ExecutionOptions(position_threshold=0.1, orientation_threshold=1.0, max_pushes=2, **kw)
        Executor(planner, robot.observe, robot.execute, options).run((0.25, 0.1, 0.5), seed=2)
        return np.array([p.control for p in robot.pushes])

    none = TrackingOptions(contact_step=0.0, beta_step=0.0, distance_step=0.0)
    np.testing.assert_array_equal(pushes(track=True, tracking=none), pushes())
    assert not np.array_equal(pushes(track=True), pushes())


def test_with_prediction_a_tracked_plan_keeps_its_poses_as_the_reference(model):
    """replan="prediction" with tracking: the shoved plan is kept (the tracked rest of it reaches a
    6 cm region), and the later steps are compared with the plan's own poses, which the tracker
    steers back to; the adapter and the memory learn from the pushes executed, not the plan's."""
    planner = Planner(model, max_iterations=5000)
    robot = ShovedRobot(model, (0, 0, 0))
    spec = ObjectSpec.from_dict(model.object_spec)
    memory = ObjectMemory(spec, "scripted")
    options = ExecutionOptions(replan="prediction", track=True, success_tolerance=(0.06, 0.2), adapt=True)
    rec = Executor(planner, robot.observe, robot.execute, options).run((0.25, 0.1, 0.5), seed=2, memory=memory)
    assert rec.success and rec.num_replans == 0 and "(kept)" in rec.steps[0].why
    for step, planned in zip(rec.steps[1:], rec.plans[0].poses[2:]):
        np.testing.assert_allclose(step.planned_pose, planned)
    executed = np.array([p.control for p in robot.pushes])
    assert any(not np.allclose(c, p) for c, p in zip(executed[1:], rec.plans[0].controls[1:]))  # tracking acted
    np.testing.assert_allclose(memory.features, spec.features(executed))


def test_in_pybullet_tracking_keeps_an_unseen_centre_of_mass_closer_to_the_plan():
    """box_corner (its centre of mass 2.8 cm off) planned with box_com, which adapts its estimate of
    that centre push by push, under thresholds loose enough that the first plan is followed to its
    end: tracking the plan's poses lands the pushes after the first nearer them than the plan's own
    pushes do (the first push is the same: nothing is known yet)."""
    from pokeplan.adapt import AdaptOptions
    from pokeplan.bench import simulate_run

    def run(track):
        options = ExecutionOptions(position_threshold=0.2, orientation_threshold=3.0, track=track, max_pushes=4,
                                   adapt=True, adapt_options=AdaptOptions(method="auto"))
        rec = simulate_run((0.2, 0.1, 1.0), object_name="box_corner", model="box_com", seed=0, options=options)
        return rec, [np.hypot(*(s.observed_pose[:2] - s.planned_pose[:2])) for s in rec.steps]

    (plain, off_plain), (tracked, off_tracked) = run(False), run(True)
    assert plain.num_replans == 0 and tracked.num_replans == 0 and len(off_plain) >= 3 and len(off_tracked) >= 3
    assert np.isclose(off_plain[0], off_tracked[0])
    assert np.mean(off_tracked[1:]) < 0.7 * np.mean(off_plain[1:])


def test_pokeplan_run_tracks_and_replans_by_prediction_by_default():
    """The CLI's default is the measured choice: the same run as --track --replan prediction, and
    not the run of Kayser's rule with the plan's pushes unchanged."""
    import json

    from click.testing import CliRunner

    from pokeplan.cli import main

    base = ["run", "--goal", "0.2,0.1,60deg", "--object", "box_corner", "--model", "box_com", "--json",
            "--optimize", "none"]

    def steps(*extra):
        res = CliRunner().invoke(main, [*base, *extra])
        assert res.exit_code == 0, res.output
        return [(s["push"]["s"], s["push"]["beta"], s["observed_pose"]) for s in json.loads(res.output)["steps"]]

    default = steps()
    assert default == steps("--track", "--replan", "prediction")
    assert default != steps("--no-track", "--replan", "deviation")


def test_pokeplan_bench_runs_the_kayser_policies_with_the_rule_it_is_given(tmp_path):
    """--replan/--track reach the Kayser policy's runs (and not GRP's), are kept in the folder's
    settings (another rule is refused on resume) and named in tables.md; without them the bench
    keeps Kayser's rule and its settings as before."""
    import json

    from click.testing import CliRunner

    from pokeplan.bench import make_trials, run_trial
    from pokeplan.cli import main

    base = ["bench", "--tasks", "both", "--objects", "box_corner:box_uniform", "--trials", "2", "--policies",
            "kayser,grp", "--workers", "1", "--no-adapt"]
    res = CliRunner().invoke(main, [*base, "--replan", "prediction", "--track", "--out", str(tmp_path / "a")])
    assert res.exit_code == 0, res.output
    rows = {(r["key"], r["policy"]): r for r in map(json.loads, (tmp_path / "a" / "rows.jsonl").read_text().splitlines())}
    trials = make_trials(["both"], ["box_corner:box_uniform"], 2, seed=0)

    def by_rule(policy, replan, track):
        return [run_trial((t, policy, 25, None, None, None, False, None, replan, track)) for t in trials]

    keep = ("success", "pushes", "replans", "final_pose")
    tracked = by_rule("kayser", "prediction", True)
    kayser = by_rule("kayser", "deviation", False)
    assert [{k: rows[(t.key, "kayser")][k] for k in keep} for t in trials] == [{k: r[k] for k in keep} for r in tracked]
    assert [r["replans"] for r in tracked] != [r["replans"] for r in kayser]
    assert [rows[(t.key, "grp")]["final_pose"] for t in trials] == [r["final_pose"] for r in by_rule("grp", "deviation",
                                                                                                          False)]
    settings = json.loads((tmp_path / "a" / "settings.json").read_text())
    assert settings["replan"] == "prediction" and settings["track"] is True
    assert "Kayser policies replan by prediction, tracking the plan" in (tmp_path / "a" / "tables.md").read_text()
    res = CliRunner().invoke(main, [*base, "--out", str(tmp_path / "a")])
    assert res.exit_code == 2 and "holds rows made with other settings (replan 'prediction' there, none now" in res.stderr
    res = CliRunner().invoke(main, [*base, "--trials", "1", "--policies", "grp", "--out", str(tmp_path / "b")])
    assert res.exit_code == 0 and not {"replan", "track"} & set(json.loads((tmp_path / "b" / "settings.json").read_text()))
    res = CliRunner().invoke(main, [*base, "--policies", "grp", "--track", "--out", str(tmp_path / "c")])
    assert res.exit_code == 2 and "--replan and --track are the Kayser policies' execution rule" in res.stderr
    assert not (tmp_path / "c").exists()
    # a job of the tuple's older, shorter form runs Kayser's rule
    old = run_trial((trials[0], "kayser", 25, None, None, None, False, None))
    assert {k: old[k] for k in keep} == {k: kayser[0][k] for k in keep}


def test_from_within_the_workspace_margin_a_tracked_plan_is_judged_as_the_planner_judged_it(model):
    """After a push that ends within 5 mm of a wall, the prediction rule and the tracker judge the push
    that leaves the margin as the planner judged the plan's first push (its end and the pusher's path;
    CollisionChecker.push_valid_from), instead of rejecting every push whose first millimetres are
    still within it (which replanned after every such push)."""
    from pokeplan.planner import GoalRegion

    start, goal = np.array([0.0, -0.369, 0.0]), np.array([0.0, -0.2, 0.0])  # the -y face 1 mm from the wall
    planner = Planner(model, max_iterations=3000)
    plan = planner.plan(start, goal, time_limit=60, seed=0)
    checker = planner.checker
    assert plan.status == "exact" and not checker.pose_valid(start)
    assert not checker.push_valid(start, plan.controls[0], plan.poses[1])  # its first steps are within the margin
    ex = Executor(planner, lambda: start, lambda push: None, ExecutionOptions(replan="prediction", track=True))
    rest = ex._predicted_rest(plan, 0, start, GoalRegion(tuple(goal), *ex.goal_tolerances), goal)
    assert rest is not None and checker.poses_valid(rest[1:]).all()
