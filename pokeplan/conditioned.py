"""A forward model conditioned on the object's centre of mass, and its estimate from executed pushes.

A model trained on one object predicts pushes of that object; the same box with its centre of
mass elsewhere (a weight inside, a real object nobody weighed) is, to the model, another object.
A :class:`ConditionedModel` is one network with two more inputs, the centre of mass (x, y in m,
object frame, from the footprint's centre, as ``ObjectSpec.com_offset``), trained in simulation
on the object with its centre moved over a range (``experiments/train_com_model.py``,
:func:`fit_conditioned`). Min-max normalisation covers the two new inputs like the others.

At a fixed centre it *is* an ordinary network of the five push features: the centre's two
inputs fold into the first layer's bias, so :class:`ConditionedModel` is a
:class:`pokeplan.model.ForwardModel` at the centre it currently assumes (``com``; the training
object's own centre unless told), planning with it costs what planning with any network costs,
and :meth:`ConditionedModel.at` gives the same network at another centre.

:func:`com_posterior` estimates the centre from executed pushes (features F (n, 5), observed
displacements Y (n, 3), object frame before the push, m and rad): a uniform prior over the
trained range, and independent Gaussian errors per component, evaluated on a grid over the range.
Their standard deviations are the file's noise model (:meth:`ConditionedModel.push_noise`): a
line in the push distance fitted to the validation split's errors (a 2 cm push errs by about 2 mm,
a 7 cm push by 6 mm), times a scale per component fitted on the pushes of planned runs
(``experiments/com_noise.py``; 1.20-1.36 for box_com). Older files without one use the mean
held-out errors (for a Gaussian, the mean absolute error of one component is sigma * sqrt(2 / pi),
the mean length of a 2-D error sigma * sqrt(pi / 2)). It returns the posterior mean and covariance; the online adaptation
(:mod:`pokeplan.adapt`, method ``latent``) plans with the network at the posterior mean. One
push constrains the centre mostly across its line of push, so the mean moves only as far as
the pushes so far say, instead of jumping to one point of a ridge.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from dataclasses import dataclass, field

import numpy as np

from . import se2
from .errors import InvalidArgument, InvalidArgumentType
from .model import (FORMAT_VERSION, ForwardModel, Metrics, ModelConfig, ModelError, _as_float_arrays, _train_network,
                    check_training_data, data_hash, encode_features, network_parts, split_indices, write_model_file)
from .validate import integer, point, seed as validate_seed

__all__ = ["ConditionedModel", "ConditionedFit", "fit_conditioned", "fit_noise_model", "noise_model_of", "com_posterior"]

LATENT = ("com_x", "com_y")
GRID = 41  # points per axis of the posterior grid


class ConditionedModel(ForwardModel):
    """A network of the push features and the centre of mass, at the centre ``com`` it assumes.

    Attributes (beyond :class:`pokeplan.model.ForwardModel`'s, which describe the network at ``com``):
        full_weights: the layers of the whole network, its first layer taking 8 inputs (the 6
            encoded push features, then com_x and com_y).
        full_in_low, full_in_high: (8,) min-max bounds of those inputs.
        com_range: (2, 2) ``[[x_low, x_high], [y_low, y_high]]`` (m), the centres it was trained on.
        com: (2,) the centre of mass this copy assumes (m, object frame).
        com_cov: (2, 2) how uncertain that centre is (m^2): by default the covariance of a uniform
            distribution over ``com_range``; the online estimate sets its posterior's. It gives
            :meth:`predict_with_uncertainty` its spread, so ``--risk`` plans prefer pushes whose
            outcome the unknown centre changes least.
    """

    kind = "conditioned"
    has_spread = True  # the spread the centre's covariance causes

    def __init__(self, full_weights, in_low, in_high, out_mean, out_scale, config: ModelConfig, meta: dict,
                 com_range, com=None, com_cov=None):
        self.full_weights = [(np.asarray(w, np.float32), np.asarray(b, np.float32)) for w, b in full_weights]
        self.full_in_low = np.asarray(in_low, float)
        self.full_in_high = np.asarray(in_high, float)
        self.com_range = np.asarray(com_range, float)
        self._check_full(config)
        if com is None:
            own = (meta.get("object") or {}).get("com_offset", (0.0, 0.0))
            com = np.clip(np.asarray(own, float), self.com_range[:, 0], self.com_range[:, 1])
        self.com = self._checked_com(com)
        if com_cov is None:  # uniform over the trained range
            com_cov = np.diag((self.com_range[:, 1] - self.com_range[:, 0]) ** 2 / 12.0)
        self.com_cov = _checked_cov(com_cov)
        _check_noise_model(meta.get("noise_model"))
        w0, b0 = self.full_weights[0]
        u = 2.0 * (self.com - self.full_in_low[6:]) / self._span()[6:] - 1.0
        folded = (w0[:, :6], (b0.astype(float) + w0[:, 6:].astype(float) @ u).astype(np.float32))
        super().__init__([folded, *self.full_weights[1:]], self.full_in_low[:6], self.full_in_high[:6], out_mean,
                         out_scale, config, meta)

    def _check_full(self, config: ModelConfig):
        """Raise ModelError unless the whole network chains 8 -> hidden... -> 3, its input bounds are
        ordered and finite, and com_range lies within the bounds of the centre's inputs."""
        widths = [8, *config.hidden, 3]
        if len(self.full_weights) != len(widths) - 1:
            raise ModelError(f"the conditioned model has {len(self.full_weights)} layers, its config says "
                             f"{len(widths) - 1}")
        for i, (w, b) in enumerate(self.full_weights):
            if w.shape != (widths[i + 1], widths[i]) or b.shape != (widths[i + 1],):
                raise ModelError(f"conditioned layer {i} has weights {w.shape} and bias {b.shape}, expected "
                                 f"{(widths[i + 1], widths[i])} and {(widths[i + 1],)} (8 inputs: the push, then the "
                                 "centre of mass)")
        lo, hi, r = self.full_in_low, self.full_in_high, self.com_range
        if lo.shape != (8,) or hi.shape != (8,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))) \
                or np.any(hi < lo):
            raise ModelError("a conditioned model's input bounds must be 8 finite values, high above low")
        if r.shape != (2, 2) or not np.all(np.isfinite(r)) or np.any(r[:, 1] < r[:, 0]) \
                or np.any(r[:, 0] < lo[6:] - 1e-9) or np.any(r[:, 1] > hi[6:] + 1e-9):
            raise ModelError("a conditioned model's com_range must be [[x_low, x_high], [y_low, y_high]] (m) within "
                             "the bounds of its centre-of-mass inputs")

    def _span(self):
        s = self.full_in_high - self.full_in_low
        return np.where(s > 1e-12, s, 1.0)  # the rule of ForwardModel's normalisation

    def _checked_com(self, com) -> np.ndarray:
        c = point(com, "com")
        lo, hi = self.com_range[:, 0] - 1e-6, self.com_range[:, 1] + 1e-6
        if np.any(c < lo) or np.any(c > hi):
            r = self.com_range
            raise InvalidArgument(f"the centre of mass ({c[0]:.4f}, {c[1]:.4f}) m is outside the range the model was "
                                  f"trained on (x {r[0, 0]:.4f}..{r[0, 1]:.4f}, y {r[1, 0]:.4f}..{r[1, 1]:.4f} m)")
        return c

    def at(self, com, cov=None) -> "ConditionedModel":
        """The same network assuming the centre of mass ``com`` (x, y in m, object frame), known to
        covariance ``cov`` (2, 2) (m^2; None: exactly, a zero covariance; the constructor's None is
        the uniform prior instead). This model is unchanged, and so is the metadata's object
        description (its ``com_offset`` stays the training object's)."""
        return ConditionedModel(self.full_weights, self.full_in_low, self.full_in_high, self.out_mean,
                                self.out_scale, self.config, self.meta, self.com_range, com,
                                np.zeros((2, 2)) if cov is None else cov)

    def with_output_correction(self, dw, db, meta: dict | None = None):
        raise InvalidArgument("a conditioned model adapts its centre of mass (method 'latent'), not its output layer")

    def predict_with_uncertainty(self, features) -> tuple[np.ndarray, np.ndarray]:
        """(mean (N, 3), spread (N, 3)): the prediction at ``com`` and its first-order std under the
        centre's covariance ``com_cov``: half the change between the centre moved by minus and plus
        one std along each of the covariance's two principal axes, added in quadrature."""
        mean = self.predict(features)
        vals, vecs = np.linalg.eigh(self.com_cov)
        steps = (vecs * np.sqrt(np.clip(vals, 0.0, None))).T  # (2, 2): one row per principal axis
        if not np.any(steps):
            return mean, np.zeros_like(mean)
        moved = self.predict_grid(features, np.concatenate([self.com + steps, self.com - steps]))  # (4, N, 3)
        d = 0.5 * (moved[:2] - moved[2:])
        d[..., 2] = 0.5 * se2.wrap_angle(moved[:2, :, 2] - moved[2:, :, 2])
        return mean, np.sqrt(np.sum(d ** 2, axis=0))

    def describe(self) -> str:
        return (f"conditioned: network {'x'.join(map(str, self.config.hidden))} {self.config.activation} of the "
                f"push and the centre of mass, at ({self.com[0]:+.4f}, {self.com[1]:+.4f}) m")

    def predict_grid(self, features, coms) -> np.ndarray:
        """Displacements (G, N, 3) of the pushes ``features`` (N, 5) for each centre of ``coms`` (G, 2) (m)."""
        from .validate import push_features

        f = push_features(features)
        c = _coms(coms)
        lo, span = self.full_in_low, self._span()
        u_push = 2.0 * (encode_features(f) - lo[:6]) / span[:6] - 1.0  # (N, 6)
        u_com = 2.0 * (c - lo[6:]) / span[6:] - 1.0  # (G, 2)
        w0, b0 = (a.astype(float) for a in self.full_weights[0])
        return self._after_first((u_push @ w0[:, :6].T)[None] + (u_com @ w0[:, 6:].T + b0)[:, None])  # (G, N, H)

    def predict_at(self, features, coms) -> np.ndarray:
        """Displacements (N, 3) of the pushes ``features`` (N, 5), push k at the centre ``coms[k]`` (N, 2) (m)."""
        from .validate import push_features

        f = push_features(features)
        c = _coms(coms)
        if len(c) != len(f):
            raise InvalidArgument(f"coms must have one row per push, got {len(c)} for {len(f)}")
        x = np.column_stack([encode_features(f), c])
        w0, b0 = (a.astype(float) for a in self.full_weights[0])
        return self._after_first((2.0 * (x - self.full_in_low) / self._span() - 1.0) @ w0.T + b0)

    def _after_first(self, h) -> np.ndarray:
        """The rest of the whole network (float64) from the first layer's pre-activations."""
        h = self._act(h)
        rest = self.full_weights[1:]
        for i, (w, b) in enumerate(rest):
            h = h @ w.astype(float).T + b.astype(float)
            if i < len(rest) - 1:
                h = self._act(h)
        return h * self.out_scale + self.out_mean

    def push_noise(self, features) -> np.ndarray:
        """(n, 3) standard deviations (m, m, rad) of the error of each executed push of ``features``
        (n, 5). With the file's noise model (``meta["noise_model"]``, :func:`fit_noise_model`):
        ``planned_scale * (intercept + slope_per_m * d)`` per component, d the push distance (m);
        without one (an older file), :meth:`noise` for every push."""
        from .validate import push_features

        f = push_features(features)
        nm = self.meta.get("noise_model")
        if nm is None:
            return np.tile(self.noise(), (len(f), 1))
        line = np.asarray(nm["intercept"], float) + f[:, 4:5] * np.asarray(nm["slope_per_m"], float)
        return line * np.asarray(nm.get("planned_scale", (1.0, 1.0, 1.0)), float)

    def noise(self) -> np.ndarray:
        """(3,) standard deviations (m, m, rad) of one push's error, from the held-out mean errors."""
        m = self.meta.get("test_metrics") or {}
        t, a = m.get("translation_error_m"), m.get("angle_error_rad")
        if not (isinstance(t, (int, float)) and isinstance(a, (int, float)) and t > 0 and a > 0):
            raise ModelError("the conditioned model has no held-out errors (test_metrics) to set its noise from")
        s_t = t / math.sqrt(math.pi / 2)  # mean length of a 2-D Gaussian error is sigma * sqrt(pi / 2)
        s_a = a * math.sqrt(math.pi / 2)  # mean |error| of a 1-D Gaussian is sigma * sqrt(2 / pi)
        return np.array([s_t, s_t, s_a])

    # --- files -----------------------------------------------------------------------------------
    def tensors(self, prefix: str = "") -> dict[str, np.ndarray]:
        """The arrays of the whole network (8 inputs) and its range, names prefixed by ``prefix``."""
        tensors = {}
        for i, (w, b) in enumerate(self.full_weights):
            tensors[f"{prefix}layer{i}.weight"] = np.ascontiguousarray(w)
            tensors[f"{prefix}layer{i}.bias"] = np.ascontiguousarray(b)
        tensors[prefix + "in_low"], tensors[prefix + "in_high"] = self.full_in_low, self.full_in_high
        tensors[prefix + "out_mean"], tensors[prefix + "out_scale"] = self.out_mean, self.out_scale
        tensors[prefix + "com_range"] = self.com_range  # the float64 arrays stay float64, the layers float32
        return tensors

    def save(self, path, inputs=()) -> Path:
        """Write the whole network (8 inputs), its range and the centre it assumes, atomically."""
        meta = dict(self.meta, format_version=FORMAT_VERSION, kind=self.kind, config=self.config.to_dict(),
                    layers=len(self.full_weights), latent=list(LATENT), com=[float(v) for v in self.com],
                    com_cov=self.com_cov.tolist())
        return write_model_file(path, self.tensors(), meta, inputs)

    @classmethod
    def from_parts(cls, tensors: dict, meta: dict) -> "ConditionedModel":
        """A conditioned model from a file's tensors and metadata (``config``, ``layers``, ``com``, ``com_cov``)."""
        config, weights, rest = network_parts(tensors, meta, own_keys=("com", "com_cov", "latent"))
        return cls(weights, tensors["in_low"], tensors["in_high"], tensors["out_mean"], tensors["out_scale"], config,
                   rest, tensors["com_range"], meta.get("com"), meta.get("com_cov"))


