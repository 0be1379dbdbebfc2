"""Read the published Push-Net checkpoints without running their pickle code.

The files are PyTorch 0.3 "legacy" saves: a sequence of Python 2 pickles (a
magic number, a protocol version, system info, the main object, the list of
storage keys) followed by the raw bytes of every storage (an int64
little-endian element count, then the elements). The main object refers to
storages through persistent ids ``("storage", torch.FloatStorage, key,
location, size, None)`` and rebuilds tensors with
``torch._utils._rebuild_tensor(storage, offset, size, stride)``.

:func:`read_legacy_checkpoint` unpickles with :class:`RestrictedUnpickler`,
which resolves exactly the globals such a file needs (``collections.OrderedDict``,
the tensor-rebuild functions and the storage classes) to local, inert
stand-ins and refuses every other global, so a crafted file cannot make it
call anything. Tensors come back as NumPy arrays.

Everything the file says is checked before any memory is touched, so that a
crafted file can neither read outside a storage (into the process's heap) nor
make the reader allocate much more than the file holds:

- The unpickler runs only the opcodes of pickle protocols 0-2 (those a
  Python 2 ``torch.save`` writes) minus the extension-registry and class
  instantiation ones; dictionary keys must be plain scalars (so hashing one
  cannot take exponential time); the stand-ins refuse ``BUILD``.
- A persistent id must be ``("storage", <storage class>, key, location,
  size[, None])`` with a short string key and a non-negative integer size
  whose bytes fit in the file; storage views (a sixth field other than None)
  are refused; a key named twice must name the same type and size.
- A tensor's offset, sizes and strides must be integers (not bools, floats
  or anything else), non-negative, at most 64 dimensions; its element count
  times the item size, and the product of its non-zero sizes, at most the
  file's size; its last element (offset + sum((size - 1) * stride)) inside
  its storage as the persistent id sizes it (for an empty tensor, the offset
  at most the storage's size). These checks run when the tensor is rebuilt,
  before any storage is read.
- The magic number and protocol version must be torch's (0x1950a86a20f9469cfc6c,
  1001), the system info a dict that does not say big-endian.
- After the pickles, the key list must name every referenced storage exactly
  once and nothing else; each storage's count in the file must equal the size
  its persistent id gave, its bytes must be present, and the file must end
  after the last storage.
- Tensors are materialised once each (a tensor referenced many times is one
  array), by slicing for C-contiguous strides and by plain (bounds-checked)
  index arrays otherwise, never through a strided view; all tensors together
  may hold at most as many bytes as the file. Containers nested deeper than
  100 levels are refused.

Any violation raises :class:`CheckpointError` (:class:`UnsafeCheckpoint` for
a file that asks for code), with a one-line message naming the file.
"""

from __future__ import annotations

import functools
import io
import os
import pickle
import pickletools
import struct
from collections import OrderedDict
from pathlib import Path

import numpy as np

from ..errors import PokeplanError

__all__ = ["UnsafeCheckpoint", "CheckpointError", "RestrictedUnpickler", "read_legacy_checkpoint"]

_LEGACY_MAGIC = 0x1950A86A20F9469CFC6C
_LEGACY_PROTOCOL = 1001
_MAX_NDIM = 64
_MAX_DEPTH = 100
_MAX_KEY_LENGTH = 64


class CheckpointError(PokeplanError):
    """A checkpoint file that cannot be read."""


class UnsafeCheckpoint(CheckpointError):
    """A checkpoint that asks the unpickler for something other than tensors and containers."""


_STORAGE_DTYPES = {
    "FloatStorage": np.float32, "DoubleStorage": np.float64, "HalfStorage": np.float16,
    "LongStorage": np.int64, "IntStorage": np.int32, "ShortStorage": np.int16, "CharStorage": np.int8,
    "ByteStorage": np.uint8,
}
_SCALARS = (type(None), bool, int, float, complex, str, bytes)


def _num(value) -> str:
    """An integer for a message, without printing a megabyte of digits."""
    return str(value) if -10**30 < value < 10**30 else ("a huge number" if value > 0 else "a huge negative number")


def _what(value) -> str:
    """A short description of an untrusted value for a message."""
    if type(value) is int:
        return _num(value)
    if type(value) is str:
        return repr(value[:_MAX_KEY_LENGTH])
    return f"a {type(value).__name__}"


