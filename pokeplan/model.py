"""The forward model: push features -> SE(2) displacement (Kayser et al., III-B).

Input: push features ``(N, 5)`` <x_p, y_p, alpha_p, beta_p, d_p> (object frame,
meters and radians, see :mod:`pokeplan.objects`). ``alpha_p`` is an angle,
so the network sees it as ``(cos alpha, sin alpha)``: 6 inputs, each min-max
normalised to [-1, 1] with bounds taken from the training split and stored
in the model file. Output: the displacement ``(N, 3)`` <dx, dy, dgamma> in the
object frame before the push; the network predicts standardised targets and
the model maps them back to meters and radians.

Loss per sample (the SE(2) loss): ``sqrt(e_x^2 + e_y^2) + eta * |wrap(e_gamma)|``,
averaged over the batch, eta = 0.5.

Files: one ``.safetensors`` file holding the tensors and, in its header's
metadata, a JSON document (format version, feature bounds, architecture,
eta, the object spec, a hash of the training data, test metrics, package
version). Nothing is unpickled.

Inference: :meth:`ForwardModel.predict` runs in NumPy with normalisation
folded into the first and last layers (cheap for the planner's small
batches); :meth:`ForwardModel.predict_torch` runs the same weights in torch
for large batches. They agree to 1e-6.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from . import __version__, se2
from .errors import InvalidArgument, InvalidArgumentType, PokeplanError
from .files import atomic_write, check_output
from .validate import integer, number, push_features
from .validate import seed as validate_seed

__all__ = [
    "FORMAT_VERSION", "ModelConfig", "Metrics", "ForwardModel", "FitResult", "ModelError",
    "encode_features", "se2_errors", "evaluate", "fit", "search", "load_model", "split_indices",
    "check_training_data", "check_same_object", "check_model_output", "MIN_SAMPLES", "MODEL_KINDS",
    "read_model_file", "write_model_file", "is_model",
]

FORMAT_VERSION = 2  # 2: the file names its kind (physics, residual, ensemble); one network is written as 1 (no kind)
_META_KEY = "pokeplan_model"
MIN_SAMPLES = 50
ACTIVATIONS = ("relu", "tanh", "elu")
MAX_WIDTH = 4096  # units per hidden layer
MAX_DEPTH = 16  # hidden layers
MAX_MODEL_BYTES = 256 << 20
MAX_FEATURE = 1000.0  # |feature| and |displacement| (m, rad) beyond this are not pushes on a table


class ModelError(PokeplanError):
    """A model file that cannot be used, or data a model cannot be trained on."""


# --- features and errors ---------------------------------------------------------------
def encode_features(features) -> np.ndarray:
    """Features (N, 5) -> network inputs (N, 6): x_p, y_p, cos a, sin a, beta_p, d_p."""
    f = np.asarray(features, dtype=float)
    if f.ndim != 2 or f.shape[1] != 5:
        raise ModelError(f"push features must have shape (N, 5), got {f.shape}")
    out = np.empty((len(f), 6))
    out[:, :2] = f[:, :2]
    out[:, 2] = np.cos(f[:, 2])
    out[:, 3] = np.sin(f[:, 2])
    out[:, 4:] = f[:, 3:]
    return out


def se2_errors(pred, true):
    """Per-sample translation error (m) and absolute wrapped angle error (rad), each (N,)."""
    pred, true = np.asarray(pred, float), np.asarray(true, float)
    return (np.hypot(pred[:, 0] - true[:, 0], pred[:, 1] - true[:, 1]),
            np.abs(se2.angle_difference(pred[:, 2], true[:, 2])))


@dataclass(frozen=True)
class Metrics:
    """Mean errors over ``n`` samples: meters, radians, and translation + eta * angle."""

    n: int
    translation_error_m: float
    angle_error_rad: float
    se2_error: float

    @classmethod
    def of(cls, pred, true, eta: float) -> "Metrics":
        t, a = se2_errors(pred, true)
        return cls(len(t), float(t.mean()), float(a.mean()), float(t.mean() + eta * a.mean()))

    def to_dict(self) -> dict:
        return asdict(self)


# --- configuration -----------------------------------------------------------------------
@dataclass(frozen=True)
class ModelConfig:
    """Architecture and training settings. Defaults: the paper's 1 x 100 ReLU MLP."""

    hidden: tuple[int, ...] = (100,)
    activation: str = "relu"
    eta: float = 0.5
    learning_rate: float = 1e-3
    weight_decay: float = 0.0
    batch_size: int = 64
    max_epochs: int = 800
    patience: int = 60  # epochs without validation improvement before stopping
    # an exponential moving average of the weights, updated after every optimiser step with this decay
    # (0: none, the trained weights themselves); validation, early stopping and the returned network use
    # the average. 0.999 averages over about 1000 steps: it removes most of the jitter a constant
    # learning rate leaves in the weights (box_com's 64 x 64: 4.26 -> 3.74 mm / 0.050 -> 0.045 rad on its
    # test split, experiments/results/train_box_com_plain.json and train_box_com_64.json)
    ema_decay: float = 0.0

    def __post_init__(self):
        hidden = self.hidden
        if isinstance(hidden, (str, bytes)) or not isinstance(hidden, (tuple, list)):
            raise InvalidArgumentType(f"hidden must be a tuple of layer widths, got {type(hidden).__name__}")
        if not 1 <= len(hidden) <= MAX_DEPTH:
            raise InvalidArgument(f"hidden needs 1 to {MAX_DEPTH} layer widths, got {len(hidden)}")
        hidden = tuple(integer(h, "hidden width", 1, MAX_WIDTH) for h in hidden)
        if self.activation not in ACTIVATIONS:
            raise InvalidArgument(f"activation must be one of {', '.join(ACTIVATIONS)}, got {self.activation!r:.30}")
        number(self.eta, "eta", 0.0)
        number(self.learning_rate, "learning_rate", 0.0, low_open=True)
        number(self.weight_decay, "weight_decay", 0.0)
        for key in ("batch_size", "max_epochs", "patience"):
            integer(getattr(self, key), key, 1)
        number(self.ema_decay, "ema_decay", 0.0, 1.0, high_open=True)
        for key in ("eta", "learning_rate", "weight_decay", "ema_decay"):
            object.__setattr__(self, key, float(getattr(self, key)))
        object.__setattr__(self, "hidden", hidden)

    def check_trainable(self) -> "ModelConfig":
        """Raise InvalidArgument for settings no training should run with (a learning rate above 1,
        a batch above 65536, more than 100,000 epochs, eta above 100). A model file is loaded
        whatever its training settings were; :func:`fit` and :func:`search` call this."""
        number(self.eta, "eta", 0.0, 100.0)
        number(self.learning_rate, "learning_rate", 0.0, 1.0, low_open=True)
        number(self.weight_decay, "weight_decay", 0.0, 1.0)
        integer(self.batch_size, "batch_size", 1, 1 << 16)
        integer(self.max_epochs, "max_epochs", 1, 100_000)
        integer(self.patience, "patience", 1, 100_000)
        return self

    def to_dict(self) -> dict:
        """The settings as JSON; ``ema_decay`` only when set, so a file trained without it reads as
        before in versions that do not know it."""
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        if not d["ema_decay"]:
            del d["ema_decay"]
        return d


