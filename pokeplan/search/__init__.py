"""The push search core, apart from OMPL: NumPy classes that plan pushes with a forward model.

Modules, in the order a search uses them:
    goal       the goals a plan may end in: GoalRegion (a pose), OverhangGoal (over a table edge)
    problem    the query (PlannerOptions) and SearchProblem (model, object, checks, goal)
    tree       the tree of poses, parents, pushes and costs; nearest-neighbour queries
    extend     Extender: k model-scored candidate pushes per extension
    cost       PlanCost: pushes + travel_weight * pusher travel (+ clearance)
    rrt        the first solution (Kayser et al.'s RRT) and its greedy shortening
    optimize   the anytime optimiser: model-based shortcuts and SST
    solve      solve(): all of the above for one query

:mod:`pokeplan.planner` wraps this core as an OMPL planner; nothing here imports OMPL.
"""

from .cost import PlanCost, plan_cost
from .extend import Extender
from .goal import EDGES, Goal, GoalRegion, OverhangGoal
from .problem import MAX_K, OPTIMIZERS, ContactPrior, PlannerOptions, PlanningError, Scorer, SearchProblem
from .solve import SearchResult, solve
from .tree import Tree

__all__ = ["ContactPrior", "PlanCost", "plan_cost", "Extender", "EDGES", "Goal", "GoalRegion", "OverhangGoal", "PlannerOptions", "PlanningError", "Scorer",
           "SearchProblem", "SearchResult", "solve", "Tree", "MAX_K", "OPTIMIZERS"]