def _check_noise_model(nm) -> None:
    """Raise ModelError unless ``nm`` is None or a noise model of :func:`fit_noise_model`."""
    if nm is None:
        return
    try:
        parts = [np.asarray(nm[k], float) for k in ("intercept", "slope_per_m")]
        parts.append(np.asarray(nm.get("planned_scale", (1.0, 1.0, 1.0)), float))
    except (AttributeError, KeyError, TypeError, ValueError):
        raise ModelError("a conditioned model's noise_model must have three numbers 'intercept' and "
                         "'slope_per_m' (and optionally 'planned_scale')") from None
    a, b, c = parts
    if any(v.shape != (3,) or not np.all(np.isfinite(v)) for v in parts) or np.any(a <= 0) or np.any(b < 0) \
            or np.any(c <= 0):
        raise ModelError("a conditioned model's noise_model must have three positive intercepts, three "
                         "non-negative slopes and three positive planned scales")


def noise_model_of(model: "ConditionedModel", features, coms, targets) -> dict:
    """:func:`fit_noise_model` of ``model``'s errors on held-out pushes ``features`` (n, 5) made at the
    centres ``coms`` (n, 2) (m) with displacements ``targets`` (n, 3) (m, rad, object frame)."""
    e = model.predict_at(features, coms) - targets
    e[:, 2] = se2.wrap_angle(e[:, 2])
    return fit_noise_model(e, np.asarray(features)[:, 4])