# --- the model -------------------------------------------------------------------------------
class ModelFacts:
    """What every kind of model says of itself from its metadata ``meta``: the object it learned."""

    meta: dict

    @property
    def object_spec(self) -> dict:
        return self.meta.get("object", {})

    @property
    def object_name(self) -> str:
        return self.object_spec.get("name", "?")


class ForwardModel(ModelFacts):
    """A trained forward model; immutable after construction.

    Attributes:
        weights: list of (W (out, in), b (out,)) float32 arrays of the raw network.
        in_low, in_high: (6,) bounds of the encoded inputs (min-max normalisation).
        out_mean, out_scale: (3,) target standardisation.
        config: the ModelConfig it was trained with.
        meta: the JSON metadata (object spec, data hash, metrics, ...).
    """

    kind = "mlp"

    def __init__(self, weights, in_low, in_high, out_mean, out_scale, config: ModelConfig, meta: dict):
        self.weights = [(np.asarray(w, np.float32), np.asarray(b, np.float32)) for w, b in weights]
        self.in_low = np.asarray(in_low, float)
        self.in_high = np.asarray(in_high, float)
        self.out_mean = np.asarray(out_mean, float)
        self.out_scale = np.asarray(out_scale, float)
        self.config = config
        self.meta = dict(meta)
        self._check_shapes()
        self._act = {"relu": _relu, "tanh": np.tanh, "elu": _elu}[config.activation]
        self._folded = self._fold()
        self._hidden, self._last = self._folded[:-1], self._folded[-1]
        self._torch = None

    def _check_shapes(self):
        """Raise ModelError unless the layers chain 6 -> hidden... -> 3 and every number is finite."""
        widths = [6, *self.config.hidden, 3]
        if len(self.weights) != len(widths) - 1:
            raise ModelError(f"the model has {len(self.weights)} layers, its config says {len(widths) - 1}")
        for i, (w, b) in enumerate(self.weights):
            if w.shape != (widths[i + 1], widths[i]) or b.shape != (widths[i + 1],):
                raise ModelError(f"layer {i} has weights {w.shape} and bias {b.shape}, expected "
                                 f"{(widths[i + 1], widths[i])} and {(widths[i + 1],)}")
        for key, n in (("in_low", 6), ("in_high", 6), ("out_mean", 3), ("out_scale", 3)):
            if getattr(self, key).shape != (n,):
                raise ModelError(f"{key} has shape {getattr(self, key).shape}, expected ({n},)")
        if np.any(self.in_high < self.in_low) or np.any(self.out_scale <= 0):
            raise ModelError("the model's normalisation is invalid (in_high below in_low, or out_scale not positive)")
        arrays = [a for wb in self.weights for a in wb] + [self.in_low, self.in_high, self.out_mean, self.out_scale]
        if not all(np.all(np.isfinite(a)) for a in arrays):
            raise ModelError("the model holds NaN or infinite weights")

    # normalisation folded into the first and last layers: x -> W'x + b' on raw encodings
    def _fold(self):
        span = np.where(self.in_high - self.in_low > 1e-12, self.in_high - self.in_low, 1.0)
        a = 2.0 / span
        c = -2.0 * self.in_low / span - 1.0
        layers = [(w.astype(float).T.copy(), b.astype(float)) for w, b in self.weights]  # (in, out)
        w0, b0 = layers[0]
        layers[0] = (w0 * a[:, None], b0 + c @ w0)
        wl, bl = layers[-1]
        layers[-1] = (wl * self.out_scale[None, :], bl * self.out_scale + self.out_mean)
        return [(_flush_subnormals(w.astype(np.float32)), _flush_subnormals(b.astype(np.float32)))
                for w, b in layers]

    @property
    def eta(self) -> float:
        return self.config.eta

    def predict(self, features) -> np.ndarray:
        """Features (N, 5) -> displacements (N, 3) in the object frame (NumPy path).

        Features with NaN or infinite values raise :class:`InvalidArgument`
        (a ``ValueError``) naming the first bad row: a silent NaN displacement
        would turn into a NaN pose downstream. Written for small batches:
        in-place float32 operations, no temporaries beyond one array per layer.
        """
        f = push_features(features)
        h = np.empty((len(f), 6), dtype=np.float32)
        h[:, :2] = f[:, :2]
        np.cos(f[:, 2], out=h[:, 2], casting="same_kind")
        np.sin(f[:, 2], out=h[:, 3], casting="same_kind")
        h[:, 4:] = f[:, 3:]
        act = self._act
        for w, b in self._hidden:
            h = h @ w
            h += b
            h = act(h)
        h = h @ self._last[0]
        h += self._last[1]
        return h.astype(float)

    has_spread = False  # predict_with_uncertainty's spread is zero (the planner's risk skips it)

    def predict_with_uncertainty(self, features) -> tuple[np.ndarray, np.ndarray]:
        """(mean (N, 3), spread (N, 3)): one network has no spread, so the spread is zero."""
        mean = self.predict(features)
        return mean, np.zeros_like(mean)

    def hidden_features(self, features) -> np.ndarray:
        """The last hidden layer's activations (N, width) for features (N, 5); the output is
        ``hidden_features(f) @ W + b`` with ``W, b = last_layer`` (meters and radians)."""
        f = push_features(features)
        h = encode_features(f).astype(np.float32)
        for w, b in self._hidden:
            h = self._act(h @ w + b)
        return h.astype(float)

    @property
    def last_layer(self) -> tuple[np.ndarray, np.ndarray]:
        """The folded output layer (W (width, 3), b (3,)), mapping hidden activations to meters and radians."""
        return self._last[0].astype(float), self._last[1].astype(float)

    def with_output_correction(self, dw, db, meta: dict | None = None) -> "ForwardModel":
        """A copy whose output gains ``hidden_features(f) @ dw + db`` (dw (width, 3), db (3,), meters
        and radians): the last-layer correction of online adaptation. This model is unchanged."""
        w, b = self.weights[-1]
        dw, db = np.asarray(dw, float), np.asarray(db, float)
        w_new = w + (dw / self.out_scale[None, :]).T
        b_new = b + db / self.out_scale
        return ForwardModel([*self.weights[:-1], (w_new, b_new)], self.in_low, self.in_high, self.out_mean,
                            self.out_scale, self.config, meta if meta is not None else self.meta)

    def predict_torch(self, features, device: str = "cpu") -> np.ndarray:
        """The same as :meth:`predict`, run by torch (faster for batches of 10^4 and more)."""
        import torch

        net = self.torch_module(device)
        x = torch.as_tensor(encode_features(push_features(features)), dtype=torch.float32, device=device)
        with torch.inference_mode():
            return net(x).double().cpu().numpy()

    def torch_module(self, device: str = "cpu"):
        """A torch module mapping raw encoded inputs (N, 6) to displacements (N, 3)."""
        if self._torch is None or self._torch[0] != device:
            import torch

            mods = []
            for i, (w, b) in enumerate(self._folded):
                lin = torch.nn.Linear(w.shape[0], w.shape[1])
                with torch.no_grad():
                    lin.weight.copy_(torch.from_numpy(w.T.copy()))
                    lin.bias.copy_(torch.from_numpy(b))
                mods.append(lin)
                if i < len(self._folded) - 1:
                    mods.append(_torch_activation(self.config.activation))
            self._torch = (device, torch.nn.Sequential(*mods).to(device).eval())
        return self._torch[1]

    # --- files -----------------------------------------------------------------------------------
    def tensors(self, prefix: str = "") -> dict[str, np.ndarray]:
        """The arrays of this network for a safetensors file, names prefixed by ``prefix``."""
        tensors = {}
        for i, (w, b) in enumerate(self.weights):
            tensors[f"{prefix}layer{i}.weight"] = np.ascontiguousarray(w)
            tensors[f"{prefix}layer{i}.bias"] = np.ascontiguousarray(b)
        for key in ("in_low", "in_high", "out_mean", "out_scale"):
            tensors[prefix + key] = getattr(self, key).astype(np.float64)
        return tensors

    def save(self, path, inputs=()) -> Path:
        """Write the model atomically (temporary file, then rename). Refuses a path that is
        one of ``inputs``, the dataset the model was trained on (``meta["dataset"]``), or any
        existing SQLite dataset."""
        # one network keeps format 1 (no kind: an older pokeplan reads it); the other kinds are format 2
        meta = dict(self.meta, format_version=1, config=self.config.to_dict(), layers=len(self.weights))
        return write_model_file(path, self.tensors(), meta, inputs)

    @classmethod
    def load(cls, path) -> "ForwardModel":
        """Read a one-network model file; a truncated, foreign or newer-format file is a ModelError,
        and so is a file of another kind (read those with :func:`load_model`)."""
        model = read_model_file(path)
        if not isinstance(model, ForwardModel):
            raise ModelError(f"{path} holds a {model.kind} model, not one network; read it with load_model")
        return model

    @classmethod
    def from_parts(cls, tensors: dict, meta: dict, prefix: str = "") -> "ForwardModel":
        """A network from a file's tensors and its own metadata (``config``, ``layers``)."""
        config, weights, rest = network_parts(tensors, meta, prefix)
        return cls(weights, *(tensors[prefix + k] for k in ("in_low", "in_high", "out_mean", "out_scale")), config,
                   rest)


