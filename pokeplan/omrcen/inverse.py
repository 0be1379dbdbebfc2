"""The inverse pushing problem of Omrčen et al. (section IV, equation 1).

For a desired motion ``X_des`` find the contact point and push angle whose predicted motion
``X_pred`` minimises ``e = |W (X_des - X_pred)|^2``. Both motions live in the network's normalised
output space, turned into the object frame (translation x, y and rotation). As the paper says,
"only the direction of the object's movement is considered": when the desired translation is not
zero, both translations are compared as unit vectors (so ``|û_des - û_pred|^2 = 2 - 2 cos`` of the
angle between them); when it is zero (a pure turn), the predicted translation itself is penalised.
The rotation component is compared as it is (normalised, in [-1, 1]). The default weights
``W = (1, 1, 0)`` ask for the direction of the translation only.

The unknowns are the control's contour parameter ``s`` and push angle ``beta`` (the paper's point
and angle of contact); the push distance does not enter the prediction. Search ("classical
optimisation", several starts): every candidate of a grid (``grid`` contacts spread along the
contour by arc length, at least two per edge, times ``betas`` angles within ``|beta| < beta_max``)
is scored in one batch; the best ``starts`` grid points are refined by L-BFGS-B (numerical
gradients) with the contact kept on its edge (the inward normal, and with it the push direction,
jumps at a vertex) and ``|beta|`` below ``beta_max`` (the range the network saw in exploration).
The retina's anti-aliased pixels make the error continuous in both unknowns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from ..errors import InvalidArgument, InvalidArgumentType
from ..objects import Contour, PushBounds, as_contour
from ..validate import integer
from .network import OmrcenNetwork
from .retina import retina_images

__all__ = ["InverseSolution", "predicted_outputs", "motion_error", "solve_inverse"]


@dataclass(frozen=True)
class InverseSolution:
    """The push found for a desired motion.

    ``s``, ``beta``: the control (contour parameter in [0, 1), push angle from the inward normal, rad).
    ``error``: equation 1 at the solution. ``outputs``: the network's normalised prediction (3,) in the
    object frame; ``motion``: the same in physical units (m/m, m/m, rad/m: per meter of push).
    ``direction_error``: angle (rad) between predicted and desired translation (NaN for a pure turn).
    ``evaluations``: predictions made.
    """

    s: float
    beta: float
    error: float
    outputs: np.ndarray
    motion: np.ndarray
    direction_error: float
    evaluations: int




def predicted_outputs(net: OmrcenNetwork, contour, s, beta) -> np.ndarray:
    """The network's normalised outputs (N, 3) turned into the object frame, for controls ``s``
    (N,) and ``beta`` (N,)."""
    contour = as_contour(contour)
    s = np.asarray(s, dtype=float).reshape(-1)
    beta = np.asarray(beta, dtype=float).reshape(-1)
    pts, alpha = contour.point_at(s)
    phi = alpha + beta
    y = net.forward(retina_images(contour, pts, phi, net.retina, dtype=np.float64))
    c, si = np.cos(phi), np.sin(phi)
    return np.column_stack([c * y[:, 0] - si * y[:, 1], si * y[:, 0] + c * y[:, 1], y[:, 2]])


def _check_desired(desired, weights):
    try:
        x = np.asarray(desired, dtype=float).reshape(3)
        w = np.asarray(weights, dtype=float).reshape(3)
    except (TypeError, ValueError):
        raise InvalidArgumentType("desired and weights must be three numbers each (x, y, rotation)") from None
    if not (np.isfinite(x).all() and np.isfinite(w).all()):
        raise InvalidArgument("desired and weights must be finite")
    if np.any(w < 0) or not np.any(w > 0):
        raise InvalidArgument(f"weights must be non-negative and not all zero, got {w.tolist()}")
    if abs(x[2]) > 1.0:
        raise InvalidArgument(f"the desired rotation is a normalised output in [-1, 1], got {x[2]:g}")
    if math.hypot(x[0], x[1]) == 0.0 and x[2] == 0.0:
        raise InvalidArgument("the desired motion is zero: give a direction to move or a rotation")
    return x, w


def _error(outputs: np.ndarray, x: np.ndarray, w: np.ndarray) -> np.ndarray:
    t = outputs[:, :2]
    n = math.hypot(x[0], x[1])
    if n > 0:
        tn = np.maximum(np.hypot(t[:, 0], t[:, 1]), 1e-9)[:, None]
        rt = w[:2] * (x[:2] / n - t / tn)
    else:
        rt = -w[:2] * t
    rr = w[2] * (x[2] - outputs[:, 2])
    return np.sum(rt * rt, axis=1) + rr * rr


def motion_error(net: OmrcenNetwork, contour, s, beta, desired, weights=(1.0, 1.0, 0.0)) -> np.ndarray:
    """Equation 1 (N,) for controls ``s``, ``beta`` (N,) and the desired motion ``desired`` (3,):
    object-frame translation (any length: its direction counts) and normalised rotation in [-1, 1]."""
    x, w = _check_desired(desired, weights)
    return _error(predicted_outputs(net, contour, s, beta), x, w)


def _grid(contour: Contour, n: int):
    """Contour parameters (K,) spread by arc length, at least 2 inside every edge, and their edge."""
    lengths = contour.edge_lengths
    per = np.maximum(2, np.round(n * lengths / contour.perimeter).astype(int))
    s, edge = [], []
    for i, (k, start) in enumerate(zip(per, contour.cumulative[:-1])):
        s.append((start + (np.arange(k) + 0.5) / k * lengths[i]) / contour.perimeter)
        edge.append(np.full(k, i))
    return np.concatenate(s), np.concatenate(edge)


def solve_inverse(net: OmrcenNetwork, contour, desired, weights=(1.0, 1.0, 0.0), bounds: PushBounds = PushBounds(),
                  grid: int = 64, betas: int = 5, starts: int = 4, refine: bool = True) -> InverseSolution:
    """The push (s, beta) that minimises equation 1 for ``desired`` (see the module docstring).

    Args:
        net: the trained pushing rule. contour: an ObjectSpec or Contour (object frame).
        desired: (3,) the desired motion in the object frame: translation (x, y) (its direction) and
            the normalised rotation in [-1, 1] (the sign turns counter-clockwise for +).
        weights: W (3,), non-negative. bounds: beta stays within ``|beta| < bounds.beta_max``.
        grid, betas: the start grid (contacts, angles). starts: grid points refined. refine: run
            L-BFGS-B from them (else the best grid point is returned).
    """
    if not isinstance(net, OmrcenNetwork):
        raise InvalidArgumentType(f"net must be an OmrcenNetwork, got {type(net).__name__}")
    if not isinstance(bounds, PushBounds):
        raise InvalidArgumentType(f"bounds must be a PushBounds, got {type(bounds).__name__}")
    contour = as_contour(contour)
    x, w = _check_desired(desired, weights)
    grid = integer(grid, "grid", 3, 100_000)
    betas = integer(betas, "betas", 1, 1000)
    starts = integer(starts, "starts", 1, 1000)
    bmax = bounds.beta_max * (1.0 - 1e-3)
    s0, edge0 = _grid(contour, grid)
    b0 = np.linspace(-0.9 * bmax, 0.9 * bmax, betas) if betas > 1 else np.zeros(1)
    S, B = np.repeat(s0, len(b0)), np.tile(b0, len(s0))
    E = np.repeat(edge0, len(b0))
    out = predicted_outputs(net, contour, S, B)
    err = _error(out, x, w)
    evaluations = len(S)
    order = np.argsort(err, kind="stable")
    best = (float(err[order[0]]), float(S[order[0]]), float(B[order[0]]))
    if refine:
        per, scale_s, scale_b = contour.perimeter, 0.01, 0.1  # optimise in cm of arc and 0.1 rad
        for i in order[:starts]:
            lo_arc, hi_arc = contour.cumulative[E[i]], contour.cumulative[E[i] + 1]
            margin = 1e-4 * (hi_arc - lo_arc)
            box = [((lo_arc + margin) / scale_s, (hi_arc - margin) / scale_s), (-bmax / scale_b, bmax / scale_b)]
            count = [0]

            def f(z):
                count[0] += 1
                o = predicted_outputs(net, contour, [z[0] * scale_s / per], [z[1] * scale_b])
                return float(_error(o, x, w)[0])

            r = minimize(f, np.array([S[i] * per / scale_s, B[i] / scale_b]), method="L-BFGS-B", bounds=box,
                         options={"eps": 1e-4, "maxiter": 50})
            evaluations += count[0]
            if r.fun < best[0]:
                best = (float(r.fun), float(r.x[0] * scale_s / per), float(r.x[1] * scale_b))
    e, s, beta = best
    s = float(np.mod(s, 1.0))
    o = predicted_outputs(net, contour, [s], [beta])[0]
    motion = o * net.output_scale
    n = math.hypot(x[0], x[1])
    derr = (abs(math.remainder(math.atan2(o[1], o[0]) - math.atan2(x[1], x[0]), 2 * math.pi))
            if n > 0 else math.nan)
    return InverseSolution(s, beta, e, o, motion, derr, evaluations + 1)
