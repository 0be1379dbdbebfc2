"""The retina of Omrčen et al. (section III, Fig. 5): the object's footprint seen from the push.

The footprint is drawn in the *push frame*: origin at the contact point on the contour, u axis
along the push direction (angle ``alpha_p + beta_p`` in the object frame), v axis 90 degrees to
its left. The image has ``rows`` x ``cols`` pixels (15 x 20, the paper's reduced resolution) of
``pixel`` meters; the contact point always sits at the fixed retina point (``contact_col``,
``contact_row``), given in continuous pixel coordinates from the image's left and top edges, and
the push direction always points along +column (left to right). Rows run top to bottom, from +v
(left of the push) to -v. Images are flattened row-major to ``rows * cols`` values.

A pixel's value is the fraction of its area the footprint covers, in [0, 1] (0: no object, 1:
covered, as the paper's reduced binary image): ``subsamples`` x ``subsamples`` points per pixel,
each counted with a linear ramp one sub-sample wide across the contour, so the image changes
continuously with the contact point and the push angle (the inverse problem optimises over them).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import InvalidArgument, InvalidArgumentType
from ..objects import Contour
from ..validate import integer, number

__all__ = ["RetinaConfig", "retina_images", "retina_from_features", "retina_coordinates", "retina_points",
           "as_image"]

_CHUNK_POINTS = 4_000_000  # pushes x sample points per block (about 16 MB of float32 per edge pass)


@dataclass(frozen=True)
class RetinaConfig:
    """The retina's geometry (meters, pixels). Frozen: a trained network depends on every field.

    Defaults: the paper's 20 x 15 pixels; 1 cm per pixel (a 20 x 15 cm view; the objects here reach 3
    to 7 cm from their centre); the contact 3 pixels from the left edge, on the middle row (7.5 pixels
    from the top), so 3 cm behind the contact (the contour's tangent there is tilted by up to beta_max)
    and 17 cm ahead of it are seen, and 7.5 cm to either side; 3 x 3 sub-samples per pixel. On the
    built-in objects the view holds 95 to 100 % of the footprint on average (at least 51 % for the
    triangle pushed near a corner at a slant).
    """

    cols: int = 20
    rows: int = 15
    pixel: float = 0.01
    contact_col: float = 3.0
    contact_row: float = 7.5
    subsamples: int = 3

    def __post_init__(self):
        integer(self.cols, "cols", 1, 256)
        integer(self.rows, "rows", 1, 256)
        integer(self.subsamples, "subsamples", 1, 16)
        number(self.pixel, "pixel", 1e-4, 1.0, unit="m")
        number(self.contact_col, "contact_col", 0.0, float(self.cols))
        number(self.contact_row, "contact_row", 0.0, float(self.rows))

    @property
    def size(self) -> int:
        """Pixels per image (the network's inputs): rows * cols."""
        return self.rows * self.cols

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d) -> "RetinaConfig":
        if not isinstance(d, dict):
            raise InvalidArgumentType(f"a retina description must be a mapping, got {type(d).__name__}")
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise InvalidArgument(f"unknown retina field(s) {', '.join(sorted(map(str, unknown)))[:80]}")
        return cls(**d)


def retina_points(config: RetinaConfig = RetinaConfig()) -> np.ndarray:
    """The sample points (rows * cols * subsamples**2, 2) in the push frame (u, v), meters, grouped by
    pixel in row-major pixel order (each pixel's subsamples**2 points together)."""
    k = config.subsamples
    sub = (np.arange(k) + 0.5) / k  # offsets within a pixel, in pixels
    col = np.arange(config.cols)[None, :, None, None] + sub[None, None, None, :]  # (1, C, 1, k)
    row = np.arange(config.rows)[:, None, None, None] + sub[None, None, :, None]  # (R, 1, k, 1)
    u = (col - config.contact_col) * config.pixel
    v = (config.contact_row - row) * config.pixel
    u, v = np.broadcast_arrays(u, v)  # (R, C, k, k)
    return np.stack([u.reshape(-1), v.reshape(-1)], axis=1)


def retina_coordinates(points, contact, angle, config: RetinaConfig = RetinaConfig()) -> np.ndarray:
    """Object-frame points (N, 2) -> continuous retina coordinates (N, 2) (column, row) in pixels, for
    the push at ``contact`` (2,) with direction ``angle`` (rad, object frame). The contact itself maps
    to (contact_col, contact_row)."""
    p = np.atleast_2d(np.asarray(points, dtype=float)) - np.asarray(contact, dtype=float).reshape(1, 2)
    c, s = math.cos(float(angle)), math.sin(float(angle))
    u = p[:, 0] * c + p[:, 1] * s
    v = -p[:, 0] * s + p[:, 1] * c
    return np.column_stack([config.contact_col + u / config.pixel, config.contact_row - v / config.pixel])


def retina_images(contour: Contour, contacts, angles, config: RetinaConfig = RetinaConfig(),
                  dtype=np.float32) -> np.ndarray:
    """Retina images (N, rows * cols) in [0, 1] of the footprint ``contour`` for N pushes.

    Args:
        contour: the object's convex footprint (object frame).
        contacts: (N, 2) contact points in the object frame (m); they need not lie on the contour.
        angles: (N,) push directions in the object frame (rad): alpha_p + beta_p.
    """
    if not isinstance(contour, Contour):
        raise InvalidArgumentType(f"contour must be a pokeplan.objects.Contour, got {type(contour).__name__}")
    c = np.asarray(contacts, dtype=float).reshape(-1, 2)
    a = np.asarray(angles, dtype=float).reshape(-1)
    if len(c) != len(a):
        raise InvalidArgument(f"contacts ({len(c)}) and angles ({len(a)}) must have the same length")
    if not (np.isfinite(c).all() and np.isfinite(a).all()):
        raise InvalidArgument("contacts and angles must be finite")
    g = retina_points(config)  # (K, 2) push frame
    k2 = config.subsamples ** 2
    ramp = config.pixel / config.subsamples  # width of the anti-aliasing ramp (m)
    verts, normals = contour.vertices, contour.edge_normals  # (M, 2) each, inward normals
    out = np.empty((len(c), config.size), dtype=dtype)
    chunk = max(1, _CHUNK_POINTS // len(g))
    cos_a, sin_a = np.cos(a), np.sin(a)
    for lo in range(0, len(c), chunk):
        hi = min(len(c), lo + chunk)
        cc, ca, sa = c[lo:hi], cos_a[lo:hi], sin_a[lo:hi]
        f = None  # signed distance-like value: min over edges of the inward distance (> 0 inside)
        for vert, n in zip(verts, normals):
            # n . (contact + R(angle) g - vert) = n . (contact - vert) + (R(-angle) n) . g
            off = (cc - vert) @ n  # (B,)
            bu = n[0] * ca + n[1] * sa  # R(-angle) n, u component
            bv = -n[0] * sa + n[1] * ca
            d = (off[:, None] + bu[:, None] * g[None, :, 0] + bv[:, None] * g[None, :, 1]).astype(dtype, copy=False)
            f = d if f is None else np.minimum(f, d, out=f)
        cover = np.clip(0.5 + f / ramp, 0.0, 1.0)
        out[lo:hi] = cover.reshape(hi - lo, config.size, k2).mean(axis=2)
    return out


def retina_from_features(contour: Contour, features, config: RetinaConfig = RetinaConfig(),
                         dtype=np.float32) -> np.ndarray:
    """Retina images (N, rows * cols) for push features (N, 5) <x_p, y_p, alpha_p, beta_p, d_p>
    (the distance d_p does not enter the image)."""
    f = np.atleast_2d(np.asarray(features, dtype=float))
    if f.ndim != 2 or f.shape[1] != 5:
        raise InvalidArgument(f"push features must have shape (N, 5), got {f.shape}")
    return retina_images(contour, f[:, :2], f[:, 2] + f[:, 3], config, dtype)


def as_image(image, config: RetinaConfig = RetinaConfig()) -> np.ndarray:
    """One flattened retina image (rows * cols,) as a (rows, cols) array (row 0 at the top)."""
    return np.asarray(image).reshape(config.rows, config.cols)
