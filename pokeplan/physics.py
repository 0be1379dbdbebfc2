"""An analytic quasi-static push model: ellipsoidal limit surface, sticking and sliding contact.

A forward model with the learned MLP's contract: push features (N, 5)
<x_p, y_p, alpha_p, beta_p, d_p> -> displacements (N, 3) <dx, dy, dgamma> of the
object frame (origin at the footprint's area centroid), expressed in the
object frame before the push. Meters and radians; "current frame" below is the
object frame at the present instant of the stroke, "p" a point relative to the
centre of mass (COM) in that frame.

Limit surface (Goyal, Ruina and Papadopoulos 1991; its ellipsoidal
approximation: Lee and Cutkosky 1991, Lynch, Maekawa and Tanie 1992; the compact
form below: Hogan and Rodriguez 2016, "Feedback control of the pusher-slider
system"). A slowly sliding object carries the friction wrench F = (f_x, f_y, m)
(force at and moment about the COM, current frame) on the convex limit surface
H(F) = 1, here the ellipsoid

    H(F) = f_x^2 / f_max^2 + f_y^2 / f_max^2 + m^2 / m_max^2,

and by the maximum-work principle its body twist V = (v_x, v_y, omega) at the
COM is normal to it, V ∝ ∇H(F) ∝ A F with A = diag(1, 1, 1/c^2), where
c = m_max / f_max (m). With f_max = mu_t ∫p dA and m_max = mu_t ∫|r - com| p dA
the table friction mu_t (and the mass) cancel: c is the pressure-weighted mean
distance from the COM (:func:`limit_surface_ratio`), and the model does not use
the table friction at all. ``ls_scale`` multiplies c to absorb what the
pressure model gets wrong.

Contact. The pusher is a disc of radius r; the contact point is the contour
point nearest its centre, the (inward) normal n points from the pusher centre
to it (an edge's normal on a face, rotating round a corner), t = (-n_y, n_x).
A contact force f at p gives the wrench F = J^T f with the contact Jacobian
J = [[1, 0, -p_y], [0, 1, p_x]], and the body point p moves with J V. So
(J A J^T) f ∝ v_o, the velocity of the object's contact point, with

    J A J^T = I + w w^T / c^2,   w = (-p_y, p_x).

Sticking: v_o equals the pusher velocity v_p, f = (J A J^T)^-1 v_p. It is the
solution when f lies in the friction cone of the pusher friction mu_p,
f.n > 0 and |f.t| <= mu_p f.n; equivalently v_p lies in the motion cone
spanned by (J A J^T)(n ± mu_p t) (Lynch et al. 1992). Sliding: otherwise f lies
on the cone's edge on the side the sticking force left it, f_e = n + s mu_p t
with s = sign(f.t) (the edge that opposes the slip), and only the normal
velocity is matched: v_o = k (J A J^T) f_e with k = (n.v_p) / (n.(J A J^T) f_e).
(Of the three candidate modes exactly one is consistent, with n.(J A J^T) f_e > 0; a
random check of 2e5 contacts agreed with this rule in every case.) Either way
V = A J^T f, a COM twist per meter of pusher travel. No motion where the pusher
moves away from the surface or does not reach it within the substep
(n.v_p - gap / h <= 0, see below).

Integration over the stroke: the pusher centre moves on the straight line
P(s) = c0 - r n0 + s u, s in [0, d], fixed in the frame before the push, while
the object turns under it (the disc translates without turning: on a sticking
face its centre rolls along the face by r dgamma). The object pose q(s)
(centroid frame, in the frame before the push) obeys dq/ds = q ∘ exp(V_g(q, P(s))),
integrated by the explicit midpoint rule (second order) on ``steps`` equal
substeps h = d / steps with the SE(2) exponential map (body displacement
h (v_x + i v_y) e^(i w/2) sinc(w/2), w = omega h, in complex notation). A
Baumgarte term, v_p - (gap / h) n, keeps the pusher on the surface against
the drift (a remaining penetration is O(h^2): 0.3 mm at worst at 8 steps on
8 cm pushes). The COM twist moves to the centroid frame by the adjoint,
V_g = (v_x + omega com_y, v_y - omega com_x, omega).

Pressure (a choice of this module; the papers leave it open): uniform when the
COM is the area centroid; otherwise the smallest-L2 pressure p >= 0 whose
centroid is the COM, which by its Lagrange conditions is p = max(0, l0 + l.r):
the linear pressure 1 + g.(r - centroid) while that stays non-negative, a
linear pressure clipped at 0 beyond (``pressure_clipped``).

Approximations: quasi-static (no inertia: at 5 cm/s the object stops when the
pusher stops), one rigid disc contact with Coulomb friction, the ellipsoid in
place of the exact limit surface, the pressure model above (a simulator's box
rests on its corners, which ``ls_scale`` absorbs), and no tipping.
"""

