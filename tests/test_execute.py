"""Closed-loop execution, GRP and the benchmark, in a real PyBullet world."""

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from pokeplan import se2
from pokeplan.bench import make_trials, simulate_run, tables
from pokeplan.cli import main
from pokeplan.errors import InvalidArgument, PokeplanError
from pokeplan.execute import ExecutionOptions, Executor, SimulatedWorld
from pokeplan.objects import load_object
from pokeplan.planner import Planner
from pokeplan.policies import GreedyReactivePolicy, run_policy
from pokeplan.worlds import PushWorld

from helpers import ScriptedRobot, ShovedRobot


def test_executor_issues_the_plans_pushes_in_order(model):
    robot = ScriptedRobot(model, (0, 0, 0))
    planner = Planner(model)
    rec = Executor(planner, robot.observe, robot.execute).run((0.2, 0.1, 0.6), seed=3)
    assert rec.success and rec.reason == "goal_reached" and rec.num_replans == 0
    plan = rec.plans[0]
    assert len(rec.plans) == 1 and rec.num_pushes == plan.num_pushes
    assert np.allclose([p.control for p in robot.pushes], plan.controls)
    assert np.allclose([s.observed_pose for s in rec.steps], plan.poses[1:], atol=1e-9)
    # the world-frame pushes it hands over are those of the plan
    assert np.allclose([p.prepush_world for p in robot.pushes], plan.prepush_world, atol=1e-9)


def test_executor_reports_a_lost_object(model):
    robot = ScriptedRobot(model, (0, 0, 0), lose_at=1)
    rec = Executor(Planner(model), robot.observe, robot.execute).run((0.25, 0.0, 0.0))
    assert not rec.success and rec.reason == "object_lost" and "fell off" in rec.message
    assert rec.num_pushes == 2


def test_closed_loop_reaches_an_easy_goal():
    rec = simulate_run((0.15, 0.05, 0.3), seed=0)
    assert rec.success and rec.num_pushes <= 25
    final = rec.final_pose
    assert math.hypot(final[0] - 0.15, final[1] - 0.05) <= 0.02
    assert abs(se2.angle_difference(final[2], 0.3)) <= 0.1
    d = rec.to_dict()
    json.dumps(d)
    assert d["num_pushes"] == len(d["steps"]) and set(d["steps"][0]) >= {"push", "planned_pose", "observed_pose",
                                                                         "replanned", "why"}


def test_replans_only_when_disturbed(model):
    spec = load_object("box_uniform")
    planner = Planner(model)
    for disturbed in (False, True):
        with PushWorld(spec) as world:
            def shove(w, i):
                if disturbed and i == 0:  # an external 4 cm shift between the first and second push
                    p = w.observe()
                    w.reset_object((p[0], p[1] + 0.04, p[2]))

            sim = SimulatedWorld(world, shove)
            rec = Executor(planner, sim.observe, sim.execute).run((0.06, 0.0, 0.0), seed=0)
        assert rec.success
        if disturbed:
            assert rec.steps[0].replanned and "from the plan" in rec.steps[0].why
        else:
            assert rec.num_replans == 0


def test_an_object_pushed_off_the_workspace_ends_the_run_as_a_plan_failure(model):
    """A push that leaves the object where no plan can start (here: shoved past the workspace's
    edge, its centre inside, where no push of a pusher inside the workspace brings it back) ends the
    run with reason plan_failed and what is wrong with the pose, not an exception."""
    planner = Planner(model)
    with PushWorld(load_object("box_uniform")) as world:
        def shove(w, i):
            if i == 0:
                w.reset_object((0.47, 0.0, 0.0))  # on PyBullet's table, its footprint past the workspace

        sim = SimulatedWorld(world, shove)
        rec = Executor(planner, sim.observe, sim.execute).run((0.2, 0.1, 0.0), seed=0)
    assert rec.reason == "plan_failed" and not rec.success and rec.num_pushes == 1
    assert "outside the workspace" in rec.message and rec.steps[0].replanned


