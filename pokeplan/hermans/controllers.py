"""The paper's two feedback controllers, their scores, and the fixed-length trials that measure them.

World frame, meters, radians, seconds; velocities in m/s. A *pose* is the object's (x, y, theta)
(geometric centre, :mod:`pokeplan.objects`); the *pusher* is its centre (x, y).

**Centroid alignment** (straight-line pushing, equations 6-8)::

    u = sigma_gc * (x* - x) + sigma_c * e_centroid

with ``x`` the object's centroid, ``x*`` the goal position and ``e_centroid`` the perpendicular
vector from the pusher to the line through the goal and the centroid; sigma_gc = 0.1 /s,
sigma_c = 0.2 /s. It pushes towards the goal while keeping the pusher on the goal-centroid line.

**Rotate push** (equations 9-10): forward speed ``sigma_g * |theta* - theta|`` along the pusher's
heading ``psi``, and the heading turns with the object, ``psi' = sigma_s * theta'``; sigma_g = 0.1
m/(s rad), sigma_s = 0.9. Equation 10's minus sign is the gripper's frame, whose vertical axis
points down in the paper's overhead push: in the table frame the hand turns *with* the object
("rotating the robot's wrist to maintain contact", IV-B). The round pusher has no wrist, so
``psi`` is the controller's state; ``theta'`` is a finite difference of the observed headings.

Where the paper is silent: both controllers cap the pusher's speed at ``MAX_SPEED`` = 5 cm/s, the
PyBullet world's quasi-static push speed (0.1 x pi rad asks for 31 cm/s at the start of a rotate
trial, which a PR2 arm would not give either); the control period is 1/30 s (the Kinect's rate).

**Scores** (section III-A): push stability ``s_s`` (equation 1) is the mean distance of the
observed centroid path ``X[1..K]`` from the line through ``X[0]`` and the goal 30 cm past the
centre along the contact-to-centre direction; rotate-push ``s_r = |wrap(theta[K] - theta[0])|``
for a goal 180 degrees away. Trials last 5 s (IV-A, IV-B) and start with the pusher 5 mm
(``clearance``) before the contact: straight trials push from the contact towards the centre;
rotate trials start perpendicular to the side of the footprint's principal-axis bounding box
nearest the contact, pointing into the object (Fig. 6). Where that side's normal would not push
into the contour at the contact (more than 75 degrees from its inward normal) the next-nearest
side is used, and the contour's own inward normal where no side works (our choice).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import se2
from ..errors import InvalidArgument, InvalidArgumentType

__all__ = ["SIGMA_GC", "SIGMA_C", "SIGMA_G", "SIGMA_S", "MAX_SPEED", "CONTROL_DT", "TRIAL_DURATION",
           "STRAIGHT_GOAL_DISTANCE", "centroid_alignment_velocity", "rotate_push_velocity", "heading_rate",
           "CentroidAlignmentController", "RotatePushController", "straight_push_direction",
           "rotate_push_direction", "principal_axes", "push_stability_score", "rotate_push_score", "TrialResult",
           "straight_trial", "rotate_trial"]

SIGMA_GC, SIGMA_C = 0.1, 0.2  # 1/s (equations 6-7)
SIGMA_G, SIGMA_S = 0.1, 0.9  # m/(s rad) and 1 (equations 9-10)
MAX_SPEED = 0.05  # m/s, our cap on the pusher's speed (the paper is silent)
CONTROL_DT = 1.0 / 30.0  # s between observations (our choice: the Kinect's frame rate)
TRIAL_DURATION = 5.0  # s, fixed-length trials (IV-A, IV-B)
STRAIGHT_GOAL_DISTANCE = 0.3  # m past the centre (IV-A)
_MIN_PUSH_COS = math.cos(math.radians(75))  # a rotate-push direction must push into the contour


def _cap(u: np.ndarray, max_speed: float) -> np.ndarray:
    n = np.linalg.norm(u, axis=-1, keepdims=True)
    return u * np.minimum(1.0, max_speed / np.maximum(n, 1e-12))


def centroid_alignment_velocity(pose, pusher, goal, sigma_gc: float = SIGMA_GC, sigma_c: float = SIGMA_C,
                                max_speed: float = MAX_SPEED) -> np.ndarray:
    """Equations 6-8: the pusher velocity (..., 2) for object poses (..., 3), pusher centres
    (..., 2) and goal positions (..., 2), world frame; capped at ``max_speed`` m/s."""
    pose, pusher, goal = (np.asarray(v, dtype=float) for v in (pose, pusher, goal))
    centre = pose[..., :2]
    e_g = goal[..., :2] - centre
    g = e_g / np.maximum(np.linalg.norm(e_g, axis=-1, keepdims=True), 1e-12)
    rel = pusher - centre
    e_centroid = -(rel - np.sum(rel * g, axis=-1, keepdims=True) * g)  # pusher -> goal-centroid line
    return _cap(sigma_gc * e_g + sigma_c * e_centroid, max_speed)


def rotate_push_velocity(pose, goal_theta, heading, sigma_g: float = SIGMA_G,
                         max_speed: float = MAX_SPEED) -> np.ndarray:
    """Equation 9: the pusher velocity (..., 2), speed ``sigma_g * |wrap(goal_theta - theta)|``
    (capped at ``max_speed``) along the world-frame heading ``heading`` (...,) rad."""
    pose = np.asarray(pose, dtype=float)
    err = np.abs(se2.wrap_angle(np.asarray(goal_theta, float) - pose[..., 2]))
    speed = np.minimum(sigma_g * err, max_speed)
    h = np.asarray(heading, float)
    return speed[..., None] * np.stack([np.cos(h), np.sin(h)], axis=-1)


def heading_rate(theta_rate, sigma_s: float = SIGMA_S):
    """Equation 10 in the table frame: the pusher heading's rate (rad/s) for the object's turn rate."""
    return sigma_s * np.asarray(theta_rate, dtype=float)


class CentroidAlignmentController:
    """Closed-loop straight-line pushing towards ``goal`` (x, y): ``(pose, pusher, t) -> velocity``."""

    def __init__(self, goal, sigma_gc: float = SIGMA_GC, sigma_c: float = SIGMA_C, max_speed: float = MAX_SPEED):
        self.goal = np.asarray(goal, dtype=float).reshape(-1)[:2].copy()
        self.sigma_gc, self.sigma_c, self.max_speed = float(sigma_gc), float(sigma_c), float(max_speed)

    def __call__(self, pose, pusher, t: float) -> np.ndarray:
        return centroid_alignment_velocity(pose, pusher, self.goal, self.sigma_gc, self.sigma_c, self.max_speed)


class RotatePushController:
    """Closed-loop rotate push to heading ``goal_theta`` from heading ``heading`` (world, rad).

    Keeps the heading ``psi`` and the last observation; each call estimates the object's turn
    rate by a finite difference and turns ``psi`` by ``sigma_s`` times the object's turn.
    """

    def __init__(self, goal_theta: float, heading: float, sigma_g: float = SIGMA_G, sigma_s: float = SIGMA_S,
                 max_speed: float = MAX_SPEED):
        self.goal_theta, self.heading = float(goal_theta), float(heading)
        self.sigma_g, self.sigma_s, self.max_speed = float(sigma_g), float(sigma_s), float(max_speed)
        self._last: tuple[float, float] | None = None  # (t, theta)

    def __call__(self, pose, pusher, t: float) -> np.ndarray:
        theta = float(pose[2])
        if self._last is not None and t > self._last[0]:
            dt = t - self._last[0]
            rate = float(se2.wrap_angle(theta - self._last[1])) / dt
            self.heading += float(heading_rate(rate, self.sigma_s)) * dt
        self._last = (float(t), theta)
        return rotate_push_velocity(pose, self.goal_theta, self.heading, self.sigma_g, self.max_speed)


# --- where trials start -------------------------------------------------------------------------
def straight_push_direction(spec, s) -> np.ndarray:
    """Unit directions (N, 2), object frame: from the contacts at ``s`` (N,) towards the centre."""
    c, _ = spec.contour.point_at(np.atleast_1d(np.asarray(s, float)))
    return -c / np.maximum(np.hypot(c[:, 0], c[:, 1]), 1e-12)[:, None]


def principal_axes(contour) -> np.ndarray:
    """(2, 2) rows: the footprint's major and minor axes (object frame) from its second moments of
    area; the object's own x and y axes when the two moments are equal (a regular polygon)."""
    v = contour.vertices
    x0, y0 = v[:, 0], v[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    cross = x0 * y1 - x1 * y0
    ixx = np.sum(cross * (y0 ** 2 + y0 * y1 + y1 ** 2)) / 12.0  # integral of y^2
    iyy = np.sum(cross * (x0 ** 2 + x0 * x1 + x1 ** 2)) / 12.0  # integral of x^2
    ixy = np.sum(cross * (x0 * y1 + 2 * x0 * y0 + 2 * x1 * y1 + x1 * y0)) / 24.0  # integral of x y
    m = np.array([[iyy, ixy], [ixy, ixx]])  # covariance-like: spread along x, y
    w, vec = np.linalg.eigh(m)
    if abs(w[1] - w[0]) <= 1e-6 * abs(w[1] + w[0]):
        return np.eye(2)
    major, minor = vec[:, 1], vec[:, 0]
    if major[0] < 0 or (major[0] == 0 and major[1] < 0):
        major = -major
    minor = np.array([-major[1], major[0]])
    return np.vstack([major, minor])


def rotate_push_direction(spec, s) -> np.ndarray:
    """Unit directions (N, 2), object frame, of rotate trials at ``s`` (N,): the inward normal of
    the principal-axis bounding box's side nearest each contact (Fig. 6; see the module docstring)."""
    contour = spec.contour
    s = np.atleast_1d(np.asarray(s, float))
    c, alpha = contour.point_at(s)
    n = np.stack([np.cos(alpha), np.sin(alpha)], axis=1)
    axes = principal_axes(contour)
    pv = contour.vertices @ axes.T
    lo, hi = pv.min(axis=0), pv.max(axis=0)
    pc = c @ axes.T
    # distances to the four sides (min major, max major, min minor, max minor) and their inward normals
    dist = np.column_stack([pc[:, 0] - lo[0], hi[0] - pc[:, 0], pc[:, 1] - lo[1], hi[1] - pc[:, 1]])
    normals = np.stack([axes[0], -axes[0], axes[1], -axes[1]])  # (4, 2)
    good = (n @ normals.T) >= _MIN_PUSH_COS  # (N, 4)
    dist = np.where(good, dist, np.inf)
    side = np.argmin(dist, axis=1)
    u = normals[side]
    none = ~good.any(axis=1)
    u[none] = n[none]
    return u


def _start(spec, pose, s: float, u_obj, pusher_radius: float, clearance: float) -> np.ndarray:
    """The pusher's start (2,), world: ``clearance`` back along -u from the centre touching at s."""
    _, alpha = spec.contour.point_at(np.array([s]))
    beta = float(se2.wrap_angle(math.atan2(u_obj[1], u_obj[0]) - alpha[0]))
    return spec.stroke(pose, np.array([[s, beta, 0.01]]), pusher_radius, clearance).prepush[0]


# --- scores -------------------------------------------------------------------------------------
def push_stability_score(path, goal) -> float:
    """Equation 1: the mean distance (m) of ``path[1:]`` (K, >= 2) positions from the line
    through ``path[0]`` and ``goal`` (2,)."""
    p = np.asarray(path, dtype=float)[:, :2]
    if len(p) < 2:
        raise InvalidArgument("a path needs at least two points to score")
    d = np.asarray(goal, float)[:2] - p[0]
    n = float(np.hypot(*d))
    if n < 1e-9:
        raise InvalidArgument("the goal must differ from the path's start")
    rel = p[1:] - p[0]
    return float(np.mean(np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0]) / n))