from __future__ import annotations

import cmath
import math
import time

import numpy as np

from . import se2
from .errors import InvalidArgument, InvalidArgumentType, ObjectSpecError
from .objects import Contour, ObjectSpec
from .validate import integer, number, push_features

__all__ = [
    "PARAM_NAMES",
    "limit_surface_ratio",
    "QuasiStaticModel",
    "fit_physics",
]

PARAM_NAMES = ("ls_scale", "pusher_friction", "com_x", "com_y")
DEFAULT_STEPS = 8  # midpoint substeps: within 0.2 % of the converged displacement on typical pushes
MAX_PUSHER_FRICTION = 5.0
_SCALAR_MAX = 16  # batches up to this size take the scalar path (70 us a push; the array path ~1.4 ms a call)
_LS_SAMPLES = 16  # subdivisions per side of each fan triangle in the limit-surface quadrature
_FORMAT = "pokeplan.physics.QuasiStaticModel/1"


# --- limit surface ---------------------------------------------------------------------
class _Quadrature:
    """Equal-weight points (K, 2) over a convex polygon: each triangle of the fan from the
    area centroid split into ``k^2`` sub-triangles, one point at each one's centroid."""

    def __init__(self, vertices: np.ndarray, k: int):
        v = np.asarray(vertices, dtype=float)
        x, y = v[:, 0], v[:, 1]
        cr = x * np.roll(y, -1) - np.roll(x, -1) * y
        area = 0.5 * cr.sum()
        self.centroid = np.array([np.sum((x + np.roll(x, -1)) * cr), np.sum((y + np.roll(y, -1)) * cr)]) / (6 * area)
        i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
        up = i + j <= k - 1
        down = i + j <= k - 2
        a = np.concatenate([(i[up] + 1 / 3), (i[down] + 2 / 3)]) / k  # barycentric along e1
        b = np.concatenate([(j[up] + 1 / 3), (j[down] + 2 / 3)]) / k  # along e2
        e1 = v - self.centroid
        e2 = np.roll(v, -1, axis=0) - self.centroid
        pts = self.centroid + a[None, :, None] * e1[:, None, :] + b[None, :, None] * e2[:, None, :]
        tri_area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])  # (M,)
        self.points = pts.reshape(-1, 2)
        self.weights = np.repeat(tri_area / k**2, len(a))  # sums to the area
        self.area = float(area)
        self.scale = float(np.max(np.hypot(*(v - self.centroid).T)))

    def pressure(self, com) -> tuple[np.ndarray, bool]:
        """Normalised pressure weights (K,) (sum 1) whose centroid is ``com``, and whether it was clipped.

        The smallest-L2 pressure with that centroid, p >= 0: by its Lagrange conditions
        p = max(0, l0 + l.r), the linear pressure where that is non-negative everywhere and a
        linear pressure clipped at 0 otherwise. Solved by Newton's method on the dual.
        """
        com = np.asarray(com, dtype=float)
        r = (self.points - self.centroid) / self.scale  # dimensionless
        target = (com - self.centroid) / self.scale
        w = self.weights / self.area  # sums to 1
        basis = np.column_stack([np.ones(len(r)), r])  # (K, 3)
        rhs = np.array([1.0, target[0], target[1]])
        # the unclipped linear solution first (exact where it stays non-negative)
        h_full = basis.T @ (basis * w[:, None])
        lam = np.linalg.solve(h_full, rhs)
        p = basis @ lam
        if np.all(p >= 0):
            return w * p, False

        def dual(lm):
            q = np.maximum(basis @ lm, 0.0)
            return lm @ rhs - 0.5 * np.sum(w * q * q), q

        lam = np.array([1.0, 0.0, 0.0])
        val, q = dual(lam)
        for _ in range(100):
            grad = rhs - basis.T @ (w * q)
            if np.max(np.abs(grad)) < 1e-12:
                break
            active = q > 0
            hess = basis[active].T @ (basis[active] * w[active, None]) + 1e-14 * np.eye(3)
            step = np.linalg.solve(hess, grad)
            t = 1.0
            while t > 1e-8:
                new_val, new_q = dual(lam + t * step)
                if new_val >= val - 1e-15:
                    break
                t *= 0.5
            lam, val, q = lam + t * step, new_val, new_q
        return w * q, True


