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
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import PokeplanError
from ..files import atomic_write
from .checkpoint import CheckpointError, UnsafeCheckpoint, read_legacy_checkpoint

__all__ = ["load", "PushNet", "ScoreResult", "convert", "UnsafeCheckpoint", "CheckpointError", "MASK_SHAPE"]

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
        if not 0 <= i < len(self.sim):
            raise IndexError(f"candidate {i} out of range 0..{len(self.sim) - 1}")
        return (self._h[:, i:i + 1].clone(), self._c[:, i:i + 1].clone())


def _variant_of(state_dict: dict, arch: str = "") -> str:
    if "lstm.weight_ih_l0" not in state_dict:
        return "push_net_nomem"
    return "push_net_sim" if arch.endswith("_sim") or "_sim_" in arch else "push_net"


class PushNet:
    """A loaded Push-Net variant, ready to score candidates (CPU, float32, no gradients)."""

    def __init__(self, state_dict: dict, variant: str, meta: dict | None = None):
        import torch

        from .network import PushNetModule

        self.variant = variant
        self.meta = dict(meta or {})
        self.module = PushNetModule(variant)
        try:
            self.module.load_state_dict({k: torch.as_tensor(np.asarray(v, dtype=np.float32))
                                         for k, v in state_dict.items()}, strict=True)
        except RuntimeError as exc:
            raise CheckpointError(f"the weights do not fit {variant}: {str(exc).splitlines()[0]}") from None
        self.module.eval()
        self._state_dict = {k: np.asarray(v, dtype=np.float32) for k, v in state_dict.items()}

    @property
    def has_com(self) -> bool:
        return self.variant == "push_net"

    def score(self, mask_current, mask_goal, actions, state=None) -> ScoreResult:
        """SIM (and COM) of ``actions`` (N, 4) for going from ``mask_current`` to ``mask_goal``."""
        import torch

        cur, goal = _check_mask(mask_current, "mask_current"), _check_mask(mask_goal, "mask_goal")
        a = np.asarray(actions, dtype=np.float32)
        if a.ndim != 2 or a.shape[1] != 4 or len(a) == 0:
            raise PokeplanError(f"actions must have shape (N, 4) with N >= 1, got {a.shape}")
        with torch.inference_mode():
            sim, com, st = self.module(torch.from_numpy(cur)[None, None], torch.from_numpy(goal)[None, None],
                                       torch.from_numpy(a), state)
        return ScoreResult(sim.double().numpy(), None if com is None else com.double().numpy(),
                           None if st is None else st[0], None if st is None else st[1])

    def save(self, path) -> Path:
        """Write the project's safe format: safetensors plus JSON metadata, atomically."""
        from safetensors.numpy import save as st_save

        path = Path(path)
        if path.is_dir():
            raise PokeplanError(f"{path} is a directory; give a file name such as push_net.safetensors")
        meta = dict(self.meta, format_version=FORMAT_VERSION, variant=self.variant)
        blob = st_save(self._state_dict, metadata={_META_KEY: json.dumps(meta, sort_keys=True)})
        return atomic_write(path, lambda fh: fh.write(blob), what="Push-Net model")


def _check_mask(mask, name) -> np.ndarray:
    m = np.asarray(mask)
    if m.shape != MASK_SHAPE:
        raise PokeplanError(f"{name} must be a {MASK_SHAPE[0]} x {MASK_SHAPE[1]} array (rows x columns), "
                            f"got shape {m.shape}")
    return (m.astype(np.float32) / 255.0).astype(np.float32)


def load(path) -> PushNet:
    """A Push-Net from a published checkpoint (.pth.tar, read safely) or a converted .safetensors file."""
    path = Path(path)
    if path.is_dir():
        raise PokeplanError(f"{path} is a directory, not a Push-Net file")
    if not path.is_file():
        raise PokeplanError(f"Push-Net file {path} does not exist")
    with open(path, "rb") as fh:
        head = fh.read(2)
    if head == b"\x80\x02":  # a protocol-2 pickle: the published legacy checkpoint
        ckpt = read_legacy_checkpoint(path)
        if not isinstance(ckpt, dict) or "state_dict" not in ckpt:
            raise CheckpointError(f"{path} holds no state_dict")
        arch = str(ckpt.get("arch", ""))
        sd = ckpt["state_dict"]
        return PushNet(sd, _variant_of(sd, arch), {"source": path.name, "arch": arch,
                                                   "epoch": ckpt.get("epoch")})
    from safetensors import SafetensorError
    from safetensors.numpy import load as st_load

    data = path.read_bytes()
    try:
        tensors = st_load(data)
        header = json.loads(data[8:8 + int.from_bytes(data[:8], "little")])
    except (SafetensorError, ValueError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{path} is neither a Push-Net checkpoint nor a converted model ({exc})") from None
    raw = (header.get("__metadata__") or {}).get(_META_KEY)
    if raw is None:
        raise CheckpointError(f"{path} is a safetensors file but not a converted Push-Net")
    meta = json.loads(raw)
    if int(meta.get("format_version", 0)) > FORMAT_VERSION:
        raise CheckpointError(f"{path} has Push-Net format {meta['format_version']}; this pokeplan reads up to "
                              f"{FORMAT_VERSION}")
    return PushNet(tensors, meta["variant"], {k: v for k, v in meta.items() if k not in ("format_version",)})


def convert(checkpoint, out) -> PushNet:
    """Read a published checkpoint safely and write it in the project's format."""
    net = load(checkpoint)
    net.save(out)
    return net