def network_parts(tensors: dict, meta: dict, prefix: str = "", own_keys=()) -> tuple:
    """(config, layers [(W, b)], the rest of the metadata) of a network in a model file; the rest
    leaves out the file's own keys (format, kind, config, layers and ``own_keys``). Raises
    KeyError, TypeError or ValueError on a malformed file (read_model_file makes them one line)."""
    cfg = meta["config"]
    if not isinstance(cfg, dict) or not isinstance(cfg.get("hidden"), list):
        raise TypeError("config must be an object with a list 'hidden'")
    config = ModelConfig(**{**cfg, "hidden": tuple(cfg["hidden"])})
    layers = meta["layers"]
    if isinstance(layers, bool) or not isinstance(layers, int) or not 1 <= layers <= MAX_DEPTH + 1:
        raise ValueError(f"'layers' is {layers!r:.20}")
    if not isinstance(meta.get("object", {}), dict):
        raise TypeError("'object' must be an object description")
    weights = [(tensors[f"{prefix}layer{i}.weight"], tensors[f"{prefix}layer{i}.bias"]) for i in range(layers)]
    skip = {"config", "layers", "format_version", "kind", *own_keys}
    return config, weights, {k: v for k, v in meta.items() if k not in skip}


MODEL_KINDS = ("mlp", "physics", "residual", "ensemble", "conditioned")