def _ratio(quad: _Quadrature, com) -> tuple[float, bool]:
    p, clipped = quad.pressure(com)
    dist = np.hypot(quad.points[:, 0] - com[0], quad.points[:, 1] - com[1])
    return float(np.sum(p * dist) / np.sum(p)), clipped


def limit_surface_ratio(contour: Contour, com=(0.0, 0.0), samples: int = _LS_SAMPLES) -> float:
    """c = m_max / f_max (m) of the footprint's pressure distribution about the COM.

    Args:
        contour: the footprint (object frame).
        com: centre of mass (x, y), object frame (m); must lie inside the contour.
        samples: quadrature subdivisions per side of each centroid-fan triangle
            (``samples^2`` points per triangle); 16 is within 0.3 % on boxes and disks.
    Returns:
        c = ∫|r - com| p dA / ∫p dA. The pressure p is uniform when ``com`` is the area
        centroid, linear, p = 1 + g.(r - centroid) with its centroid at ``com``, while that is
        non-negative on the whole footprint, and beyond that the linear pressure clipped at
        0 (the smallest-L2 pressure p >= 0 with its centroid at ``com``), which puts the
        load on the side of the COM.
    """
    if not isinstance(contour, Contour):
        raise InvalidArgumentType(f"contour must be a Contour, got {type(contour).__name__}")
    samples = integer(samples, "samples", 1, 200)
    com = _check_com(contour, com)
    return _ratio(_Quadrature(contour.vertices, samples), com)[0]


def _check_com(contour: Contour, com) -> np.ndarray:
    try:
        c = np.asarray(com, dtype=float).reshape(2)
    except (TypeError, ValueError):
        raise InvalidArgument(f"com must be two finite numbers (m), got {com!r:.40}") from None
    if not np.all(np.isfinite(c)):
        raise InvalidArgument(f"com must be two finite numbers (m), got {c.tolist()}")
    if not contour.contains(c[None])[0]:
        raise InvalidArgument(f"com {c.tolist()} lies outside the contour")
    return c