def fit_noise_model(errors, distances) -> dict:
    """The noise model of held-out pushes: per component (x, y in m, angle in rad), the standard
    deviation sigma(d) = intercept + slope * d of the error as a line in the push distance d (m),
    fitted to the absolute errors by non-negative least squares (a Gaussian's mean absolute value is
    sigma * sqrt(2 / pi)). ``errors`` (n, 3) are predicted minus observed displacements (the
    angle wrapped), ``distances`` (n,). A push's error grows with how far it pushes (about 2 mm
    at 2 cm, 6 mm at 7 cm for box_com), so a constant noise overweights long pushes and
    underweights short ones."""
    from scipy.optimize import nnls

    e = np.abs(np.asarray(errors, float))
    d = np.asarray(distances, float).reshape(-1)
    if e.ndim != 2 or e.shape[1] != 3 or len(e) != len(d) or len(d) < 10 or np.ptp(d) <= 0:
        raise InvalidArgument("fit_noise_model needs at least 10 errors (n, 3) with their push distances (n,), "
                              "not all the same")
    a = np.column_stack([np.ones_like(d), d])
    coef = np.array([nnls(a, e[:, j])[0] for j in range(3)]) * math.sqrt(math.pi / 2)  # (3, 2)
    # a line through 0 would call a zero-length push exact: at least a tenth of the component's mean sigma
    intercept = np.maximum(coef[:, 0], 0.1 * math.sqrt(math.pi / 2) * np.mean(e, axis=0) + 1e-9)
    return {"intercept": [float(v) for v in intercept], "slope_per_m": [float(v) for v in coef[:, 1]],
            "pushes": int(len(d))}