class _StandIn:
    """Base of the stand-ins: a pickle cannot set their attributes (``BUILD``)."""

    __slots__ = ()

    def __setstate__(self, state):
        raise UnsafeCheckpoint(f"the checkpoint tries to set the state of {self!r}, which a weights file never does")


class _StorageType(_StandIn):
    """Stand-in for ``torch.FloatStorage`` and friends: only carries a dtype."""

    __slots__ = ("name", "dtype")

    def __init__(self, name: str):
        self.name = name
        self.dtype = np.dtype(_STORAGE_DTYPES[name])

    def __repr__(self):
        return f"torch.{self.name}"


class _StorageRef(_StandIn):
    """A storage named in the pickle; its bytes come after the pickles."""

    __slots__ = ("key", "dtype", "size", "data")

    def __init__(self, key: str, dtype: np.dtype, size: int):
        self.key, self.dtype, self.size = key, dtype, size
        self.data: np.ndarray | None = None

    def __repr__(self):
        return f"storage {self.key!r}"


class _TensorRef(_StandIn):
    """A validated tensor view (storage, offset, size, stride) to materialise once storages are read."""

    __slots__ = ("storage", "offset", "size", "stride", "numel")

    def __init__(self, storage: _StorageRef, offset: int, size: tuple, stride: tuple, numel: int):
        self.storage, self.offset, self.size, self.stride, self.numel = storage, offset, size, stride, numel

    def __repr__(self):
        return f"a tensor of {self.storage!r}"

    def materialise(self) -> np.ndarray:
        data = self.storage.data
        if data is None or len(data) != self.storage.size:  # the reader guarantees this; never trust it blindly
            raise CheckpointError(f"{self.storage!r} has no data in the file")
        dtype = self.storage.dtype
        if self.numel == 0:
            return np.zeros(self.size, dtype=dtype)
        # Sizes and strides were validated against the storage's size in _rebuild_tensor:
        # every element lies in data[offset : offset + extent + 1].
        expected, contiguous = 1, True
        for n, s in zip(reversed(self.size), reversed(self.stride)):
            if n != 1 and s != expected:
                contiguous = False
                break
            expected *= n
        if contiguous:
            flat = data[self.offset:self.offset + self.numel]
        else:
            index = np.full(1, self.offset, dtype=np.int64)
            for n, s in zip(self.size, self.stride):
                step = np.arange(n, dtype=np.int64) * (s if n > 1 else 0)
                index = (index[:, None] + step[None, :]).reshape(-1)
            flat = data[index]  # numpy checks every index against the storage's length
        if len(flat) != self.numel:  # cannot happen after the checks; refuse rather than reshape garbage
            raise CheckpointError(f"a tensor of {self.storage!r} does not fit it")
        return np.array(flat, dtype=dtype).reshape(self.size)


class _Callable(_StandIn):
    """Stand-in for one of torch's rebuild functions."""

    __slots__ = ("name", "fn")

    def __init__(self, name, fn):
        self.name, self.fn = name, fn

    def __call__(self, *args):
        return self.fn(*args)

    def __repr__(self):
        return self.name


def _index_tuple(value, what: str) -> tuple:
    if type(value) not in (tuple, list):
        raise CheckpointError(f"a tensor's {what} is {_what(value)}, not a tuple of integers")
    if len(value) > _MAX_NDIM:
        raise CheckpointError(f"a tensor has {len(value)} dimensions (at most {_MAX_NDIM})")
    out = tuple(value)
    for v in out:
        if type(v) is not int:
            raise CheckpointError(f"a tensor's {what} holds {_what(v)}, not an integer")
        if v < 0:
            raise CheckpointError(f"a tensor's {what} holds {_num(v)}; sizes and strides must not be negative")
    return out