# --- the model -------------------------------------------------------------------------
class QuasiStaticModel:
    """Quasi-static pusher-slider forward model of one object (see the module docstring).

    Args:
        contour: the footprint, object frame (origin at its area centroid).
        ls_scale: factor (> 0) on the computed limit-surface ratio c.
        pusher_friction: pusher-object Coulomb coefficient mu_p in [0, 5].
        com: centre of mass (x, y) in the object frame (m), inside the contour.
        pusher_radius: radius of the round pusher (m), > 0.
        steps: midpoint integration substeps per stroke (1 to 1000).
    Attributes:
        c: the limit-surface ratio used, ls_scale * c_0 (m). c0: the computed ratio (m).
        pressure_clipped: whether the pressure model had to clip a linear pressure at 0.
    """

    def __init__(self, contour: Contour, *, ls_scale: float = 1.0, pusher_friction: float = 0.3,
                 com=(0.0, 0.0), pusher_radius: float = 0.01, steps: int = DEFAULT_STEPS, _quad=None, _ratio0=None):
        if not isinstance(contour, Contour):
            raise InvalidArgumentType(f"contour must be a Contour, got {type(contour).__name__}")
        self.contour = contour
        self.ls_scale = number(ls_scale, "ls_scale", 0.0, 1e3, low_open=True)
        self.pusher_friction = number(pusher_friction, "pusher_friction", 0.0, MAX_PUSHER_FRICTION)
        self.pusher_radius = number(pusher_radius, "pusher_radius", 0.0, 1.0, low_open=True, unit="m")
        self.steps = integer(steps, "steps", 1, 1000)
        self.com = _check_com(contour, com)
        self._quad = _quad if _quad is not None else _Quadrature(contour.vertices, _LS_SAMPLES)
        # _ratio0: (c0, clipped) of this centre of mass, from a model that differs in ls_scale or mu_p only
        self.c0, self.pressure_clipped = _ratio0 if _ratio0 is not None else _ratio(self._quad, self.com)
        self.c = self.ls_scale * self.c0
        # the prediction loop works on points as complex numbers x + iy: contour arrays, (1, M)
        cv = contour.vertices[:, 0] + 1j * contour.vertices[:, 1]
        self._verts = cv[None]
        self._edir_conj = np.conj(contour.edge_dirs[:, 0] + 1j * contour.edge_dirs[:, 1])[None]
        self._edir = np.conj(self._edir_conj)
        self._enrm = (contour.edge_normals[:, 0] + 1j * contour.edge_normals[:, 1])
        self._enrm_conj = np.conj(self._enrm)[None]
        self._len = contour.edge_lengths[None].copy()
        self._com = complex(self.com[0], self.com[1])
        # the same as Python numbers for the scalar path (small batches: no per-call array overhead)
        self._edges = [(complex(vv), complex(ed), complex(np.conj(ed)), float(ln), complex(en), complex(np.conj(en)))
                       for vv, ed, en, ln in zip(cv, self._edir[0], self._enrm, contour.edge_lengths)]

    @classmethod
    def from_spec(cls, spec: ObjectSpec, **kwargs) -> "QuasiStaticModel":
        """The model of an :class:`ObjectSpec`: its contour, and its COM unless ``com`` is given."""
        if not isinstance(spec, ObjectSpec):
            raise InvalidArgumentType(f"spec must be an ObjectSpec, got {type(spec).__name__}")
        kwargs.setdefault("com", spec.com_offset)
        return cls(spec.contour, **kwargs)

    # --- parameters --------------------------------------------------------------------
    @property
    def params(self) -> np.ndarray:
        """[ls_scale, pusher_friction, com_x, com_y] (PARAM_NAMES)."""
        return np.array([self.ls_scale, self.pusher_friction, self.com[0], self.com[1]])

    def with_params(self, params) -> "QuasiStaticModel":
        """A new model with params [ls_scale, pusher_friction, com_x, com_y], the same contour,
        pusher radius and steps."""
        p = np.asarray(params, dtype=float)
        if p.shape != (4,):
            raise InvalidArgument(f"params must be [ls_scale, pusher_friction, com_x, com_y], got shape {p.shape}")
        same_com = bool(np.all(p[2:] == self.com))  # the pressure (and c0) depend on the centre of mass only
        return QuasiStaticModel(self.contour, ls_scale=float(p[0]), pusher_friction=float(p[1]), com=p[2:],
                                pusher_radius=self.pusher_radius, steps=self.steps, _quad=self._quad,
                                _ratio0=(self.c0, self.pressure_clipped) if same_com else None)

    def to_dict(self) -> dict:
        """A JSON-able description: contour vertices, parameters, pusher radius, steps."""
        return {"format": _FORMAT, "vertices": self.contour.vertices.tolist(), "ls_scale": self.ls_scale,
                "pusher_friction": self.pusher_friction, "com": self.com.tolist(),
                "pusher_radius": self.pusher_radius, "steps": self.steps}

    @classmethod
    def from_dict(cls, d: dict) -> "QuasiStaticModel":
        """Inverse of :meth:`to_dict`; InvalidArgument for a malformed document."""
        if not isinstance(d, dict) or d.get("format") != _FORMAT:
            raise InvalidArgument(f"not a {_FORMAT} document")
        missing = [k for k in ("vertices", "ls_scale", "pusher_friction", "com", "pusher_radius", "steps")
                   if k not in d]
        if missing:
            raise InvalidArgument(f"quasi-static model document lacks {', '.join(missing)}")
        try:
            contour = Contour(d["vertices"])
        except ObjectSpecError as e:
            raise InvalidArgument(f"quasi-static model document: {e}") from None
        return cls(contour, ls_scale=d["ls_scale"], pusher_friction=d["pusher_friction"], com=d["com"],
                   pusher_radius=d["pusher_radius"], steps=d["steps"])

    def __repr__(self) -> str:
        return (f"QuasiStaticModel(ls_scale={self.ls_scale:.4g}, pusher_friction={self.pusher_friction:.4g}, "
                f"com=({self.com[0]:.4g}, {self.com[1]:.4g}), c={self.c:.4g} m, steps={self.steps})")

    # --- prediction --------------------------------------------------------------------
    def predict(self, features) -> np.ndarray:
        """Features (N, 5) <x_p, y_p, alpha_p, beta_p, d_p> -> displacements (N, 3) <dx, dy, dgamma>.

        The displacement of the object (centroid) frame in the object frame before the push
        (m, m, rad; the angle wrapped to [-pi, pi)). InvalidArgument for another shape or a
        NaN / infinite value. A negative d_p moves the pusher back along -u (away: no motion).
        """
        f = push_features(features)
        n = len(f)
        if n <= _SCALAR_MAX:
            return np.array([self._predict_one(*row) for row in f.tolist()]).reshape(n, 3)
        d = f[:, 4]
        u = np.exp(1j * (f[:, 2] + f[:, 3])) * np.where(d < 0, -1.0, 1.0)  # unit push direction
        h = np.abs(d) / self.steps  # substep length (m)
        p0 = f[:, 0] + 1j * f[:, 1] - self.pusher_radius * np.exp(1j * f[:, 2])  # pusher centre at contact
        lam = 1.0 / np.maximum(h, 1e-12)
        hu = h * u
        z = np.zeros(n, dtype=complex)  # object (centroid) position, frame before the push
        rot = np.ones(n, dtype=complex)  # its orientation e^(i gamma)
        gamma = np.zeros(n)
        for k in range(self.steps):
            nu, om = self._rate(z, rot, p0 + k * hu, u, lam)
            zm, rm, _ = _exp_compose(z, rot, gamma, nu, om, 0.5 * h)
            nu, om = self._rate(zm, rm, p0 + (k + 0.5) * hu, u, lam)
            z, rot, gamma = _exp_compose(z, rot, gamma, nu, om, h)
        return np.column_stack([z.real, z.imag, se2.wrap_angle(gamma)])

    def _predict_one(self, x, y, alpha, beta, d):
        """:meth:`predict` of one push in Python numbers (the same arithmetic, the same result)."""
        u = cmath.exp(1j * (alpha + beta)) * (-1.0 if d < 0 else 1.0)
        h = abs(d) / self.steps
        p0 = complex(x, y) - self.pusher_radius * cmath.exp(1j * alpha)
        lam = 1.0 / max(h, 1e-12)
        hu = h * u
        z, rot, gamma = 0j, 1 + 0j, 0.0
        rate = self._rate_one
        for k in range(self.steps):
            nu, om = rate(z, rot, p0 + k * hu, u, lam)
            zm, rm, _ = _exp_compose_one(z, rot, gamma, nu, om, 0.5 * h)
            nu, om = rate(zm, rm, p0 + (k + 0.5) * hu, u, lam)
            z, rot, gamma = _exp_compose_one(z, rot, gamma, nu, om, h)
        return z.real, z.imag, (gamma + math.pi) % (2.0 * math.pi) - math.pi

    def _rate_one(self, z, rot, p, u, lam):
        """:meth:`_rate` of one push in Python numbers."""
        rc = rot.conjugate()
        b = rc * (p - z)
        v = rc * u
        best = math.inf
        inside = True
        for vert, ed, edc, length, en, enc in self._edges:
            rel = b - vert
            t = min(max((rel * edc).real, 0.0), length)
            g = rel - t * ed
            d2 = g.real * g.real + g.imag * g.imag
            if d2 < best:
                best, g_best, en_best = d2, g, en
            if (rel * enc).real <= 0:
                inside = False
        g = g_best
        dist = abs(g)
        if inside or dist < 1e-12:
            nrm = en_best
        else:
            nrm = -g / dist
        gap = (-dist if inside else dist) - self.pusher_radius
        v = v - (lam * gap) * nrm
        nc = nrm.conjugate()
        vc = v * nc
        if not vc.real > 0:
            return 0j, 0.0
        w = 1j * (b - g - self._com)
        c2 = self.c * self.c
        wc = w.conjugate()
        fs = v - w * ((v * wc).real / (c2 + (w * wc).real))
        fc = fs * nc
        mu = self.pusher_friction
        f = fs
        if not (fc.real > 0 and abs(fc.imag) <= mu * fc.real):
            fe = nrm * (1.0 + 1j * mu * (1.0 if fc.imag > 0 else -1.0 if fc.imag < 0 else 0.0))
            ven = 1.0 + (nrm * wc).real * (fe * wc).real / c2
            if ven > 1e-12:
                f = fe * (vc.real / ven)
        om = (f * wc).real / c2
        return f - 1j * om * self._com, om

    def _rate(self, z, rot, p, u, lam):
        """Centroid-frame body twist per meter of pusher travel: linear part (N,) complex, omega (N,).

        Object at position z, orientation rot (complex, frame before the push), the pusher
        centre at p moving along u (complex, same frame); lam: the Baumgarte gain (1 / m).
        """
        rc = np.conj(rot)
        b = rc * (p - z)  # pusher centre, current frame
        v = rc * u  # pusher velocity, current frame
        # nearest contour point: the foot on each edge, then the closest edge
        rel = b[:, None] - self._verts  # (N, M)
        t = np.minimum(np.maximum((rel * self._edir_conj).real, 0.0), self._len)
        g = rel - t * self._edir  # pusher centre minus foot
        e = np.argmin(g.real * g.real + g.imag * g.imag, axis=1)
        g = g[np.arange(len(e)), e]
        dist = np.abs(g)
        # the pusher centre inside the polygon (deep penetration): on the inner side of every edge
        inside = (rel * self._enrm_conj).real.min(axis=1) > 0
        use_edge = inside | (dist < 1e-12)
        nrm = np.where(use_edge, self._enrm[e], -g / (dist + use_edge))  # pusher centre -> contact
        gap = dist * (1.0 - 2.0 * inside) - self.pusher_radius
        v = v - (lam * gap) * nrm  # Baumgarte: close the gap (or penetration) within one substep
        vc = v * np.conj(nrm)  # (v.n) + i (v.t), t = i n
        touching = vc.real > 0  # the pusher reaches the surface within this substep
        # contact point relative to the COM rotated by +90 degrees: w = (-p_y, p_x)
        w = 1j * (b - g - self._com)
        c2 = self.c * self.c
        wc = np.conj(w)
        fs = v - w * ((v * wc).real / (c2 + (w * wc).real))  # sticking force (J A J^T)^-1 v
        fc = fs * np.conj(nrm)  # f_n + i f_t
        mu = self.pusher_friction
        stick = (fc.real > 0) & (np.abs(fc.imag) <= mu * fc.real)
        fe = nrm * (1.0 + 1j * mu * np.sign(fc.imag))  # the cone edge that opposes the slip
        ven = 1.0 + (nrm * wc).real * (fe * wc).real / c2  # n . (J A J^T) f_e
        slide = ~stick & (ven > 1e-12)
        f = np.where(slide, fe * (vc.real / np.where(slide, ven, 1.0)), fs)
        f = f * touching
        om = (f * wc).real / c2
        # COM twist -> centroid twist (the centroid sits at -com from the COM)
        return f - 1j * om * self._com, om


