"""Online adaptation: the pushes a run executes update its forward model for the rest of the run.

A model trained on one object is often used on a slightly different one: the
same box with its centre of mass elsewhere, a real object nobody weighed. Then
every push lands away from the plan and the executor replans after most
pushes. :class:`OnlineAdapter` keeps the last ``window`` executed pushes with
their observed displacements and returns a corrected copy of the model after
each one (the model it started from is never changed, and nothing is written
to a file):

- ``physics``: explain the observed errors by a change of the quasi-static
  model's parameters (limit-surface scale, pusher friction, centre of mass;
  :mod:`pokeplan.physics`). The physics model of the start model is its prior
  (``physics`` and ``residual`` kinds) or, for networks, a physics model fitted
  once to the network's own predictions (cached per model). With the Jacobian
  ``J`` of the physics prediction with respect to the parameters at the
  executed pushes, a few Gauss-Newton steps (relinearised at each, from the
  last push's estimate) minimise ``sum |e|_W^2 + |theta - theta0|_P^2`` with
  ``e`` the predicted minus observed displacement, ``W`` the inverse squared
  observation ``noise`` and ``P`` the inverse squared ``prior_sigma``. The correction ``physics(theta + dtheta) -
  physics(theta)`` is then distilled into the networks' output layer by ridge
  regression on a fixed set of synthetic pushes, so planning costs what it cost
  before (a physics-only model gets the new parameters). A wrong centre of mass
  is a global change of a few parameters, so a handful of pushes corrects the
  prediction of every push, not only of pushes like those executed.
- ``last_layer``: a Bayesian linear correction of the output layer alone, i.e.
  Gaussian-process regression of the observed errors with the linear kernel of
  the last hidden layer's activations (prior std ``correction_scale``, noise
  ``noise``); it corrects pushes similar, in the network's own features, to
  those executed.
- ``latent``: for a model conditioned on the centre of mass (:mod:`pokeplan.conditioned`,
  trained in simulation with the centre moved over a range): the posterior mean of the centre
  given the window's pushes (uniform prior over the trained range, the model's own noise model,
  :meth:`pokeplan.conditioned.ConditionedModel.push_noise`), and the same network at that centre. Planning costs what it cost.
- ``auto`` (the default): ``latent`` for a conditioned model; for the others ``physics``
  beside the start model, weighed by how well each explained the run's pushes: the sum of
  negative log densities of each push's observed displacement, each push predicted before it is
  learned from (out of sample). The start model predicts a Gaussian with the observation
  ``noise``; the correction the same noise plus its parameters' posterior covariance (the
  Gauss-Newton normal matrix's inverse) propagated through the physics model's Jacobian at the
  push. For a linear Gaussian model this sum is minus the log marginal likelihood (evidence) of
  the pushes, so the two sums give the posterior probability ``weight`` that the physics parameters
  moved rather than the start model being right (even prior odds), and the run plans with the
  start model plus ``weight`` times the correction (Bayesian model averaging of the two
  predictions: the output-layer correction of a network is linear in the change, so this costs
  nothing at planning; a physics-only model moves its parameters that fraction of the way, the
  same to first order). The scores sum every push the adapter was given (a memory's replayed
  ones too), the estimate uses the last ``window``. A first
  push the start model predicted within its noise speaks for it; a push far off speaks for the
  correction, whose uncertain parameters predict a wider distribution; pushes learned from later
  weigh by what the correction then knows. An adaptation that does not help (a footprint the
  few physics parameters cannot explain) loses its weight. Until 2026-12-17 ``auto`` chose one of
  the two by the sum of their one-step SE(2) errors, which charged the correction in full for the
  errors of its first, unsure pushes (``experiments/results/bench_bma_seed14_pairs.json``: what the
  change did); a tie after the
  first push went to the correction (``experiments/results/bench_auto_tie_before.json`` against
  ``bench_auto_tie_after.json``). ``last_layer`` used to be a third candidate; after two
  pushes with large errors it shifted every predicted rotation (its linear kernel of
  ReLU activations correlates nearly all pushes), won the one-step comparison by a
  hair, and the planner then found no plan in its time limit
  (``experiments/results/adapt_slow_replans.json``); without it the runs of wrong
  centres of mass need fewer pushes and replans (``bench_track_physics.json``,
  ``bench_auto_physics.json``). It stays available by name.

Displacements are in the object frame before the push (m, rad), as the models
predict them. :meth:`OnlineAdapter.replay` learns from pushes of earlier runs
(an object's memory, :mod:`pokeplan.memory`) before a run's first plan.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

from . import se2
from .errors import InvalidArgument, InvalidArgumentType
from .physics import PARAM_NAMES as PARAMS  # (ls_scale, pusher_friction, com_x, com_y)
from .validate import integer, number, point

__all__ = ["AdaptOptions", "OnlineAdapter", "ADAPT_METHODS", "with_centre_of_mass"]

ADAPT_METHODS = ("auto", "physics", "last_layer", "latent")


@dataclass(frozen=True)
class AdaptOptions:
    """How a run adapts its model.

    method: one of ``ADAPT_METHODS``. window: the most recent pushes used.
    prior_sigma: std of the physics parameters' prior around the trained values
    (limit-surface scale, pusher friction, centre of mass x and y in m).
    correction_scale, noise: (m, rad) prior std of the last-layer correction and
    the observation noise of a displacement (``latent`` takes its noise from the
    conditioned model's own noise model instead). The noise is not the sensor's: it is what
    is left of a planned push's error once the centre of mass is known, (7 mm, 0.09 rad)
    (``experiments/adapt_replay.py``'s oracle), the part of an error no change of the physics
    parameters explains. With (3 mm, 0.03 rad), the default until 2026-12-17, the first
    pushes' estimates overshot: on 200 fresh queries (seed 12) the larger noise lowered the
    replans of every off-centre box by 11-18 % (2.4-3.4 standard errors), the pushes by
    0.01-0.07 (within one), and left box_uniform as it was
    (``experiments/results/bench_noise7_seed12_pairs.json``). ``last_layer`` (no candidate of
    ``auto``) uses the same noise.
    """

    method: str = "auto"
    window: int = 30
    prior_sigma: tuple[float, float, float, float] = (0.3, 0.15, 0.02, 0.02)
    correction_scale: tuple[float, float] = (0.005, 0.05)
    noise: tuple[float, float] = (0.007, 0.09)

    def __post_init__(self):
        if self.method not in ADAPT_METHODS:
            raise InvalidArgument(f"adapt method must be one of {', '.join(ADAPT_METHODS)}, got {self.method!r:.30}")
        integer(self.window, "window", 1, 10_000)
        for name, vals, n in (("prior_sigma", self.prior_sigma, 4), ("correction_scale", self.correction_scale, 2),
                              ("noise", self.noise, 2)):
            if not isinstance(vals, (tuple, list)) or len(vals) != n:
                raise InvalidArgumentType(f"{name} must be {n} numbers")
            for v in vals:
                number(v, name, 0.0, 10.0, low_open=True)


class OnlineAdapter:
    """Adapts ``model`` to the pushes of one run.

    Args:
        model: the model the run starts with (any kind); it is never modified.
        options: :class:`AdaptOptions`. With method ``auto`` the adapter runs the
            ``physics`` adaptation beside the start model and after each push returns
            the start model plus the correction weighed by its posterior probability, from
            how well each predicted this run's pushes before learning from them (the module
            docstring has the score). A correction that does not help loses its weight.
    """

    def __init__(self, model, options: AdaptOptions | None = None):
        if options is not None and not isinstance(options, AdaptOptions):
            raise InvalidArgumentType(f"options must be AdaptOptions, got {type(options).__name__}")
        self.options = options or AdaptOptions()
        self.initial = model
        prior = getattr(model, "prior", None)
        method = self.options.method
        conditioned = model.kind == "conditioned"
        if conditioned and method in ("auto", "latent"):
            method = "latent"
        elif method == "latent":
            raise InvalidArgument(f"adapt method 'latent' needs a model conditioned on the centre of mass "
                                  f"(pokeplan.conditioned), not a {model.kind} model")
        elif conditioned:
            raise InvalidArgument(f"a conditioned model adapts its centre of mass with method 'latent' (or 'auto'), "
                                  f"not {method!r}")
        if method == "last_layer" and not _networks(model):
            raise InvalidArgument("adapt method 'last_layer' needs a model with networks; a physics model "
                                  "adapts with method 'physics'")
        self.method = method
        self.model = model
        self._noise = _noise_cov(self.options.noise)  # (3, 3) of an observed displacement
        self._features: list[np.ndarray] = []
        self._targets: list[np.ndarray] = []
        self.updates = 0
        self.replayed = 0  # of the updates, pushes of earlier runs (replay)
        self.last_info: dict = {}
        if method == "auto":
            from dataclasses import replace

            names = ["physics"]  # not last_layer: see the module docstring
            self._candidates = {n: OnlineAdapter(model, replace(self.options, method=n)) for n in names}
            self._scores = {"none": 0.0, **{n: 0.0 for n in names}}  # negative log predictive densities
            self._errors = dict(self._scores)  # SE(2) one-step errors, for information
            self.chosen = "none"
            self.weight = 0.0  # the correction's posterior probability
        if method == "physics":
            self._physics0 = prior if prior is not None else physics_proxy(model)
            self._synthetic = _synthetic_pushes(self._physics0.contour)
            self._physics0_synthetic = self._physics0.predict(self._synthetic)
            self._ridge = [_ridge_operator(net, self._synthetic) for net in _networks(model)]
            self._theta, self._theta_model = self._physics0.params, self._physics0
            self._posterior_cov = np.diag(np.asarray(self.options.prior_sigma, float) ** 2)
            self._delta = self._delta_of = None  # the last change on the synthetic pushes, and its physics model

    @property
    def pushes(self) -> int:
        """Pushes in the current window."""
        if self.method == "auto":
            return self._candidates["physics"].pushes
        return len(self._features)

    def replay(self, features, displacements):
        """Learn from pushes made before this run, as if they had just been executed: features (n, 5)
        ⟨x_p, y_p, α_p, β_p, d_p⟩ and observed displacements (n, 3) (object frame before each push:
        m, m, rad), oldest first (e.g. an :class:`pokeplan.memory.ObjectMemory`'s). Only the last
        ``window`` are used; non-finite rows are skipped, as in :meth:`update`. The result is that of
        learning them one by one; ``latent`` computes its posterior once, over the window, since it
        depends on the window's pushes only. Returns the adapted model."""
        F, Y = np.asarray(features, float), np.asarray(displacements, float)
        if F.ndim != 2 or F.shape[1] != 5 or Y.ndim != 2 or Y.shape[1] != 3:
            raise InvalidArgument(f"replay needs features (n, 5) and displacements (n, 3), got {F.shape} and {Y.shape}")
        if len(F) != len(Y):
            raise InvalidArgument(f"replay needs as many displacements as pushes, got {len(Y)} and {len(F)}")
        before = self.updates
        w = self.options.window
        F, Y = F[-w:], Y[-w:]
        if self.method == "latent":  # the posterior depends on the window's pushes only: one, not one per push
            ok = np.all(np.isfinite(F), axis=1) & np.all(np.isfinite(Y), axis=1)
            if ok.any():
                self.model = self._latent(*self._remember(F[ok], Y[ok]))
        else:  # the physics estimate and auto's scores follow the pushes one by one
            for f, y in zip(F, Y):
                self.update(f, y)
        self.replayed += self.updates - before
        return self.model

    def update(self, features, displacement):
        """Add one executed push (features (5,), observed displacement (3,)); returns the adapted model."""
        f = np.asarray(features, float).reshape(5)
        y = np.asarray(displacement, float).reshape(3)
        if not (np.all(np.isfinite(f)) and np.all(np.isfinite(y))):
            return self.model  # a lost track gives no information
        if self.method == "auto":
            self.updates += 1
            return self._select(f, y)
        step = {"latent": self._latent, "physics": self._physics, "last_layer": self._last_layer}[self.method]
        self.model = step(*self._remember(f[None], y[None]))
        return self.model

    def _remember(self, F, Y) -> tuple[np.ndarray, np.ndarray]:
        """Add finite pushes F (n, 5), Y (n, 3) to the window (counted as updates); the window's arrays."""
        self.updates += len(F)
        self._features.extend(F)
        self._targets.extend(Y)
        w = self.options.window
        del self._features[:-w], self._targets[:-w]
        return np.array(self._features), np.array(self._targets)

    def _latent(self, F, Y):
        from .conditioned import com_posterior

        mean, cov = com_posterior(self.initial, F, Y)
        self.last_info = {"com": [float(v) for v in mean], "com_std": [float(v) for v in np.sqrt(np.diag(cov))],
                          "start_com": [float(v) for v in self.initial.com]}
        return self.initial.at(mean, cov)

    def _select(self, f, y):
        """Score both candidates' predictions of this push (before learning from it) by their
        negative log predictive densities, update the correction, and return the start model
        corrected by the correction's posterior probability times its change (see the module
        docstring). The SE(2) one-step errors are summed beside the scores, for information."""
        eta = self.initial.eta
        physics = self._candidates["physics"]
        models = {"none": self.initial, "physics": physics.model}
        for name, m in models.items():
            e = m.predict(f[None])[0] - y
            e[2] = se2.wrap_angle(e[2])
            cov = self._noise if name == "none" else physics.predictive_cov(f)
            self._scores[name] += 0.5 * float(e @ np.linalg.solve(cov, e)) + 0.5 * math.log(np.linalg.det(cov))
            self._errors[name] += math.hypot(e[0], e[1]) + eta * abs(float(e[2]))
        physics.update(f, y)
        log_odds = self._scores["none"] - self._scores["physics"]  # log P(physics | pushes) / P(none | pushes)
        self.weight = 1.0 / (1.0 + math.exp(-min(max(log_odds, -50.0), 50.0)))
        self.chosen = "physics" if self.weight >= 0.5 else "none"
        self.model = (self.initial if self.weight < MIN_WEIGHT else
                      physics._corrected(physics._theta_model, self.weight))  # linear in the weight
        self.last_info = {"chosen": self.chosen, "weight": round(self.weight, 6),
                          "log_scores": {k: round(float(v), 4) for k, v in self._scores.items()},
                          "one_step_errors": {k: round(float(v), 6) for k, v in self._errors.items()},
                          **physics.last_info}
        return self.model

    def predictive_cov(self, features) -> np.ndarray:
        """(3, 3) covariance of the physics adaptation's prediction of one push (features (5,)): the
        observation noise plus the parameters' posterior covariance (Gauss-Newton, linearised at the
        current estimate) propagated through the physics model's Jacobian at that push."""
        J = _jacobian(self._theta_model, np.asarray(features, float).reshape(1, 5))[0]  # (3, 4)
        return self._noise + J @ self._posterior_cov @ J.T

    def _physics(self, F, Y):
        base = self.initial
        phys0 = self._physics0
        # the start model's prediction minus its physics part: the physics change adds to it
        rest = base.predict(F) - phys0.predict(F)
        w = 1 / np.diag(self._noise)
        p_inv = np.diag(1.0 / np.asarray(self.options.prior_sigma) ** 2)
        theta0 = phys0.params
        theta, model = self._theta, self._theta_model
        for _ in range(GAUSS_NEWTON_STEPS):  # Gauss-Newton from the last estimate, relinearised each step
            e = rest + model.predict(F) - Y
            e[:, 2] = se2.wrap_angle(e[:, 2])
            J = _jacobian(model, F)  # (n, 3, 4)
            a = np.einsum("nkp,k,nkq->pq", J, w, J) + p_inv
            g = np.einsum("nkp,k,nk->p", J, w, e) + p_inv @ (theta - theta0)
            new_theta = _feasible(phys0.contour, theta - np.linalg.solve(a, g), theta0)
            step = new_theta - theta
            theta, model = new_theta, phys0.with_params(new_theta)
            if np.all(np.abs(step) < (1e-3, 1e-3, 1e-4, 1e-4)):
                break
        self._theta, self._theta_model = theta, model
        self._posterior_cov = np.linalg.inv(a)  # of the last linearisation
        self.last_info = {"parameters": {k: float(v) for k, v in zip(PARAMS, theta)},
                          "start_parameters": {k: float(v) for k, v in zip(PARAMS, theta0)}}
        return self._corrected(model)

    def _corrected(self, model, weight: float = 1.0):
        """The start model with its physics part moved to the quasi-static ``model``'s parameters
        (``weight`` < 1: that fraction of the change)."""
        base = self.initial
        if not self._ridge:  # a physics-only model: the new parameters are the model
            if weight != 1.0:
                theta0 = self._physics0.params
                model = self._physics0.with_params(theta0 + weight * (model.params - theta0))
            return base.with_prior(model)
        if self._delta_of is not model:  # the change on the synthetic pushes, once per estimate
            self._delta, self._delta_of = model.predict(self._synthetic) - self._physics0_synthetic, model  # (S, 3)
        delta = weight * self._delta
        nets = [net.with_output_correction(*_split(g @ delta)) for net, g in zip(_networks(base), self._ridge)]
        if base.kind == "mlp":
            return nets[0]
        from .composite import CompositeModel

        return CompositeModel(base.prior, nets, base.meta)

    def _last_layer(self, F, Y):
        base = self.initial
        err = Y - base.predict(F)
        err[:, 2] = se2.wrap_angle(err[:, 2])
        s_t, s_a = self.options.correction_scale
        scale = np.array([s_t, s_t, s_a])
        noise2 = np.diag(self._noise)

        def corrected(net, e):
            h = np.column_stack([net.hidden_features(F), np.ones(len(F))])  # (n, H + 1)
            gram = h @ h.T
            tau2 = scale ** 2 / max(float(np.mean(np.diag(gram))), 1e-12)  # prior std of g(x) is `scale`
            dw = np.empty((h.shape[1], 3))
            for j in range(3):
                alpha = np.linalg.solve(tau2[j] * gram + noise2[j] * np.eye(len(F)), e[:, j])
                dw[:, j] = tau2[j] * (h.T @ alpha)
            return net.with_output_correction(dw[:-1], dw[-1])

        nets = _networks(base)
        if base.kind == "mlp":
            return corrected(base, err)
        # every member gets the correction of the ensemble's error (the spread is kept)
        from .composite import CompositeModel

        return CompositeModel(base.prior, [corrected(m, err) for m in nets], base.meta)

    def summary(self) -> dict:
        """What adaptation did: method, updates (the pushes learned from, ``replayed`` ones of earlier
        runs included), pushes in the window, the latest parameters."""
        return {"method": self.method, "updates": self.updates, "replayed": self.replayed,
                "window_pushes": self.pushes, **self.last_info}


def with_centre_of_mass(model, com) -> object:
    """``model`` corrected for an object whose centre of mass is at ``com`` (x, y in m, object
    frame, from the footprint's centre, as ``ObjectSpec.com_offset``) instead of where the
    model's own object has it: the correction the ``physics`` adaptation makes once it has found
    that centre (the model's quasi-static part, or its proxy, moved by the difference; the other
    parameters kept). ``model`` (any kind) is not changed; for its own centre the result predicts
    what it predicts.

    For a model conditioned on the centre of mass (:mod:`pokeplan.conditioned`) it is the same
    network at ``com``, which must lie in the range it was trained on.

    For a known change (a weight put on the object) without pushes; the benchmarks use it as an
    oracle of adaptation (``bench_adapt.py --methods oracle``)."""
    from .model import is_model

    if not is_model(model):
        raise InvalidArgumentType(f"model must be a forward model (load_model(name) gives one), got "
                                  f"{type(model).__name__}")
    com = point(com, "com")
    if model.kind == "conditioned":  # the centre is the network's own input
        return model.at(com)
    spec = model.object_spec
    if not spec:
        raise InvalidArgument("with_centre_of_mass needs a model that says which object (and centre of mass) "
                              "it was trained for")
    own = np.asarray(spec.get("com_offset", (0.0, 0.0)), float)
    adapter = OnlineAdapter(model, AdaptOptions(method="physics"))
    phys0 = adapter._physics0
    theta = phys0.params.copy()
    theta[2:] += com - own
    if not phys0.contour.contains(theta[None, 2:], margin=0.002)[0]:
        raise InvalidArgument(f"the centre of mass ({com[0]:.4f}, {com[1]:.4f}) m is not at least 2 mm inside "
                              "the footprint")
    return adapter._corrected(phys0.with_params(theta))


SYNTHETIC_PUSHES = 256
MIN_WEIGHT = 1e-6  # auto: below this posterior probability the correction is left out (the start model itself)
GAUSS_NEWTON_STEPS = 2  # per push, from the last push's estimate (warm start)
_PROXIES: dict = {}  # fingerprint -> physics proxy of a network (one process's cache)


def physics_proxy(model):
    """The quasi-static model whose parameters best explain ``model``'s own predictions on
    synthetic pushes of its object (least squares; computed once per model object)."""
    key = _fingerprint(model)
    if key in _PROXIES:
        return _PROXIES[key]
    from .objects import ObjectSpec
    from .physics import fit_physics

    if not model.object_spec:
        raise InvalidArgument("adaptation needs a model that says which object it was trained for")
    spec = ObjectSpec.from_dict(model.object_spec)
    f = _synthetic_pushes(spec.contour, seed=1)
    proxy, _ = fit_physics(spec, f, model.predict(f), eta=model.eta)
    if len(_PROXIES) >= 256:
        _PROXIES.clear()
    _PROXIES[key] = proxy
    return proxy


def _fingerprint(model) -> str:
    """A digest of the model's networks (the same file loaded twice gives the same digest)."""
    import hashlib

    h = hashlib.sha256(json.dumps(model.object_spec, sort_keys=True).encode())
    for net in _networks(model):
        for w, b in net.weights:
            h.update(w.tobytes())
            h.update(b.tobytes())
    return h.hexdigest()


def _synthetic_pushes(contour, seed: int = 0, n: int = SYNTHETIC_PUSHES) -> np.ndarray:
    """Features (n, 5) of seeded random pushes over the whole contour (the default push bounds)."""
    from .objects import PushBounds

    rng = np.random.default_rng([seed, 2025])
    c = PushBounds().sample(rng, n)
    pts, alpha = contour.point_at(c[:, 0])
    return np.column_stack([pts, alpha, c[:, 1], c[:, 2]])


def _jacobian(phys, F) -> np.ndarray:
    """d physics.predict(F) / d params by forward differences: (n, 3, 4)."""
    base = phys.predict(F)
    theta = phys.params
    out = np.empty((len(F), 3, 4))
    for j, h in enumerate((0.02 * theta[0], 0.01, 5e-4, 5e-4)):
        t = theta.copy()
        t[j] += h
        try:
            moved = phys.with_params(t)
        except ValueError:  # the centre of mass would leave the footprint: step the other way
            t[j] -= 2 * h
            h = -h
            moved = phys.with_params(t)
        out[:, :, j] = (moved.predict(F) - base) / h
    return out


def _feasible(contour, theta, theta0) -> np.ndarray:
    """Parameters clipped to a trust region around the start values ``theta0`` (the limit-surface
    scale within a factor 2, the pusher friction within [0, max(1, 2 mu0)]) and to where the physics
    model is defined (the centre of mass 2 mm inside the footprint)."""
    from .physics import MAX_PUSHER_FRICTION

    t = np.array(theta, float)
    t[0] = min(max(t[0], 0.5 * theta0[0]), 2.0 * theta0[0])
    t[1] = min(max(t[1], 0.0), max(1.0, 2.0 * theta0[1]), MAX_PUSHER_FRICTION)
    for shrink in (1.0, 0.9, 0.75, 0.5, 0.25, 0.0):
        if contour.contains(t[None, 2:] * shrink, margin=0.002)[0]:
            t[2:] *= shrink
            break
    return t


def _ridge_operator(net, features, ridge: float = 1e-3) -> np.ndarray:
    """G (H + 1, S) with ``G @ targets`` the ridge fit of targets (S, 3) on the network's last
    hidden activations and a bias; ``ridge`` relative to the activations' mean square."""
    h = np.column_stack([net.hidden_features(features), np.ones(len(features))])
    gram = h.T @ h
    lam = ridge * float(np.trace(gram)) / len(gram)
    return np.linalg.solve(gram + lam * np.eye(len(gram)), h.T)


def _noise_cov(noise) -> np.ndarray:
    """(3, 3) diagonal covariance of an observed displacement from the (translation m, angle rad) noise."""
    n_t, n_a = noise
    return np.diag([n_t ** 2, n_t ** 2, n_a ** 2])


def _split(dwb):
    return dwb[:-1], dwb[-1]


def _networks(model) -> list:
    if model.kind == "mlp":
        return [model]
    return list(getattr(model, "members", []))
