"""Active exploration: push where an ensemble of forward models disagrees most.

Random exploration (:mod:`pokeplan.explore`) pushes at uniform random controls
(s, beta, d). Active exploration draws, at each step, ``candidates`` pushes by
the same rule (inside the safe zone uniform over the bounds, outside it only
pushes that point home, so every candidate keeps the safe zone) and executes the
one an ensemble of forward models disagrees on most. The choices, and why:

- **Models.** An ``ensemble`` (K networks on bootstrap resamples) or a
  ``residual`` model (the analytic physics prior plus K networks), trained by
  :func:`pokeplan.composite.fit_model`; the disagreement is
  ``predict_with_uncertainty``'s spread, the per-component standard deviation
  over the members. A KIND (``"ensemble"``, ``"residual"``) starts with
  ``initial`` random pushes (at least :data:`pokeplan.model.MIN_SAMPLES`, the
  least a model trains on) and then fits; a model file (or shipped name) with at
  least two members is used from the first push, and refits keep its kind,
  member count and architecture. One network has no spread: refused.
- **Criterion.** ``sum_c spread_c / scale_c`` with ``scale`` the per-component
  standard deviation of the targets seen so far (dx, dy in m, dgamma in rad),
  so that meters and radians weigh alike: the maximum predictive variance of the
  ensemble. For a Gaussian ensemble this is BALD's maximiser for one output;
  BAIT needs batch selection and Fisher embeddings, and the robot executes one
  push at a time, so sequential maximum disagreement with refits is the natural
  choice. A model file used on a file with fewer than ``MIN_SCALE_SAMPLES``
  samples takes the scale its networks were trained with (``out_scale``).
- **Local penalty.** Between refits the ensemble does not change, and the
  maximum of a fixed criterion would be picked again and again. Each
  candidate's score is multiplied by ``1 - exp(-d^2 / (2 l^2))`` for every push
  selected since the ensemble last changed (executed or not: a push that missed
  the object is not picked twice), d the distance in the min-max normalised
  feature space of (x_p, y_p, cos alpha, sin alpha, beta, d), each scaled to
  [0, 1] by fixed bounds (the contour's extent, [-1, 1], the push bounds) so the
  metric does not move with the data. ``length_scale`` l = 0.1 by default: a
  candidate 0.1 (a tenth of every range) from a selected push keeps 39 % of its
  score, one 0.2 away 86 %, one 0.3 away 99 %; 100 picks then fence off a small
  part of the ~4 x 3-D space of a box's pushes (four edges, each position x
  beta x d) while still spreading them. Selection is ``argmax`` (the first of
  equal scores), so it is deterministic given the seed.
- **Refits in the background.** At each refit point t (every ``refit_every``
  samples after the first fit) training on the samples up to t starts in a
  background thread while the chooser keeps choosing with the current
  ensemble; at the next refit point t + n the thread is joined (the world waits
  only if training is slower than n pushes) and the new ensemble swapped in,
  then the next refit starts. The ensemble in use is therefore trained on the
  data up to one refit period ago, and what it is trained on, and when it is
  swapped in, depend only on the sample count: the same seed gives the same
  pushes. Training is deterministic (:func:`pokeplan.model.fit` seeds torch
  and trains on one thread; the main thread does not use torch). The first fit
  of a KIND happens in the foreground: there is nothing to choose with yet. The
  time the world waited (first fit and joins) is recorded (``wait_seconds``).
- **Training settings.** ``ModelConfig(max_epochs=200, patience=30)`` by default
  (the paper's 1 x 100 ReLU network; a model file keeps its own architecture):
  the full 800 / 60 schedule spends most of its epochs on the last fraction of a
  millimetre, which an exploration ensemble does not need; this keeps a refit on
  a few hundred samples to about a second.
- **One worker.** The chooser needs every sample as soon as it is observed and
  must choose in order, so active exploration runs in one world
  (``workers=1``); any world factory works (the worker uses only observe,
  execute and reset).
- **Resume.** The samples already in the file are the chooser's first data: a
  resumed run with at least ``initial`` samples fits on them before its first
  push (a KIND), then samples are appended as usual.

The rules the dataset records (:data:`pokeplan.dataset.RULES`): "random" and
"homing" before the first fit, then "active" (inside the safe zone) and
"active_homing" (the best of the homing candidates).
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, replace

import numpy as np

from . import validate
from .errors import InvalidArgument, InvalidArgumentType, PokeplanError
from .explore import ExploreConfig, sample_push
from .model import MIN_SAMPLES, ModelConfig, is_model, names_a_file, shipped_model_names

__all__ = ["ActiveOptions", "ActiveModel", "ActiveChooser", "resolve_model", "disagreement", "local_penalty",
           "ACTIVE_KINDS", "MAX_CANDIDATES", "MIN_SCALE_SAMPLES"]

ACTIVE_KINDS = ("ensemble", "residual")
MAX_CANDIDATES = 4096  # candidates scored per push
MIN_SCALE_SAMPLES = 10  # targets before their std is the criterion's scale (a model file's scale before)
_JOIN_ON_CLOSE_S = 30.0  # how long close() waits for a cancelled training to notice


@dataclass(frozen=True)
class ActiveOptions:
    """How active exploration chooses its pushes.

    model: ``"ensemble"`` or ``"residual"`` (fitted after ``initial`` random
    pushes), a model file path or shipped name, or a model object (at least two
    members). initial: random pushes before the first fit (a KIND; at least
    MIN_SAMPLES). candidates: M pushes drawn per step. refit_every: samples
    between refit points. members: networks of a KIND's ensemble.
    length_scale: l of the local penalty (normalised feature units).
    max_epochs, patience: the refits' training schedule.
    """

    model: object = "residual"
    initial: int = 50
    candidates: int = 32
    refit_every: int = 100
    members: int = 5
    length_scale: float = 0.1
    max_epochs: int = 200
    patience: int = 30

    def __post_init__(self):
        m = self.model
        if not (isinstance(m, str) and m) and not is_model(m):
            raise InvalidArgumentType(f"active must be 'ensemble', 'residual', a model file or a model, got "
                                      f"{type(m).__name__} {m!r:.40}")
        validate.integer(self.initial, "initial", MIN_SAMPLES, 10**9)
        validate.integer(self.candidates, "candidates", 1, MAX_CANDIDATES)
        validate.integer(self.refit_every, "refit_every", 1, 10**9)
        validate.integer(self.members, "members", 2, 64)
        validate.number(self.length_scale, "length_scale", 0.0, 10.0, low_open=True)
        validate.integer(self.max_epochs, "max_epochs", 1, 100_000)
        validate.integer(self.patience, "patience", 1, 100_000)

    def to_dict(self) -> dict:
        """For the run's config JSON: a model object is named by its kind."""
        model = self.model if isinstance(self.model, str) else f"<{self.model.kind} model object>"
        return {"model": model, "initial": self.initial, "candidates": self.candidates,
                "refit_every": self.refit_every, "members": self.members, "length_scale": self.length_scale,
                "train": {"max_epochs": self.max_epochs, "patience": self.patience}}


