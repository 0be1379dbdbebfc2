"""Writers of PyTorch 0.3 "legacy" checkpoints for tests, without torch.

The layout is the one :func:`pokeplan.pushnet.checkpoint.read_legacy_checkpoint` reads and the
published Push-Net files use: five protocol-2 pickles (magic number, protocol version, system
info, the main object, the list of storage keys), then for every key an int64 little-endian
element count and the storage's raw bytes. The main object rebuilds tensors with
``torch._utils._rebuild_tensor(storage, offset, size, stride)``, the storage being a persistent
id ``("storage", torch.FloatStorage, key, location, size, None)``.

High level: :func:`legacy_checkpoint_bytes` / :func:`write_legacy_checkpoint` write any mapping
of NumPy arrays (each its own contiguous storage); :func:`random_weights` makes random float32
weights with the exact names and shapes of one of the three published networks.

Low level: :func:`craft_legacy` writes arbitrary (also invalid) tensor references and storages:
sizes, strides, offsets, the size in the persistent id, the count in the file, the bytes and a
truncation are all the caller's, so tests can build hostile files.
"""

from __future__ import annotations

import io
import pickle
import struct
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

LEGACY_MAGIC = 0x1950A86A20F9469CFC6C
SYS_INFO = {"protocol_version": 1001, "little_endian": True, "type_sizes": {"short": 2, "int": 4, "long": 4}}

STORAGE_OF_DTYPE = {np.dtype(np.float32): "FloatStorage", np.dtype(np.float64): "DoubleStorage",
                    np.dtype(np.float16): "HalfStorage", np.dtype(np.int64): "LongStorage",
                    np.dtype(np.int32): "IntStorage", np.dtype(np.int16): "ShortStorage",
                    np.dtype(np.int8): "CharStorage", np.dtype(np.uint8): "ByteStorage"}
DTYPE_OF_STORAGE = {v: k for k, v in STORAGE_OF_DTYPE.items()}

# The tensors of the published networks, (name, shape), in the files' order.
_CNN = [("cnn.conv1.0.weight", (16, 1, 3, 3)), ("cnn.conv1.0.bias", (16,)),
        ("cnn.conv2.0.weight", (16, 16, 3, 3)), ("cnn.conv2.0.bias", (16,)),
        ("cnn.conv3.0.weight", (32, 16, 3, 3)), ("cnn.conv3.0.bias", (32,)),
        ("cnn.conv4.0.weight", (32, 32, 3, 3)), ("cnn.conv4.0.bias", (32,)),
        ("linear_act.weight", (20, 4)), ("linear_act.bias", (20,))]
_MEMORY = _CNN + [("linear_act_img_curr.weight", (80, 148)), ("linear_act_img_curr.bias", (80,)),
                  ("linear_img_img.weight", (3, 128)), ("linear_img_img.bias", (3,)),
                  ("lstm.weight_ih_l0", (320, 80)), ("lstm.weight_hh_l0", (320, 80)),
                  ("lstm.bias_ih_l0", (320,)), ("lstm.bias_hh_l0", (320,)),
                  ("linear_fnext_out.weight", (128, 80)), ("linear_fnext_out.bias", (128,)),
                  ("linear_com_out.weight", (2, 80)), ("linear_com_out.bias", (2,))]
PUBLISHED_SHAPES = {
    "push_net": OrderedDict(_MEMORY),
    "push_net_sim": OrderedDict(_MEMORY),
    "push_net_nomem": OrderedDict(_CNN + [("linear_act_img_curr.weight", (128, 148)),
                                          ("linear_act_img_curr.bias", (128,)),
                                          ("linear_img_img.weight", (3, 128)), ("linear_img_img.bias", (3,))]),
}
# The published files' `arch` strings (pokeplan tells push_net_sim from push_net by the "_sim").
PUBLISHED_ARCH = {"push_net": "cnn4_16163232_reg_sim100_com1000_all",
                  "push_net_sim": "cnn4_16163232_reg_sim100_com1000_all_sim",
                  "push_net_nomem": "cnn4_16163232_reg_sim100_com1000_all_sim_nomem"}


def random_weights(variant: str = "push_net", seed: int = 0, scale: float = 0.1) -> OrderedDict:
    """Random float32 weights with the names and shapes of the published ``variant``."""
    rng = np.random.default_rng(seed)
    return OrderedDict((name, (rng.standard_normal(shape) * scale).astype(np.float32))
                       for name, shape in PUBLISHED_SHAPES[variant].items())


# --- pickling with the GLOBAL opcodes of a torch 0.3 file --------------------------------------
class Global:
    """Pickles as ``GLOBAL module name`` (a reference to torch's own objects, which need not exist here)."""

    def __init__(self, module: str, name: str):
        self.module, self.name = module, name

    def __call__(self, *args):  # pickle's save_reduce wants a callable
        raise TypeError("a pickling stand-in")


REBUILD_TENSOR = Global("torch._utils", "_rebuild_tensor")