def write_model_file(path, tensors: dict, meta: dict, inputs=()) -> Path:
    """Write ``tensors`` and the JSON ``meta`` as one safetensors model file, atomically; refuses
    ``inputs``, the dataset named in ``meta["dataset"]`` and any existing SQLite file."""
    from safetensors.numpy import save as st_save

    path = check_model_output(path, inputs=(*inputs, meta.get("dataset")))
    blob = st_save(tensors, metadata={_META_KEY: json.dumps(meta, sort_keys=True)})
    return atomic_write(path, lambda fh: fh.write(blob), error=ModelError, what="model",
                        inputs=(*inputs, meta.get("dataset")))


def read_model_file(path):
    """Read any model file: the kind its metadata names (``mlp`` when it names none, as format 1
    files do) decides the class. A truncated, foreign, newer-format or unknown-kind file is a
    one-line ModelError."""
    from .files import safetensors_parts

    path = Path(path)
    try:
        is_dir, is_file = path.is_dir(), path.is_file()
    except OSError as exc:  # the OS refuses the name (too long, ...)
        raise ModelError(f"cannot read model file {path}: {exc.strerror}") from None
    if is_dir:
        raise ModelError(f"{path} is a directory, not a model file")
    if not is_file:
        raise ModelError(f"model file {path} does not exist")
    try:
        if path.stat().st_size > MAX_MODEL_BYTES:
            raise ModelError(f"{path} is larger than {MAX_MODEL_BYTES >> 20} MB; not a pokeplan model")
        data = path.read_bytes()
    except OSError as exc:
        raise ModelError(f"cannot read model file {path}: {exc.strerror}") from None
    try:
        tensors, metadata = safetensors_parts(data)
    except ValueError as exc:
        raise ModelError(f"{path} is not a readable model file (truncated or not safetensors: "
                         f"{str(exc)[:80]})") from None
    raw = metadata.get(_META_KEY)
    if raw is None:
        raise ModelError(f"{path} is a safetensors file but not a pokeplan model")
    try:
        meta = json.loads(raw)
    except (ValueError, RecursionError):
        raise ModelError(f"{path}: the model metadata is not JSON") from None
    if not isinstance(meta, dict):
        raise ModelError(f"{path}: the model metadata is a JSON {type(meta).__name__}, not an object")
    version = meta.get("format_version")
    if isinstance(version, bool) or not isinstance(version, int) or not 1 <= version <= FORMAT_VERSION:
        raise ModelError(f"{path} has model format {version!r:.20}; this pokeplan reads up to {FORMAT_VERSION} "
                         "(upgrade pokeplan)")
    kind = meta.get("kind", "mlp")
    if kind not in MODEL_KINDS:
        raise ModelError(f"{path} holds a model of unknown kind {kind!r:.30}; this pokeplan reads "
                         f"{', '.join(MODEL_KINDS)} (upgrade pokeplan)")
    try:
        if kind == "mlp":
            return ForwardModel.from_parts(tensors, meta)
        if kind == "conditioned":
            from .conditioned import ConditionedModel

            return ConditionedModel.from_parts(tensors, meta)
        from .composite import CompositeModel

        return CompositeModel.from_parts(tensors, meta)
    except ModelError as exc:
        raise ModelError(f"{path}: {exc}") from None
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:  # InvalidArgument(Type) included
        raise ModelError(f"{path}: model file is incomplete or malformed ({str(exc)[:100]})") from None


def check_model_output(path, inputs=()) -> Path:
    """``path`` as a Path if a model may be written there: not a directory, its folder
    exists, not one of ``inputs`` and not an existing dataset; else a one-line error."""
    if not isinstance(path, (str, Path)) or not str(path):
        raise InvalidArgumentType(f"path must be a file path, got {type(path).__name__}")
    path = Path(path)
    if path.is_dir():
        raise ModelError(f"{path} is a directory; give a file name such as model.safetensors")
    if not path.parent.is_dir():
        raise ModelError(f"cannot write model {path}: directory {path.parent} does not exist")
    check_output(path, [p for p in inputs if isinstance(p, (str, Path))], "out")
    return path


def check_same_object(model: "ForwardModel", spec, force: bool = False, what: str = "the model") -> None:
    """Raise ModelError unless ``model`` was trained for object ``spec`` (a spec, name or TOML path)
    (or ``force``)."""
    from .objects import load_object

    model, spec = load_model(model), load_object(spec)
    if force or json.dumps(model.object_spec, sort_keys=True) == spec.fingerprint():
        return
    other = f"object {spec.name!r}" if spec.name != model.object_name else f"a different spec of {spec.name!r}"
    raise ModelError(f"{what} was trained for {model.object_name!r}, the dataset holds {other} "
                     "(--force evaluates anyway)")




def _flush_subnormals(a: np.ndarray) -> np.ndarray:
    """Zero float32 subnormals: trained weights can hold some, and x86 matrix products
    slow down a hundredfold on them (changes no prediction beyond 1e-38)."""
    a = np.array(a, dtype=np.float32)
    a[np.abs(a) < np.finfo(np.float32).tiny] = 0.0
    return a


def _relu(x):
    return np.maximum(x, 0.0, out=x)


def _elu(x):
    return np.where(x > 0, x, np.expm1(np.minimum(x, 0.0)))


def _torch_activation(name):
    import torch

    return {"relu": torch.nn.ReLU, "tanh": torch.nn.Tanh, "elu": torch.nn.ELU}[name]()


# --- shipped models --------------------------------------------------------------------------------
BASELINE_MODELS = {"hermans": "Hermans et al.'s contact scores (--policy hermans)",
                   "omrcen": "Omrčen et al.'s retina network (--policy omrcen)"}  # shipped, not forward models


def shipped_model_names() -> list[str]:
    """The shipped forward models (the baselines' own model files are not among them)."""
    return sorted(f.stem for f in default_models_dir().glob("*.safetensors") if f.stem not in BASELINE_MODELS)