@dataclass(frozen=True)
class ActiveModel:
    """What a run starts from: ``model`` (None for a KIND, fitted after ``initial`` pushes) and the
    kind, member count and training config of its refits."""

    model: object | None
    kind: str
    members: int
    train: ModelConfig
    source: str


def resolve_model(options: ActiveOptions, spec) -> ActiveModel:
    """Check ``options.model`` against the object ``spec`` before anything is explored.

    Raises InvalidArgument (one line) for a model with fewer than two members
    (nothing to disagree) or one trained for another object, and the model
    reader's ModelError for a file that cannot be read.
    """
    from .composite import CompositeModel
    from .model import default_models_dir, load_model

    if not isinstance(options, ActiveOptions):
        raise InvalidArgumentType(f"active must be ActiveOptions or None, got {type(options).__name__}")
    schedule = {"max_epochs": options.max_epochs, "patience": options.patience}
    if isinstance(options.model, str) and options.model in ACTIVE_KINDS:
        return ActiveModel(None, options.model, options.members, ModelConfig(**schedule), options.model)
    if isinstance(options.model, str) and not names_a_file(options.model) \
            and not (default_models_dir() / f"{options.model}.safetensors").is_file():
        names = shipped_model_names()
        raise InvalidArgument(f"active must be {' or '.join(ACTIVE_KINDS)} (a kind to fit), a model file or a "
                              f"shipped model ({', '.join(names) or 'none'}), got {options.model!r:.60}")
    model = load_model(options.model)
    name = options.model if isinstance(options.model, str) else f"the {model.kind} model"
    k = len(model.members) if isinstance(model, CompositeModel) else 1
    if k < 2:
        raise InvalidArgument(f"active model {name} ({model.kind}) has {k} network{'s' * (k != 1)}: active "
                              "exploration needs an ensemble or residual model of at least 2 members to "
                              "disagree (or give --active ensemble / residual)")
    if json.dumps(model.object_spec, sort_keys=True) != spec.fingerprint():
        other = f"{spec.name!r}" if spec.name != model.object_name else f"this spec of {spec.name!r}"
        raise InvalidArgument(f"active model {name} was trained for {model.object_name!r}, not for {other}")
    return ActiveModel(model, model.kind, k, replace(model.config, **schedule), str(name))


