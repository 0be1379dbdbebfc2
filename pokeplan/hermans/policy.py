"""The Hermans et al. baseline as a reactive policy, and its contact prior for the Kayser planner.

**Policy** (``name = "hermans"``, the protocol of :func:`pokeplan.policies.run_policy`:
``next_push(pose, goal) -> (Push, target pose)``). The paper's plan (section I): "use a high
scoring orienting-push location to rotate the object to a pose such that a sufficiently good
stable push location aligns with a straight line trajectory to the goal pose", then push it
straight with the same controllers as in training. It runs on any world, so the closed-loop
controllers are **discretised into short straight pushes of 1-3 cm re-decided at every
observation** (a world's ``execute`` takes one straight stroke):

* the learned scores are predicted once, at construction, on ``candidates`` contacts spread
  evenly along the contour (they depend on the shape only, in the object frame);
* *re-position* (task "reposition", or "both" while the centre is far from the goal, below):
  among the *stable* contacts (predicted log s_s within ``stable_margin`` of the best), take the
  one whose contact-to-centre direction needs the least turn to point at the goal. If that turn
  is at most ``align_tolerance`` (0.35 rad), or the goal is nearer than ``align_distance``
  (10 cm, not worth aligning for), push straight: the centroid-alignment controller's steady
  state, the pusher on the goal-centroid line behind the object moving towards the goal, for
  ``clip(distance to goal, step_min, step_max)``. Otherwise rotate the object by that turn first
  (below). Once straight pushing has begun it goes on (the paper's one orienting push, then one
  straight push) while the turn stays within ``realign_tolerance`` (default pi: always): the
  controller keeps the pusher on the goal-centroid line however the object turns under it (a box
  pushed near a corner turns until the pusher is near the middle of a side, then goes straight:
  the paper's soap box, V-A);
* *re-orient* (task "reorient", or "both" near the goal) and the alignment turns: among contacts
  whose rotate-push direction (perpendicular to the nearest side of the principal-axis bounding
  box, as in the trials) turns the object the right way about its centre, the one with the
  highest predicted log s_r, preferring (while any is left) a lever of at least ``min_lever``
  (1 cm), a push within ``beta_max`` (0.5 rad) of the contour's inward normal (more oblique pushes
  slide along the edge), and contacts not marked failed: a rotate push that turned the object the
  wrong way or not at all (a centre of mass away from the centre) marks its contact and its
  neighbours (``fail_width``, 1/16 of the perimeter) failed for the rest of the run. The pusher
  goes along that direction for ``clip(sigma_g * |turn| * interval, step_min, step_max)``, one
  ``interval`` (1 s) of equation 9's speed. Re-deciding the direction from the observed pose at
  every push is the discrete form of the rotate controller's heading tracking (sigma_s = 1
  between pushes).

In task "both" the policy re-positions into ``inner * position_tolerance`` (half of it) before it
re-orients, and re-orients while the centre stays within ``position_tolerance`` (hysteresis: a
rotate push also moves the object). The policy assumes the centre of mass at the geometric
centre, as the paper does; only the failed-contact rule reacts to where it really is. The
paper's own policy is a single orienting push and a single straight push; the hysteresis, the
alignment distance, the beta preference and the failed-contact rule are ours, needed to reach
the benchmark's goals with short pushes.

**Contact prior** (for the Kayser planner's candidate sampling): :func:`contact_weights` gives
probabilities over given contour parameters, weighted by predicted push stability
``exp(-(log s_s - min) / temperature)`` mixed with a uniform share; :class:`StabilityPrior`
samples contour parameters from the same density (piecewise constant on a fine grid);
:func:`search_prior` wraps it as the planner's :class:`pokeplan.search.ContactPrior`.
"""

from __future__ import annotations

import math

import numpy as np

