"""Read the published Push-Net checkpoints without running their pickle code.

The files are PyTorch 0.3 "legacy" saves: a sequence of Python 2 pickles (a
magic number, a protocol version, system info, the main object, the list of
storage keys) followed by the raw bytes of every storage. The main object
refers to storages through persistent ids and rebuilds tensors with
``torch._utils._rebuild_tensor``.

:func:`read_legacy_checkpoint` unpickles with :class:`RestrictedUnpickler`,
which resolves exactly the globals such a file needs (``collections.OrderedDict``,
the tensor-rebuild functions and the storage classes) to local, inert
stand-ins and refuses every other global, so a crafted file cannot make it
call anything. Tensors come back as NumPy arrays.
"""

from __future__ import annotations

import io
import pickle
import struct
from collections import OrderedDict
from pathlib import Path

import numpy as np

from ..errors import PokeplanError

__all__ = ["UnsafeCheckpoint", "CheckpointError", "RestrictedUnpickler", "read_legacy_checkpoint"]

_LEGACY_MAGIC = 0x1950A86A20F9469CFC6C


class CheckpointError(PokeplanError):
    """A checkpoint file that cannot be read."""


class UnsafeCheckpoint(CheckpointError):
    """A checkpoint that asks the unpickler for something other than tensors and containers."""


_STORAGE_DTYPES = {
    "FloatStorage": np.float32, "DoubleStorage": np.float64, "HalfStorage": np.float16,
    "LongStorage": np.int64, "IntStorage": np.int32, "ShortStorage": np.int16, "CharStorage": np.int8,
    "ByteStorage": np.uint8,
}


class _StorageType:
    """Stand-in for ``torch.FloatStorage`` and friends: only carries a dtype."""

    def __init__(self, name: str):
        self.name = name
        self.dtype = np.dtype(_STORAGE_DTYPES[name])


class _StorageRef:
    """A storage named in the pickle; its bytes come after the pickles."""

    def __init__(self, key: str, dtype: np.dtype, size: int):
        self.key, self.dtype, self.size = key, dtype, size
        self.data: np.ndarray | None = None


class _TensorRef:
    """A tensor view (storage, offset, size, stride) to materialise once storages are read."""

    def __init__(self, storage: _StorageRef, offset: int, size, stride):
        self.storage, self.offset = storage, int(offset)
        self.size, self.stride = tuple(int(s) for s in size), tuple(int(s) for s in stride)

    def materialise(self) -> np.ndarray:
        data = self.storage.data
        if data is None:
            raise CheckpointError(f"storage {self.storage.key} has no data in the file")
        item = data.itemsize
        if self.size and (self.offset + sum((n - 1) * s for n, s in zip(self.size, self.stride)) >= len(data)):
            raise CheckpointError("a tensor reaches past the end of its storage")
        view = np.lib.stride_tricks.as_strided(data[self.offset:], shape=self.size,
                                               strides=[s * item for s in self.stride])
        return np.array(view)


def _rebuild_tensor(storage, storage_offset, size, stride, *unused):
    if not isinstance(storage, _StorageRef):
        raise UnsafeCheckpoint("a tensor is rebuilt from something that is not a storage")
    return _TensorRef(storage, storage_offset, size, stride)


def _rebuild_parameter(data, requires_grad=False, backward_hooks=None, *unused):
    return data


_ALLOWED = {
    ("collections", "OrderedDict"): OrderedDict,
    ("torch._utils", "_rebuild_tensor"): _rebuild_tensor,
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor,
    ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
    **{("torch", name): _StorageType(name) for name in _STORAGE_DTYPES},
}


class RestrictedUnpickler(pickle.Unpickler):
    """Resolves only the globals of a tensor checkpoint; everything else raises UnsafeCheckpoint."""

    def __init__(self, file, storages: dict[str, _StorageRef]):
        super().__init__(file, encoding="latin1")
        self.storages = storages

    def find_class(self, module, name):
        try:
            return _ALLOWED[(module, name)]
        except KeyError:
            raise UnsafeCheckpoint(f"the checkpoint asks for {module}.{name}, which a weights file never "
                                   "needs; refusing to load it") from None

    def persistent_load(self, pid):
        if not (isinstance(pid, tuple) and len(pid) >= 5 and pid[0] == "storage"):
            raise UnsafeCheckpoint(f"unexpected persistent id {pid!r:.60}")
        storage_type, key, size = pid[1], str(pid[2]), int(pid[4])  # pid[3] is the device
        if not isinstance(storage_type, _StorageType):
            raise UnsafeCheckpoint("a storage of an unknown type")
        if key not in self.storages:
            self.storages[key] = _StorageRef(key, storage_type.dtype, size)
        return self.storages[key]


def _tensors_to_arrays(obj):
    if isinstance(obj, _TensorRef):
        return obj.materialise()
    if isinstance(obj, dict):
        return type(obj)((k, _tensors_to_arrays(v)) for k, v in obj.items()) if isinstance(obj, OrderedDict) \
            else {k: _tensors_to_arrays(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_tensors_to_arrays(v) for v in obj)
    return obj


def read_legacy_checkpoint(path) -> dict:
    """The main object of a legacy (PyTorch < 0.4) checkpoint, tensors as NumPy arrays.

    Raises UnsafeCheckpoint for a file whose pickles ask for any other global,
    CheckpointError for a file that is not such a checkpoint.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise CheckpointError(f"cannot read {path}: {exc.strerror}") from None
    f = io.BytesIO(raw)
    storages: dict[str, _StorageRef] = {}

    def load():
        return RestrictedUnpickler(f, storages).load()

    try:
        magic = load()
        if magic != _LEGACY_MAGIC:
            raise CheckpointError(f"{path} is not a legacy PyTorch checkpoint (no magic number)")
        load()  # protocol version
        load()  # system info: sizes, endianness
        obj = load()
        keys = load()
        for key in keys:
            (count,) = struct.unpack("<q", f.read(8))
            ref = storages.get(str(key))
            if ref is None:
                raise CheckpointError(f"storage {key} is not referenced")
            nbytes = count * ref.dtype.itemsize
            buf = f.read(nbytes)
            if len(buf) != nbytes:
                raise CheckpointError(f"{path} is truncated")
            ref.data = np.frombuffer(buf, dtype=ref.dtype.newbyteorder("<"))
    except UnsafeCheckpoint:
        raise
    except CheckpointError:
        raise
    except (pickle.UnpicklingError, EOFError, struct.error, ValueError, TypeError, AttributeError,
            IndexError, KeyError) as exc:
        raise CheckpointError(f"{path} is not a readable Push-Net checkpoint ({type(exc).__name__}: {exc})") from None
    return _tensors_to_arrays(obj)
