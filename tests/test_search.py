"""The search core (pokeplan.search) on its own, without OMPL, and the optimiser's guarantees."""

import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from pokeplan import se2
from pokeplan.collision import CollisionChecker
from pokeplan.scene import Scene, load_scene
from pokeplan.search import GoalRegion, PlannerOptions, SearchProblem, Tree, plan_cost, solve
from pokeplan.search.optimize import PushesToGo


class ExactTranslationModel:
    """A toy forward model that is also the world: a push moves the object ``d`` along the push
    direction (object frame) and never turns it. One push moves it at most ``d_max``, so a goal
    straight ahead at distance D needs exactly ceil((D - tolerance) / d_max) pushes."""

    def predict(self, features):
        f = np.atleast_2d(features)
        ang = f[:, 2] + f[:, 3]  # inward normal alpha + push angle beta
        return np.column_stack([f[:, 4] * np.cos(ang), f[:, 4] * np.sin(ang), np.zeros(len(f))])


def toy_problem(spec, goal, **options):
    o = PlannerOptions(**options)
    checker = CollisionChecker(Scene(), spec, o.pusher_radius, o.clearance)
    region = GoalRegion(goal, o.position_tolerance, o.orientation_tolerance)
    return SearchProblem(ExactTranslationModel(), spec, checker, (0.0, 0.0, 0.0), region, o)


def budget(n):
    count = [0]

    def stop():
        count[0] += 1
        return count[0] > n

    return stop


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_optimiser_finds_the_known_optimum_on_an_exact_toy_model(spec, seed):
    """0.3 m straight ahead with 2 cm tolerance and at most 8 cm a push: 4 pushes, not fewer."""
    pr = toy_problem(spec, (0.3, 0.0, 0.0), optimize=True, optimize_iterations=3000, travel_weight=0.0)
    reach = (pr.options.bounds.d_max, 0.1)
    res = solve(pr, np.random.default_rng(seed), lambda: False, reach, PushesToGo(pr.goal, *reach))
    assert res.exact
    assert len(res.solution) - 1 == 4
    assert res.first_pushes > 4  # the first solution was not already optimal: the optimiser did it
    # the exact model is the world: replaying the pushes lands in the goal region
    pose = np.zeros(3)
    for node in res.solution[1:]:
        pose = se2.compose(pose, ExactTranslationModel().predict(spec.features(res.tree.controls[node][None]))[0])
    assert pr.goal.contains(pose[None])[0]


@pytest.mark.parametrize("scene, start, goal", [
    (None, (0.0, 0.0, 0.0), (0.25, -0.1, 1.0)),
    ("wall_gap", (-0.25, 0.0, 0.0), (0.25, 0.0, 0.0)),
])
@pytest.mark.parametrize("optimizer", ["shortcut", "sst", "beam", "all"])
def test_optimising_never_returns_worse_than_the_first_solution_and_costs_add_up(spec, scene, start, goal,
                                                                                 optimizer):
    from pokeplan.planner import Planner

    planner = Planner("box_uniform", load_scene(scene), optimize=True, optimizer=optimizer, optimize_iterations=300,
                      max_iterations=20000, travel_weight=0.5)
    for seed in range(2):
        plan = planner.plan(start, goal, time_limit=math.inf, seed=seed)
        assert plan.success and 0 < plan.num_pushes <= plan.first_solution_pushes
        # the reported cost is recomputed from the plan's own pushes
        problem = SearchProblem(planner.model, planner.spec, planner.checker, start,
                                GoalRegion(goal, 0.02, 0.1), planner.options)
        again = plan_cost(problem, plan.poses, plan.controls)
        assert again.total == pytest.approx(plan.cost.total, abs=1e-9)
        assert plan.cost.pushes == plan.num_pushes and plan.cost.travel_m > 0


def test_search_costs_equal_the_costs_recomputed_from_the_pushes(spec):
    pr = toy_problem(spec, (0.25, 0.1, 0.0), optimize=True, optimize_iterations=500, travel_weight=2.0,
                     clearance_weight=0.0)
    reach = (0.08, 0.1)
    res = solve(pr, np.random.default_rng(3), lambda: False, reach, PushesToGo(pr.goal, *reach))
    t = res.tree
    recomputed = plan_cost(pr, t.states[res.solution], t.controls[res.solution[1:]])
    assert recomputed.total == pytest.approx(t.costs[res.solution[-1]], abs=1e-9)
    assert recomputed.total <= res.first_cost + 1e-9


def test_a_replan_prefers_a_contact_near_the_last_executed_push():
    from pokeplan.planner import Planner

    planner = Planner("box_uniform", contact_weight=1.0)
    spec, per = planner.spec, planner.spec.contour.perimeter
    start, goal = (0.0, 0.0, 0.3), (0.25, 0.1, 0.0)
    changes = {True: [], False: []}
    for seed in range(12):
        previous = spec.push_at((-0.05, 0.0, 0.3), (0.6 + 0.02 * seed, 0.0, 0.05), 0.01, 0.005)
        for given in (True, False):
            plan = planner.plan(start, goal, seed=seed, previous_push=previous if given else None)
            ds = abs(plan.controls[0, 0] - previous.control[0])
            changes[given].append(min(ds, 1 - ds) * per)
    assert np.mean(changes[True]) < 0.6 * np.mean(changes[False])