@dataclass
class Storage:
    """A storage: ``size`` goes into its persistent id, ``count`` and ``data`` into the file."""

    key: str
    data: bytes
    size: int | None = None          # default: len(data) // itemsize
    count: int | None = None         # default: size
    storage_type: str = "FloatStorage"
    location: str = "cpu"
    view: object = None              # the persistent id's sixth field

    @property
    def itemsize(self) -> int:
        return DTYPE_OF_STORAGE[self.storage_type].itemsize if self.storage_type in DTYPE_OF_STORAGE else 4

    @property
    def pid_size(self):
        return len(self.data) // self.itemsize if self.size is None else self.size

    @property
    def file_count(self):
        return self.pid_size if self.count is None else self.count


@dataclass
class TensorRef:
    """``_rebuild_tensor(storage, offset, size, stride)``; anything may be invalid."""

    storage: Storage
    offset: object
    size: object
    stride: object
    extra: tuple = ()                # further arguments, as _rebuild_tensor_v2 takes
    function: Global = field(default_factory=lambda: REBUILD_TENSOR)

    def __reduce__(self):
        return (self.function, (self.storage, self.offset, self.size, self.stride) + tuple(self.extra))


class _Pickler(pickle._Pickler):  # the pure-Python pickler lets us add a dispatch entry
    dispatch = pickle._Pickler.dispatch.copy()

    def save_stand_in(self, obj):
        self.write(pickle.GLOBAL + f"{obj.module}\n{obj.name}\n".encode("ascii"))
        self.memoize(obj)

    dispatch[Global] = save_stand_in

    def persistent_id(self, obj):
        if isinstance(obj, Storage):
            return ("storage", Global("torch", obj.storage_type), obj.key, obj.location, obj.pid_size, obj.view)
        return None


def dumps(obj) -> bytes:
    """Protocol-2 pickle of ``obj`` with Storage persistent ids and Global references."""
    buf = io.BytesIO()
    _Pickler(buf, protocol=2).dump(obj)
    return buf.getvalue()


def craft_legacy(main_object, storages, keys=None, sys_info=None, magic=LEGACY_MAGIC, protocol=1001,
                 truncate: int | None = None, trailing: bytes = b"") -> bytes:
    """The bytes of a legacy checkpoint: ``main_object`` (TensorRef and Storage objects inside it
    become tensor rebuilds and persistent ids), then ``storages`` in order, each as its count and
    data. ``keys`` defaults to the storages' keys; ``truncate`` cuts the file to that many bytes."""
    out = io.BytesIO()
    for obj in (magic, protocol, SYS_INFO if sys_info is None else sys_info):
        out.write(dumps(obj))
    out.write(dumps(main_object))
    out.write(dumps([s.key for s in storages] if keys is None else list(keys)))
    for s in storages:
        out.write(struct.pack("<q", s.file_count))
        out.write(s.data)
    raw = out.getvalue() + trailing
    return raw if truncate is None else raw[:truncate]


def legacy_checkpoint_bytes(state_dict, arch: str = "push_net", epoch: int = 1, extra: dict | None = None,
                            location: str = "cpu") -> bytes:
    """A legacy checkpoint ``{"state_dict": OrderedDict(...), "epoch", "arch", "best_loss", ...}`` holding
    the arrays of ``state_dict`` (C-contiguous, one storage each, dtype kept)."""
    storages, tensors = [], OrderedDict()
    for i, (name, arr) in enumerate(state_dict.items()):
        a = np.asarray(arr)
        if not a.flags.c_contiguous:  # (np.ascontiguousarray would make a 0-d array 1-d)
            a = a.copy(order="C")
        if a.dtype not in STORAGE_OF_DTYPE:
            raise TypeError(f"no torch storage for {a.dtype}")
        a = a.astype(a.dtype.newbyteorder("<"), copy=False)
        st = Storage(key=str(1000 + i), data=a.tobytes(), storage_type=STORAGE_OF_DTYPE[a.dtype], location=location)
        strides = tuple(s // a.itemsize for s in a.strides) if a.size else tuple(
            int(np.prod(a.shape[j + 1:])) for j in range(a.ndim))
        storages.append(st)
        tensors[name] = TensorRef(st, 0, tuple(a.shape), strides)
    main = {"state_dict": tensors, "epoch": epoch, "arch": arch, "best_loss": 0.5,
            "optimizer": {"state": {}, "param_groups": []}}
    main.update(extra or {})
    return craft_legacy(main, storages)


def write_legacy_checkpoint(path, state_dict, **kw):
    """Write :func:`legacy_checkpoint_bytes` to ``path``; returns the path."""
    with open(path, "wb") as fh:
        fh.write(legacy_checkpoint_bytes(state_dict, **kw))
    return path


def write_random_network(path, variant: str = "push_net", seed: int = 0) -> OrderedDict:
    """A legacy checkpoint of random weights shaped like the published ``variant``; returns the weights."""
    weights = random_weights(variant, seed)
    write_legacy_checkpoint(path, weights, arch=PUBLISHED_ARCH[variant])
    return weights