def _rebuild_tensor(limit: int, storage, storage_offset, size, stride, *unused):
    """Validate a tensor reference against its storage's size (from the persistent id) and ``limit``,
    the file's size in bytes."""
    if type(storage) is not _StorageRef:
        raise UnsafeCheckpoint("a tensor is rebuilt from something that is not a storage")
    if type(storage_offset) is not int:
        raise CheckpointError(f"a tensor's storage offset is {_what(storage_offset)}, not an integer")
    if storage_offset < 0:
        raise CheckpointError(f"a tensor's storage offset is {_num(storage_offset)}, negative")
    size, stride = _index_tuple(size, "size"), _index_tuple(stride, "stride")
    if len(size) != len(stride):
        raise CheckpointError(f"a tensor has {len(size)} sizes but {len(stride)} strides")
    numel, span = 1, 1  # no dimension, and no product of dimensions, can exceed the file's bytes
    for n in size:
        if n > limit:
            raise CheckpointError(f"a tensor dimension of {_num(n)} is larger than the file ({limit} bytes)")
        numel, span = numel * n, span * max(n, 1)
        if span > limit:
            raise CheckpointError(f"a tensor of {'x'.join(_num(n) for n in size)} elements is larger than the "
                                  f"file ({limit} bytes)")
    if numel * storage.dtype.itemsize > limit:
        raise CheckpointError(f"a tensor of {'x'.join(_num(n) for n in size)} elements needs more bytes than the "
                              f"file holds ({limit})")
    if numel == 0:
        if storage_offset > storage.size:
            raise CheckpointError(f"an empty tensor starts at {_num(storage_offset)}, past the end of {storage!r} "
                                  f"({storage.size} elements)")
    else:
        last = storage_offset + sum((n - 1) * s for n, s in zip(size, stride) if n > 1)
        if last >= storage.size:
            raise CheckpointError(f"a tensor reaches element {_num(last)} of {storage!r}, which has {storage.size}")
    return _TensorRef(storage, storage_offset, size, stride, numel)


def _rebuild_parameter(data, *unused):
    if type(data) is not _TensorRef:
        raise CheckpointError("a parameter is rebuilt from something that is not a tensor")
    return data


def _check_keys(items, what="dictionary"):
    for k in items:
        if type(k) not in _SCALARS:
            raise CheckpointError(f"a {what} key is {_what(k)}; a weights file has only strings and numbers as keys")


def _ordered_dict(items=()):
    """Stand-in for ``collections.OrderedDict``: built only from (scalar key, value) pairs."""
    if type(items) not in (list, tuple):
        raise CheckpointError(f"an OrderedDict is built from {_what(items)}, not a list of pairs")
    pairs = []
    for pair in items:
        if type(pair) not in (list, tuple) or len(pair) != 2:
            raise CheckpointError("an OrderedDict is built from something that is not a list of pairs")
        pairs.append(pair)
    _check_keys([p[0] for p in pairs])
    return OrderedDict(pairs)


_STORAGE_TYPES = {name: _StorageType(name) for name in _STORAGE_DTYPES}


def _allowed_globals(limit: int) -> dict:
    """The globals a weights file may name, as stand-ins; the tensor rebuilds check against ``limit`` bytes."""
    rebuild = functools.partial(_rebuild_tensor, limit)
    return {
        ("collections", "OrderedDict"): _Callable("collections.OrderedDict", _ordered_dict),
        ("torch._utils", "_rebuild_tensor"): _Callable("torch._utils._rebuild_tensor", rebuild),
        ("torch._utils", "_rebuild_tensor_v2"): _Callable("torch._utils._rebuild_tensor_v2", rebuild),
        ("torch._utils", "_rebuild_parameter"): _Callable("torch._utils._rebuild_parameter", _rebuild_parameter),
        **{("torch", name): t for name, t in _STORAGE_TYPES.items()},
    }


# Opcodes of pickle protocols 0-2, which the Python 2 torch.save writes, less those that use
# the copyreg extension registry or instantiate classes (INST, OBJ). Everything else is refused.
_ALLOWED_OPCODES = {op.code.encode("latin1")[0]: op.name for op in pickletools.opcodes
                    if op.proto <= 2 and op.name not in ("EXT1", "EXT2", "EXT4", "INST", "OBJ")}


def _size_of(file) -> int:
    try:
        return len(file.getbuffer())
    except (AttributeError, TypeError, ValueError):
        pass
    try:
        return os.fstat(file.fileno()).st_size
    except (AttributeError, OSError, ValueError, io.UnsupportedOperation):
        return 2**31


def _refuse_opcode(code):
    name = next((op.name for op in pickletools.opcodes if op.code.encode("latin1")[0] == code), None)

    def refuse(self):
        raise CheckpointError(f"the checkpoint uses pickle opcode {name or hex(code)}, which a PyTorch 0.3 "
                              "weights file never does")
    return refuse


