"""Push-Net (Li, Hsu and Lee, RSS 2018) as an action scorer.

    net = pokeplan.pushnet.load(path)        # a published .pth.tar or a converted .safetensors
    result = net.score(mask_current, mask_goal, actions, state=None)
    result.sim                               # (N, 3), ordered (w, x, y); smaller is better
    result.com                               # (N, 2) for Push-Net, None for the other variants
    state = result.state_after(i)            # the LSTM state after executing candidate i

Masks are (106, 128) uint8 arrays with values 0 and 255 (rows by columns);
actions an (N, 4) array of pixel (x_start, y_start, x_end, y_end), x the
column and y the row. ``state=None`` starts a new object.

Published checkpoints are Python 2 pickles: they are read by a restricted
unpickler (:mod:`pokeplan.pushnet.checkpoint`) that refuses every global a
weights file does not need, so loading never runs code from the file.
``pokeplan pushnet import ORIGINAL.pth.tar --out MODEL.safetensors`` converts
one into the project's safe format. pokeplan ships no Push-Net weights
(the published ones are GPL-3.0 data of their authors).

Whatever the source (a published checkpoint, a converted file, a training
run), the weights must be exactly the variant's: the tensor names and shapes
of :func:`pokeplan.pushnet.network.parameter_shapes`, all float32; anything
else raises :class:`CheckpointError` with a one-line message.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InvalidArgument, InvalidArgumentType, PokeplanError
from ..files import atomic_write, check_output
from .checkpoint import CheckpointError, UnsafeCheckpoint, read_legacy_checkpoint

__all__ = ["load", "PushNet", "ScoreResult", "convert", "check_weights", "UnsafeCheckpoint", "CheckpointError",
           "MASK_SHAPE"]

MASK_SHAPE = (106, 128)
FORMAT_VERSION = 1
_META_KEY = "pokeplan_pushnet"


@dataclass(frozen=True)
class ScoreResult:
    """Scores of N candidates from one state (see the module docstring)."""

    sim: np.ndarray
    com: np.ndarray | None
    _h: object = None
    _c: object = None

    def state_after(self, i: int):
        """The LSTM state to pass to the next :meth:`PushNet.score` after candidate ``i`` was executed
        (None for Push-Net-nomem, which has no memory)."""
        if self._h is None:
            return None
        from ..validate import integer

        i = integer(i, "i", 0, len(self.sim) - 1)
        return (self._h[:, i:i + 1].clone(), self._c[:, i:i + 1].clone())


def _variant_of(state_dict: dict, arch: str = "") -> str:
    if "lstm.weight_ih_l0" not in state_dict:
        return "push_net_nomem"
    return "push_net_sim" if arch.endswith("_sim") or "_sim_" in arch else "push_net"


def _short(name) -> str:
    return repr(name[:60]) if isinstance(name, str) else f"a {type(name).__name__}"


def check_weights(state_dict, variant: str) -> dict[str, np.ndarray]:
    """``state_dict`` as float32 arrays if it holds exactly ``variant``'s tensors (names, shapes,
    dtype float32); CheckpointError otherwise."""
    from .network import VARIANTS, parameter_shapes

    if not isinstance(variant, str) or variant not in VARIANTS:
        raise CheckpointError(f"unknown Push-Net variant {_short(variant)}; expected one of {', '.join(VARIANTS)}")
    if not isinstance(state_dict, dict):
        raise CheckpointError(f"the weights of {variant} are a {type(state_dict).__name__}, not a mapping of tensors")
    expected = parameter_shapes(variant)
    bad = [k for k in state_dict if not isinstance(k, str)]
    if bad:
        kind = type(bad[0]).__name__
        raise CheckpointError(f"the weights of {variant} have a tensor named by {'an' if kind[0] in 'aeiou' else 'a'} "
                              f"{kind}, not a string")
    missing = [k for k in expected if k not in state_dict]
    unexpected = [k for k in state_dict if k not in expected]
    if missing or unexpected:
        parts = ([f"missing {', '.join(_short(k) for k in missing[:3])}{' ...' if len(missing) > 3 else ''}"]
                 if missing else []) + \
                ([f"unexpected {', '.join(_short(k) for k in unexpected[:3])}{' ...' if len(unexpected) > 3 else ''}"]
                 if unexpected else [])
        raise CheckpointError(f"the weights do not fit {variant}: {'; '.join(parts)}")
    out = {}
    for name, shape in expected.items():
        v = state_dict[name]
        if not isinstance(v, np.ndarray):
            raise CheckpointError(f"the weights do not fit {variant}: {name} is a {type(v).__name__}, not a tensor")
        if v.dtype != np.float32:
            raise CheckpointError(f"the weights do not fit {variant}: {name} is {v.dtype}, not float32")
        if v.shape != shape:
            raise CheckpointError(f"the weights do not fit {variant}: {name} has shape {v.shape}, expected {shape}")
        if not np.all(np.isfinite(v)):
            raise CheckpointError(f"the weights of {variant} hold NaN or infinite values ({name})")
        out[name] = v
    return out


class PushNet:
    """A loaded Push-Net variant, ready to score candidates (CPU, float32, no gradients)."""

    def __init__(self, state_dict: dict, variant: str, meta: dict | None = None):
        import torch

        from .network import PushNetModule

        weights = check_weights(state_dict, variant)
        self.variant = variant
        self.meta = dict(meta or {})
        self.module = PushNetModule(variant)
        self._state_dict = {k: np.array(v, dtype=np.float32) for k, v in weights.items()}  # own, writable copies
        try:
            self.module.load_state_dict({k: torch.from_numpy(v) for k, v in self._state_dict.items()}, strict=True)
        except RuntimeError as exc:
            raise CheckpointError(f"the weights do not fit {variant}: {str(exc).splitlines()[0]}") from None
        self.module.eval()

    @property
    def has_com(self) -> bool:
        return self.variant == "push_net"

    def score(self, mask_current, mask_goal, actions, state=None) -> ScoreResult:
        """SIM (and COM) of ``actions`` (N, 4) for going from ``mask_current`` to ``mask_goal``."""
        import torch

        cur, goal = _check_mask(mask_current, "mask_current"), _check_mask(mask_goal, "mask_goal")
        try:
            a = np.asarray(actions, dtype=np.float32)
        except (TypeError, ValueError):
            raise InvalidArgumentType("actions must be an (N, 4) array of pixel coordinates") from None
        if a.ndim != 2 or a.shape[1] != 4 or len(a) == 0:
            raise InvalidArgument(f"actions must have shape (N, 4) with N >= 1, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise InvalidArgument("actions must be finite pixel coordinates")
        if state is not None and not (isinstance(state, (tuple, list)) and len(state) == 2
                                      and all(isinstance(t, torch.Tensor) and t.shape[-1] == 80 for t in state)):
            raise InvalidArgumentType("state must be None or the (h, c) pair a previous score's state_after gave")
        with torch.inference_mode():
            sim, com, st = self.module(torch.from_numpy(cur)[None, None], torch.from_numpy(goal)[None, None],
                                       torch.from_numpy(a), state)
        return ScoreResult(sim.double().numpy(), None if com is None else com.double().numpy(),
                           None if st is None else st[0], None if st is None else st[1])

    def save(self, path, inputs=()) -> Path:
        """Write the project's safe format: safetensors plus JSON metadata, atomically;
        never over one of ``inputs`` or an existing dataset."""
        from safetensors.numpy import save as st_save

        path = Path(path)
        if path.is_dir():
            raise PokeplanError(f"{path} is a directory; give a file name such as push_net.safetensors")
        meta = dict(self.meta, format_version=FORMAT_VERSION, variant=self.variant)
        blob = st_save(self._state_dict, metadata={_META_KEY: json.dumps(meta, sort_keys=True)})
        return atomic_write(path, lambda fh: fh.write(blob), what="Push-Net model", inputs=inputs)


def _check_mask(mask, name) -> np.ndarray:
    """A (106, 128) mask of numbers in [0, 255] (uint8 0/255 as rendered), scaled to [0, 1]."""
    m = np.asarray(mask)
    if m.shape != MASK_SHAPE:
        raise InvalidArgument(f"{name} must be a {MASK_SHAPE[0]} x {MASK_SHAPE[1]} array (rows x columns), "
                              f"got shape {m.shape}")
    if m.dtype.kind not in "uif":
        raise InvalidArgumentType(f"{name} must hold numbers 0..255 (uint8), got dtype {m.dtype}")
    m = m.astype(np.float32)
    if not np.all(np.isfinite(m)) or m.min() < 0 or m.max() > 255:
        raise InvalidArgument(f"{name} must hold values 0..255 (0 background, 255 object)")
    return (m / 255.0).astype(np.float32)


def load(path) -> PushNet:
    """A Push-Net from a published checkpoint (.pth.tar, read safely) or a converted .safetensors file."""
    if isinstance(path, PushNet):
        return path
    if not isinstance(path, (str, os.PathLike)) or not str(path):
        raise InvalidArgumentType(f"path must be a Push-Net file path, got {type(path).__name__} {path!r:.40}")
    path = Path(path)
    try:
        is_dir, is_file = path.is_dir(), path.is_file()
    except OSError as exc:
        raise PokeplanError(f"cannot read Push-Net file {path}: {exc.strerror}") from None
    if is_dir:
        raise PokeplanError(f"{path} is a directory, not a Push-Net file")
    if not is_file:
        raise PokeplanError(f"Push-Net file {path} does not exist")
    with open(path, "rb") as fh:
        head = fh.read(2)
    if head == b"\x80\x02":  # a protocol-2 pickle: the published legacy checkpoint
        ckpt = read_legacy_checkpoint(path)
        if not isinstance(ckpt, dict) or "state_dict" not in ckpt:
            raise CheckpointError(f"{path} holds no state_dict")
        arch = ckpt.get("arch", "")
        arch = arch[:200] if isinstance(arch, str) else ""
        epoch = ckpt.get("epoch")
        epoch = epoch if type(epoch) is int and abs(epoch) < 2**63 else None  # meta must stay JSON
        sd = ckpt["state_dict"]
        if not isinstance(sd, dict):
            raise CheckpointError(f"{path}: the state_dict is a {type(sd).__name__}, not a mapping of tensors")
        return _network(path, sd, _variant_of(sd, arch), {"source": path.name, "arch": arch, "epoch": epoch})
    return _network(path, *_read_converted(path))


def _network(path, state_dict, variant, meta) -> PushNet:
    try:
        return PushNet(state_dict, variant, meta)
    except CheckpointError as exc:
        raise CheckpointError(f"{path}: {exc}") from None


def _read_converted(path: Path):
    """(tensors, variant, meta) of a converted .safetensors Push-Net; CheckpointError for anything else."""
    from safetensors import SafetensorError
    from safetensors.numpy import load as st_load

    try:
        data = path.read_bytes()
    except OSError as exc:
        raise CheckpointError(f"cannot read {path}: {exc.strerror}") from None
    try:
        tensors = st_load(data)
        header = json.loads(data[8:8 + int.from_bytes(data[:8], "little")])
    except (SafetensorError, ValueError, TypeError, KeyError, UnicodeDecodeError, OverflowError, MemoryError,
            RecursionError) as exc:
        reason = str(exc).splitlines()[0][:160] if str(exc) else type(exc).__name__
        raise CheckpointError(f"{path} is neither a Push-Net checkpoint nor a converted model ({reason})") from None
    raw = (header.get("__metadata__") or {}).get(_META_KEY) if isinstance(header, dict) else None
    if not isinstance(raw, str):
        raise CheckpointError(f"{path} is a safetensors file but not a converted Push-Net")
    try:
        meta = json.loads(raw)
    except (ValueError, RecursionError):
        meta = None
    if not isinstance(meta, dict):
        raise CheckpointError(f"{path}: its Push-Net metadata is not a JSON object")
    version = meta.get("format_version", 1)
    if type(version) is not int or version < 1:
        raise CheckpointError(f"{path}: its Push-Net format version is not a positive integer")
    if version > FORMAT_VERSION:
        raise CheckpointError(f"{path} has Push-Net format {version}; this pokeplan reads up to {FORMAT_VERSION}")
    variant = meta.get("variant")
    from .network import VARIANTS

    if not isinstance(variant, str) or variant not in VARIANTS:
        raise CheckpointError(f"{path}: its metadata names no Push-Net variant ({', '.join(VARIANTS)})")
    return tensors, variant, {k: v for k, v in meta.items() if k not in ("format_version",)}


def convert(checkpoint, out) -> PushNet:
    """Read a published checkpoint safely and write it in the project's format
    (``out`` must not be ``checkpoint`` itself)."""
    check_output(out, [checkpoint], "out")
    net = load(checkpoint)
    net.save(out, inputs=[checkpoint])
    return net