def rotate_push_score(path) -> float:
    """``s_r = |wrap(theta[K] - theta[0])|`` (rad) of a pose path (K + 1, 3)."""
    p = np.asarray(path, dtype=float)
    return float(abs(se2.wrap_angle(p[-1, 2] - p[0, 2])))


# --- trials -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrialResult:
    """One fixed-length exploration or test trial at contact ``s`` (world frame, m, rad).

    ``goal`` is (x, y, theta): the straight trial's goal position (theta unused: the start's) or
    the rotate trial's goal heading (x, y: the start's). ``score`` is s_s (m) or s_r (rad);
    ``position_error`` the final centroid's distance from the goal position and ``heading_error``
    the final heading's from the goal heading (the paper's Fig. 8 and Fig. 9 measures).
    """

    kind: str  # "straight" | "rotate"
    s: float
    start_pose: np.ndarray
    goal: np.ndarray
    score: float
    position_error: float
    heading_error: float
    object_path: np.ndarray
    pusher_path: np.ndarray
    contact_steps: int
    tipped: bool
    off_table: bool

    @property
    def ok(self) -> bool:
        return not (self.tipped or self.off_table or self.contact_steps == 0)

    def to_dict(self, paths: bool = False) -> dict:
        d = {"kind": self.kind, "s": self.s, "start_pose": self.start_pose.tolist(), "goal": self.goal.tolist(),
             "score": self.score, "position_error": self.position_error, "heading_error": self.heading_error,
             "final_pose": self.object_path[-1].tolist(), "contact_steps": self.contact_steps,
             "tipped": self.tipped, "off_table": self.off_table}
        if paths:
            d["object_path"] = self.object_path.tolist()
            d["pusher_path"] = self.pusher_path.tolist()
        return d