def disagreement(spread, scale) -> np.ndarray:
    """The criterion of spreads (N, 3) (m, m, rad): ``sum_c spread_c / scale_c`` (N,)."""
    return (np.asarray(spread, float) / np.asarray(scale, float)).sum(axis=1)


def local_penalty(x, selected, length_scale: float) -> np.ndarray:
    """``prod_j 1 - exp(-|x_i - s_j|^2 / (2 l^2))`` (N,) for normalised points x (N, D) and the
    selected points (P, D); ones for P = 0."""
    x, selected = np.asarray(x, float), np.asarray(selected, float)
    if not len(selected):
        return np.ones(len(x))
    d2 = ((x[:, None, :] - selected[None, :, :]) ** 2).sum(axis=2)
    return np.prod(-np.expm1(-d2 / (2.0 * length_scale ** 2)), axis=1)


def _import_training():
    """Import what training needs (the first fit would otherwise wait for it)."""
    try:
        import torch  # noqa: F401

        from . import composite, physics  # noqa: F401
        import scipy.optimize  # noqa: F401
    except Exception:  # the first fit imports them again and reports what is missing
        pass


class _Cancelled(Exception):
    """Raised inside a background training that is no longer wanted."""


class ActiveChooser:
    """The push rule of active exploration (the chooser protocol of :func:`pokeplan.explore.explore_worker`).

    ``chooser(rng, pose) -> (control (3,), rule)`` picks the next push at world
    pose (3,); ``chooser.observe(features (5,), displacement (3,))`` records an
    executed push and refits on schedule. ``features`` / ``targets`` (N, 5) /
    (N, 3): the samples the file already holds (a resume). Call :meth:`close` at
    the end: it stops a background training that is still running.

    Attributes: ``refits`` (ensembles trained and put to use), ``wait_seconds``
    (how long the world waited for training), ``model`` (the ensemble in use, or
    None before the first fit).
    """

    def __init__(self, spec, config: ExploreConfig, options: ActiveOptions, start: ActiveModel, seed: int,
                 features=None, targets=None):
        self._spec, self._bounds, self._zone = spec, config.bounds, config.zone
        self._options, self._start = options, start
        self._pusher_radius = config.world.pusher_radius
        self._seed = validate.seed(seed)
        self._m = options.candidates
        self._batch = max(64, 2 * options.candidates)
        self._length = options.length_scale
        v = spec.contour.vertices
        b = config.bounds
        self._lo = np.array([v[:, 0].min(), v[:, 1].min(), -1.0, -1.0, -b.beta_max, b.d_min])
        hi = np.array([v[:, 0].max(), v[:, 1].max(), 1.0, 1.0, b.beta_max, b.d_max])
        self._span = np.where(hi - self._lo > 1e-12, hi - self._lo, 1.0)
        f0 = np.zeros((0, 5)) if features is None else np.asarray(features, float).reshape(-1, 5)
        y0 = np.zeros((0, 3)) if targets is None else np.asarray(targets, float).reshape(-1, 3)
        if len(f0) != len(y0):
            raise InvalidArgument(f"features and targets differ in length ({len(f0)} and {len(y0)})")
        cap = max(1024, 2 * len(f0))
        self._f, self._y, self._n = np.empty((cap, 5)), np.empty((cap, 3)), len(f0)
        self._f[:self._n], self._y[:self._n] = f0, y0
        self._picked, self._npicked = np.empty((256, 6)), 0  # grows by doubling
        self.model = None
        self._spread = None
        self._scale_n, self._scale_v = -1, np.ones(3)
        self.refits, self.wait_seconds = 0, 0.0
        self._fits = 0  # trainings started (their seeds' index)
        self._thread, self._result, self._cancel = None, [], threading.Event()
        if start.model is None:
            self._first_fit_at, self._next = max(options.initial, self._n), None
            # torch and scipy take seconds to import: during the random pushes, not at the first fit
            threading.Thread(target=_import_training, name="pokeplan-import", daemon=True).start()
        else:
            self._use(start.model)
            self._first_fit_at, self._next = None, self._n + options.refit_every

    # --- the chooser protocol ---------------------------------------------------------------------
    def __call__(self, rng: np.random.Generator, pose) -> tuple[np.ndarray, str]:
        """The next push's control (3,) (s, beta, d) at world ``pose`` and the rule that chose it."""
        if self.model is None:
            if self._n < self._first_fit_at:
                control, homing = sample_push(rng, self._spec, pose, self._bounds, self._zone)
                return control, "homing" if homing else "random"
            self._refit_point()
        homing = self._zone.distance(pose) > self._zone.safe_radius
        cand = self._homing_candidates(rng, pose) if homing else self._bounds.sample(rng, self._m)
        feats = self._spec.features(cand)
        x = self.normalise(feats)
        score = self.score(feats, x)
        i = int(np.argmax(score))
        self._remember(x[i])
        return cand[i], "active_homing" if homing else "active"

    def observe(self, features, displacement):
        """Record an executed push: features (5,), displacement (3,) (m, m, rad)."""
        if self._n == len(self._f):
            self._f = np.concatenate([self._f, np.empty_like(self._f)])
            self._y = np.concatenate([self._y, np.empty_like(self._y)])
        self._f[self._n], self._y[self._n] = features, displacement
        self._n += 1
        if self._next is not None and self._n >= self._next:
            self._refit_point()

    def close(self):
        """Stop a background training that is still running (its result is not used)."""
        self._cancel.set()
        if self._thread is not None:
            self._thread.join(timeout=_JOIN_ON_CLOSE_S)
            self._thread = None

    # --- scoring ------------------------------------------------------------------------------------
    @property
    def samples(self) -> int:
        """Samples the chooser has seen (the file's before the run, and the run's)."""
        return self._n

    @property
    def selected(self) -> np.ndarray:
        """Normalised features (P, 6) of the pushes selected since the ensemble last changed."""
        return self._picked[:self._npicked].copy()

    def normalise(self, features) -> np.ndarray:
        """Features (N, 5) -> (N, 6) (x_p, y_p, cos alpha, sin alpha, beta, d) scaled to [0, 1] by fixed bounds."""
        f = np.asarray(features, float)
        x = np.column_stack([f[:, 0], f[:, 1], np.cos(f[:, 2]), np.sin(f[:, 2]), f[:, 3], f[:, 4]])
        return (x - self._lo) / self._span

    def scale(self) -> np.ndarray:
        """The criterion's per-component scale (3,): the std of the targets seen so far (m, m, rad)."""
        if self._scale_n != self._n:  # once per sample
            if self._n >= MIN_SCALE_SAMPLES or self._start.model is None:
                s = self._y[:self._n].std(axis=0) if self._n >= 2 else np.ones(3)
            else:  # a model file on a (nearly) empty file: the scale its networks were trained with
                s = np.asarray(self._start.model.members[0].out_scale, float)
            self._scale_n, self._scale_v = self._n, np.maximum(s, 1e-9)
        return self._scale_v

    def score(self, features, x=None) -> np.ndarray:
        """Score (N,) of candidate features (N, 5): disagreement times the local penalty."""
        if self.model is None:
            raise PokeplanError("the active chooser has no ensemble yet (fewer samples than initial)")
        spread = self._spread(np.asarray(features, float))
        x = self.normalise(features) if x is None else x
        return disagreement(spread, self.scale()) * local_penalty(x, self._picked[:self._npicked], self._length)

    def _homing_candidates(self, rng, pose) -> np.ndarray:
        """M controls (M, 3) that point home, rejection-sampled like :func:`pokeplan.explore.sample_push`."""
        got, n = [], 0
        for _ in range(max(1, 100_000 // self._batch)):
            cand = self._bounds.sample(rng, self._batch)
            ok = cand[self._zone.points_home(self._spec, pose, cand)]
            got.append(ok)
            n += len(ok)
            if n >= self._m:
                return np.concatenate(got)[:self._m]
        raise PokeplanError("no push points back to the safe centre (return_cone too narrow?)")

    def _remember(self, x):
        if self._npicked == len(self._picked):
            self._picked = np.concatenate([self._picked, np.empty_like(self._picked)])
        self._picked[self._npicked] = x
        self._npicked += 1

    def _use(self, model):
        """Put ``model`` to use (resolved once: its members' spread, or predict_with_uncertainty's)."""
        from .composite import CompositeModel

        self.model = model
        if isinstance(model, CompositeModel) and len(model.members) >= 2:
            members = model.members  # the spread without the prior's prediction: the same numbers, cheaper

            def spread(f):
                return np.stack([m.predict(f) for m in members]).std(axis=0, ddof=1)
        else:
            def spread(f):
                return model.predict_with_uncertainty(f)[1]
        self._spread = spread
        self._npicked = 0

    # --- refits -------------------------------------------------------------------------------------
    def _refit_point(self):
        """At t samples: the first fit (the world waits), or swap in the training started one period
        ago (waiting only if it is still running); then start training on the samples up to t."""
        t = self._n
        t0 = time.perf_counter()
        first = self.model is None
        if first:
            self._use(self._train(self._f[:t].copy(), self._y[:t].copy(), self._next_seed(), None))
            self.refits += 1
        elif self._thread is not None:
            self._thread.join()
            self._thread = None
            (kind, value), = self._result
            self._result = []
            if kind == "error":
                raise value
            self._use(value)
            self.refits += 1
        self.wait_seconds += time.perf_counter() - t0
        self._next = t + self._options.refit_every
        if not first and t >= MIN_SAMPLES:
            self._start_training(self._f[:t].copy(), self._y[:t].copy())

    def _next_seed(self) -> int:
        k = self._fits
        self._fits += 1
        return int(np.random.SeedSequence([self._seed, k]).generate_state(1, np.uint64)[0] >> np.uint64(1))

    def _start_training(self, f, y):
        seed = self._next_seed()
        out = self._result

        def work():
            try:
                out.append(("model", self._train(f, y, seed, self._cancel)))
            except _Cancelled:
                out.append(("error", _Cancelled()))
            except BaseException as exc:  # handed to the chooser's thread at the join
                out.append(("error", exc))

        self._thread = threading.Thread(target=work, name="pokeplan-refit", daemon=True)
        self._thread.start()

    def _train(self, f, y, seed: int, cancel: threading.Event | None):
        from .composite import fit_model

        progress = None
        if cancel is not None:
            def progress(epoch, train, val):
                if cancel.is_set():
                    raise _Cancelled()
        return fit_model(f, y, self._start.kind, self._spec, self._start.train, seed=seed,
                         members=self._start.members, progress=progress, pusher_radius=self._pusher_radius).model

    def stats(self) -> dict:
        return {"refits": self.refits, "wait_seconds": self.wait_seconds, "samples": self._n,
                "model": None if self.model is None else self.model.kind}

