"""The pushing rule of Omrčen et al.: a 300-10-3 tansig network trained by Levenberg-Marquardt.

Input: a retina image (:mod:`pokeplan.omrcen.retina`), 300 pixel values in [0, 1], mapped to
[-1, 1] (``2 x - 1``). Hidden layer: 10 tansig (tanh) units. Output layer: 3 tansig units, the
object's motion in the *push frame* (u along the push, v to its left) normalised to [-1, 1]:
``(v_u, v_v, omega) / output_scale``. The physical quantity is the velocity stand-in of
:mod:`pokeplan.omrcen.training`: the object centre's displacement per meter of pusher travel
(m/m) and its rotation per meter of pusher travel (rad/m), i.e. the velocity over the pusher's
speed for a push at constant speed.

Training (:func:`train_lm`) is Marquardt's damped Gauss-Newton method as Matlab's ``trainlm``
runs it (the paper's "Levenberg-Marquardt training function"): mean squared error over the
three normalised outputs; each epoch solves ``(J^T J + mu I) dx = -J^T e`` (or, with fewer
residuals than weights, the same step as ``dx = -J^T (J J^T + mu I)^-1 e``), trying mu x 10
until the error falls, then mu x 0.1; mu starts at 0.001; it stops at ``max_epochs``, when mu
passes 1e10, when the gradient falls below 1e-7, or after 6 epochs in a row without a better
validation error, keeping the weights of the best validation epoch. As Matlab's default
``removeconstantrows``, pixels that are constant over the training images are left out (their
weights stay 0). Initial weights: Nguyen-Widrow, as Matlab's ``initnw``, from a seed. The
analytic Jacobian is exact; ``scipy.optimize.least_squares(method="lm")`` (MINPACK) would do the
same steps but refuses fewer residuals than the 3043 weights (fewer than 1015 instances) and its
unblocked QR is far slower than the normal equations with BLAS at this size.

Files: safetensors (``w1`` (10, 300), ``b1``, ``w2`` (3, 10), ``b2``, ``output_scale`` (3,)) with a
JSON document in the header (format version, the retina's geometry, the training record).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.linalg as sla

from .. import __version__
from ..errors import InvalidArgument, InvalidArgumentType
from ..files import atomic_write
from ..model import ModelError, check_model_output
from ..objects import as_contour
from ..validate import integer, number, push_features
from ..validate import seed as validate_seed
from .retina import RetinaConfig, retina_images

__all__ = ["OmrcenNetwork", "LMResult", "train_lm", "FORMAT_VERSION", "HIDDEN", "OUTPUTS"]

FORMAT_VERSION = 1
HIDDEN = 10
OUTPUTS = 3
_META_KEY = "pokeplan_omrcen"
_MAX_BYTES = 16 << 20
_CHUNK_ROWS = 3000  # Jacobian rows per block when forming J^T J


def _images(x, size: int) -> np.ndarray:
    if np.iscomplexobj(x):
        raise InvalidArgumentType("retina images must be real numbers")
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise InvalidArgumentType("retina images must be an (N, pixels) array of numbers") from None
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2 or a.shape[1] != size:
        raise InvalidArgument(f"retina images must have shape (N, {size}), got {a.shape}")
    if not np.isfinite(a).all():
        raise InvalidArgument("retina images hold NaN or infinite values")
    return a


class OmrcenNetwork:
    """The 300-10-3 pushing-rule network and the retina it was trained with.

    Args:
        w1: (hidden, retina.size) input weights; b1: (hidden,); w2: (3, hidden); b2: (3,).
        output_scale: (3,) positive: physical motion = normalised output * output_scale
            (m/m, m/m, rad/m, push frame).
        retina: the retina geometry the images are drawn with.
        meta: the training record (JSON-able).
    """

    def __init__(self, w1, b1, w2, b2, output_scale, retina: RetinaConfig = RetinaConfig(), meta: dict | None = None):
        if not isinstance(retina, RetinaConfig):
            raise InvalidArgumentType(f"retina must be a RetinaConfig, got {type(retina).__name__}")
        arrays = [np.array(a, dtype=float) for a in (w1, b1, w2, b2, output_scale)]
        w1, b1, w2, b2, scale = arrays
        h = b1.shape[0] if b1.ndim == 1 else -1
        if (w1.shape != (h, retina.size) or b1.shape != (h,) or w2.shape != (OUTPUTS, h) or b2.shape != (OUTPUTS,)
                or scale.shape != (OUTPUTS,) or h < 1):
            raise ModelError(f"network weights do not fit a {retina.size}-hidden-{OUTPUTS} network: w1 {w1.shape}, "
                             f"b1 {b1.shape}, w2 {w2.shape}, b2 {b2.shape}, output_scale {scale.shape}")
        if not all(np.isfinite(a).all() for a in arrays):
            raise ModelError("network weights hold NaN or infinite values")
        if not np.all(scale > 0):
            raise ModelError(f"output_scale must be positive, got {scale.tolist()}")
        self.w1, self.b1, self.w2, self.b2, self.output_scale = w1, b1, w2, b2, scale
        self.retina = retina
        self.meta = dict(meta or {})

    @property
    def hidden(self) -> int:
        return len(self.b1)

    @property
    def num_parameters(self) -> int:
        return self.w1.size + self.b1.size + self.w2.size + self.b2.size

    @classmethod
    def initial(cls, retina: RetinaConfig = RetinaConfig(), output_scale=(1.0, 1.0, 1.0), hidden: int = HIDDEN,
                seed: int = 0, active=None) -> "OmrcenNetwork":
        """Nguyen-Widrow initial weights (Matlab's ``initnw``) for inputs in [-1, 1], from ``seed``.
        ``active``: (retina.size,) bool, the pixels that get weights (default all)."""
        hidden = integer(hidden, "hidden", 1, 1000)
        rng = np.random.default_rng(validate_seed(seed))
        active = np.ones(retina.size, bool) if active is None else np.asarray(active, bool)
        if active.shape != (retina.size,):
            raise InvalidArgument(f"active must be {retina.size} booleans (one per pixel), got shape {active.shape}")
        k = max(1, int(active.sum()))

        def layer(s, r):
            mag = 0.7 * s ** (1.0 / r)
            w = rng.uniform(-1.0, 1.0, (s, r))
            w *= mag / np.linalg.norm(w, axis=1, keepdims=True)
            b = mag * (np.linspace(-1.0, 1.0, s) if s > 1 else np.zeros(1)) * np.sign(w[:, 0])
            return w, b

        w1k, b1 = layer(hidden, k)
        w1 = np.zeros((hidden, retina.size))
        w1[:, active] = w1k
        w2, b2 = layer(OUTPUTS, hidden)
        return cls(w1, b1, w2, b2, output_scale, retina)

    # --- evaluation --------------------------------------------------------------------------------
    def _forward(self, x: np.ndarray):
        a = np.tanh((2.0 * x - 1.0) @ self.w1.T + self.b1)
        return a, np.tanh(a @ self.w2.T + self.b2)

    def forward(self, images) -> np.ndarray:
        """Normalised outputs (N, 3) in (-1, 1) for retina images (N, retina.size): push frame."""
        return self._forward(_images(images, self.retina.size))[1]

    def velocity(self, images) -> np.ndarray:
        """The velocity stand-in (N, 3) in the push frame: (m/m, m/m, rad/m)."""
        return self.forward(images) * self.output_scale

    def motion(self, contour, contacts, angles) -> np.ndarray:
        """The velocity stand-in (N, 3) in the object frame for pushes at ``contacts`` (N, 2) along
        ``angles`` (N,) (object frame): translation per meter of push rotated out of the push frame."""
        a = np.asarray(angles, dtype=float).reshape(-1)
        v = self.velocity(retina_images(as_contour(contour), contacts, a, self.retina, dtype=np.float64))
        c, s = np.cos(a), np.sin(a)
        return np.column_stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1], v[:, 2]])

    def predict(self, contour, features) -> np.ndarray:
        """Predicted displacement (N, 3) <dx, dy, dgamma> in the object frame for push features (N, 5)
        of the object with footprint ``contour`` (an ObjectSpec or a Contour): the velocity stand-in
        times the push distance d_p (the quasi-static, constant-velocity reading of the paper's output)."""
        f = push_features(features)
        return self.motion(contour, f[:, :2], f[:, 2] + f[:, 3]) * f[:, 4:5]

    # --- parameters --------------------------------------------------------------------------------
    def _pack(self, active: np.ndarray) -> np.ndarray:
        return np.concatenate([self.w1[:, active].ravel(), self.b1, self.w2.ravel(), self.b2])

    def _unpack(self, theta: np.ndarray, active: np.ndarray):
        h, k = self.hidden, int(active.sum())
        i = h * k
        self.w1 = np.zeros_like(self.w1)
        self.w1[:, active] = theta[:i].reshape(h, k)
        self.b1 = theta[i:i + h].copy()
        self.w2 = theta[i + h:i + h + OUTPUTS * h].reshape(OUTPUTS, h).copy()
        self.b2 = theta[i + h + OUTPUTS * h:].copy()

    def copy(self) -> "OmrcenNetwork":
        return OmrcenNetwork(self.w1, self.b1, self.w2, self.b2, self.output_scale, self.retina, self.meta)

    # --- files -------------------------------------------------------------------------------------
    def save(self, path, inputs=()) -> Path:
        """Write the network atomically as safetensors with its metadata; refuses one of ``inputs``
        and any existing SQLite dataset."""
        from safetensors.numpy import save as st_save

        path = check_model_output(path, inputs=inputs)
        meta = dict(self.meta, format_version=FORMAT_VERSION, kind="omrcen", retina=self.retina.to_dict(),
                    hidden=self.hidden, pokeplan_version=self.meta.get("pokeplan_version", __version__))
        tensors = {"w1": self.w1, "b1": self.b1, "w2": self.w2, "b2": self.b2, "output_scale": self.output_scale}
        blob = st_save({k: np.ascontiguousarray(v, dtype=np.float64) for k, v in tensors.items()},
                       metadata={_META_KEY: json.dumps(meta, sort_keys=True)})
        return atomic_write(path, lambda fh: fh.write(blob), error=ModelError, what="Omrčen model", inputs=inputs)

    @classmethod
    def load(cls, path) -> "OmrcenNetwork":
        """Read a file written by :meth:`save`; anything else is a one-line ModelError."""
        from ..files import safetensors_parts

        if isinstance(path, OmrcenNetwork):
            return path
        if not isinstance(path, (str, Path)) or not str(path):
            raise InvalidArgumentType(f"an Omrčen model must be a file path, got {type(path).__name__}")
        path = Path(path)
        try:
            if path.is_dir():
                raise ModelError(f"{path} is a directory, not an Omrčen model file")
            if not path.is_file():
                raise ModelError(f"Omrčen model file {path} does not exist")
            if path.stat().st_size > _MAX_BYTES:
                raise ModelError(f"{path} is larger than {_MAX_BYTES >> 20} MB; not an Omrčen model")
            data = path.read_bytes()
        except OSError as exc:
            raise ModelError(f"cannot read Omrčen model file {path}: {exc.strerror}") from None
        try:
            tensors, metadata = safetensors_parts(data)
            raw = metadata.get(_META_KEY)
        except ValueError as exc:
            raise ModelError(f"{path} is not a readable model file (truncated or not safetensors: "
                             f"{str(exc)[:80]})") from None
        if raw is None:
            raise ModelError(f"{path} is a safetensors file but not an Omrčen model (a Kayser model? "
                             "read those with pokeplan.model.load_model)")
        try:
            meta = json.loads(raw)
            if not isinstance(meta, dict):
                raise ValueError("not an object")
            version = meta.get("format_version")
            if isinstance(version, bool) or not isinstance(version, int) or not 1 <= version <= FORMAT_VERSION:
                raise ModelError(f"{path} has Omrčen model format {version!r:.20}; this pokeplan reads up to "
                                 f"{FORMAT_VERSION} (upgrade pokeplan)")
            retina = RetinaConfig.from_dict(meta["retina"])
            meta = {k: v for k, v in meta.items() if k not in ("format_version", "kind", "retina", "hidden")}
            return cls(tensors["w1"], tensors["b1"], tensors["w2"], tensors["b2"], tensors["output_scale"], retina,
                       meta)
        except ModelError as exc:
            msg = str(exc)
            raise ModelError(msg if msg.startswith(str(path)) else f"{path}: {msg}") from None
        except (KeyError, TypeError, ValueError, RecursionError) as exc:  # InvalidArgument(Type) included
            raise ModelError(f"{path}: Omrčen model file is incomplete or malformed ({str(exc)[:100]})") from None


# --- Levenberg-Marquardt -------------------------------------------------------------------------------
@dataclass
class LMResult:
    """What :func:`train_lm` did: per-epoch training and validation MSE (normalised outputs), mu,
    why it stopped, the epoch whose weights were kept, and the seconds it took."""

    history: list = field(default_factory=list)
    stop_reason: str = ""
    best_epoch: int = 0
    train_mse: float = math.nan
    val_mse: float = math.nan
    seconds: float = 0.0
    active_inputs: int = 0

    def to_dict(self) -> dict:
        return {"epochs": len(self.history) - 1, "stop_reason": self.stop_reason, "best_epoch": self.best_epoch,
                "train_mse": self.train_mse, "val_mse": self.val_mse, "seconds": round(self.seconds, 3),
                "active_inputs": self.active_inputs}


def _targets(t, n: int) -> np.ndarray:
    try:
        a = np.asarray(t, dtype=float)
    except (TypeError, ValueError):
        raise InvalidArgumentType("targets must be an (N, 3) array of numbers") from None
    if a.shape != (n, OUTPUTS):
        raise InvalidArgument(f"targets must have shape ({n}, {OUTPUTS}), got {a.shape}")
    if not np.isfinite(a).all() or np.abs(a).max(initial=0.0) > 1.0 + 1e-9:
        raise InvalidArgument("normalised targets must be finite and within [-1, 1]")
    return a


def _residuals(net: OmrcenNetwork, x: np.ndarray, t: np.ndarray) -> np.ndarray:
    return (net._forward(x)[1] - t).ravel()


def _jacobian(net: OmrcenNetwork, x: np.ndarray, active: np.ndarray):
    """Residuals e (3N,) and the Jacobian (3N, P) of the outputs w.r.t. the packed parameters."""
    a, y = net._forward(x)
    n, h = len(x), net.hidden
    xa = 2.0 * x[:, active] - 1.0  # (N, K)
    k = xa.shape[1]
    dy = 1.0 - y * y  # (N, 3)
    g = dy[:, :, None] * net.w2[None] * (1.0 - a * a)[:, None, :]  # (N, 3, H): d y_k / d b1_h
    p = h * k + h + OUTPUTS * h + OUTPUTS
    jac = np.zeros((n, OUTPUTS, p))
    jac[:, :, :h * k] = (g[:, :, :, None] * xa[:, None, None, :]).reshape(n, OUTPUTS, h * k)
    jac[:, :, h * k:h * k + h] = g
    base = h * k + h
    for o in range(OUTPUTS):
        jac[:, o, base + o * h:base + (o + 1) * h] = dy[:, o:o + 1] * a
        jac[:, o, base + OUTPUTS * h + o] = dy[:, o]
    return y.ravel(), jac.reshape(n * OUTPUTS, p)


def train_lm(net: OmrcenNetwork, images, targets, val_images=None, val_targets=None, *, max_epochs: int = 1000,
             mu: float = 1e-3, mu_dec: float = 0.1, mu_inc: float = 10.0, mu_max: float = 1e10, max_fail: int = 6,
             min_grad: float = 1e-7, goal: float = 0.0, time_limit: float | None = None,
             verbose: bool = False) -> tuple[OmrcenNetwork, LMResult]:
    """Train a copy of ``net`` by Levenberg-Marquardt (Matlab ``trainlm``'s schedule, see the module).

    Args:
        images: (N, retina.size) training images in [0, 1]; targets: (N, 3) normalised in [-1, 1].
        val_images, val_targets: the validation set for early stopping (optional).
        time_limit: seconds after which training stops (None: no limit).
    Returns the trained network (best validation epoch, or last epoch without validation) and an
    :class:`LMResult`.
    """
    if not isinstance(net, OmrcenNetwork):
        raise InvalidArgumentType(f"net must be an OmrcenNetwork, got {type(net).__name__}")
    x = _images(images, net.retina.size)
    t = _targets(targets, len(x))
    if len(x) < 1:
        raise InvalidArgument("training needs at least one instance")
    has_val = val_images is not None and len(val_images) > 0
    if has_val:
        xv = _images(val_images, net.retina.size)
        tv = _targets(val_targets, len(xv))
    max_epochs = integer(max_epochs, "max_epochs", 0, 1_000_000)
    max_fail = integer(max_fail, "max_fail", 1, 1_000_000)
    mu = number(mu, "mu", 0.0, 1e20, low_open=True)
    if time_limit is not None:
        number(time_limit, "time_limit", 0.0, 1e7)
    t0 = time.perf_counter()
    net = net.copy()
    active = x.min(axis=0) != x.max(axis=0)  # removeconstantrows
    if not active.any():
        active[0] = True
    net.w1[:, ~active] = 0.0
    theta = net._pack(active)
    res = LMResult(active_inputs=int(active.sum()))

    def perf(th, xx, tt):
        trial = net.copy()
        trial._unpack(th, active)
        return float(np.mean(_residuals(trial, xx, tt) ** 2))

    mse = perf(theta, x, t)
    best_val = perf(theta, xv, tv) if has_val else math.nan
    best_theta, fails = theta.copy(), 0
    res.history.append({"epoch": 0, "mse": mse, "val_mse": best_val, "mu": mu})
    reason = "max_epochs"
    eye = None
    for epoch in range(1, max_epochs + 1):
        if mse <= goal:
            reason = "goal"
            break
        net._unpack(theta, active)
        # normal equations, in blocks of rows (J^T J) or at once (J J^T, fewer residuals than weights)
        p = theta.size
        dual = OUTPUTS * len(x) < p
        if dual:
            y, jac = _jacobian(net, x, active)
            e = y - t.ravel()
            grad = jac.T @ e
            gram = jac @ jac.T
        else:
            gram = np.zeros((p, p))
            grad = np.zeros(p)
            rows = max(1, _CHUNK_ROWS // OUTPUTS)
            for lo in range(0, len(x), rows):
                y, jac = _jacobian(net, x[lo:lo + rows], active)
                e = y - t[lo:lo + rows].ravel()
                gram += jac.T @ jac
                grad += jac.T @ e
        if float(np.linalg.norm(grad)) * 2.0 / t.size < min_grad:
            reason = "min_grad"
            break
        eye = np.eye(len(gram)) if eye is None or len(eye) != len(gram) else eye
        improved = False
        while mu <= mu_max:
            try:
                cf = sla.cho_factor(gram + mu * eye, check_finite=False)
                step = (-(jac.T @ sla.cho_solve(cf, e, check_finite=False)) if dual
                        else -sla.cho_solve(cf, grad, check_finite=False))
            except (np.linalg.LinAlgError, sla.LinAlgError):
                mu *= mu_inc
                continue
            new = theta + step
            new_mse = perf(new, x, t)
            if new_mse < mse:
                theta, mse, improved = new, new_mse, True
                mu *= mu_dec
                break
            mu *= mu_inc
        if not improved:
            reason = "mu_max"
            res.history.append({"epoch": epoch, "mse": mse, "val_mse": math.nan, "mu": mu})
            break
        val = perf(theta, xv, tv) if has_val else math.nan
        res.history.append({"epoch": epoch, "mse": mse, "val_mse": val, "mu": mu})
        if verbose:
            print(f"epoch {epoch}: mse {mse:.5f} val {val:.5f} mu {mu:.1e}", flush=True)
        if has_val:
            if val < best_val:
                best_val, best_theta, fails, res.best_epoch = val, theta.copy(), 0, epoch
            else:
                fails += 1
                if fails >= max_fail:
                    reason = "validation"
                    break
        else:
            best_theta, res.best_epoch = theta.copy(), epoch
        if time_limit is not None and time.perf_counter() - t0 > time_limit:
            reason = "time_limit"
            break
    net._unpack(best_theta, active)
    res.stop_reason = reason
    res.train_mse = perf(best_theta, x, t)
    res.val_mse = best_val if has_val else math.nan
    res.seconds = time.perf_counter() - t0
    return net, res