def _exp_compose(z, rot, gamma, nu, om, h):
    """Pose (z, rot, gamma) composed with exp(h (nu, om)), the body twist nu (complex, m/m),
    om (rad/m) over the length h (m): exp gives the body displacement h nu e^(iw/2) sinc(w/2)."""
    w = om * h
    half = np.exp(0.5j * w)
    small = np.abs(w) < 1e-6
    sinc = np.where(small, 1.0 - w * w / 24.0, 2.0 * half.imag / (w + small))  # sin(w/2) / (w/2)
    local = (h * nu) * half * sinc
    return z + rot * local, rot * half * half, gamma + w


def _exp_compose_one(z, rot, gamma, nu, om, h):
    """:func:`_exp_compose` in Python numbers."""
    w = om * h
    half = cmath.exp(0.5j * w)
    sinc = 1.0 - w * w / 24.0 if abs(w) < 1e-6 else 2.0 * half.imag / w
    return z + rot * ((h * nu) * half * sinc), rot * half * half, gamma + w


# --- fitting ---------------------------------------------------------------------------
_LOSSES = ("linear", "soft_l1", "huber", "cauchy", "arctan")
_BOUNDS = {"ls_scale": (0.05, 20.0), "pusher_friction": (0.0, MAX_PUSHER_FRICTION)}
_X_SCALE = {"ls_scale": 1.0, "pusher_friction": 0.3}