class RestrictedUnpickler(pickle._Unpickler):
    """Resolves only the globals of a tensor checkpoint; everything else raises UnsafeCheckpoint.

    Built on the pure-Python unpickler so that every opcode is under control: only those of
    protocols 0-2 run (no ``bytearray(n)`` from protocol 5, no memo table sized by the file),
    and dictionary keys must be scalars.
    """

    dispatch = {code: _refuse_opcode(code) for code in range(256)}
    dispatch.update({code: pickle._Unpickler.dispatch[code] for code in _ALLOWED_OPCODES})

    def __init__(self, file, storages: dict[str, _StorageRef], limit: int | None = None):
        """``limit``: the size of the whole checkpoint file in bytes, which bounds every storage and
        tensor (by default the size of ``file`` if it can tell, else 2 GiB)."""
        super().__init__(file, encoding="latin1")
        self.storages = storages
        self.limit = _size_of(file) if limit is None else int(limit)
        self._allowed = _allowed_globals(self.limit)

    def find_class(self, module, name):
        try:
            return self._allowed[(module, name)]
        except (KeyError, TypeError):
            raise UnsafeCheckpoint(f"the checkpoint asks for {str(module)[:80]}.{str(name)[:80]}, which a weights "
                                   "file never needs; refusing to load it") from None

    def persistent_load(self, pid):
        if not (type(pid) is tuple and len(pid) in (5, 6) and pid[0] == "storage"):
            raise UnsafeCheckpoint(f"unexpected persistent id ({_what(pid)})")
        storage_type, key, location, size = pid[1:5]
        if type(storage_type) is not _StorageType:
            raise UnsafeCheckpoint("a storage of an unknown type")
        if type(key) is not str or not 0 < len(key) <= _MAX_KEY_LENGTH:
            raise CheckpointError(f"a storage key is {_what(key)}, not a short string")
        if type(location) is not str:
            raise CheckpointError(f"storage {key!r} has location {_what(location)}, not a string")
        if type(size) is not int or size < 0:
            raise CheckpointError(f"storage {key!r} has size {_what(size)}, not a non-negative integer")
        if size * storage_type.dtype.itemsize > self.limit:
            raise CheckpointError(f"storage {key!r} claims {_num(size)} elements, more than the file holds")
        if len(pid) == 6 and pid[5] is not None:
            raise CheckpointError(f"storage {key!r} is a view of another storage, which pokeplan does not read")
        ref = self.storages.get(key)
        if ref is None:
            ref = self.storages[key] = _StorageRef(key, storage_type.dtype, size)
        elif ref.dtype != storage_type.dtype or ref.size != size:
            raise CheckpointError(f"storage {key!r} is named twice with different types or sizes")
        return ref

    # Dictionaries: keys must be scalars, and the target a dictionary.
    def _target_dict(self):
        target = self.stack[-1] if self.stack else None
        if type(target) not in (dict, OrderedDict):
            raise CheckpointError(f"the checkpoint sets an item of {_what(target)}")
        return target

    def load_dict(self):
        items = self.pop_mark()
        if len(items) % 2:
            raise CheckpointError("a dictionary with an odd number of keys and values")
        _check_keys(items[0::2])
        self.append({items[i]: items[i + 1] for i in range(0, len(items), 2)})

    def load_setitem(self):
        if len(self.stack) < 3:
            raise CheckpointError("a SETITEM without a dictionary")
        value, key = self.stack.pop(), self.stack.pop()
        _check_keys([key])
        self._target_dict()[key] = value

    def load_setitems(self):
        items = self.pop_mark()
        if len(items) % 2:
            raise CheckpointError("a dictionary with an odd number of keys and values")
        _check_keys(items[0::2])
        target = self._target_dict()
        for i in range(0, len(items), 2):
            target[items[i]] = items[i + 1]

    for _op, _fn in (("d", load_dict), ("s", load_setitem), ("u", load_setitems)):
        dispatch[ord(_op)] = _fn
    del _op, _fn


