"""Forward models made of parts: a physics prior, an ensemble of networks, or both.

One class, :class:`CompositeModel`, covers three kinds of model file:

- ``physics``: the analytic quasi-static model alone (:mod:`pokeplan.physics`),
  its few parameters fitted to data by least squares;
- ``ensemble``: K networks (:class:`pokeplan.model.ForwardModel`), each trained on
  a bootstrap resample of the training split from its own seed; the prediction
  is their mean and the spread their standard deviation;
- ``residual``: the physics prediction plus K >= 1 networks that learned the
  difference between the observed displacement and the prior.

The contract is :class:`~pokeplan.model.ForwardModel`'s: ``predict(features (N, 5))
-> (N, 3)`` displacement in the object frame before the push (m, rad), plus
``predict_with_uncertainty``. A file holds every part: the networks' tensors
under ``member{k}.``, the prior's parameters and the kind in the JSON metadata.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import InvalidArgumentType
from .model import FORMAT_VERSION, ForwardModel, ModelConfig, ModelError, ModelFacts, write_model_file
from .validate import push_features

__all__ = ["CompositeModel", "fit_model"]


class CompositeModel(ModelFacts):
    """``prior.predict(f) + mean_k member_k.predict(f)``; immutable after construction.

    Args:
        prior: a :class:`pokeplan.physics.QuasiStaticModel` or None.
        members: networks (each predicting the residual when there is a prior).
        meta: the JSON metadata (object spec, data hash, metrics, ...).
    """

    def __init__(self, prior, members, meta: dict):
        members = list(members)
        if prior is None and not members:
            raise ModelError("a composite model needs a physics prior, networks, or both")
        if not all(isinstance(m, ForwardModel) and m.kind == "mlp" for m in members):
            raise InvalidArgumentType("members must be ForwardModels (networks of the push alone)")
        self.prior = prior
        self.members = members
        self.meta = dict(meta)
        self._k = len(members)

    @property
    def kind(self) -> str:
        if not self.members:
            return "physics"
        return "residual" if self.prior is not None else "ensemble"

    @property
    def config(self) -> ModelConfig | None:
        """The networks' configuration (None for a physics-only model)."""
        return self.members[0].config if self.members else None

    @property
    def eta(self) -> float:
        return self.members[0].config.eta if self.members else float(self.meta.get("eta", 0.5))

    def describe(self) -> str:
        """A short description: ``residual: physics + 5 x 1x100 relu``."""
        parts = ["physics"] if self.prior is not None else []
        if self.members:
            c = self.config
            parts.append(f"{self._k} x {'x'.join(map(str, c.hidden))} {c.activation}" if self._k > 1
                         else f"{'x'.join(map(str, c.hidden))} {c.activation}")
        return f"{self.kind}: {' + '.join(parts)}"

    def predict(self, features) -> np.ndarray:
        """Features (N, 5) -> displacements (N, 3): the prior plus the members' mean."""
        f = push_features(features)
        out = self.prior.predict(f) if self.prior is not None else np.zeros((len(f), 3))
        if self._k == 1:
            out = out + self.members[0].predict(f)
        elif self._k:
            out = out + sum(m.predict(f) for m in self.members) / self._k
        return out

    @property
    def has_spread(self) -> bool:
        """True with two or more networks: their disagreement is the spread."""
        return self._k > 1

    def predict_with_uncertainty(self, features) -> tuple[np.ndarray, np.ndarray]:
        """(mean (N, 3), spread (N, 3)): the spread is the members' standard deviation per
        component (m, m, rad; ddof 1), zero for fewer than two members."""
        f = push_features(features)
        base = self.prior.predict(f) if self.prior is not None else np.zeros((len(f), 3))
        if self._k < 2:
            mean = base + (self.members[0].predict(f) if self._k else 0.0)
            return mean, np.zeros_like(mean)
        preds = np.stack([m.predict(f) for m in self.members])
        return base + preds.mean(axis=0), preds.std(axis=0, ddof=1)

    def with_prior(self, prior, meta: dict | None = None) -> "CompositeModel":
        """The same networks over another prior (online adaptation re-fits the prior's parameters)."""
        return CompositeModel(prior, self.members, self.meta if meta is None else meta)

    # --- files -----------------------------------------------------------------------------------
    def save(self, path, inputs=()) -> Path:
        """Write all parts as one model file (atomic; the same refusals as ForwardModel.save)."""
        tensors = {}
        members = []
        for k, m in enumerate(self.members):
            tensors.update(m.tensors(f"member{k}."))
            members.append({**m.meta, "config": m.config.to_dict(), "layers": len(m.weights)})
        meta = dict(self.meta, format_version=FORMAT_VERSION, kind=self.kind, members=members)
        if self.prior is not None:
            meta["prior"] = self.prior.to_dict()
        else:
            meta.pop("prior", None)
        return write_model_file(path, tensors, meta, inputs)

    @classmethod
    def from_parts(cls, tensors: dict, meta: dict) -> "CompositeModel":
        """A model from a file's tensors and metadata (raises KeyError, TypeError or ValueError
        for a malformed file; the reader turns them into one-line ModelErrors)."""
        from .physics import QuasiStaticModel

        kind, members = meta["kind"], meta.get("members", [])
        if not isinstance(members, list) or not all(isinstance(m, dict) for m in members) or len(members) > 64:
            raise TypeError("'members' must be a list of at most 64 network descriptions")
        prior = meta.get("prior")
        if prior is not None and not isinstance(prior, dict):
            raise TypeError("'prior' must be an object")
        if (kind == "physics") != (not members) or (kind == "residual") != (prior is not None and bool(members)) \
                or (kind == "physics" and prior is None):
            raise ValueError(f"a {kind} model file with {len(members)} networks and "
                             f"{'a' if prior is not None else 'no'} physics prior")
        nets = [ForwardModel.from_parts(tensors, {**m, "object": {}}, f"member{k}.") for k, m in enumerate(members)]
        for net, m in zip(nets, members):
            net.meta = {k: v for k, v in m.items() if k not in ("config", "layers", "object")}
        model = cls(None if prior is None else QuasiStaticModel.from_dict(prior), nets,
                    {k: v for k, v in meta.items() if k not in ("members", "prior", "format_version", "kind")})
        return model


