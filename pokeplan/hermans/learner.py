"""The two push-score regressors (Hermans et al., III-C, IV-C) and their model file.

Each score is an epsilon-SVR on the 96-dim features of :mod:`pokeplan.hermans.features` with the
weighted sum of exponential chi-squared kernels (:func:`pokeplan.hermans.kernels.hermans_kernel`),
fitted by scikit-learn's ``SVR(kernel="precomputed")`` on the logarithm of the score:

* straight (push stability s_s, m): epsilon 0.3, C 2, gamma_local 2.5, gamma_global 2.0;
* rotate (rotate-push s_r, rad): epsilon 0.2, C 1, gamma_local 0.05, gamma_global 2.5;
* both: kernel weights local 0.3, global 0.7.

Scores are floored before the logarithm (``SCORE_FLOOR``: 0.1 mm and 1 mrad; our choice, the
paper is silent) so a push that never moved the object does not become -inf.

Prediction needs no scikit-learn: ``f(z) = sum_i a_i K(z, z_i) + b`` over the support vectors,
in NumPy. The file (safetensors) holds, per score, the whole training set (features, log
targets and which object each row came from), the support-vector indices, the dual coefficients
and the intercept; its metadata (JSON under the key ``pokeplan_hermans``) the hyper-parameters,
the feature configuration (a file made with other feature settings is refused) and provenance.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..errors import InvalidArgument, InvalidArgumentType, MissingDependency
from .features import FEATURE_CONFIG, FEATURE_DIM, shape_features
from .kernels import hermans_kernel

__all__ = ["SVRParams", "STRAIGHT", "ROTATE", "SCORE_FLOOR", "ScoreRegressor", "HermansModel", "log_score",
           "default_model_path", "load_hermans_model", "META_KEY", "FORMAT_VERSION"]

META_KEY = "pokeplan_hermans"
FORMAT_VERSION = 1
SCORE_FLOOR = {"straight": 1e-4, "rotate": 1e-3}  # m, rad
KINDS = ("straight", "rotate")
MAX_TRAINING_ROWS = 20_000  # the precomputed kernel is (n, n): 3.2 GB at this bound
MAX_FILE_BYTES = 64 << 20


@dataclass(frozen=True)
class SVRParams:
    """epsilon-SVR settings and kernel widths/weights of one score (section IV-C)."""

    epsilon: float
    C: float
    gamma_local: float
    gamma_global: float
    weight_local: float = 0.3
    weight_global: float = 0.7

    def __post_init__(self):
        for key in ("epsilon", "C", "gamma_local", "gamma_global", "weight_local", "weight_global"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise InvalidArgument(f"{key} must be a finite non-negative number, got {v!r:.20}")
        if self.C <= 0 or self.gamma_local <= 0 or self.gamma_global <= 0:
            raise InvalidArgument("C and the kernel widths gamma must be positive")

    def kernel(self, a, b) -> np.ndarray:
        return hermans_kernel(a, b, self.gamma_local, self.gamma_global, self.weight_local, self.weight_global)


STRAIGHT = SVRParams(epsilon=0.3, C=2.0, gamma_local=2.5, gamma_global=2.0)
ROTATE = SVRParams(epsilon=0.2, C=1.0, gamma_local=0.05, gamma_global=2.5)
_DEFAULT_PARAMS = {"straight": STRAIGHT, "rotate": ROTATE}


def log_score(score, kind: str) -> np.ndarray:
    """The regression target: ``log(max(score, SCORE_FLOOR[kind]))``."""
    if kind not in KINDS:
        raise InvalidArgument(f"kind must be 'straight' or 'rotate', got {kind!r:.20}")
    return np.log(np.maximum(np.asarray(score, dtype=float), SCORE_FLOOR[kind]))


def _check_features(z, name: str = "features") -> np.ndarray:
    try:
        z = np.asarray(z, dtype=float)
    except (TypeError, ValueError):
        raise InvalidArgumentType(f"{name} must be an array (N, {FEATURE_DIM}) of numbers") from None
    if z.ndim != 2 or z.shape[1] != FEATURE_DIM:
        raise InvalidArgument(f"{name} must have shape (N, {FEATURE_DIM}), got {z.shape}")
    if not np.all(np.isfinite(z)) or np.any(z < 0):
        raise InvalidArgument(f"{name} must be finite, non-negative histogram values")
    return z


@dataclass(frozen=True, eq=False)
class ScoreRegressor:
    """One fitted SVR: training features (n, 96), log targets (n,), the object index of each row
    (n,), support indices (m,), dual coefficients (m,), intercept; ``predict`` in NumPy."""

    params: SVRParams
    features: np.ndarray
    targets: np.ndarray
    groups: np.ndarray
    support: np.ndarray
    dual_coef: np.ndarray
    intercept: float

    @classmethod
    def fit(cls, features, targets, params: SVRParams, groups=None) -> "ScoreRegressor":
        """Fit ``SVR(kernel="precomputed")`` on features (n, 96) and log targets (n,)."""
        try:
            from sklearn.svm import SVR
        except ImportError:
            raise MissingDependency("the Hermans baseline needs scikit-learn to fit (pip install scikit-learn)") \
                from None
        z = _check_features(features)
        y = np.asarray(targets, dtype=float).reshape(-1)
        if len(y) != len(z) or len(z) < 2:
            raise InvalidArgument(f"need at least 2 rows and one target per row, got {len(z)} rows, {len(y)} targets")
        if len(z) > MAX_TRAINING_ROWS:
            raise InvalidArgument(f"at most {MAX_TRAINING_ROWS} training rows (the kernel is n x n), got {len(z)}")
        if not np.all(np.isfinite(y)):
            raise InvalidArgument("targets must be finite (take log_score of the scores)")
        g = np.zeros(len(z), dtype=np.int64) if groups is None else np.asarray(groups, dtype=np.int64).reshape(-1)
        if len(g) != len(z):
            raise InvalidArgument("groups must have one entry per row")
        svr = SVR(kernel="precomputed", C=params.C, epsilon=params.epsilon)
        svr.fit(params.kernel(z, z), y)
        return cls(params, z, y, g, np.asarray(svr.support_, np.int64), np.asarray(svr.dual_coef_[0], float),
                   float(svr.intercept_[0]))

    def predict(self, features) -> np.ndarray:
        """Predicted log scores (N,) for features (N, 96)."""
        z = _check_features(features)
        if len(self.support) == 0:
            return np.full(len(z), self.intercept)
        return self.params.kernel(z, self.features[self.support]) @ self.dual_coef + self.intercept


class HermansModel:
    """The two regressors: ``straight`` predicts log s_s (lower is a more stable push), ``rotate``
    log s_r (higher turns the object more). Either may be None (not trained)."""

    def __init__(self, straight: ScoreRegressor | None, rotate: ScoreRegressor | None, meta: dict | None = None):
        if straight is None and rotate is None:
            raise InvalidArgument("a HermansModel needs at least one of the two regressors")
        self.straight, self.rotate = straight, rotate
        self.meta = dict(meta or {})

    @classmethod
    def fit(cls, straight=None, rotate=None, params: dict | None = None, meta: dict | None = None) -> "HermansModel":
        """Fit from ``straight`` and ``rotate``, each None or ``(features (n, 96), scores (n,))`` or
        ``(features, scores, groups)``; scores are raw (m, rad): the log is taken here."""
        params = {**_DEFAULT_PARAMS, **(params or {})}
        fitted = {}
        for kind, data in (("straight", straight), ("rotate", rotate)):
            if data is None:
                fitted[kind] = None
                continue
            if not isinstance(data, (tuple, list)) or len(data) not in (2, 3):
                raise InvalidArgumentType(f"{kind} must be (features, scores) or (features, scores, groups)")
            groups = data[2] if len(data) == 3 else None
            fitted[kind] = ScoreRegressor.fit(data[0], log_score(data[1], kind), params[kind], groups)
        return cls(fitted["straight"], fitted["rotate"], meta)

    def _need(self, kind: str) -> ScoreRegressor:
        reg = getattr(self, kind)
        if reg is None:
            raise InvalidArgument(f"this Hermans model has no {kind} regressor")
        return reg

    def predict_straight(self, features) -> np.ndarray:
        """Predicted log push-stability scores (N,) (log m; lower is better)."""
        return self._need("straight").predict(features)

    def predict_rotate(self, features) -> np.ndarray:
        """Predicted log rotate-push scores (N,) (log rad; higher is better)."""
        return self._need("rotate").predict(features)

    def predict_contacts(self, spec, s) -> dict:
        """Both predictions at contour parameters ``s`` (N,) of ``spec``: ``{"straight": (N,), "rotate": (N,)}``
        (a missing regressor gives None)."""
        z = shape_features(spec, s)
        return {kind: (getattr(self, kind).predict(z) if getattr(self, kind) is not None else None) for kind in KINDS}

    # --- file --------------------------------------------------------------------------------
    def save(self, path, extra_meta: dict | None = None) -> Path:
        """Write the model as one safetensors file (atomically); see the module docstring."""
        from safetensors.numpy import save as st_save

        from .. import __version__
        from ..files import atomic_write
        from ..model import ModelError

        if not isinstance(path, (str, Path)) or not str(path):
            raise InvalidArgumentType(f"path must be a file path, got {type(path).__name__}")
        path = Path(path)
        if not path.parent.is_dir():
            raise ModelError(f"cannot write {path}: directory {path.parent} does not exist")
        tensors, kinds = {}, {}
        for kind in KINDS:
            reg = getattr(self, kind)
            if reg is None:
                continue
            tensors.update({f"{kind}.features": np.ascontiguousarray(reg.features),
                            f"{kind}.targets": np.ascontiguousarray(reg.targets),
                            f"{kind}.groups": np.ascontiguousarray(reg.groups),
                            f"{kind}.support": np.ascontiguousarray(reg.support),
                            f"{kind}.dual_coef": np.ascontiguousarray(reg.dual_coef),
                            f"{kind}.intercept": np.array([reg.intercept])})
            kinds[kind] = asdict(reg.params)
        meta = {**self.meta, **(extra_meta or {}), "format_version": FORMAT_VERSION, "kind": "hermans",
                "regressors": kinds, "features": FEATURE_CONFIG, "score_floor": SCORE_FLOOR,
                "pokeplan_version": __version__}
        blob = st_save(tensors, metadata={META_KEY: json.dumps(meta, sort_keys=True)})
        return atomic_write(path, lambda fh: fh.write(blob), error=ModelError, what="Hermans model")

    @classmethod
    def load(cls, path) -> "HermansModel":
        """Read a file written by :meth:`save`; a missing, foreign or inconsistent file is a
        one-line :class:`pokeplan.model.ModelError`."""
        from ..files import safetensors_parts
        from ..model import ModelError

        if not isinstance(path, (str, Path)) or not str(path):
            raise InvalidArgumentType(f"path must be a file path, got {type(path).__name__}")
        path = Path(path)
        if not path.is_file():
            raise ModelError(f"Hermans model file {path} does not exist")
        if path.stat().st_size > MAX_FILE_BYTES:
            raise ModelError(f"{path} is larger than {MAX_FILE_BYTES >> 20} MB; not a Hermans model")
        data = path.read_bytes()
        try:
            tensors, metadata = safetensors_parts(data)
            meta = json.loads(metadata[META_KEY])
        except (ValueError, KeyError, TypeError, RecursionError):
            raise ModelError(f"{path} is not a Hermans model file (a safetensors file with "
                             f"{META_KEY} metadata)") from None
        if not isinstance(meta, dict) or meta.get("kind") != "hermans":
            raise ModelError(f"{path} is not a Hermans model file")
        if meta.get("format_version") != FORMAT_VERSION:
            raise ModelError(f"{path} has Hermans model format {meta.get('format_version')!r:.20}; this pokeplan "
                             f"reads {FORMAT_VERSION}")
        if meta.get("features") != FEATURE_CONFIG:
            raise ModelError(f"{path} was trained on other shape features ({meta.get('features')!r:.80}); retrain it")
        regs = {}
        try:
            for kind in KINDS:
                p = (meta.get("regressors") or {}).get(kind)
                if p is None:
                    regs[kind] = None
                    continue
                z = tensors[f"{kind}.features"]
                support = tensors[f"{kind}.support"].astype(np.int64)
                dual = tensors[f"{kind}.dual_coef"].astype(float)
                if (z.ndim != 2 or z.shape[1] != FEATURE_DIM or support.shape != dual.shape
                        or (len(support) and (support.min() < 0 or support.max() >= len(z)))
                        or not np.all(np.isfinite(dual))):
                    raise ModelError(f"{path}: the {kind} regressor's arrays are inconsistent")
                regs[kind] = ScoreRegressor(SVRParams(**p), z, tensors[f"{kind}.targets"], tensors[f"{kind}.groups"],
                                            support, dual, float(tensors[f"{kind}.intercept"][0]))
        except KeyError as exc:
            raise ModelError(f"{path}: the Hermans model file is missing {exc}") from None
        except (TypeError, InvalidArgument) as exc:
            raise ModelError(f"{path}: malformed Hermans model ({str(exc)[:80]})") from None
        if regs["straight"] is None and regs["rotate"] is None:
            raise ModelError(f"{path} holds no regressor")
        keep = {k: v for k, v in meta.items() if k not in ("regressors", "features", "format_version", "kind")}
        return cls(regs["straight"], regs["rotate"], keep)


def default_model_path() -> Path:
    """The shipped model: ``hermans.safetensors`` in :func:`pokeplan.model.default_models_dir`."""
    from ..model import default_models_dir

    return default_models_dir() / "hermans.safetensors"


def load_hermans_model(model=None) -> HermansModel:
    """A :class:`HermansModel` as given, or read from a path, or the shipped one for None."""
    if isinstance(model, HermansModel):
        return model
    if model is None:
        return HermansModel.load(default_model_path())
    if isinstance(model, (str, Path)):
        return HermansModel.load(model)
    raise InvalidArgumentType(f"model must be a HermansModel, a path or None, got {type(model).__name__}")