def _coms(coms) -> np.ndarray:
    try:
        c = np.asarray(coms, float)
    except (TypeError, ValueError):
        raise InvalidArgumentType("centres of mass must be numbers (x, y in m)") from None
    if c.size % 2 or not np.all(np.isfinite(c)):
        raise InvalidArgument(f"centres of mass must be finite pairs (x, y in m), got shape {c.shape}")
    return c.reshape(-1, 2)


def _checked_cov(cov) -> np.ndarray:
    try:
        c = np.asarray(cov, float)
    except (TypeError, ValueError):
        raise InvalidArgumentType("com_cov must be a 2 x 2 covariance (m^2)") from None
    if c.shape != (2, 2) or not np.all(np.isfinite(c)) or not np.allclose(c, c.T, atol=1e-12) \
            or np.any(np.linalg.eigvalsh(0.5 * (c + c.T)) < -1e-12):
        raise InvalidArgument("com_cov must be a finite, symmetric, positive semi-definite 2 x 2 covariance (m^2)")
    return 0.5 * (c + c.T)


@dataclass
class ConditionedFit:
    """A trained conditioned model, its curves and its held-out metrics (test split of all centres)."""

    model: ConditionedModel
    train_loss: list[float]
    val_loss: list[float]
    best_epoch: int
    best_validation_loss: float
    test: Metrics
    seconds: float
    test_indices: np.ndarray = field(repr=False)