def default_models_dir() -> Path:
    """Where the shipped models live.

    ``$POKEPLAN_MODELS`` if set; else ``pokeplan/default_models`` of an
    installed wheel (the repository's ``models/`` mapped into the package);
    else ``models/`` beside the package in a source checkout.
    """
    env = os.environ.get("POKEPLAN_MODELS")
    if env:
        return Path(env)
    here = Path(__file__).resolve().parent
    for cand in (here / "default_models", here.parent / "models"):
        if cand.is_dir():
            return cand
    return here.parent / "models"


def names_a_file(text: str) -> bool:
    """True when :func:`load_model` reads ``text`` as a model file path rather than a shipped name
    (it ends in .safetensors, names an existing path, or holds a path separator)."""
    try:
        exists = Path(text).exists()
    except (OSError, ValueError):
        exists = False
    return text.endswith(".safetensors") or exists or os.sep in text


def is_model(obj) -> bool:
    """True for a forward model of any kind (a network or a :class:`pokeplan.composite.CompositeModel`)."""
    from .composite import CompositeModel

    return isinstance(obj, (ForwardModel, CompositeModel))


def load_model(name_or_path):
    """A model of any kind by shipped name (``"box_uniform"``) or by file path; a model object
    is returned as it is."""
    if is_model(name_or_path):
        return name_or_path
    if not isinstance(name_or_path, (str, Path)) or not str(name_or_path):
        raise InvalidArgumentType(f"a model must be a ForwardModel, a shipped name or a .safetensors path, got "
                                  f"{type(name_or_path).__name__} {name_or_path!r:.40}")
    p = Path(str(name_or_path))
    if names_a_file(str(name_or_path)):
        return read_model_file(p)
    if str(name_or_path) in BASELINE_MODELS:
        raise ModelError(f"{name_or_path!r} is {BASELINE_MODELS[str(name_or_path)]}, not a forward model; "
                         f"shipped forward models: {', '.join(shipped_model_names())}")
    shipped = default_models_dir() / f"{name_or_path}.safetensors"
    if not shipped.is_file():
        names = shipped_model_names()
        raise ModelError(f"unknown model {str(name_or_path)!r}; shipped: {', '.join(names) or 'none'} "
                         "(or give a .safetensors path)")
    return read_model_file(shipped)


# --- training --------------------------------------------------------------------------------------
def _as_float_arrays(*arrays):
    if any(np.iscomplexobj(a) for a in arrays):
        raise InvalidArgumentType("features and targets must be arrays of real numbers, not complex")
    try:
        return tuple(np.asarray(a, dtype=float) for a in arrays)
    except (TypeError, ValueError):
        raise InvalidArgumentType("features and targets must be arrays of numbers") from None


def _check_object_ids(object_ids):
    if object_ids is None:
        return
    if isinstance(object_ids, str) or not hasattr(object_ids, "__iter__") \
            or not all(isinstance(i, str) for i in object_ids):
        raise InvalidArgumentType("object_ids must be a list of object names (str) or None")


def check_training_data(features, targets, object_ids=None, min_samples: int = MIN_SAMPLES) -> None:
    """Raise ModelError for data a model cannot be trained (or scored) on."""
    f, t = _as_float_arrays(features, targets)
    if f.ndim != 2 or f.shape[1] != 5 or t.shape != (len(f), 3):
        raise ModelError(f"need features (N, 5) and targets (N, 3), got {f.shape} and {t.shape}")
    if len(f) < min_samples:
        raise ModelError(f"the dataset holds {len(f)} samples; this needs at least {min_samples}")
    bad = ~np.all(np.isfinite(f), axis=1) | ~np.all(np.isfinite(t), axis=1)
    if bad.any():
        raise ModelError(f"the dataset has {int(bad.sum())} samples with NaN or infinite values "
                         f"(first at row {int(np.flatnonzero(bad)[0])})")
    huge = (np.abs(f) > MAX_FEATURE).any(axis=1) | (np.abs(t) > MAX_FEATURE).any(axis=1)
    if huge.any():
        raise ModelError(f"the dataset has {int(huge.sum())} samples with values beyond {MAX_FEATURE:g} (m or rad; "
                         f"first at row {int(np.flatnonzero(huge)[0])}): not pushes of an object on a table")
    if object_ids is not None and len(set(object_ids)) > 1:
        raise ModelError(f"the dataset mixes objects ({', '.join(sorted(set(object_ids)))}); "
                         "a forward model is for one object")


def split_indices(n: int, seed: int, fractions=(0.7, 0.15, 0.15)):
    """Shuffled train / validation / test index arrays for n samples."""
    perm = np.random.default_rng(seed).permutation(n)
    n_train = int(round(fractions[0] * n))
    n_val = int(round(fractions[1] * n))
    return perm[:n_train], perm[n_train:n_train + n_val], perm[n_train + n_val:]


def data_hash(features, targets) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(features, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(targets, dtype=np.float64).tobytes())
    return h.hexdigest()


def se2_loss_torch(pred, true, eta: float):
    """The SE(2) loss averaged over the batch: sqrt(ex^2 + ey^2) + eta * |wrap(e_gamma)|."""
    import torch

    e = pred - true
    trans = torch.sqrt(e[:, 0] ** 2 + e[:, 1] ** 2 + 1e-18)  # the epsilon keeps the gradient finite at 0
    ang = torch.remainder(e[:, 2] + math.pi, 2 * math.pi) - math.pi
    return (trans + eta * ang.abs()).mean()


@dataclass(frozen=True)
class FitResult:
    """A trained model with its learning curves and held-out metrics."""

    model: ForwardModel
    train_loss: list[float]
    val_loss: list[float]
    best_epoch: int
    best_val_loss: float
    test: Metrics | None
    baselines: dict[str, Metrics]
    seconds: float
    test_predictions: np.ndarray = field(repr=False)
    test_targets: np.ndarray = field(repr=False)


