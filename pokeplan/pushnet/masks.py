"""Masks and pixel actions for Push-Net in pokeplan's world.

The image: 128 columns x 106 rows, a top-down view with world +x to the right
(columns) and world +y up (decreasing rows), ``scale`` meters per pixel. Pixel
coordinates are indices (column, row) as in Push-Net's actions; index (c, r)
covers the square whose centre is at (c + 0.5, r + 0.5) in image units, and the
world point ``centre`` sits at image point (64, 53), the middle of the image.

Scale: 3 mm per pixel by default. At that scale the 10 x 6 cm box covers about
667 pixels, close to the 622 of the authors' example mask (test_mask.png), so
objects appear at the size the published weights saw; a 2.5 cm step is 8
pixels and the image spans 38 x 32 cm.

A pixel action (x_start, y_start, x_end, y_end) is the pusher's path from a
background pixel to a pixel inside the object. As a pokeplan push: the
contact is where the line enters the contour, the direction is the line's,
beta the angle to the inward normal there, and d the distance from the
contact to the end point. The reverse puts the start ``lead`` meters before
the contact (default 2 cm, outside the object).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import se2
from ..errors import PokeplanError
from ..objects import ObjectSpec

__all__ = ["MaskView", "render_mask", "pixel_actions_to_controls", "controls_to_pixel_actions", "sample_actions"]

WIDTH, HEIGHT = 128, 106


@dataclass(frozen=True)
class MaskView:
    """World <-> pixel mapping: ``centre`` (x, y) m at pixel (64, 53), ``scale`` m per pixel."""

    centre: tuple[float, float] = (0.0, 0.0)
    scale: float = 0.003

    def __post_init__(self):
        if not self.scale > 0:
            raise PokeplanError(f"the mask scale must be positive (m per pixel), got {self.scale}")

    def to_pixels(self, xy) -> np.ndarray:
        """World points (N, 2) -> pixel index coordinates (N, 2) as (column, row), floats."""
        p = np.atleast_2d(np.asarray(xy, float))
        return np.column_stack([WIDTH / 2 - 0.5 + (p[:, 0] - self.centre[0]) / self.scale,
                                HEIGHT / 2 - 0.5 - (p[:, 1] - self.centre[1]) / self.scale])

    def to_world(self, px) -> np.ndarray:
        """Pixel index coordinates (N, 2) (column, row) -> world points (N, 2) at the pixels' centres."""
        q = np.atleast_2d(np.asarray(px, float))
        return np.column_stack([self.centre[0] + (q[:, 0] + 0.5 - WIDTH / 2) * self.scale,
                                self.centre[1] - (q[:, 1] + 0.5 - HEIGHT / 2) * self.scale])


_COLS, _ROWS = np.meshgrid(np.arange(WIDTH), np.arange(HEIGHT))
_PIXEL_CENTRES = np.column_stack([_COLS.ravel(), _ROWS.ravel()])


def render_mask(spec: ObjectSpec, pose, view: MaskView) -> np.ndarray:
    """The footprint at world ``pose`` as a (106, 128) uint8 mask (255 inside, 0 outside).

    A pixel is inside when its centre is.
    """
    world = view.to_world(_PIXEL_CENTRES)
    local = se2.transform_points(se2.inverse(np.asarray(pose, float)), world)
    inside = spec.contour.contains(local)
    return (inside.reshape(HEIGHT, WIDTH) * 255).astype(np.uint8)


def _entry(spec: ObjectSpec, a_local: np.ndarray, b_local: np.ndarray):
    """Parameter t in [0, 1] where segments a->b (N, 2) enter the convex contour, NaN if they miss."""
    v = spec.contour.vertices
    n = spec.contour.edge_normals  # inward
    d = b_local - a_local
    t_enter = np.zeros(len(d))
    t_exit = np.ones(len(d))
    for i in range(len(v)):
        num = (a_local - v[i]) @ n[i]  # >= 0 inside the edge's half-plane
        den = d @ n[i]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -num / den
        entering = den > 0
        t_enter = np.where(entering, np.maximum(t_enter, t), t_enter)
        t_exit = np.where(den < 0, np.minimum(t_exit, t), t_exit)
        outside_parallel = (den == 0) & (num < 0)
        t_exit = np.where(outside_parallel, -1.0, t_exit)
    return np.where(t_enter <= t_exit, t_enter, np.nan)


def pixel_actions_to_controls(spec: ObjectSpec, pose, actions, view: MaskView) -> np.ndarray:
    """Pixel actions (N, 4) -> controls (N, 3) (s, beta, d) for the object at ``pose``.

    Rows whose line never enters the object come back as NaN.
    """
    a = np.asarray(actions, float).reshape(-1, 4)
    inv = se2.inverse(np.asarray(pose, float))
    start = se2.transform_points(inv, view.to_world(a[:, :2]))
    end = se2.transform_points(inv, view.to_world(a[:, 2:]))
    t = _entry(spec, start, end)
    contact = start + t[:, None] * (end - start)
    s = spec.contour.project(np.nan_to_num(contact))
    _, alpha = spec.contour.point_at(s)
    u = end - start
    ang = np.arctan2(u[:, 1], u[:, 0])
    out = np.column_stack([s, se2.wrap_angle(ang - alpha), np.hypot(*(end - contact).T)])
    out[np.isnan(t)] = np.nan
    return out


def controls_to_pixel_actions(spec: ObjectSpec, pose, controls, view: MaskView, lead: float = 0.02) -> np.ndarray:
    """Controls (N, 3) -> pixel actions (N, 4): start ``lead`` m before the contact, end ``d`` after it."""
    c = np.atleast_2d(np.asarray(controls, float))
    pts, alpha = spec.contour.point_at(c[:, 0])
    u = np.column_stack([np.cos(alpha + c[:, 1]), np.sin(alpha + c[:, 1])])
    pose = np.asarray(pose, float)
    start = se2.transform_points(pose, pts - lead * u)
    end = se2.transform_points(pose, pts + c[:, 2:3] * u)
    return np.hstack([view.to_pixels(start), view.to_pixels(end)])


def sample_actions(mask: np.ndarray, n: int, rng: np.random.Generator, max_length: float = 30.0,
                   min_length: float = 3.0) -> np.ndarray:
    """Push-Net's candidate sampler: the end on a uniform object pixel, the start on a random
    segment from it (direction uniform, length uniform in [min_length, max_length] pixels),
    resampled until the start lies in the background. Returns (n, 4) integer pixel actions."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        raise PokeplanError("the mask is empty: no object to push")
    out = np.zeros((n, 4))
    todo = np.arange(n)
    for _ in range(1000):
        if len(todo) == 0:
            break
        k = rng.integers(len(xs), size=len(todo))
        ex, ey = xs[k], ys[k]
        ang = rng.uniform(-math.pi, math.pi, len(todo))
        length = rng.uniform(min_length, max_length, len(todo))
        sx = np.rint(ex + length * np.cos(ang)).astype(int)
        sy = np.rint(ey + length * np.sin(ang)).astype(int)
        inside_image = (sx >= 0) & (sx < mask.shape[1]) & (sy >= 0) & (sy < mask.shape[0])
        ok = inside_image.copy()
        ok[inside_image] = mask[sy[inside_image], sx[inside_image]] == 0
        out[todo[ok]] = np.column_stack([sx[ok], sy[ok], ex[ok], ey[ok]])
        todo = todo[~ok]
    if len(todo):
        raise PokeplanError("could not sample push actions (the object fills the image?)")
    return out
