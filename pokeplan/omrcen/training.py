"""Training sets for the Omrčen network from several objects' exploration datasets.

The paper learns one pushing rule across shapes, so a training set here is built from several
single-object datasets (one :class:`pokeplan.dataset.Dataset` file per object, as exploration
writes them; a file whose samples name more than one object is refused, as the Kayser models
refuse it). Each sample becomes one *instance*: the retina image of its push (contact point
``(x_p, y_p)``, direction ``alpha_p + beta_p``, the object's own footprint) and its target.

Target (the paper's object velocity, x, y and rotation): the PyBullet pushes are quasi-static and
the pusher moves at a constant speed, so the object's mean velocity over a push is its
displacement divided by the push's duration ``d_p / v_pusher``. The target is that velocity over
the pusher's speed, i.e. the displacement per meter of pusher travel: ``(R(-phi) (dx, dy), dgamma)
/ d_p`` with ``phi = alpha_p + beta_p``, the centre's translation in the push frame (m/m, along
the push and to its left) and the rotation (rad/m). Exploration's pushes have lengths 1 to 8 cm;
dividing by the length makes them one quantity (a fixed-length push's displacement over its
length). The network's outputs are these divided by ``output_scale`` so that they lie in [-1, 1]:
the largest |component| of the training set, one scale for both translation components (a
direction in the normalised outputs is the physical direction) and one for the rotation.

As the paper keeps "only those [samples] that resulted in significant object movements", samples
whose centre moved less than ``min_translation`` (2 mm) are dropped (none of the built-in datasets
has one: their smallest motion is about 6 mm).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..dataset import Dataset
from ..errors import DatasetError, InvalidArgument, InvalidArgumentType
from ..model import data_hash
from ..objects import ObjectSpec
from ..validate import integer, number
from ..validate import seed as validate_seed
from .network import HIDDEN, LMResult, OmrcenNetwork, train_lm
from .retina import RetinaConfig, retina_from_features

__all__ = ["TrainingSet", "velocity_targets", "load_training_set", "output_scale", "normalise", "fit",
           "direction_errors", "split_per_object", "draw_per_object", "MIN_TRANSLATION"]

MIN_TRANSLATION = 0.002  # m: smaller motions are not "significant" (and their direction is noise)


def velocity_targets(features, displacement) -> np.ndarray:
    """The velocity stand-in (N, 3) in the push frame: the displacement's translation rotated by
    ``-(alpha_p + beta_p)`` and the rotation, both divided by the push distance ``d_p``."""
    f = np.asarray(features, dtype=float).reshape(-1, 5)
    d = np.asarray(displacement, dtype=float).reshape(-1, 3)
    phi = f[:, 2] + f[:, 3]
    c, s = np.cos(phi), np.sin(phi)
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]]) / f[:, 4:5]


@dataclass
class TrainingSet:
    """Instances from one or several objects: retina images (N, pixels) float32, velocity targets
    (N, 3) (push frame, unnormalised), the source features (N, 5) and displacements (N, 3), each
    instance's object name, the objects' specs, and where the data came from."""

    images: np.ndarray
    targets: np.ndarray
    features: np.ndarray
    displacement: np.ndarray
    objects: np.ndarray
    specs: dict = field(default_factory=dict)
    sources: list = field(default_factory=list)
    retina: RetinaConfig = RetinaConfig()

    def __len__(self) -> int:
        return len(self.images)

    def subset(self, idx) -> "TrainingSet":
        idx = np.asarray(idx, dtype=np.int64)
        return TrainingSet(self.images[idx], self.targets[idx], self.features[idx], self.displacement[idx],
                           self.objects[idx], self.specs, self.sources, self.retina)

    @property
    def object_names(self) -> list[str]:
        """The objects in first-seen order."""
        return list(dict.fromkeys(self.objects.tolist()))

    def counts(self) -> dict[str, int]:
        return {n: int(np.sum(self.objects == n)) for n in self.object_names}


def load_training_set(paths, retina: RetinaConfig = RetinaConfig(), min_translation: float = MIN_TRANSLATION,
                      max_per_object: int | None = None, seed: int = 0) -> TrainingSet:
    """Read single-object datasets (paths) into one training set.

    Args:
        paths: dataset files (one object each; several files of one object are pooled).
        min_translation: drop samples whose centre moved less than this (m).
        max_per_object: keep at most this many samples of each object (a seeded draw), None: all.
    Raises DatasetError for a file that cannot be read or mixes objects, or for two files that give one
    object name two different specs; InvalidArgument for no files.
    """
    if isinstance(paths, (str, bytes)) or not hasattr(paths, "__iter__"):
        raise InvalidArgumentType("paths must be a list of dataset files")
    paths = list(paths)
    if not paths:
        raise InvalidArgument("paths must name at least one dataset file")
    if not isinstance(retina, RetinaConfig):
        raise InvalidArgumentType(f"retina must be a RetinaConfig, got {type(retina).__name__}")
    number(min_translation, "min_translation", 0.0, 1.0, unit="m")
    if max_per_object is not None:
        integer(max_per_object, "max_per_object", 1)
    rng = np.random.default_rng(validate_seed(seed))
    specs: dict[str, ObjectSpec] = {}
    parts, sources = [], []
    for path in paths:
        with Dataset.open(path) as ds:
            ids = ds.object_ids()
            if len(ids) > 1:
                raise DatasetError(f"{path} mixes objects ({', '.join(sorted(map(str, ids)))[:80]}); give one "
                                   "dataset file per object")
            spec = ds.spec
            a = ds.arrays()
        name = spec.name
        if name in specs and specs[name].fingerprint() != spec.fingerprint():
            raise DatasetError(f"{path}: object {name!r} has another spec than in an earlier file")
        specs[name] = spec
        f, d = a["features"], a["displacement"]
        keep = np.hypot(d[:, 0], d[:, 1]) >= min_translation
        sources.append({"path": str(path), "object": name, "samples": int(len(f)), "kept": int(keep.sum()),
                        "sha256": data_hash(f, d)})
        parts.append((name, f[keep], d[keep]))
    by_object: dict[str, list] = {}
    for name, f, d in parts:
        by_object.setdefault(name, []).append((f, d))
    imgs, tgts, feats, disps, objs = [], [], [], [], []
    for name, chunks in by_object.items():
        f = np.concatenate([c[0] for c in chunks])
        d = np.concatenate([c[1] for c in chunks])
        if max_per_object is not None and len(f) > max_per_object:
            idx = np.sort(rng.choice(len(f), max_per_object, replace=False))
            f, d = f[idx], d[idx]
        imgs.append(retina_from_features(specs[name].contour, f, retina))
        tgts.append(velocity_targets(f, d))
        feats.append(f)
        disps.append(d)
        objs.append(np.full(len(f), name, dtype=object))
    ts = TrainingSet(np.concatenate(imgs), np.concatenate(tgts), np.concatenate(feats), np.concatenate(disps),
                     np.concatenate(objs).astype(str), specs, sources, retina)
    if len(ts) == 0:
        raise DatasetError("the datasets hold no sample with a significant motion (at least "
                           f"{min_translation * 1000:g} mm)")
    return ts


def output_scale(targets) -> np.ndarray:
    """(3,) scales mapping velocity targets into [-1, 1]: the largest |translation component| (both
    translation axes share it) and the largest |rotation|, each at least 1e-6."""
    t = np.asarray(targets, dtype=float).reshape(-1, 3)
    st = max(float(np.abs(t[:, :2]).max(initial=0.0)), 1e-6)
    sr = max(float(np.abs(t[:, 2]).max(initial=0.0)), 1e-6)
    return np.array([st, st, sr])


def normalise(targets, scale) -> np.ndarray:
    """Targets divided by ``scale``, clipped into [-1, 1] (values beyond the training range)."""
    return np.clip(np.asarray(targets, dtype=float) / np.asarray(scale, dtype=float), -1.0, 1.0)


def split_per_object(ts: TrainingSet, fraction: float, seed: int = 0, at_least: int = 1):
    """Two index arrays: ``fraction`` of each object's instances (at least ``at_least`` where it has
    more than one) and the rest, a seeded draw per object."""
    number(fraction, "fraction", 0.0, 1.0)
    rng = np.random.default_rng(validate_seed(seed))
    first, rest = [], []
    for name in ts.object_names:
        idx = rng.permutation(np.flatnonzero(ts.objects == name))
        k = int(round(fraction * len(idx)))
        if len(idx) > 1:
            k = min(len(idx) - 1, max(k, at_least))
        first.append(idx[:k])
        rest.append(idx[k:])
    return np.sort(np.concatenate(first)), np.sort(np.concatenate(rest))


def draw_per_object(ts: TrainingSet, n: int, pool, seed: int = 0) -> np.ndarray:
    """``n`` instances from the indices ``pool``, spread as evenly as the pool allows over its objects
    (a seeded draw): the paper's instances came from several objects explored alike."""
    n = integer(n, "n", 1)
    pool = np.asarray(pool, dtype=np.int64)
    if n > len(pool):
        raise InvalidArgument(f"n ({n}) is larger than the pool ({len(pool)} instances)")
    rng = np.random.default_rng(validate_seed(seed))
    groups = [rng.permutation(pool[ts.objects[pool] == name]) for name in dict.fromkeys(ts.objects[pool].tolist())]
    take = [0] * len(groups)
    left = n
    while left:
        open_ = [i for i, g in enumerate(groups) if take[i] < len(g)]
        share = max(1, left // len(open_))
        for i in rng.permutation(open_):
            k = min(share, len(groups[i]) - take[i], left)
            take[i] += k
            left -= k
            if not left:
                break
    return np.sort(np.concatenate([g[:k] for g, k in zip(groups, take)]))


def fit(ts: TrainingSet, seed: int = 0, val_fraction: float = 0.15, hidden: int = HIDDEN, max_epochs: int = 1000,
        time_limit: float | None = None, max_fail: int = 6, verbose: bool = False) -> tuple[OmrcenNetwork, LMResult]:
    """Train the pushing rule on ``ts``: a seeded ``val_fraction`` of each object's instances is held
    out for early stopping (none with fewer than 4 instances or ``val_fraction=0``), Nguyen-Widrow
    initial weights from ``seed``, Levenberg-Marquardt (:func:`pokeplan.omrcen.network.train_lm`).
    The network's metadata records the objects, sources, instance counts, seed and training record."""
    if not isinstance(ts, TrainingSet):
        raise InvalidArgumentType(f"ts must be a TrainingSet, got {type(ts).__name__}")
    seed = validate_seed(seed)
    number(val_fraction, "val_fraction", 0.0, 0.9)
    if val_fraction > 0 and len(ts) >= 4:
        val, train = split_per_object(ts, val_fraction, seed)
    else:
        val, train = np.zeros(0, np.int64), np.arange(len(ts))
    scale = output_scale(ts.targets[train])
    x = ts.images[train].astype(float)
    active = x.min(axis=0) != x.max(axis=0)
    net = OmrcenNetwork.initial(ts.retina, scale, hidden, seed, active if active.any() else None)
    net, res = train_lm(net, x, normalise(ts.targets[train], scale),
                        ts.images[val].astype(float) if len(val) else None,
                        normalise(ts.targets[val], scale) if len(val) else None,
                        max_epochs=max_epochs, time_limit=time_limit, max_fail=max_fail, verbose=verbose)
    net.meta.update({
        "objects": ts.object_names, "instances": {k: int(np.sum(ts.objects[train] == k)) for k in ts.object_names},
        "validation_instances": int(len(val)), "seed": seed, "training": res.to_dict(),
        "sources": ts.sources, "target": "displacement / d_p in the push frame (m/m, m/m, rad/m)",
    })
    return net, res


def direction_errors(net: OmrcenNetwork, ts: TrainingSet) -> np.ndarray:
    """(N,) angle (rad, in [0, pi]) between the predicted and the observed direction of the centre's
    motion for each instance of ``ts`` (the paper's Fig. 10 error)."""
    if net.retina != ts.retina:
        raise InvalidArgument("the network and the training set use different retinas")
    pred = net.velocity(ts.images.astype(float))
    a = np.arctan2(pred[:, 1], pred[:, 0])
    b = np.arctan2(ts.targets[:, 1], ts.targets[:, 0])
    return np.abs((a - b + math.pi) % (2 * math.pi) - math.pi)