def _train_network(x_tr, y_tr, x_va, y_va, out_mean, out_scale, config: ModelConfig, seed: int,
                   progress: Callable[[int, float, float], None] | None):
    """Adam on standardised data; returns weights of the best-validation epoch (of their moving
    average with ``config.ema_decay``) and the curves (training loss of the weights as trained,
    validation loss of the network kept: the average, when there is one)."""
    import torch

    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    layers, width = [], x_tr.shape[1]
    for h in config.hidden:
        layers += [torch.nn.Linear(width, h), _torch_activation(config.activation)]
        width = h
    layers.append(torch.nn.Linear(width, 3))
    net = torch.nn.Sequential(*layers)  # float32
    opt = torch.optim.Adam(net.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    average = None
    if config.ema_decay > 0.0:
        from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

        average = AveragedModel(net, multi_avg_fn=get_ema_multi_avg_fn(config.ema_decay))
    judged = net if average is None else average.module  # the network validated, kept and returned
    def t32(a):
        return torch.as_tensor(np.asarray(a, dtype=np.float32))

    xt, yt, xv, yv = t32(x_tr), t32(y_tr), t32(x_va), t32(y_va)
    scale, mean = t32(out_scale), t32(out_mean)
    best, best_epoch, best_state = math.inf, -1, None
    train_curve, val_curve = [], []
    n = len(xt)
    for epoch in range(config.max_epochs):
        net.train()
        perm = torch.randperm(n, generator=gen)
        total = 0.0
        for i in range(0, n, config.batch_size):
            idx = perm[i:i + config.batch_size]
            pred = net(xt[idx]) * scale + mean
            loss = se2_loss_torch(pred, yt[idx], config.eta)
            opt.zero_grad()
            loss.backward()
            opt.step()
            if average is not None:
                average.update_parameters(net)
            total += loss.item() * len(idx)
        net.eval()
        judged.eval()
        with torch.no_grad():
            val = float(se2_loss_torch(judged(xv) * scale + mean, yv, config.eta))
        if not (math.isfinite(total) and math.isfinite(val)):
            raise ModelError(f"training diverged at epoch {epoch + 1} (loss {total / n:g}, validation {val:g}); "
                             f"lower learning_rate (now {config.learning_rate:g})")
        train_curve.append(total / n)
        val_curve.append(val)
        if val < best - 1e-9:
            best, best_epoch = val, epoch
            best_state = [p.detach().clone() for p in judged.parameters()]
        if progress is not None:
            progress(epoch, total / n, val)
        if epoch - best_epoch >= config.patience:
            break
    for p, b in zip(net.parameters(), best_state):
        p.data.copy_(b)
    lins = [m for m in net if isinstance(m, torch.nn.Linear)]
    weights = [(m.weight.detach().numpy().astype(np.float32), m.bias.detach().numpy().astype(np.float32))
               for m in lins]
    return weights, train_curve, val_curve, best_epoch, best


def fit(features, targets, config: ModelConfig | None = None, seed: int = 0, object_spec: dict | None = None,
        object_ids=None, progress: Callable[[int, float, float], None] | None = None,
        extra_meta: dict | None = None, score_test: bool = True, members: int = 1, prior=None,
        symmetries=()) -> FitResult:
    """Train a forward model on explored samples.

    Args:
        features: (N, 5) push features. targets: (N, 3) displacements.
        config: architecture and training settings. seed: split and initialisation.
        object_spec: the object's ``ObjectSpec.to_dict()``, stored in the model.
        progress: called after every epoch with (epoch, train loss, validation loss)
            (for every member in turn when ``members`` > 1).
        score_test: compute the test metrics and reference predictors (the
            search turns this off for its trials: they see only validation).
        members: networks to train. One gives a :class:`ForwardModel`; K > 1 an
            ensemble (:class:`pokeplan.composite.CompositeModel`) whose members each
            train on a bootstrap resample of the training split, from their own
            initialisation seed, with early stopping on the shared validation split.
        prior: a physics model (:class:`pokeplan.physics.QuasiStaticModel`): the
            networks learn the residual ``target - prior.predict(features)`` and the
            result is a ``residual`` model predicting prior + networks.
        symmetries: :class:`pokeplan.symmetry.Symmetry` objects of the object
            (:func:`pokeplan.symmetry.object_symmetries`): the training split also holds every
            training push's image under each, so one push teaches |G| (validation, test and
            the reference predictors stay the explored pushes; an ensemble's bootstrap
            resamples the training split with its images).
    The test split is the same for every kind and member count (it depends only on
    ``seed`` and N), so the kinds' test metrics compare.
    """
    import torch

    config = config or ModelConfig()
    if not isinstance(config, ModelConfig):
        raise InvalidArgumentType(f"config must be a ModelConfig, got {type(config).__name__}")
    config.check_trainable()
    seed = validate_seed(seed)
    members = integer(members, "members", 1, 64)
    if progress is not None and not callable(progress):
        raise InvalidArgumentType(f"progress must be a callable or None, got {type(progress).__name__}")
    if prior is not None and not callable(getattr(prior, "predict", None)):
        raise InvalidArgumentType(f"prior must be a physics model with predict(), got {type(prior).__name__}")
    _check_object_ids(object_ids)
    features, targets = _as_float_arrays(features, targets)
    check_training_data(features, targets, object_ids)
    t0 = time.perf_counter()
    tr, va, te = split_indices(len(features), seed)
    explored_features, explored_targets, explored_train = features, targets, tr
    symmetries = list(symmetries)
    if symmetries:
        from .symmetry import augment

        f_img, y_img = augment(features[tr], targets[tr], symmetries)
        tr = np.concatenate([tr, len(features) + np.arange(len(f_img))])
        features, targets = np.concatenate([features, f_img]), np.concatenate([targets, y_img])
    x = encode_features(features)
    lo, hi = x[tr].min(axis=0), x[tr].max(axis=0)
    span = np.where(hi - lo > 1e-12, hi - lo, 1.0)
    xn = 2.0 * (x - lo) / span - 1.0
    goal = targets
    if prior is not None:
        goal = targets - prior.predict(features)
        goal[:, 2] = se2.wrap_angle(goal[:, 2])
    mean, scale = goal[tr].mean(axis=0), goal[tr].std(axis=0)
    scale = np.where(scale > 1e-12, scale, 1.0)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a 100-unit MLP trains faster on one thread
    nets = []
    try:
        for k in range(members):
            idx, member_seed = tr, seed
            if members > 1:  # bootstrap resample and own initialisation
                idx = np.sort(np.random.default_rng([seed, k, 1]).choice(tr, len(tr), replace=True))
                member_seed = int(np.random.SeedSequence([seed, k]).generate_state(1)[0])
            weights, c_tr, c_va, e_best, v_best = _train_network(xn[idx], goal[idx], xn[va], goal[va], mean, scale,
                                                                 config, member_seed, progress)
            if k == 0:
                tc, vc, best_epoch, best = c_tr, c_va, e_best, v_best
            nets.append(ForwardModel(weights, lo, hi, mean, scale, config,
                                     {"best_epoch": e_best, "best_validation_loss": v_best, "seed": member_seed}))
    finally:
        torch.set_num_threads(threads)
    meta = {
        "object": object_spec or {},
        "data_hash": data_hash(explored_features, explored_targets),
        "num_samples": int(len(explored_features)),
        "split": {"seed": seed, "train": len(tr), "validation": len(va), "test": len(te)},
        "pokeplan_version": __version__,
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "best_epoch": best_epoch,
        "best_validation_loss": best,
        **(extra_meta or {}),
    }
    if symmetries:
        meta["symmetries"] = [g.describe() for g in symmetries]
        meta["split"]["train_explored"] = int(len(tr) - len(f_img))
    if members == 1 and prior is None:
        model = ForwardModel(nets[0].weights, lo, hi, mean, scale, config, meta)
    else:
        from .composite import CompositeModel

        model = CompositeModel(prior, nets, meta)
        if members > 1:
            model.meta["ensemble"] = {"members": members, "resampling": "bootstrap of the training split",
                                      "seeds": "SeedSequence([seed, k])"}
    if not score_test:
        return FitResult(model, tc, vc, best_epoch, best, None, {}, time.perf_counter() - t0, None, None)
    pred = model.predict(features[te])
    test = Metrics.of(pred, targets[te], config.eta)
    # the reference predictors see the explored training pushes (not their images), as in a plain fit
    base = baselines(features[explored_train], targets[explored_train], features[te], targets[te], config.eta)
    model.meta["test_metrics"] = test.to_dict()
    model.meta["baselines"] = {k: v.to_dict() for k, v in base.items()}
    return FitResult(model, tc, vc, best_epoch, best, test, base, time.perf_counter() - t0, pred, targets[te])


# --- reference predictors ------------------------------------------------------------------------------
def baselines(f_train, y_train, f_test, y_test, eta: float, k: int = 10) -> dict[str, Metrics]:
    """Mean displacement, linear least squares and k-nearest neighbours, scored on the test set."""
    from scipy.spatial import cKDTree

    x_tr, x_te = encode_features(f_train), encode_features(f_test)
    lo, hi = x_tr.min(axis=0), x_tr.max(axis=0)
    span = np.where(hi - lo > 1e-12, hi - lo, 1.0)
    x_tr, x_te = (x_tr - lo) / span, (x_te - lo) / span
    out = {}
    mean = y_train.mean(axis=0)
    mean[2] = math.atan2(np.sin(y_train[:, 2]).mean(), np.cos(y_train[:, 2]).mean())
    out["mean"] = Metrics.of(np.tile(mean, (len(y_test), 1)), y_test, eta)
    a_tr = np.column_stack([x_tr, np.ones(len(x_tr))])
    coef, *_ = np.linalg.lstsq(a_tr, y_train, rcond=None)
    out["linear"] = Metrics.of(np.column_stack([x_te, np.ones(len(x_te))]) @ coef, y_test, eta)
    kk = min(k, len(x_tr))
    _, idx = cKDTree(x_tr).query(x_te, k=kk)
    idx = idx.reshape(len(x_te), kk)
    nb = y_train[idx]
    knn = nb.mean(axis=1)
    knn[:, 2] = np.arctan2(np.sin(nb[..., 2]).mean(axis=1), np.cos(nb[..., 2]).mean(axis=1))
    out["knn"] = Metrics.of(knn, y_test, eta)
    return out


def evaluate(model: ForwardModel, features, targets) -> tuple[Metrics, dict[str, Metrics]]:
    """A model's metrics on a dataset, with the reference predictors fit on half of it
    and scored on the other half (so the reference numbers need no training data)."""
    features, targets = np.asarray(features, float), np.asarray(targets, float)
    metrics = Metrics.of(model.predict(features), targets, model.eta)
    tr, va, te = split_indices(len(features), 0, (0.5, 0.0, 0.5))
    base = baselines(features[tr], targets[tr], features[te], targets[te], model.eta)
    return metrics, base


# --- hyperparameter search ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Trial:
    number: int
    config: ModelConfig
    val_loss: float
    best_epoch: int
    seconds: float


def search(features, targets, n_trials: int, seed: int = 0, base: ModelConfig | None = None,
           object_spec: dict | None = None, object_ids=None,
           on_trial: Callable[[Trial], None] | None = None, backend=None, address: str | None = None,
           workers: int | None = None) -> tuple[FitResult, list[Trial]]:
    """Hyperopt TPE over width, depth, learning rate, weight decay and batch size.

    Trials are scored on the validation split only; the best configuration is
    returned as a fitted model (its test metrics are the first look at the
    test split). eta stays fixed: it defines the error being minimised, so
    searching it would change the question rather than the answer.

    ``workers`` trials run at a time (default: 1 on the local backend, every CPU of the
    cluster on Ray), on ``backend`` ("local" processes or "ray" tasks on the cluster at
    ``address``; :mod:`pokeplan.backends`). With one, this is hyperopt's ``fmin``, one
    trial after another. With more, TPE suggests ``workers`` trials at once from every
    result so far, they train in parallel, and their results are told back in the order
    they were suggested: the trials, and the best one (the lowest validation loss, the
    first of equals), depend only on the data, ``seed`` and ``workers``, whichever
    backend ran them and in whatever order they finished.
    """
    from hyperopt import STATUS_OK, Trials, fmin, hp, tpe  # the objective receives values, not indices
    from .backends import backend as get_backend

    n_trials = integer(n_trials, "n_trials", 1, 10_000)
    seed = validate_seed(seed)
    base = base or ModelConfig()
    if not isinstance(base, ModelConfig):
        raise InvalidArgumentType(f"base must be a ModelConfig, got {type(base).__name__}")
    base.check_trainable()
    _check_object_ids(object_ids)
    if on_trial is not None and not callable(on_trial):
        raise InvalidArgumentType(f"on_trial must be a callable or None, got {type(on_trial).__name__}")
    check_training_data(features, targets, object_ids)
    bk = get_backend(backend, address)
    workers = (1 if bk.name == "local" else bk.parallelism()) if workers is None else workers
    workers = integer(workers, "workers", 1, 1024)
    space = {
        "width": hp.choice("width", [32, 64, 100, 128, 256]),
        "depth": hp.choice("depth", [1, 2, 3]),
        "learning_rate": hp.loguniform("learning_rate", math.log(3e-4), math.log(1e-2)),
        "weight_decay": hp.choice("weight_decay", [0.0, hp.loguniform("wd", math.log(1e-7), math.log(1e-3))]),
        "batch_size": hp.choice("batch_size", [32, 64, 128, 256]),
    }
    trials_out: list[Trial] = []

    def config_of(p):
        return replace(base, hidden=(int(p["width"]),) * int(p["depth"]), learning_rate=float(p["learning_rate"]),
                       weight_decay=float(p["weight_decay"]), batch_size=int(p["batch_size"]))

    def objective(p):
        cfg = config_of(p)
        try:
            res = fit(features, targets, cfg, seed=seed, object_spec=object_spec, score_test=False)
            t = Trial(len(trials_out), cfg, float(res.best_val_loss), res.best_epoch, res.seconds)
        except ModelError:  # this trial's training diverged: the worst score, and the search goes on
            t = Trial(len(trials_out), cfg, math.inf, -1, 0.0)
        trials_out.append(t)
        if on_trial is not None:
            on_trial(t)
        return {"loss": t.val_loss, "status": STATUS_OK}

    ht = Trials()
    if workers == 1 and bk.name == "local":
        fmin(objective, space, algo=tpe.suggest, max_evals=n_trials, trials=ht,
             rstate=np.random.default_rng(seed), show_progressbar=False)
    else:
        _parallel_tpe(space, n_trials, seed, workers, bk, trials_out, on_trial, config_of,
                      (np.asarray(features, float), np.asarray(targets, float), seed, object_spec))
    best = min(trials_out, key=lambda t: t.val_loss)
    # refit the winner with test scoring (deterministic: the same model as its trial)
    result = fit(features, targets, best.config, seed=seed, object_spec=object_spec)
    result.model.meta["search"] = {
        "trials": n_trials, "seed": seed, "best_trial": best.number, "workers": workers,
        "table": [{"trial": t.number, **_trial_row(t)} for t in trials_out],
    }
    return result, trials_out


def _trial_row(t: Trial) -> dict:
    return {"hidden": list(t.config.hidden), "learning_rate": t.config.learning_rate,
            "weight_decay": t.config.weight_decay, "batch_size": t.config.batch_size,
            "val_loss": t.val_loss, "best_epoch": t.best_epoch, "seconds": round(t.seconds, 2)}


def _search_trial(job) -> tuple[int, float, int, float]:
    """One search trial (a backend job): ``(index, validation loss, best epoch, seconds)``."""
    index, features, targets, cfg, seed, object_spec = job
    try:
        res = fit(features, targets, cfg, seed=seed, object_spec=object_spec, score_test=False)
        return index, float(res.best_val_loss), res.best_epoch, res.seconds
    except ModelError:  # this trial's training diverged: the worst score, and the search goes on
        return index, math.inf, -1, 0.0


def _parallel_tpe(space, n_trials, seed, workers, bk, trials_out, on_trial, config_of, data):
    """Hyperopt's TPE, ``workers`` suggestions at a time, each batch trained on backend ``bk``.

    The same TPE as ``fmin`` (``tpe.suggest`` on a ``Trials`` of every result so far, its
    seeds drawn from ``default_rng(seed)``); a batch's results are told back in the order
    its trials were suggested, so the search does not depend on which finished first.
    """
    from hyperopt import STATUS_OK, Trials, space_eval, tpe
    from hyperopt.base import JOB_STATE_DONE, Domain, spec_from_misc

    features, targets, fit_seed, object_spec = data
    domain = Domain(lambda p: None, space)
    ht = Trials()
    rstate = np.random.default_rng(seed)
    while len(trials_out) < n_trials:
        ids = ht.new_trial_ids(min(workers, n_trials - len(trials_out)))
        ht.refresh()
        docs = tpe.suggest(ids, domain, ht, rstate.integers(2**31 - 1))
        ht.insert_trial_docs(docs)
        ht.refresh()
        configs = [config_of(space_eval(space, spec_from_misc(d["misc"]))) for d in docs]
        jobs = [(k, features, targets, cfg, fit_seed, object_spec) for k, cfg in enumerate(configs)]
        results = sorted(bk.map_unordered(_search_trial, jobs, workers))
        for (k, loss, epoch, seconds), cfg in zip(results, configs):
            t = Trial(len(trials_out), cfg, loss, epoch, seconds)
            trials_out.append(t)
            if on_trial is not None:
                on_trial(t)
        for doc, t in zip(ht._dynamic_trials[-len(docs):], trials_out[-len(docs):]):
            doc["state"] = JOB_STATE_DONE
            doc["result"] = {"loss": t.val_loss, "status": STATUS_OK}
        ht.refresh()