from .. import se2, validate
from ..errors import InvalidArgument, InvalidArgumentType
from ..objects import ObjectSpec, Push
from .controllers import SIGMA_G, rotate_push_direction, straight_push_direction
from .features import shape_features
from .learner import HermansModel, load_hermans_model

__all__ = ["HermansPolicy", "StabilityPrior", "contact_weights", "search_prior", "TASKS"]

TASKS = ("reposition", "reorient", "both")


def _spec(spec) -> ObjectSpec:
    from ..objects import load_object

    if isinstance(spec, (ObjectSpec, str)):
        return load_object(spec)
    raise InvalidArgumentType(f"spec must be an ObjectSpec or an object name, got {type(spec).__name__}")


def _positive(value, name: str, high: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (0 < value <= high):
        raise InvalidArgument(f"{name} must be a number in (0, {high:g}], got {value!r:.20}")
    return float(value)


class HermansPolicy:
    """The Hermans et al. baseline for one object and task ("reposition", "reorient" or "both").

    Args:
        spec: the object (an ObjectSpec or a built-in name); only its footprint is used.
        task: which dimensions to work on.
        model: a :class:`HermansModel`, a model file, or None for the shipped
            ``models/hermans.safetensors``.
        position_tolerance: m; in "both", re-position while farther than this (see ``inner``);
            the bench passes its success tolerance (at most 5 cm), as it does to GRP.
        step_min, step_max: m, the range of one push's stroke.
        align_tolerance: rad; the largest misalignment at which straight pushing begins.
        realign_tolerance: rad; the misalignment at which straight pushing stops to re-align.
        stable_margin: log units; contacts within this of the best predicted log s_s count as stable.
        min_lever: m; the smallest lever arm about the centre a rotate push may use.
        inner: task "both": re-position into ``inner * position_tolerance`` before re-orienting,
            and re-orient while within ``position_tolerance`` (hysteresis).
        align_distance: m; nearer the goal than this, straight pushes go without aligning first.
        beta_max: rad; rotate pushes prefer contacts whose push direction is within this of the
            contour's inward normal (more oblique pushes slide along the edge).
        fail_width: a contact whose rotate push turned the object the wrong way, and its
            neighbours within this fraction of the perimeter, are avoided for the rest of the run.
        sigma_g, interval: a rotate push travels ``clip(sigma_g * |turn| * interval, step_min,
            step_max)``: ``interval`` s of equation 9.
        candidates: contacts evaluated along the contour.
    """

    name = "hermans"

    def __init__(self, spec, task: str = "both", model=None, pusher_radius: float = 0.01, clearance: float = 0.005,
                 position_tolerance: float = 0.05, step_min: float = 0.01, step_max: float = 0.03,
                 align_tolerance: float = 0.35, realign_tolerance: float = math.pi,
                 stable_margin: float = math.log(1.5), min_lever: float = 0.01, inner: float = 0.5,
                 sigma_g: float = SIGMA_G, interval: float = 1.0, align_distance: float = 0.1,
                 beta_max: float = 0.5, fail_width: float = 1.0 / 16, candidates: int = 256):
        if task not in TASKS:
            raise InvalidArgument(f"task must be one of {', '.join(TASKS)}, got {task!r:.30}")
        self.spec, self.task = _spec(spec), task
        self.model: HermansModel = load_hermans_model(model)
        if self.model.straight is None or self.model.rotate is None:
            raise InvalidArgument("the Hermans policy needs a model with both the straight and the rotate regressor")
        self.r = _positive(pusher_radius, "pusher_radius", 0.1)
        if isinstance(clearance, bool) or not isinstance(clearance, (int, float)) or not 0 <= clearance <= 0.1:
            raise InvalidArgument(f"clearance must be a number in [0, 0.1] m, got {clearance!r:.20}")
        self.clearance = float(clearance)
        self.position_tolerance = _positive(position_tolerance, "position_tolerance", 10.0)
        self.step_min = _positive(step_min, "step_min", 1.0)
        self.step_max = _positive(step_max, "step_max", 1.0)
        if self.step_min > self.step_max:
            raise InvalidArgument(f"step_min must be at most step_max, got {step_min} > {step_max}")
        self.align_tolerance = _positive(align_tolerance, "align_tolerance", math.pi)
        self.realign_tolerance = _positive(realign_tolerance, "realign_tolerance", 2 * math.pi)
        if self.realign_tolerance < self.align_tolerance:
            raise InvalidArgument("realign_tolerance must be at least align_tolerance")
        self._pushing_straight_to = None  # the goal straight pushing has begun towards, else None
        self._reorienting_to = None  # task "both": the goal whose orientation is being worked on, else None
        self._goal = None  # the goal of the run in progress
        self._last_rotate = None  # (candidate index, heading before, sign) of the last rotate push
        self._failed = np.zeros(candidates, dtype=bool)  # contacts that turned the object the wrong way
        self.align_distance = float(validate.number(align_distance, "align_distance", 0.0, 10.0, unit="m"))
        self.beta_max = _positive(beta_max, "beta_max", math.pi / 2)
        self.fail_width = _positive(fail_width, "fail_width", 1.0)
        self.inner = _positive(inner, "inner", 1.0)
        self.sigma_g = _positive(sigma_g, "sigma_g", 10.0)
        self.interval = _positive(interval, "interval", 10.0)
        self.stable_margin = _positive(stable_margin, "stable_margin", 100.0)
        self.min_lever = _positive(min_lever, "min_lever", 1.0)
        if isinstance(candidates, bool) or not isinstance(candidates, int) or not 8 <= candidates <= 4096:
            raise InvalidArgument(f"candidates must be an integer in [8, 4096], got {candidates!r:.20}")
        # everything that depends on the shape only, in the object frame
        s = (np.arange(candidates) + 0.5) / candidates
        pred = self.model.predict_contacts(self.spec, s)
        self.s = s
        self.pred_straight, self.pred_rotate = pred["straight"], pred["rotate"]
        self.points, self.alpha = self.spec.contour.point_at(s)
        d = straight_push_direction(self.spec, s)
        self.push_angle = np.arctan2(d[:, 1], d[:, 0])  # contact -> centre, object frame
        self.stable = self.pred_straight <= self.pred_straight.min() + self.stable_margin
        u = rotate_push_direction(self.spec, s)
        self.rot_dir = u
        self.rot_beta = se2.wrap_angle(np.arctan2(u[:, 1], u[:, 0]) - self.alpha)
        self.lever = self.points[:, 0] * u[:, 1] - self.points[:, 1] * u[:, 0]  # z-torque of a unit push (m)

    # --- the two kinds of step --------------------------------------------------------------
    def _straight(self, pose, goal) -> tuple[Push, np.ndarray]:
        g = goal[:2] - pose[:2]
        dist = float(np.hypot(*g))
        g_hat = g / dist
        u_obj = se2.rotate(g_hat, -pose[2])
        # the pusher centre on the line through the centre, behind the object, touching it
        reach = self.spec.contour.radius + self.r + 0.01
        t = np.linspace(-reach, 0.0, 2001)
        centres = t[:, None] * u_obj[None]
        touching = np.flatnonzero(self.spec.contour.boundary_distance(centres) <= self.r)
        start_obj = centres[touching[0]] if len(touching) else centres[-1]
        step = float(np.clip(dist, self.step_min, self.step_max))
        start = se2.transform_points(pose, start_obj[None])[0]
        end = start + step * g_hat
        control = self.spec.controls_from_stroke(pose, start[None], end[None], self.r)[0]
        contact = self.spec.contour.point_at(control[:1])[0][0]
        push = Push(control, contact, se2.transform_points(pose, contact[None])[0], g_hat, start, end,
                    start - self.clearance * g_hat)
        target = pose.copy()
        target[:2] += min(step, dist) * g_hat
        return push, target

    def _rotate(self, pose, heading) -> tuple[Push, np.ndarray]:
        err = float(se2.angle_difference(heading, pose[2]))
        sign = 1.0 if err >= 0 else -1.0
        right_way = (sign * self.lever) > 0
        # preferences, dropped in turn while none is left: a lever of min_lever, |beta| <= beta_max,
        # not among the contacts that turned the object the wrong way (or not at all) this run
        ok = right_way
        for extra in ((sign * self.lever) >= self.min_lever, np.abs(self.rot_beta) <= self.beta_max, ~self._failed):
            if (ok & extra).any():
                ok = ok & extra
        j = int(np.argmax(np.where(ok, self.pred_rotate, -np.inf))) if ok.any() else int(np.argmax(sign * self.lever))
        lever = abs(float(self.lever[j]))
        step = float(np.clip(self.sigma_g * abs(err) * self.interval, self.step_min, self.step_max))
        push = self.spec.push_at(pose, (self.s[j], self.rot_beta[j], step), self.r, self.clearance)
        target = pose.copy()
        target[2] = se2.wrap_angle(pose[2] + sign * min(abs(err), step / max(lever, 1e-9)))
        self._last_rotate = (j, float(pose[2]), sign)
        return push, target

    def _observe(self, pose, goal):
        """Forget the run's state for a new goal; mark the last rotate push's contacts as failed when
        the object did not turn its way (the centre of mass may not be where the policy assumes)."""
        if self._goal is None or not np.array_equal(self._goal, goal):
            self._goal = goal.copy()
            self._failed[:] = False
            self._pushing_straight_to = self._reorienting_to = None
        elif self._last_rotate is not None:
            j, before, sign = self._last_rotate
            if sign * float(se2.angle_difference(pose[2], before)) <= 0.0:
                gap = np.abs(((self.s - self.s[j]) + 0.5) % 1.0 - 0.5)
                self._failed |= gap <= self.fail_width / 2
        self._last_rotate = None

    def _reposition(self, pose, goal) -> tuple[Push, np.ndarray]:
        g = goal[:2] - pose[:2]
        if float(np.hypot(*g)) < 1e-9:
            return self._rotate(pose, goal[2])
        turn = se2.wrap_angle(math.atan2(g[1], g[0]) - pose[2] - self.push_angle)  # (candidates,)
        j = int(np.argmin(np.where(self.stable, np.abs(turn), np.inf)))
        pushing = self._pushing_straight_to is not None and np.array_equal(self._pushing_straight_to, goal)
        limit = self.realign_tolerance if pushing else self.align_tolerance
        if abs(float(turn[j])) <= limit or float(np.hypot(*g)) <= self.align_distance:
            self._pushing_straight_to = goal.copy()
            return self._straight(pose, goal)
        self._pushing_straight_to = None
        return self._rotate(pose, se2.wrap_angle(pose[2] + float(turn[j])))

    def next_push(self, pose, goal) -> tuple[Push, np.ndarray]:
        """The next push (world frame, for the object at ``pose`` (3,)) and the pose it aims at.
        The policy remembers whether it is pushing straight towards ``goal`` (see the module
        docstring); a new goal or a re-orienting step forgets it."""
        pose, goal = validate.pose(pose, "pose"), validate.pose(goal, "goal")
        self._observe(pose, goal)
        dist = math.hypot(goal[0] - pose[0], goal[1] - pose[1])
        if self.task == "both":
            # hysteresis: re-position into inner * tolerance, re-orient while within the tolerance
            reorienting = self._reorienting_to is not None and np.array_equal(self._reorienting_to, goal)
            far = dist > (self.position_tolerance if reorienting else self.inner * self.position_tolerance)
            self._reorienting_to = None if far else goal.copy()
        else:
            far = dist > self.position_tolerance
        if self.task == "reposition" or (self.task == "both" and far):
            return self._reposition(pose, goal)
        self._pushing_straight_to = None
        return self._rotate(pose, goal[2])


class StabilityPrior:
    """A density over contour parameters s in [0, 1) favouring stable pushes (predicted by the
    straight regressor): ``(1 - uniform) * w(s) / mean(w) + uniform`` with
    ``w = exp(-(log s_s - min log s_s) / temperature)``, piecewise constant on ``grid`` cells."""

    def __init__(self, spec, model=None, temperature: float = 1.0, uniform: float = 0.2, grid: int = 512):
        spec = _spec(spec)
        model = load_hermans_model(model)
        if model.straight is None:
            raise InvalidArgument("the contact prior needs a model with the straight (push stability) regressor")
        self.temperature = _positive(temperature, "temperature", 1e6)
        if isinstance(uniform, bool) or not isinstance(uniform, (int, float)) or not 0 <= uniform <= 1:
            raise InvalidArgument(f"uniform must be a number in [0, 1], got {uniform!r:.20}")
        if isinstance(grid, bool) or not isinstance(grid, int) or not 8 <= grid <= 65536:
            raise InvalidArgument(f"grid must be an integer in [8, 65536], got {grid!r:.20}")
        self.uniform, self.grid = float(uniform), grid
        centres = (np.arange(grid) + 0.5) / grid
        pred = model.predict_straight(shape_features(spec, centres))
        w = np.exp(-(pred - pred.min()) / self.temperature)
        self.density = (1.0 - self.uniform) * w / w.mean() + self.uniform  # integrates to 1 over [0, 1)
        self.cell_p = self.density / self.density.sum()

    def pdf(self, s) -> np.ndarray:
        """The density (N,) at contour parameters ``s`` (N,)."""
        s = np.mod(np.asarray(s, dtype=float), 1.0)
        return self.density[np.minimum((s * self.grid).astype(int), self.grid - 1)]

    def weights(self, s) -> np.ndarray:
        """Probabilities (N,) over the given contour parameters ``s`` (N,): the density, normalised."""
        d = self.pdf(np.atleast_1d(s))
        return d / d.sum()

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` contour parameters (n,) drawn from the density with ``rng``."""
        if not isinstance(rng, np.random.Generator):
            raise InvalidArgumentType(f"rng must be a numpy Generator, got {type(rng).__name__}")
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 0 <= n <= 10_000_000:
            raise InvalidArgument(f"n must be an integer in [0, 1e7], got {n!r:.20}")
        cells = rng.choice(self.grid, size=int(n), p=self.cell_p)
        return (cells + rng.random(int(n))) / self.grid


def contact_weights(spec, s, model=None, temperature: float = 1.0, uniform: float = 0.2) -> np.ndarray:
    """Probabilities (N,) (non-negative, summing to 1) over contour parameters ``s`` (N,) of
    ``spec``, weighted by the predicted push stability (see :class:`StabilityPrior`); ``model``
    None reads the shipped model."""
    s = np.atleast_1d(np.asarray(s, dtype=float))
    if s.ndim != 1 or len(s) == 0 or not np.all(np.isfinite(s)):
        raise InvalidArgument("s must be a non-empty 1-D array of finite contour parameters")
    return StabilityPrior(spec, model, temperature, uniform).weights(s)


def search_prior(spec, model=None, cells: int = 256, temperature: float = 1.0, uniform: float = 0.2):
    """The Kayser planner's :class:`pokeplan.search.ContactPrior` (``name="hermans"``): the
    :class:`StabilityPrior` density of ``spec`` on ``cells`` equal cells of s; ``model`` None
    reads the shipped model. Pass it as ``PlannerOptions(contact_prior=...)``."""
    from ..search import ContactPrior

    return ContactPrior(StabilityPrior(spec, model, temperature, uniform, grid=cells).density, name="hermans")