def fit_conditioned(features, coms, targets, config: ModelConfig | None = None, seed: int = 0,
                    object_spec: dict | None = None, progress=None) -> ConditionedFit:
    """Train a :class:`ConditionedModel` on pushes of one footprint explored with its centre of
    mass at ``coms`` (N, 2) (m, object frame; one row per push), features (N, 5), displacements
    (N, 3). The split (70/15/15 by ``seed``), Adam, the SE(2) loss and early stopping are those of
    :func:`pokeplan.model.fit`; the trained range of centres is the range of the training split's
    ``coms``, and the model assumes its object's own centre (clipped to that range) until told."""
    config = config or ModelConfig()
    if not isinstance(config, ModelConfig):
        raise InvalidArgumentType(f"config must be a ModelConfig, got {type(config).__name__}")
    config.check_trainable()
    seed = validate_seed(seed)
    features, coms, targets = _as_float_arrays(features, coms, targets)
    check_training_data(features, targets)
    if coms.shape != (len(features), 2) or not np.all(np.isfinite(coms)):
        raise InvalidArgument(f"coms must be finite numbers of shape ({len(features)}, 2), got {coms.shape}")
    integer(len(np.unique(coms, axis=0)), "distinct centres of mass", 2, 10 ** 9)
    import torch

    t0 = time.perf_counter()
    tr, va, te = split_indices(len(features), seed)
    x = np.column_stack([encode_features(features), coms])
    lo, hi = x[tr].min(axis=0), x[tr].max(axis=0)
    span = np.where(hi - lo > 1e-12, hi - lo, 1.0)
    xn = 2.0 * (x - lo) / span - 1.0
    mean, scale = targets[tr].mean(axis=0), targets[tr].std(axis=0)
    scale = np.where(scale > 1e-12, scale, 1.0)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        weights, c_tr, c_va, best_epoch, best = _train_network(xn[tr], targets[tr], xn[va], targets[va], mean, scale,
                                                               config, seed, progress)
    finally:
        torch.set_num_threads(threads)
    meta = {"object": object_spec or {}, "data_hash": data_hash(np.column_stack([features, coms]), targets),
            "num_samples": int(len(features)), "num_centres": int(len(np.unique(coms, axis=0))),
            "split": {"seed": seed, "train": len(tr), "validation": len(va), "test": len(te)},
            "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "best_epoch": best_epoch,
            "best_validation_loss": best}
    com_range = np.column_stack([lo[6:], hi[6:]])
    model = ConditionedModel(weights, lo, hi, mean, scale, config, meta, com_range)
    test = Metrics.of(model.predict_at(features[te], coms[te]), targets[te], config.eta)
    model.meta["test_metrics"] = test.to_dict()
    try:  # on the validation split; without enough of it the model keeps the mean held-out noise
        model.meta["noise_model"] = noise_model_of(model, features[va], coms[va], targets[va])
    except InvalidArgument:
        pass
    return ConditionedFit(model, c_tr, c_va, best_epoch, best, test, time.perf_counter() - t0, te)