def _trial_args(world, s, pose, duration):
    from ..worlds.base import ControlledPushing

    if not isinstance(world, ControlledPushing):
        raise InvalidArgumentType(f"a Hermans trial needs a world with push_controlled (ControlledPushing), got "
                                  f"{type(world).__name__}")
    s = float(s)
    if not (math.isfinite(s) and 0.0 <= s < 1.0):
        raise InvalidArgument(f"s must be a contour parameter in [0, 1), got {s!r:.20}")
    if not (isinstance(duration, (int, float)) and 0 < duration <= 60):
        raise InvalidArgument(f"duration must be in (0, 60] s, got {duration!r:.20}")
    config = getattr(world, "config", None)
    r = float(getattr(config, "pusher_radius", getattr(world, "pusher_radius", 0.01)))
    clearance = float(getattr(config, "clearance", getattr(world, "clearance", 0.005)))
    world.reset(pose)
    return s, r, clearance, np.asarray(world.observe(), float)


def straight_trial(world, spec, s: float, pose=(0.0, 0.0, 0.0), duration: float = TRIAL_DURATION,
                   dt: float = CONTROL_DT, goal_distance: float = STRAIGHT_GOAL_DISTANCE,
                   sigma_gc: float = SIGMA_GC, sigma_c: float = SIGMA_C, max_speed: float = MAX_SPEED) -> TrialResult:
    """A straight-line trial (IV-A): object reset to ``pose``, pusher before contact ``s``,
    goal ``goal_distance`` past the centre along the contact-to-centre direction, the
    centroid-alignment controller for ``duration`` s. Returns s_s and the final position error."""
    s, r, clearance, start = _trial_args(world, s, pose, duration)
    u_obj = straight_push_direction(spec, s)[0]
    goal_xy = start[:2] + goal_distance * se2.rotate(u_obj, start[2])
    res = world.push_controlled(_start(spec, start, s, u_obj, r, clearance),
                                CentroidAlignmentController(goal_xy, sigma_gc, sigma_c, max_speed), duration, dt)
    path = res.object_path
    goal = np.array([goal_xy[0], goal_xy[1], start[2]])
    return TrialResult("straight", s, start, goal, push_stability_score(path, goal_xy),
                       float(np.hypot(*(path[-1, :2] - goal_xy))), float(abs(se2.wrap_angle(path[-1, 2] - start[2]))),
                       path, res.pusher_path, res.contact_steps, res.tipped, res.off_table)


