"""SE(2) pose algebra on arrays of poses.

A pose is ``(x, y, theta)``: position in meters, heading in radians. Every
function accepts a single pose of shape ``(3,)`` or a batch of shape ``(N, 3)``
and broadcasts like NumPy (a ``(3,)`` pose against an ``(N, 3)`` batch works).
Angles returned are wrapped to ``[-pi, pi)``.

Conventions: ``compose(a, b)`` is the pose ``b`` expressed in frame ``a``
mapped to the world, i.e. ``a ∘ b``; ``relative(a, b) = inverse(a) ∘ b`` is
``b`` expressed in the frame of ``a`` (the displacement from ``a`` to ``b``
in ``a``'s frame).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "wrap_angle",
    "compose",
    "inverse",
    "relative",
    "transform_points",
    "rotate",
    "distance",
    "angle_difference",
]


def wrap_angle(angle):
    """Wrap angles (radians, any shape) to ``[-pi, pi)``."""
    return (np.asarray(angle, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def angle_difference(a, b):
    """Signed smallest difference ``a - b`` of angles, in ``[-pi, pi)``."""
    return wrap_angle(np.asarray(a, dtype=float) - np.asarray(b, dtype=float))


def _split(pose):
    p = np.asarray(pose, dtype=float)
    if p.shape[-1] != 3:
        raise ValueError(f"an SE(2) pose has 3 components (x, y, theta), got shape {p.shape}")
    return p[..., 0], p[..., 1], p[..., 2]


def rotate(vectors, theta):
    """Rotate 2-D vectors ``(..., 2)`` by angles ``theta`` (radians, broadcast)."""
    v = np.asarray(vectors, dtype=float)
    c, s = np.cos(theta), np.sin(theta)
    vx, vy = v[..., 0], v[..., 1]
    rx = c * vx - s * vy
    out = np.empty(rx.shape + (2,))  # filled in place: np.stack costs more on these small arrays
    out[..., 0] = rx
    out[..., 1] = s * vx + c * vy
    return out


def compose(a, b):
    """``a ∘ b``: apply pose ``b`` (given in the frame of ``a``) after ``a``."""
    ax, ay, at = _split(a)
    bx, by, bt = _split(b)
    c, s = np.cos(at), np.sin(at)
    return np.stack([ax + c * bx - s * by, ay + s * bx + c * by, wrap_angle(at + bt)], axis=-1)


def inverse(a):
    """The inverse pose: ``compose(a, inverse(a))`` is the identity."""
    ax, ay, at = _split(a)
    c, s = np.cos(at), np.sin(at)
    return np.stack([-c * ax - s * ay, s * ax - c * ay, wrap_angle(-at)], axis=-1)


def relative(a, b):
    """``inverse(a) ∘ b``: pose ``b`` expressed in the frame of pose ``a``."""
    ax, ay, at = _split(a)
    bx, by, bt = _split(b)
    c, s = np.cos(at), np.sin(at)
    dx, dy = bx - ax, by - ay
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(bt - at)], axis=-1)


def transform_points(pose, points):
    """Map points ``(..., 2)`` from the frame of ``pose`` to the world frame.

    ``pose`` (3,) with points (M, 2) gives (M, 2); poses (N, 3) with points
    (M, 2) gives (N, M, 2).
    """
    x, y, t = _split(pose)
    pts = np.asarray(points, dtype=float)
    if np.ndim(x) > 0:
        x, y, t = x[..., None], y[..., None], t[..., None]
    c, s = np.cos(t), np.sin(t)
    px, py = pts[..., 0], pts[..., 1]
    wx = x + c * px - s * py
    out = np.empty(wx.shape + (2,))  # filled in place: np.stack costs more on these small arrays
    out[..., 0] = wx
    out[..., 1] = y + s * px + c * py
    return out


def distance(a, b, orientation_weight: float = 0.5):
    """SE(2) distance ``||p_a - p_b|| + w * |wrap(theta_a - theta_b)|``.

    Meters plus ``orientation_weight`` meters per radian. The default weight
    0.5 matches the forward model's loss (eta = 0.5).
    """
    ax, ay, at = _split(a)
    bx, by, bt = _split(b)
    return np.hypot(ax - bx, ay - by) + orientation_weight * np.abs(angle_difference(at, bt))