class _Materialiser:
    """Turns the unpickled object into plain containers and arrays, each tensor once, within a byte budget."""

    def __init__(self, budget: int):
        self.budget = budget
        self.memo: dict[int, object] = {}
        self.active: set[int] = set()

    def _spend(self, nbytes: int):
        self.budget -= nbytes
        if self.budget < 0:
            raise CheckpointError("the tensors together hold more bytes than the file")

    def convert(self, obj, depth=0):
        t = type(obj)
        if t in _SCALARS:
            return obj
        if depth > _MAX_DEPTH:
            raise CheckpointError(f"the checkpoint nests containers deeper than {_MAX_DEPTH} levels")
        oid = id(obj)
        if oid in self.memo:
            return self.memo[oid]
        if t is _TensorRef:
            self._spend(obj.numel * obj.storage.dtype.itemsize)
            out = obj.materialise()
        elif t is _StorageRef:  # a bare storage: its elements as a 1-d array
            self._spend(obj.size * obj.dtype.itemsize)
            out = _TensorRef(obj, 0, (obj.size,), (1,), obj.size).materialise()
        elif t is list:
            out = self.memo[oid] = []
            out.extend(self.convert(v, depth + 1) for v in obj)
        elif t in (dict, OrderedDict):
            out = self.memo[oid] = t()
            for k, v in obj.items():
                out[k] = self.convert(v, depth + 1)
        elif t is tuple:
            if oid in self.active:
                raise CheckpointError("a tuple in the checkpoint contains itself")
            self.active.add(oid)
            out = tuple(self.convert(v, depth + 1) for v in obj)
            self.active.discard(oid)
        else:
            raise CheckpointError(f"the checkpoint holds {obj!r}" if isinstance(obj, _StandIn) else
                                  f"the checkpoint holds a {t.__name__}, which a weights file never holds")
        self.memo[oid] = out
        return out


def read_legacy_checkpoint(path) -> dict:
    """The main object of a legacy (PyTorch < 0.4) checkpoint, tensors as NumPy arrays.

    Raises UnsafeCheckpoint for a file whose pickles ask for any other global,
    CheckpointError for a file that is not such a checkpoint or whose tensors
    do not fit their storages (see the module docstring for every check).
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise CheckpointError(f"cannot read {path}: {exc.strerror}") from None
    try:
        return _read(raw)
    except CheckpointError as exc:
        raise type(exc)(f"{path}: {exc}") from None
    except (pickle.UnpicklingError, EOFError, struct.error, ValueError, TypeError, AttributeError, IndexError,
            KeyError, OverflowError, RecursionError, MemoryError) as exc:
        reason = f"{type(exc).__name__}: {str(exc).splitlines()[0][:120]}" if str(exc) else type(exc).__name__
        raise CheckpointError(f"{path} is not a readable Push-Net checkpoint ({reason})") from None


def _read(raw: bytes):
    f = io.BytesIO(raw)
    storages: dict[str, _StorageRef] = {}

    def load():
        return RestrictedUnpickler(f, storages, limit=len(raw)).load()

    magic = load()
    if type(magic) is not int or magic != _LEGACY_MAGIC:
        raise CheckpointError("not a legacy PyTorch checkpoint (no magic number)")
    protocol = load()
    if type(protocol) is not int or protocol != _LEGACY_PROTOCOL:
        raise CheckpointError(f"legacy protocol version {_what(protocol)}, not {_LEGACY_PROTOCOL}")
    sys_info = load()
    if type(sys_info) is not dict or sys_info.get("little_endian", True) is not True:
        raise CheckpointError("the system info is missing or says big-endian; pokeplan reads little-endian files")
    obj = load()
    keys = load()
    if type(keys) not in (list, tuple):
        raise CheckpointError(f"the storage key list is {_what(keys)}")
    pos = f.tell()
    seen = set()
    for key in keys:
        if type(key) is not str or key not in storages:
            raise CheckpointError(f"the key list names {_what(key)}, which no tensor references")
        if key in seen:
            raise CheckpointError(f"the key list names storage {key!r} twice")
        seen.add(key)
        ref = storages[key]
        if len(raw) - pos < 8:
            raise CheckpointError(f"the file is truncated before storage {key!r}")
        count = int.from_bytes(raw[pos:pos + 8], "little", signed=True)
        pos += 8
        if count != ref.size:
            raise CheckpointError(f"storage {key!r} holds {_num(count)} elements in the file but its persistent id "
                                  f"says {ref.size}")
        nbytes = count * ref.dtype.itemsize
        if nbytes > len(raw) - pos:
            raise CheckpointError(f"the file is truncated in storage {key!r} ({len(raw) - pos} of {nbytes} bytes)")
        ref.data = np.frombuffer(raw, dtype=ref.dtype.newbyteorder("<"), count=count, offset=pos)
        pos += nbytes
    missing = [k for k in storages if k not in seen]
    if missing:
        raise CheckpointError(f"storage {missing[0]!r} is referenced but has no data in the file")
    if pos != len(raw):
        raise CheckpointError(f"{len(raw) - pos} bytes follow the last storage")
    return _Materialiser(len(raw)).convert(obj)