def rotate_trial(world, spec, s: float, pose=(0.0, 0.0, 0.0), duration: float = TRIAL_DURATION,
                 dt: float = CONTROL_DT, sigma_g: float = SIGMA_G, sigma_s: float = SIGMA_S,
                 max_speed: float = MAX_SPEED) -> TrialResult:
    """A rotate trial (IV-B): object reset to ``pose``, pusher before contact ``s`` heading
    perpendicular to the nearest bounding-box side, goal heading 180 degrees away, the rotate
    controller for ``duration`` s. Returns s_r and the final heading error."""
    s, r, clearance, start = _trial_args(world, s, pose, duration)
    u_obj = rotate_push_direction(spec, s)[0]
    u = se2.rotate(u_obj, start[2])
    goal_theta = float(se2.wrap_angle(start[2] + math.pi))
    res = world.push_controlled(_start(spec, start, s, u_obj, r, clearance),
                                RotatePushController(goal_theta, math.atan2(u[1], u[0]), sigma_g, sigma_s, max_speed),
                                duration, dt)
    path = res.object_path
    goal = np.array([start[0], start[1], goal_theta])
    return TrialResult("rotate", s, start, goal, rotate_push_score(path),
                       float(np.hypot(*(path[-1, :2] - start[:2]))), float(abs(se2.wrap_angle(goal_theta - path[-1, 2]))),
                       path, res.pusher_path, res.contact_steps, res.tipped, res.off_table)
