"""Shape features at a contact point (Hermans et al., sections III-B and IV-C).

For a contact at contour parameter ``s`` (see :mod:`pokeplan.objects`) the features live in the
*contact frame*: origin at the contact point, x axis from the contact towards the footprint's
centroid (the object frame's origin), y axis 90 degrees counter-clockwise from it. Meters.

* **Local descriptor** (36 values): walking along the boundary to both sides of the contact,
  the boundary points whose local y lies within ``LOCAL_BAND`` (0.05 m) of the contact, until
  the walk first leaves the band; binned into a 6 x 6 histogram with uniform 1/60 m bins,
  y in [-0.05, 0.05] m and x in [-0.05, 0.05] m shifted by half a bin along +x (see below).
* **Global shape context** (60 values): every boundary point's distance and angle from the
  contact, binned into 12 angle x 5 log-radius bins; the first angle bin is centred on the
  direction towards the centroid, bins run counter-clockwise; radii are divided by their mean
  (the standard shape context's scale normalisation) and binned log-uniformly between 1/8 and
  2 (nearer points go to the first radius bin, farther ones to the last).

Both are binarised (1 where a bin holds a point) and each is normalised to sum 1 (section IV-C).
The feature vector is ``[local (36, row-major over (x bin, y bin)) | global (60, row-major over
(angle bin, radius bin))]``: 96 values.

The boundary is the contour sampled every ``SPACING`` (1 mm; 63 to 2047 points), phase-locked
to each contact: the points sit at arc offsets ``k / B`` (k = +-1 .. +-(B-1)/2, B odd) of the
perimeter from the contact, the contact itself left out ("all other points"). So the samples
of a mirror-symmetric contact are mirror-symmetric and none lies on the symmetry axis.

Where the paper is silent we chose: (1) the radial normalisation and range (1/8 to 2 of the
mean distance, Belongie et al.'s defaults), with out-of-range radii clipped into the end bins
rather than dropped; (2) the angle bins centred on the centroid direction (the paper says the
first bin "starts" there; with a start edge there, a flat edge through the contact lies at
exactly +-90 degrees, on bin edges, and round-off would split it); (3) the local histogram
shifted by half a bin along +x for the same reason (a flat edge through the contact lies at
x = 0, the middle edge of a centred 6-bin histogram); its x range is 0.1 m like its y range.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InvalidArgument, InvalidArgumentType
from ..objects import as_contour

__all__ = ["shape_features", "local_histograms", "shape_contexts", "contact_frames", "boundary_samples",
           "mirror_local", "mirror_global", "FEATURE_CONFIG", "LOCAL_DIM", "GLOBAL_DIM", "FEATURE_DIM"]

LOCAL_BAND = 0.05  # m, half-width of the local band in the contact frame's y
LOCAL_BINS = 6
ANGLE_BINS = 12
RADIUS_BINS = 5
R_INNER, R_OUTER = 0.125, 2.0  # radius bin range, in units of the mean contact-to-boundary distance
SPACING = 0.001  # m between boundary samples
MIN_SAMPLES, MAX_SAMPLES = 63, 2047
LOCAL_DIM = LOCAL_BINS * LOCAL_BINS
GLOBAL_DIM = ANGLE_BINS * RADIUS_BINS
FEATURE_DIM = LOCAL_DIM + GLOBAL_DIM
MAX_CONTACTS = 100_000  # contacts per call

_LOCAL_WIDTH = 2 * LOCAL_BAND / LOCAL_BINS
_LOCAL_X0 = -LOCAL_BAND + 0.5 * _LOCAL_WIDTH  # the x range's lower edge (half a bin towards +x)
_RADIUS_EDGES = np.exp(np.linspace(math.log(R_INNER), math.log(R_OUTER), RADIUS_BINS + 1))

# what a model file records of the features it was trained on; a file with other values is refused
FEATURE_CONFIG = {"local_band": LOCAL_BAND, "local_bins": LOCAL_BINS, "local_x0": _LOCAL_X0,
                  "angle_bins": ANGLE_BINS, "radius_bins": RADIUS_BINS, "r_inner": R_INNER, "r_outer": R_OUTER,
                  "spacing": SPACING, "binarised": True, "version": 1}


def _params(s) -> np.ndarray:
    try:
        s = np.asarray(s, dtype=float)
    except (TypeError, ValueError):
        raise InvalidArgumentType("s must be contour parameters (N,) in [0, 1)") from None
    if s.ndim > 1:
        raise InvalidArgument(f"s must be a scalar or a 1-D array of contour parameters, got shape {s.shape}")
    s = np.atleast_1d(s)
    if not np.all(np.isfinite(s)):
        raise InvalidArgument("s must be finite contour parameters in [0, 1)")
    if len(s) > MAX_CONTACTS:
        raise InvalidArgument(f"at most {MAX_CONTACTS} contacts per call, got {len(s)}")
    return np.mod(s, 1.0)


def boundary_samples(contour) -> np.ndarray:
    """Arc offsets (B - 1,) in units of the perimeter, ordered along the boundary: ``k / B`` for
    k = -(B-1)/2 .. -1, 1 .. (B-1)/2 with B odd, about one per ``SPACING`` m."""
    b = int(np.clip(round(contour.perimeter / SPACING), MIN_SAMPLES, MAX_SAMPLES))
    b += 1 - b % 2  # odd
    half = (b - 1) // 2
    k = np.concatenate([np.arange(-half, 0), np.arange(1, half + 1)])
    return k / b


def contact_frames(spec, s):
    """The contact points (N, 2) and the unit x and y axes (N, 2) of their contact frames (object frame)."""
    contour = as_contour(spec)
    s = _params(s)
    c, _ = contour.point_at(s)
    norm = np.hypot(c[:, 0], c[:, 1])
    ex = -c / np.maximum(norm, 1e-12)[:, None]
    ey = np.column_stack([-ex[:, 1], ex[:, 0]])
    return c, ex, ey


def _local_coordinates(spec, s):
    """Boundary samples in each contact frame: x, y (N, B - 1), ordered along the boundary."""
    contour = as_contour(spec)
    s = _params(s)
    c, ex, ey = contact_frames(contour, s)
    offsets = boundary_samples(contour)
    pts, _ = contour.point_at((s[:, None] + offsets[None]).ravel())
    rel = pts.reshape(len(s), len(offsets), 2) - c[:, None, :]
    x = np.einsum("nbk,nk->nb", rel, ex)
    y = np.einsum("nbk,nk->nb", rel, ey)
    return x, y


def _normalise_binary(counts: np.ndarray) -> np.ndarray:
    occupied = (counts > 0).astype(float)
    total = occupied.sum(axis=1, keepdims=True)
    return occupied / np.maximum(total, 1.0)


def _local_from(x, y) -> np.ndarray:
    n, b = x.shape
    half = b // 2
    inside = np.abs(y) <= LOCAL_BAND
    # walk from the contact outwards on each side; stop at the first point out of the band
    keep = np.empty_like(inside)
    keep[:, half:] = np.logical_and.accumulate(inside[:, half:], axis=1)
    keep[:, :half] = np.logical_and.accumulate(inside[:, :half][:, ::-1], axis=1)[:, ::-1]
    ix = np.floor((x - _LOCAL_X0) / _LOCAL_WIDTH).astype(int)
    iy = np.clip(np.floor((y + LOCAL_BAND) / _LOCAL_WIDTH).astype(int), 0, LOCAL_BINS - 1)
    keep &= (ix >= 0) & (ix < LOCAL_BINS)
    counts = np.zeros((n, LOCAL_DIM))
    rows = np.broadcast_to(np.arange(n)[:, None], x.shape)
    np.add.at(counts, (rows[keep], (ix * LOCAL_BINS + iy)[keep]), 1.0)
    return _normalise_binary(counts)


def _global_from(x, y) -> np.ndarray:
    n = x.shape[0]
    r = np.hypot(x, y)
    r = r / np.maximum(r.mean(axis=1, keepdims=True), 1e-12)
    phi = np.arctan2(y, x)  # 0 towards the centroid
    width = 2 * math.pi / ANGLE_BINS
    ia = np.floor((phi + 0.5 * width) / width).astype(int) % ANGLE_BINS
    ir = np.clip(np.searchsorted(_RADIUS_EDGES[1:-1], r, side="right"), 0, RADIUS_BINS - 1)
    counts = np.zeros((n, GLOBAL_DIM))
    rows = np.broadcast_to(np.arange(n)[:, None], x.shape)
    np.add.at(counts, (rows.ravel(), (ia * RADIUS_BINS + ir).ravel()), 1.0)
    return _normalise_binary(counts)


def local_histograms(spec, s) -> np.ndarray:
    """The local descriptors (N, 36) at contour parameters ``s`` (N,): binarised, each sums to 1."""
    return _local_from(*_local_coordinates(spec, s))


def shape_contexts(spec, s) -> np.ndarray:
    """The global shape contexts (N, 60) at contour parameters ``s`` (N,): binarised, each sums to 1."""
    return _global_from(*_local_coordinates(spec, s))


def shape_features(spec, s) -> np.ndarray:
    """The 96-dimensional features (N, 96) ``[local (36) | global (60)]`` at contour parameters
    ``s`` (N,) of an ObjectSpec's (or a Contour's) footprint; see the module docstring."""
    x, y = _local_coordinates(spec, s)
    return np.hstack([_local_from(x, y), _global_from(x, y)])


def mirror_local(h) -> np.ndarray:
    """A local descriptor (..., 36) as seen in the mirror y -> -y of the contact frame."""
    h = np.asarray(h)
    return h.reshape(*h.shape[:-1], LOCAL_BINS, LOCAL_BINS)[..., ::-1].reshape(h.shape)


def mirror_global(h) -> np.ndarray:
    """A shape context (..., 60) as seen in the mirror y -> -y of the contact frame (angle bin k -> -k)."""
    h = np.asarray(h)
    g = h.reshape(*h.shape[:-1], ANGLE_BINS, RADIUS_BINS)
    return g[..., (-np.arange(ANGLE_BINS)) % ANGLE_BINS, :].reshape(h.shape)