def _param_indices(fit) -> list[int]:
    if isinstance(fit, str):
        fit = (fit,)
    try:
        names = list(fit)
    except TypeError:
        raise InvalidArgumentType("fit must be a sequence of parameter names") from None
    idx: list[int] = []
    for name in names:
        if name == "com":
            add = [2, 3]
        elif name in PARAM_NAMES:
            add = [PARAM_NAMES.index(name)]
        else:
            raise InvalidArgument(f"fit names ls_scale, pusher_friction, com, com_x or com_y, got {name!r:.40}")
        idx += [i for i in add if i not in idx]
    if not idx:
        raise InvalidArgument("fit names no parameter")
    return sorted(idx)


def _clamp_inside(contour: Contour, centre: np.ndarray, com: np.ndarray, margin: float) -> np.ndarray:
    """com, or where the segment from ``centre`` (inside) to it leaves the contour shrunk by
    ``margin`` (m), when com lies outside that."""
    if contour.contains(com[None], margin)[0]:
        return com
    lo, hi = 0.0, 1.0  # bisection on the segment (convex: inside up to one crossing)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if contour.contains((centre + mid * (com - centre))[None], margin)[0]:
            lo = mid
        else:
            hi = mid
    return centre + lo * (com - centre)


def fit_physics(contour, features, targets, *, init=None, fit=("ls_scale", "pusher_friction", "com"),
                prior=None, prior_sigma=None, eta: float = 0.5, pusher_radius: float = 0.01, steps=None,
                noise: float = 0.003, loss: str = "linear", max_nfev: int = 100):
    """Fit the model's parameters to observed pushes by (regularised) least squares.

    Args:
        contour: the footprint (Contour), or an ObjectSpec (its contour; its COM as the init COM).
        features: (N, 5) pushes; targets: (N, 3) observed displacements (object frame).
        init: starting [ls_scale, pusher_friction, com_x, com_y], or a QuasiStaticModel; the
            parameters not fitted keep their init values. Default [1, 0.3, spec COM or (0, 0)].
        fit: names among ls_scale, pusher_friction, com (both), com_x, com_y.
        prior, prior_sigma: Gaussian prior on the fitted parameters, each [ls_scale,
            pusher_friction, com_x, com_y] (sigma may be one number for all); a prior_sigma
            without a prior centres it on ``init``. Adds residuals (param - prior) / sigma.
        eta: meters per radian in the data residuals [e_x, e_y, eta * wrap(e_gamma)].
        noise: the data residuals' scale (m): they enter as residual / noise, which sets the
            balance against the prior (and the robust loss's knee at one ``noise``).
        loss: scipy least_squares loss ("linear", "soft_l1", "huber", "cauchy", "arctan").
        steps: integration substeps (default DEFAULT_STEPS).
    Returns:
        (model, info): the fitted QuasiStaticModel and a dict: params (by name), c (m), cost
        (final 0.5 * sum of squared scaled residuals), n_samples, nfev, success, message,
        translation_error_m and angle_error_rad (means over the samples; None without
        samples), seconds. JSON-able.

    ls_scale is bounded to [0.05, 20], pusher_friction to [0, 5], the COM to the contour
    shrunk by 2 % of its size (a COM proposed outside it is clamped inside).
    """
    from scipy.optimize import least_squares

    t0 = time.perf_counter()
    com0 = (0.0, 0.0)
    if isinstance(contour, ObjectSpec):
        com0 = contour.com_offset
        contour = contour.contour
    if not isinstance(contour, Contour):
        raise InvalidArgumentType(f"contour must be a Contour or ObjectSpec, got {type(contour).__name__}")
    f = push_features(features)
    try:
        y = np.asarray(targets, dtype=float)
    except (TypeError, ValueError):
        raise InvalidArgumentType("targets must be an (N, 3) array of numbers") from None
    if y.shape != (len(f), 3):
        raise InvalidArgument(f"targets must have shape ({len(f)}, 3) to match the features, got {y.shape}")
    if not np.isfinite(y).all():
        raise InvalidArgument("targets hold NaN or infinite values")
    if len(f) == 0 and prior is None and prior_sigma is None:
        raise InvalidArgument("fit_physics needs at least one sample or a prior")
    eta = number(eta, "eta", 0.0, 100.0)
    max_nfev = integer(max_nfev, "max_nfev", 1, 100000)
    if loss not in _LOSSES:
        raise InvalidArgument(f"loss must be one of {', '.join(_LOSSES)}, got {loss!r:.30}")
    noise = number(noise, "noise", 0.0, 1.0, low_open=True, unit="m")
    steps = DEFAULT_STEPS if steps is None else steps
    if isinstance(init, QuasiStaticModel):
        x0 = init.params
    elif init is None:
        x0 = np.array([1.0, 0.3, com0[0], com0[1]])
    else:
        x0 = np.asarray(init, dtype=float)
        if x0.shape != (4,) or not np.isfinite(x0).all():
            raise InvalidArgument("init must be [ls_scale, pusher_friction, com_x, com_y] (finite)")
    idx = _param_indices(fit)
    base = QuasiStaticModel(contour, ls_scale=x0[0], pusher_friction=x0[1], com=x0[2:],
                            pusher_radius=pusher_radius, steps=steps)
    size = math.sqrt(contour.area)
    margin = 0.02 * size
    lo_xy, hi_xy = contour.vertices.min(axis=0) + margin, contour.vertices.max(axis=0) - margin
    bounds_all = [_BOUNDS["ls_scale"], _BOUNDS["pusher_friction"], (lo_xy[0], hi_xy[0]), (lo_xy[1], hi_xy[1])]
    x_scale_all = [_X_SCALE["ls_scale"], _X_SCALE["pusher_friction"], 0.1 * size, 0.1 * size]

    if prior_sigma is not None:
        sig = np.broadcast_to(np.asarray(prior_sigma, dtype=float), (4,)).copy()
        if not (np.isfinite(sig).all() and np.all(sig > 0)):
            raise InvalidArgument("prior_sigma must be positive finite numbers")
        mu0 = x0 if prior is None else np.asarray(prior, dtype=float)
        if mu0.shape != (4,) or not np.isfinite(mu0).all():
            raise InvalidArgument("prior must be [ls_scale, pusher_friction, com_x, com_y] (finite)")
    elif prior is not None:
        raise InvalidArgument("a prior needs prior_sigma")
    else:
        sig = mu0 = None

    def full(x):
        p = x0.copy()
        p[idx] = x
        p[2:] = _clamp_inside(contour, base._quad.centroid, p[2:], margin)
        return p

    w = np.array([1.0, 1.0, eta]) / noise

    def residuals(x):
        p = full(x)
        m = base.with_params(p)
        e = m.predict(f) - y
        e[:, 2] = se2.wrap_angle(e[:, 2])
        r = (e * w).ravel()
        if sig is not None:
            r = np.concatenate([r, (p[idx] - mu0[idx]) / sig[idx]])
        return r

    lo = np.array([bounds_all[i][0] for i in idx])
    hi = np.array([bounds_all[i][1] for i in idx])
    start = np.clip(x0[idx], lo, hi)
    res = least_squares(residuals, start, bounds=(lo, hi), x_scale=np.array([x_scale_all[i] for i in idx]),
                        loss=loss, f_scale=1.0, max_nfev=max_nfev, diff_step=1e-6, method="trf",
                        ftol=1e-6, xtol=1e-6, gtol=1e-8)
    model = base.with_params(full(res.x))
    if len(f):
        e = model.predict(f) - y
        trans = float(np.mean(np.hypot(e[:, 0], e[:, 1])))
        ang = float(np.mean(np.abs(se2.wrap_angle(e[:, 2]))))
    else:
        trans = ang = None
    info = {"params": dict(zip(PARAM_NAMES, map(float, model.params))), "c": model.c, "cost": float(res.cost),
            "n_samples": len(f), "nfev": int(res.nfev), "success": bool(res.success), "message": str(res.message),
            "translation_error_m": trans, "angle_error_rad": ang, "seconds": time.perf_counter() - t0}
    return model, info