def com_posterior(model: ConditionedModel, features, observed, noise=None, grid: int = GRID):
    """Posterior mean (2,) and covariance (2, 2) of the centre of mass (m, object frame) given
    executed pushes ``features`` (n, 5) and their observed displacements ``observed`` (n, 3);
    uniform prior over ``model.com_range``, independent Gaussian errors of std ``noise`` (3,)
    (m, m, rad; default :meth:`ConditionedModel.push_noise`, each push's own), on a ``grid`` x
    ``grid`` lattice."""
    if not isinstance(model, ConditionedModel):
        raise InvalidArgumentType(f"com_posterior needs a ConditionedModel, got {type(model).__name__}")
    grid = integer(grid, "grid", 3, 201)
    r = model.com_range
    gx, gy = np.meshgrid(np.linspace(r[0, 0], r[0, 1], grid), np.linspace(r[1, 0], r[1, 1], grid), indexing="ij")
    coms = np.column_stack([gx.ravel(), gy.ravel()])
    from .validate import push_features

    F = push_features(features)
    try:
        Y = np.asarray(observed, float)
    except (TypeError, ValueError):
        raise InvalidArgumentType("observed must be an (n, 3) array of displacements") from None
    if Y.shape != (len(F), 3) or not np.all(np.isfinite(Y)):
        raise InvalidArgument(f"observed must be finite displacements (n, 3), one per push: got shape {Y.shape} "
                              f"for {len(F)} pushes")
    if len(F) == 0:
        w = np.full(len(coms), 1.0 / len(coms))
    else:
        if noise is None:
            sigma = model.push_noise(F)  # (n, 3)
        else:
            sigma = np.asarray(noise, float).reshape(-1)
            if sigma.shape != (3,) or not np.all(np.isfinite(sigma)) or np.any(sigma <= 0):
                raise InvalidArgument("noise must be three positive standard deviations (m, m, rad)")
        e = model.predict_grid(F, coms) - Y[None]  # (G, n, 3)
        e[..., 2] = se2.wrap_angle(e[..., 2])
        log_lik = -0.5 * np.sum((e / sigma) ** 2, axis=(1, 2))
        w = np.exp(log_lik - log_lik.max())
        w /= w.sum()
    mean = w @ coms
    d = coms - mean
    h = (r[:, 1] - r[:, 0]) / (grid - 1)  # the lattice's spacing: a posterior narrower than it keeps its width
    cov = (w[:, None] * d).T @ d + np.diag(h ** 2 / 12.0)
    return mean, cov