def test_grp_reaches_a_straight_repositioning_goal():
    spec = load_object("box_uniform")
    goal = np.array([0.2, 0.0, 0.0])
    with PushWorld(spec) as world:
        sim = SimulatedWorld(world)
        rec = run_policy(GreedyReactivePolicy(spec, "reposition"), sim.observe, sim.execute, goal,
                         lambda p: math.hypot(p[0] - 0.2, p[1]) <= 0.05)
    assert rec.success and 4 <= rec.num_pushes <= 12


def test_bad_runs():
    with pytest.raises(PokeplanError, match="start pose .* invalid in the simulated world"):
        from pokeplan.scene import load_scene

        simulate_run((0.25, 0, 0), start=(0.0, -0.2, 0.0), scene=load_scene("wall_gap"))
    with pytest.raises(PokeplanError, match="max_pushes must be at least 1"):
        ExecutionOptions(max_pushes=0)
    res = CliRunner().invoke(main, ["run", "--goal", "0.2,0,0", "--max-pushes", "0"])
    assert res.exit_code == 2 and "--max-pushes must be at least 1, got 0" in res.output


def test_cli_run_json_plot(tmp_path):
    res = CliRunner().invoke(main, ["run", "--goal", "0.1,0.05,0.2", "--json", "--plot", str(tmp_path / "r.png"),
                                    "--record", str(tmp_path / "r.gif")])
    assert res.exit_code == 0, res.output
    d = json.loads(res.output)
    assert d["success"] and d["reason"] == "goal_reached"
    for key in ("start", "goal", "final_pose", "num_pushes", "num_replans", "time_s", "seed", "steps"):
        assert key in d
    assert (tmp_path / "r.png").exists() and (tmp_path / "r.gif").exists()


def test_trials_share_goals_across_objects():
    t = make_trials(["reposition", "reorient"], ["box_uniform", "hexagon"], 3, seed=1)
    a = [x for x in t if x.object == "box_uniform"]
    b = [x for x in t if x.object == "hexagon"]
    assert [x.goal for x in a] == [x.goal for x in b]
    rep = [x for x in a if x.task == "reposition"]
    assert all(abs(x.goal[0]) <= 0.3 and abs(x.goal[1]) <= 0.3 and x.goal[2] == x.start[2] for x in rep)
    ori = [x for x in a if x.task == "reorient"]
    assert all(x.goal[:2] == (0.0, 0.0) for x in ori)


def test_cli_bench_quick_writes_tables_and_resumes(tmp_path):
    args = ["bench", "--quick", "--tasks", "reposition", "--workers", "1", "--out", str(tmp_path)]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    rows = (tmp_path / "rows.jsonl").read_text().splitlines()
    assert len(rows) == 2 * 2 * 2  # objects x trials x policies
    # run_trial turns errors into rows: the trials must really have run and reached their goals
    parsed = [json.loads(r) for r in rows]
    assert {(r["object"], r["policy"]) for r in parsed} == {(o, p) for o in ("box_uniform", "box_biased")
                                                           for p in ("kayser", "grp")}
    for r in parsed:
        assert "error" not in r, r
        assert r["success"] is True and r["reason"] == "goal_reached" and r["pushes"] >= 1, r
        # reposition with the Push-Net tolerance (5 cm): checked here from the final pose itself
        assert math.hypot(r["final_pose"][0] - r["goal"][0], r["final_pose"][1] - r["goal"][1]) < 0.05, r
    text = (tmp_path / "tables.md").read_text()
    assert "reposition" in text and "kayser" in text and "grp" in text
    res = CliRunner().invoke(main, args)  # resume: nothing left to run
    assert res.exit_code == 0 and len((tmp_path / "rows.jsonl").read_text().splitlines()) == 8
    assert "**all**" in tables([json.loads(r) for r in rows])


@pytest.mark.parametrize("which, expected", [("none", False), ("first", True), ("all", True)])
def test_the_executor_optimises_the_plans_it_is_told_to(model, which, expected):
    planner = Planner(model, optimize_iterations=60, max_iterations=5000)
    robot = ShovedRobot(model, (0, 0, 0))
    rec = Executor(planner, robot.observe, robot.execute, ExecutionOptions(optimize=which)).run((0.25, 0.1, 0.5),
                                                                                                seed=2)
    assert rec.success and len(rec.plans) >= 2 and rec.steps[0].replanned
    assert rec.plans[0].optimized == expected
    assert all(p.optimized == (which == "all") for p in rec.plans[1:])
    for p in rec.plans:
        assert p.num_pushes <= p.first_solution_pushes
    assert not planner.options.optimize  # the planner's own options are left as they were
    with pytest.raises(InvalidArgument, match="optimize must be None or one of"):
        ExecutionOptions(optimize="sometimes")


def test_an_optimiser_budget_makes_the_runs_plans_the_same_on_any_machine(model):
    """ExecutionOptions.optimize_iterations reaches every optimised plan: with a generous time limit the
    budget alone ends the optimiser, so two runs build the same trees, and a smaller budget a smaller one."""
    planner = Planner(model, max_iterations=5000)

    def run(budget):
        robot = ShovedRobot(model, (0, 0, 0))
        options = ExecutionOptions(optimize="all", optimize_iterations=budget, optimize_time_limit=60.0)
        return Executor(planner, robot.observe, robot.execute, options).run((0.25, 0.1, 0.5), seed=2)

    a, b, small = run(80), run(80), run(2)
    assert a.success and len(a.plans) >= 2 and all(p.optimized for p in a.plans)
    assert [p.tree_size for p in a.plans] == [p.tree_size for p in b.plans]
    for p, q in zip(a.plans, b.plans):
        np.testing.assert_array_equal(p.poses, q.poses)
    assert small.plans[0].tree_size < a.plans[0].tree_size
    assert planner.options.optimize_iterations is None  # the planner's own options are left as they were
    with pytest.raises(InvalidArgument, match="optimize_iterations"):
        ExecutionOptions(optimize_iterations=0)


def test_a_deviation_keeps_the_plan_while_the_model_says_the_rest_of_it_still_succeeds(model):
    """replan="prediction": shoved 3 cm after the first push, the object is off the plan; the rest of
    the plan predicted from there still ends within a 6 cm success region, so the plan is kept (its
    expected poses move with the shove), where Kayser's deviation rule replans; a 5 mm region
    the shoved plan cannot reach replans under both rules."""
    planner = Planner(model, max_iterations=5000)

    def run(rule, tol, budget=25):
        robot = ShovedRobot(model, (0, 0, 0))
        options = ExecutionOptions(replan=rule, success_tolerance=tol, max_pushes=budget)
        return Executor(planner, robot.observe, robot.execute, options).run((0.25, 0.1, 0.5), seed=2)

    kept = run("prediction", (0.06, 0.2))
    assert kept.plans[0].num_pushes >= 2  # a push is left to keep after the shove
    assert kept.success and kept.num_replans == 0 and len(kept.plans) == 1
    assert not kept.steps[0].replanned and "(kept)" in kept.steps[0].why
    shoved = np.asarray(kept.steps[0].observed_pose) - np.asarray(kept.plans[0].poses[1])
    np.testing.assert_allclose(shoved, [0.0, 0.03, 0.0], atol=1e-6)
    for step, planned in zip(kept.steps[1:], kept.plans[0].poses[2:]):  # later steps expect the shifted poses
        np.testing.assert_allclose(step.planned_pose[:2], planned[:2] + [0.0, 0.03], atol=1e-6)
    assert run("deviation", (0.06, 0.2)).steps[0].replanned
    assert run("prediction", (0.005, 0.2), budget=2).steps[0].replanned
    with pytest.raises(InvalidArgument, match="replan must be one of deviation, prediction"):
        ExecutionOptions(replan="never")