def test_the_root_inherits_the_previous_contact(spec):
    """Every extension from the root of a replan weighs the contact change from the last push."""
    from pokeplan.search.extend import Extender

    previous = spec.push_at((-0.05, 0.0, 0.0), (0.3, 0.0, 0.05), 0.01, 0.005)
    per = spec.contour.perimeter
    changes = {}
    for given in (True, False):
        o = PlannerOptions(contact_weight=2.0)
        checker = CollisionChecker(Scene(), spec, o.pusher_radius, o.clearance)
        pr = SearchProblem(ExactTranslationModel(), spec, checker, (0.0, 0.0, 0.0), GoalRegion((0.3, 0.1, 0.0)), o,
                           previous_push=previous if given else None)
        t = Tree(pr.start, pr.incoming_control, pr.incoming_end)
        ext = Extender(pr, np.random.default_rng(0))
        rng = np.random.default_rng(1)
        nodes = [ext.extend(t, 0, (rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), 0.0)) for _ in range(60)]
        ds = np.abs(t.controls[[n for n in nodes if n > 0], 0] - 0.3)
        changes[given] = np.minimum(ds, 1 - ds) * per
        if given:  # the pusher's travel from the last stroke's end is costed
            assert np.all(t.costs[1:t.n] > 1.0) and np.all(np.isfinite(t.ends[0]))
    assert np.mean(changes[True]) < 0.5 * np.mean(changes[False])


def test_tree_queries():
    t = Tree((0.0, 0.0, 0.0))
    a = t.add((0.1, 0.0, 0.0), 0, (0.1, 0.0, 0.05), 1.0, (0.0, 0.0))
    b = t.add((0.12, 0.0, 0.0), a, (0.1, 0.0, 0.05), 2.0, (0.0, 0.0))
    c = t.add((0.11, 0.01, 0.0), 0, (0.2, 0.0, 0.05), 1.5, (0.0, 0.0))
    assert t.chain(b) == [0, a, b] and t.depth(b) == 2 and len(t) == 4
    target = np.array([0.115, 0.0, 0.0])
    assert t.nearest(target, 0.1) in (b, c)
    assert t.best_near(target, 0.05, 0.1) == a  # the cheapest within the ball, not the nearest (b)
    t.active[a] = False
    assert t.best_near(target, 0.05, 0.1) == c
    assert t.best_near((0.4, 0.0, 0.0), 0.01, 0.1) == b  # none within the ball: the nearest active node
    for _ in range(300):  # the arrays grow
        t.add((0.0, 0.0, 0.0), 0, (0.0, 0.0, 0.0), 1.0, (np.nan, np.nan))
    assert len(t) == 304 and t.chain(b) == [0, a, b]


def test_sst_keeps_at_most_one_active_node_per_witness_ball(spec):
    from pokeplan.search.extend import Extender
    from pokeplan.search.optimize import sst

    pr = toy_problem(spec, (0.3, 0.2, 0.0), witness_radius=0.03)
    t = Tree(pr.start)
    ext = Extender(pr, np.random.default_rng(0))
    sst(pr, t, ext, np.random.default_rng(1), -1, budget(400), PushesToGo(pr.goal, 0.08, 0.1))
    act = t.states[:t.n][t.active[:t.n]]
    assert t.n > 50 and len(act) < t.n
    d = np.hypot(act[:, None, 0] - act[None, :, 0], act[:, None, 1] - act[None, :, 1])
    np.fill_diagonal(d, np.inf)
    assert d.min() > pr.options.witness_radius / 2 - 1e-9  # two actives never share a ball's centre region


def test_the_search_core_runs_without_ompl():
    code = textwrap.dedent("""
        import sys, numpy as np
        from pokeplan.collision import CollisionChecker
        from pokeplan.model import load_model
        from pokeplan.objects import ObjectSpec
        from pokeplan.scene import load_scene
        from pokeplan.search import GoalRegion, PlannerOptions, SearchProblem, solve
        from pokeplan.search.optimize import PushesToGo
        m = load_model("box_uniform"); spec = ObjectSpec.from_dict(m.object_spec)
        o = PlannerOptions(optimize=True, optimize_iterations=200)
        pr = SearchProblem(m, spec, CollisionChecker(load_scene("wall_gap"), spec), (-0.25, 0, 0),
                           GoalRegion((0.25, 0, 0)), o)
        res = solve(pr, np.random.default_rng(0), lambda: False, (0.08, 0.8), PushesToGo(pr.goal, 0.08, 0.8))
        assert res.exact and len(res.solution) > 2
        assert not any(name == "ompl" or name.startswith("ompl.") for name in sys.modules), "OMPL was imported"
        print("ok", len(res.solution) - 1)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.startswith("ok")


def test_a_contact_prior_draws_the_candidates_contacts():
    from pokeplan.errors import InvalidArgument
    from pokeplan.planner import Planner
    from pokeplan.search import ContactPrior

    prior = ContactPrior.from_function(lambda s: ((s > 0.25) & (s < 0.5)).astype(float), cells=64)
    s = prior.sample(np.random.default_rng(0), 5000)
    assert np.all((s >= 0.25) & (s < 0.5)) and abs(np.mean(s) - 0.375) < 0.01
    plan = Planner("box_uniform", contact_prior=prior).plan((0, 0, 0), (0.2, 0.1, 0.3), seed=0)
    assert plan.success and np.all((plan.controls[:, 0] >= 0.25) & (plan.controls[:, 0] < 0.5))
    with pytest.raises(InvalidArgument, match="contact prior weights"):
        ContactPrior([0.0, 0.0])