def fit_model(features, targets, kind: str = "mlp", spec=None, config: ModelConfig | None = None, seed: int = 0,
              members: int = 1, progress=None, extra_meta: dict | None = None, pusher_radius: float = 0.01,
              symmetric: bool = False):
    """Train a model of any kind on explored samples; returns a :class:`pokeplan.model.FitResult`.

    Args:
        kind: ``mlp`` (one network, or an ensemble when ``members`` > 1), ``ensemble``
            (``members`` networks, at least 2), ``physics`` (the analytic model's
            parameters by least squares) or ``residual`` (physics prior + networks).
        spec: the :class:`pokeplan.objects.ObjectSpec` (its contour is the physics
            model's footprint; stored in the model).
        members: networks of an ensemble (at least 2) or residual model (bootstrap resamples).
        symmetric: train also on the images of the training pushes under the object's
            symmetries (:func:`pokeplan.symmetry.object_symmetries`; it assumes the mass
            distribution shares them); the physics parameters are fitted on those images too.
    The physics parameters are fitted on the training split only; every kind is scored
    on the same test split (:func:`pokeplan.model.split_indices` with ``seed``).
    """
    import time

    from . import model as fm
    from .errors import InvalidArgument
    from .validate import integer

    if kind == "conditioned":
        raise InvalidArgument("a conditioned model trains on pushes of several centres of mass: "
                              "pokeplan.conditioned.fit_conditioned (experiments/train_com_model.py)")
    if kind not in fm.MODEL_KINDS:
        raise InvalidArgument(f"kind must be one of {', '.join(fm.MODEL_KINDS)}, got {kind!r:.30}")
    members = integer(members, "members", 1, 64)
    if kind == "ensemble" and members < 2:
        raise InvalidArgument(f"an ensemble needs at least 2 members, got {members}")
    if kind == "physics" and members != 1:
        raise InvalidArgument(f"a physics model has no networks; members must be 1, got {members}")
    object_spec = spec.to_dict() if spec is not None else {}
    if not isinstance(symmetric, bool):
        raise InvalidArgumentType(f"symmetric must be True or False, got {symmetric!r:.20}")
    if symmetric and spec is None:
        raise InvalidArgument("symmetric needs the object (its footprint and centre of mass give the symmetries)")
    from .symmetry import augment, object_symmetries

    symmetries = object_symmetries(spec) if symmetric else []
    if symmetric:  # recorded even when none was found
        extra_meta = {"symmetries": [g.describe() for g in symmetries], **(extra_meta or {})}
    if kind in ("mlp", "ensemble"):
        return fm.fit(features, targets, config, seed=seed, object_spec=object_spec, progress=progress,
                      extra_meta=extra_meta, members=members, symmetries=symmetries)
    if spec is None:
        raise InvalidArgument(f"a {kind} model needs the object (its footprint is the physics model's)")
    features, targets = fm._as_float_arrays(features, targets)
    fm.check_training_data(features, targets)
    eta = (config or ModelConfig()).eta
    t0 = time.perf_counter()
    tr, va, te = fm.split_indices(len(features), fm.validate_seed(seed))
    from .physics import fit_physics

    f_img, y_img = augment(features[tr], targets[tr], symmetries)
    prior, info = fit_physics(spec, np.concatenate([features[tr], f_img]), np.concatenate([targets[tr], y_img]),
                              eta=eta, pusher_radius=pusher_radius)
    physics_meta = {"physics_fit": _jsonable(info), **(extra_meta or {})}
    if kind == "residual":
        result = fm.fit(features, targets, config, seed=seed, object_spec=object_spec, progress=progress,
                        extra_meta=physics_meta, members=members, prior=prior, symmetries=symmetries)
        return result
    meta = {"object": object_spec, "data_hash": fm.data_hash(features, targets), "num_samples": int(len(features)),
            "split": {"seed": seed, "train": len(tr), "validation": len(va), "test": len(te)},
            "pokeplan_version": fm.__version__, "eta": eta,
            "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), **physics_meta}
    model = CompositeModel(prior, [], meta)
    pred = model.predict(features[te])
    test = fm.Metrics.of(pred, targets[te], eta)
    base = fm.baselines(features[tr], targets[tr], features[te], targets[te], eta)
    model.meta["test_metrics"] = test.to_dict()
    model.meta["baselines"] = {k: v.to_dict() for k, v in base.items()}
    return fm.FitResult(model, [], [], 0, float("nan"), test, base, time.perf_counter() - t0, pred, targets[te])


def _jsonable(obj):
    """NumPy scalars and arrays inside ``obj`` as plain JSON values."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj
