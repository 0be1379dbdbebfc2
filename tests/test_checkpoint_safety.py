"""The Push-Net checkpoint readers are memory-safe and fail with one-line CheckpointErrors.

Legacy (.pth.tar) files are crafted with tests/pushnet_fixtures.py: explicit hostile cases
(negative and zero strides, offsets and sizes past a storage, counts that disagree, truncation,
pickle opcodes that make the unpickler allocate or hash without bound), then property tests
that generate random checkpoints from the allowed globals and require that loading returns
exactly the stored tensors or raises CheckpointError, within a memory bound. Then the
converted .safetensors reader and `pushnet train --resume` with foreign files.
"""

import io
import json
import re
import struct
import tracemalloc
from collections import OrderedDict
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import safetensors.numpy  # noqa: F401 - imported before any memory is measured
import torch  # noqa: F401 - likewise

import pokeplan.pushnet as pushnet
from pokeplan.cli import main
from pokeplan.errors import PokeplanError
from pokeplan.pushnet.checkpoint import CheckpointError, UnsafeCheckpoint, read_legacy_checkpoint
from pokeplan.pushnet.network import VARIANTS, PushNetModule, parameter_shapes
from pushnet_fixtures import (DTYPE_OF_STORAGE, PUBLISHED_ARCH, PUBLISHED_SHAPES, SYS_INFO, Global, Storage,
                              TensorRef, craft_legacy, dumps, legacy_checkpoint_bytes, random_weights,
                              write_legacy_checkpoint, write_random_network)

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, assume, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "pushnet"
needs_shared = pytest.mark.skipif(not (SHARED / "push_net.pth.tar").exists(),
                                  reason="../shared/pushnet is not beside the project")
MiB = 2**20


def floats(n, start=0.0):
    return (np.arange(n, dtype="<f4") + start).tobytes()


def one_tensor(shape, stride, offset=0, n=4, **storage_kw):
    """A checkpoint with one tensor ``w`` viewing a storage of ``n`` float32 0, 1, 2, ...
    (``storage_kw``: the Storage's fields, e.g. ``size`` for its persistent id)."""
    s = Storage("1", floats(n), **storage_kw)
    return craft_legacy({"state_dict": OrderedDict(w=TensorRef(s, offset, shape, stride)), "arch": "x"}, [s])


def load_bytes(tmp_path, raw, name="c.pth.tar"):
    p = tmp_path / name
    p.write_bytes(raw)
    return read_legacy_checkpoint(p)


def peak_bytes(fn):
    """Run fn; return (its result or exception, the peak of traced allocations during it, in bytes)."""
    started = not tracemalloc.is_tracing()
    if started:
        tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        tracemalloc.reset_peak()
        try:
            out = fn()
        except Exception as exc:  # noqa: BLE001 - the caller checks the type
            out = exc
        return out, tracemalloc.get_traced_memory()[1] - base
    finally:
        if started:
            tracemalloc.stop()


def one_line(exc):
    msg = str(exc)
    assert msg and "\n" not in msg and len(msg) < 400, msg
    return msg


# --- the fixtures themselves -----------------------------------------------------------------------
def test_fixture_shapes_are_the_networks_and_the_published_files():
    for v in VARIANTS:
        assert dict(PUBLISHED_SHAPES[v]) == parameter_shapes(v)
        assert {k: tuple(t.shape) for k, t in PushNetModule(v).state_dict().items()} == parameter_shapes(v)


@needs_shared
@pytest.mark.parametrize("variant", VARIANTS)
def test_published_files_hold_the_expected_names_and_shapes(variant):
    ckpt = read_legacy_checkpoint(SHARED / f"{variant}.pth.tar")
    sd = ckpt["state_dict"]
    assert isinstance(sd, OrderedDict) and list(sd) == list(PUBLISHED_SHAPES[variant])
    assert {k: v.shape for k, v in sd.items()} == parameter_shapes(variant)
    assert all(v.dtype == np.float32 and v.flags.writeable for v in sd.values())
    assert ckpt["arch"] == PUBLISHED_ARCH[variant]


@pytest.mark.parametrize("variant", VARIANTS)
def test_random_weights_round_trip_through_legacy_and_converted(variant, tmp_path):
    weights = write_random_network(tmp_path / "r.pth.tar", variant, seed=3)
    got = read_legacy_checkpoint(tmp_path / "r.pth.tar")["state_dict"]
    assert list(got) == list(weights)
    for k in weights:
        assert got[k].dtype == np.float32 and np.array_equal(got[k], weights[k])
    net = pushnet.load(tmp_path / "r.pth.tar")
    assert net.variant == variant
    res = CliRunner().invoke(main, ["pushnet", "import", str(tmp_path / "r.pth.tar"), "--out",
                                    str(tmp_path / "r.safetensors")])
    assert res.exit_code == 0, res.output
    again = pushnet.load(tmp_path / "r.safetensors")
    assert again.variant == variant
    assert all(np.array_equal(again._state_dict[k], weights[k]) for k in weights)


# --- explicit hostile legacy files --------------------------------------------------------------------
@pytest.mark.parametrize("size, stride, offset", [
    ((4096,), (-1,), 3),                 # reads backwards into the heap
    ((2, 4096), (-4096, 1), 0),
    ((2, 4096), (8192, -2), 0),          # a negative stride hides a forward overrun from the old check
    ((1 << 20,), (-1,), 3),              # segfaulted
    ((4,), (1,), -2),                    # negative offset
])
def test_negative_strides_and_offsets_are_refused(tmp_path, size, stride, offset):
    with pytest.raises(CheckpointError, match="negative") as e:
        load_bytes(tmp_path, one_tensor(size, stride, offset))
    one_line(e.value)


def test_the_heap_leak_through_import_is_gone(tmp_path):
    """A push_net_nomem whose 128 x 148 weight views a 148-float storage with rows going backwards:
    `pokeplan pushnet import` exited 0 and wrote 75 kB of process memory into the model."""
    w = random_weights("push_net_nomem")
    storages, sd = [], OrderedDict()
    for i, (k, a) in enumerate(w.items()):
        s = Storage(str(i), a.tobytes())
        storages.append(s)
        sd[k] = TensorRef(s, 0, a.shape, tuple(x // 4 for x in a.strides))
    storages[10].data = w["linear_act_img_curr.weight"][0].tobytes()
    sd["linear_act_img_curr.weight"] = TensorRef(storages[10], 0, (128, 148), (-148, 1))
    (tmp_path / "leak.pth.tar").write_bytes(craft_legacy({"state_dict": sd, "arch": "x_nomem"}, storages))
    res = CliRunner().invoke(main, ["pushnet", "import", str(tmp_path / "leak.pth.tar"), "--out",
                                    str(tmp_path / "leak.safetensors")])
    assert res.exit_code == 2 and "pokeplan: error:" in res.output and "negative" in res.output
    assert "Traceback" not in res.output and len(res.output.strip().splitlines()) == 1
    assert not (tmp_path / "leak.safetensors").exists()


def test_a_zero_stride_view_of_four_floats_allocates_nothing(tmp_path):
    raw = one_tensor((20000, 20000), (0, 0))   # was 1.6 GB from a 379-byte file
    assert len(raw) < 400
    out, peak = peak_bytes(lambda: load_bytes(tmp_path, raw))
    assert isinstance(out, CheckpointError) and "larger than the file" in one_line(out)
    assert peak < 2 * MiB


def test_zero_strides_within_the_file_are_read_exactly(tmp_path):
    got = load_bytes(tmp_path, one_tensor((3, 2), (0, 1), offset=1))["state_dict"]["w"]
    assert np.array_equal(got, [[1, 2], [1, 2], [1, 2]]) and got.flags.writeable
    got = load_bytes(tmp_path, one_tensor((2, 3), (1, 2), offset=0, n=6))["state_dict"]["w"]  # transposed
    assert np.array_equal(got, np.arange(6, dtype=np.float32).reshape(3, 2).T)


@pytest.mark.parametrize("size, stride, offset, match", [
    ((4,), (1,), 1, "reaches element 4"),
    ((5,), (1,), 0, "reaches element 4"),
    ((2, 2), (3, 1), 0, "reaches element 4"),
    ((2,), (2**62,), 0, "reaches element"),
    ((0,), (1,), 5, "empty tensor starts at 5"),
    ((1,), (1,), 2**64, "reaches element 18446744073709551616 "),
    ((1,), (1,), 2**200, "reaches element a huge number"),
])
def test_views_past_the_storage_are_refused(tmp_path, size, stride, offset, match):
    with pytest.raises(CheckpointError, match=match) as e:
        load_bytes(tmp_path, one_tensor(size, stride, offset))
    one_line(e.value)


def test_edge_views_that_fit_are_read(tmp_path):
    sd = load_bytes(tmp_path, one_tensor((1,), (10**40,), 3))["state_dict"]  # stride of a size-1 dim is moot
    assert np.array_equal(sd["w"], [3.0])
    assert load_bytes(tmp_path, one_tensor((0, 7), (7, 1), 4))["state_dict"]["w"].shape == (0, 7)
    assert load_bytes(tmp_path, one_tensor((), (), 2))["state_dict"]["w"] == np.float32(2)


@pytest.mark.parametrize("field, value", [
    ("size", (True,)), ("size", (2.0,)), ("size", (None,)), ("size", ("2",)), ("size", 2), ("size", None),
    ("stride", (1.0,)), ("stride", (False,)), ("offset", 1.5), ("offset", True), ("offset", "0"),
    ("size", (1,) * 65),
])
def test_non_integers_are_refused(tmp_path, field, value):
    args = {"size": (2,), "stride": (1,), "offset": 0}
    args[field] = value
    if field == "size" and isinstance(value, tuple) and len(value) == 65:
        args["stride"] = (1,) * 65
    with pytest.raises(CheckpointError) as e:
        load_bytes(tmp_path, one_tensor(args["size"], args["stride"], args["offset"]))
    one_line(e.value)


def test_size_and_stride_lengths_must_agree(tmp_path):
    with pytest.raises(CheckpointError, match="2 sizes but 1 strides"):
        load_bytes(tmp_path, one_tensor((2, 2), (1,)))


@pytest.mark.parametrize("kw, match", [
    ({"count": 3}, "holds 3 elements in the file but its persistent id says 4"),
    ({"count": -1}, "holds -1 elements"),
    ({"count": 2**62}, "holds 4611686018427387904 elements"),
    ({"size": 3, "count": 4}, "holds 4 elements in the file but its persistent id says 3"),
    ({"size": 5, "count": 5}, "truncated in storage"),
    ({"size": 10**6, "count": 10**6}, "claims 1000000 elements, more than the file holds"),
    ({"size": -4}, "not a non-negative integer"),
    ({"size": True}, "not a non-negative integer"),
    ({"view": ("2", 0, 4)}, "view of another storage"),
    ({"location": 7}, "not a string"),
])
def test_storages_must_match_their_persistent_ids(tmp_path, kw, match):
    kw = dict(kw)
    count = kw.pop("count", None)
    raw = one_tensor((2,), (1,), **kw)
    if count is not None:  # rewrite the int64 count in front of the storage's 16 bytes
        raw = raw[:-24] + struct.pack("<q", count) + raw[-16:]
    with pytest.raises(CheckpointError, match=match) as e:
        load_bytes(tmp_path, raw)
    one_line(e.value)


def test_every_truncation_and_trailing_bytes_are_refused(tmp_path):
    raw = one_tensor((2, 2), (2, 1))
    assert np.array_equal(load_bytes(tmp_path, raw)["state_dict"]["w"], [[0, 1], [2, 3]])
    for n in range(len(raw)):
        with pytest.raises(CheckpointError) as e:
            load_bytes(tmp_path, raw[:n])
        one_line(e.value)
    with pytest.raises(CheckpointError, match="1 bytes follow the last storage"):
        load_bytes(tmp_path, raw + b"\0")


def test_key_list_must_name_each_storage_once(tmp_path):
    a, b = Storage("a", floats(2)), Storage("b", floats(2))
    main_obj = {"state_dict": OrderedDict(x=TensorRef(a, 0, (2,), (1,)), y=TensorRef(b, 0, (2,), (1,)))}
    with pytest.raises(CheckpointError, match="'b' is referenced but has no data"):
        load_bytes(tmp_path, craft_legacy(main_obj, [a], keys=["a"]))
    with pytest.raises(CheckpointError, match="names 'zz', which no tensor references"):
        load_bytes(tmp_path, craft_legacy(main_obj, [a, b], keys=["a", "zz"]))
    with pytest.raises(CheckpointError, match="names storage 'a' twice"):
        load_bytes(tmp_path, craft_legacy(main_obj, [a, a, b], keys=["a", "a", "b"]))
    out = io.BytesIO()
    for obj in (0x1950A86A20F9469CFC6C, 1001, SYS_INFO, main_obj, {"a": 1}):
        out.write(dumps(obj))
    with pytest.raises(CheckpointError, match="key list is a dict"):
        load_bytes(tmp_path, out.getvalue())


def test_a_storage_named_twice_must_agree(tmp_path):
    a = Storage("a", floats(4))
    twin = Storage("a", floats(4), size=3)
    raw = craft_legacy({"state_dict": OrderedDict(x=TensorRef(a, 0, (2,), (1,)), y=TensorRef(twin, 0, (2,), (1,)))},
                       [a])
    with pytest.raises(CheckpointError, match="named twice with different types or sizes"):
        load_bytes(tmp_path, raw)
    other = Storage("a", floats(4), storage_type="IntStorage")
    raw = craft_legacy({"state_dict": OrderedDict(x=TensorRef(a, 0, (2,), (1,)), y=TensorRef(other, 0, (2,), (1,)))},
                       [a])
    with pytest.raises(CheckpointError, match="named twice"):
        load_bytes(tmp_path, raw)


def test_lstm_style_shared_storage_is_read_exactly(tmp_path):
    """The published LSTM weights are four views of one storage, as here."""
    s = Storage("flat", floats(10))
    sd = OrderedDict(a=TensorRef(s, 0, (2, 3), (3, 1)), b=TensorRef(s, 6, (4,), (1,)))
    got = load_bytes(tmp_path, craft_legacy({"state_dict": sd}, [s]))["state_dict"]
    assert np.array_equal(got["a"], [[0, 1, 2], [3, 4, 5]]) and np.array_equal(got["b"], [6, 7, 8, 9])


def test_many_references_to_one_tensor_are_one_array(tmp_path):
    """3000 references to one 1 MB tensor (2-byte BINGETs) made 3000 copies: 2.9 GB from a 1 MB file."""
    s = Storage("1", np.zeros(250000, "<f4").tobytes())
    t = TensorRef(s, 0, (250000,), (1,))
    raw = craft_legacy({"state_dict": OrderedDict(w=t), "refs": [t] * 3000}, [s])
    out, peak = peak_bytes(lambda: load_bytes(tmp_path, raw))
    assert not isinstance(out, Exception), out
    assert all(r is out["state_dict"]["w"] for r in out["refs"])
    assert peak < 3 * len(raw) + 8 * MiB


def test_distinct_overlapping_views_cannot_exceed_the_file(tmp_path):
    s = Storage("1", np.zeros(2500, "<f4").tobytes())
    views = [TensorRef(s, 0, (2500,), (1,)) for _ in range(50)]  # 50 distinct full views, 500 kB
    with pytest.raises(CheckpointError, match="more bytes than the file"):
        load_bytes(tmp_path, craft_legacy({"state_dict": OrderedDict((f"w{i}", v) for i, v in enumerate(views))},
                                          [s]))


def test_deep_nesting_and_shared_subtrees(tmp_path):
    head = b"".join(dumps(o) for o in (0x1950A86A20F9469CFC6C, 1001, SYS_INFO))
    deep = b"\x80\x02" + b"]" * 5000 + b"a" * 4999 + b"."  # 5000 nested lists, in 10 kB
    with pytest.raises(CheckpointError, match="deeper than 100"):
        load_bytes(tmp_path, head + deep + dumps([]))
    dag = [1]
    for _ in range(80):  # 2**80 paths if walked as a tree
        dag = [dag, dag]
    out = load_bytes(tmp_path, craft_legacy({"state_dict": OrderedDict(), "x": dag}, []))
    assert out["x"][0] is out["x"][1]
    cyc = []
    cyc.append(cyc)
    out = load_bytes(tmp_path, craft_legacy({"state_dict": OrderedDict(), "x": cyc}, []))
    assert out["x"][0] is out["x"]


def test_pickle_memory_and_hash_bombs_are_refused(tmp_path):
    # LONG_BINPUT 2**31: the C unpickler sizes its memo table by the index (32 GB; 1 GB measured for 2**26)
    bomb = b"\x80\x02N" + b"r" + struct.pack("<I", 2**31) + b"."
    out, peak = peak_bytes(lambda: load_bytes(tmp_path, bomb))
    assert isinstance(out, CheckpointError) and peak < 2 * MiB
    # protocol 5's BYTEARRAY8 allocates its length first; FRAME; both refused as opcodes
    for raw in (b"\x80\x05\x96" + struct.pack("<Q", 2**40) + b"xx.", b"\x80\x04\x95" + struct.pack("<Q", 2**40)):
        out, peak = peak_bytes(lambda: load_bytes(tmp_path, raw))
        assert isinstance(out, CheckpointError) and "opcode" in one_line(out) and peak < 2 * MiB
    # a dictionary keyed by a tuple DAG: hashing it takes 2**60 steps (the C unpickler hangs)
    key = b"K\x01\x85" + b"2\x86" * 60
    raw = b"\x80\x02}" + key + b"K\x00s."
    with pytest.raises(CheckpointError, match="key is a tuple"):
        load_bytes(tmp_path, raw)
    raw = b"\x80\x02(" + key + b"K\x00d."  # the DICT opcode
    with pytest.raises(CheckpointError, match="key is a tuple"):
        load_bytes(tmp_path, raw)
    # OrderedDict([[key, value]])
    raw = b"\x80\x02ccollections\nOrderedDict\n]](" + key + b"K\x00ea\x85R."
    with pytest.raises(CheckpointError, match="key is a tuple"):
        load_bytes(tmp_path, raw)


def test_build_cannot_change_the_stand_ins(tmp_path):
    # GLOBAL torch FloatStorage; BUILD {"dtype": "O"}: would change every later load in the process
    raw = b"\x80\x02ctorch\nFloatStorage\n}U\x05dtypeU\x01Os" + b"b."
    with pytest.raises(UnsafeCheckpoint, match="set the state of torch.FloatStorage"):
        load_bytes(tmp_path, raw)
    raw = b"\x80\x02ctorch._utils\n_rebuild_tensor\n}U\x01aK\x01sb."
    with pytest.raises(UnsafeCheckpoint, match="set the state"):
        load_bytes(tmp_path, raw)
    assert np.array_equal(load_bytes(tmp_path, one_tensor((2,), (1,)))["state_dict"]["w"], [0, 1])


@pytest.mark.parametrize("opcode", [b"c__builtin__\neval\n", b"ccopyreg\n_reconstructor\n", b"cposix\nsystem\n"])
def test_other_globals_are_refused(tmp_path, opcode):
    with pytest.raises(UnsafeCheckpoint, match="refusing"):
        load_bytes(tmp_path, b"\x80\x02" + opcode + b".")


@pytest.mark.parametrize("raw", [b"\x80\x02\x82\x01.", b"\x80\x02(i__builtin__\nlist\n.", b"\x80\x02P0\n."])
def test_extension_and_instantiation_opcodes_are_refused(tmp_path, raw):
    with pytest.raises(CheckpointError) as e:
        load_bytes(tmp_path, raw)
    one_line(e.value)


@pytest.mark.parametrize("thing", [Global("torch", "FloatStorage"), Global("collections", "OrderedDict"),
                                   Storage("s", floats(2))])
def test_bare_stand_ins(tmp_path, thing):
    main_obj = {"state_dict": OrderedDict(), "x": thing}
    storages = [thing] if isinstance(thing, Storage) else []
    if isinstance(thing, Storage):  # a bare storage reads as its elements
        assert np.array_equal(load_bytes(tmp_path, craft_legacy(main_obj, storages))["x"], [0, 1])
    else:
        with pytest.raises(CheckpointError, match="holds"):
            load_bytes(tmp_path, craft_legacy(main_obj, storages))


# --- network-level checks (names, shapes, dtypes) -----------------------------------------------------
def _mutated(variant, change):
    w = random_weights(variant, seed=1)
    change(w)
    return w


@pytest.mark.parametrize("variant, change, match", [
    ("push_net", lambda w: w.pop("linear_com_out.bias"), "missing 'linear_com_out.bias'"),
    ("push_net_nomem", lambda w: w.update(extra=np.zeros(2, np.float32)), "unexpected 'extra'"),
    ("push_net", lambda w: w.update({"linear_act.weight": np.zeros((4, 20), np.float32)}),
     r"linear_act.weight has shape \(4, 20\), expected \(20, 4\)"),
    ("push_net_nomem", lambda w: w.update({"linear_act.bias": np.zeros(20, np.float64)}),
     "linear_act.bias is float64, not float32"),
    ("push_net_nomem", lambda w: w.update({"linear_act.bias": np.zeros(20, np.int32)}), "int32, not float32"),
    ("push_net_nomem", lambda w: w.update({"linear_act.bias": np.zeros((), np.float32)}), r"shape \(\)"),
])
def test_legacy_networks_must_have_the_published_names_shapes_and_dtype(tmp_path, variant, change, match):
    write_legacy_checkpoint(tmp_path / "n.pth.tar", _mutated(variant, change), arch=PUBLISHED_ARCH[variant])
    with pytest.raises(CheckpointError, match=match) as e:
        pushnet.load(tmp_path / "n.pth.tar")
    one_line(e.value)
    res = CliRunner().invoke(main, ["pushnet", "import", str(tmp_path / "n.pth.tar"), "--out",
                                    str(tmp_path / "n.safetensors")])
    assert res.exit_code == 2 and res.output.startswith("pokeplan: error:") and "Traceback" not in res.output
    assert not (tmp_path / "n.safetensors").exists()


@pytest.mark.parametrize("main_obj, match", [
    ({"arch": "x"}, "holds no state_dict"),
    ({"state_dict": [1, 2]}, "state_dict is a list"),
    ({"state_dict": OrderedDict(w="abc")}, "do not fit"),
    ({"state_dict": OrderedDict([(1, 2)])}, "a tensor named by an int, not a string"),
])
def test_legacy_files_that_are_not_networks(tmp_path, main_obj, match):
    (tmp_path / "x.pth.tar").write_bytes(craft_legacy(main_obj, []))
    with pytest.raises(CheckpointError, match=match) as e:
        pushnet.load(tmp_path / "x.pth.tar")
    one_line(e.value)


def test_odd_metadata_does_not_break_the_conversion(tmp_path):
    w = random_weights("push_net_nomem", seed=2)
    raw = legacy_checkpoint_bytes(w, extra={"arch": ["not", "a", "string"], "epoch": 2.5})
    (tmp_path / "m.pth.tar").write_bytes(raw)
    net = pushnet.convert(tmp_path / "m.pth.tar", tmp_path / "m.safetensors")
    assert net.meta["arch"] == "" and net.meta["epoch"] is None
    assert pushnet.load(tmp_path / "m.safetensors").variant == "push_net_nomem"


# --- property tests: random legacy checkpoints from the allowed globals ----------------------------
STORAGE_TYPES = ["FloatStorage", "FloatStorage", "DoubleStorage", "HalfStorage", "LongStorage", "ByteStorage"]
WEIRD = st.sampled_from([-1, -5, 20000, 2**31, 2**63, 2**80, True, False, 1.0, None, "2"])
def mostly(common, rare, n=7):
    """``common`` n times out of n + 1."""
    return st.integers(0, n).flatmap(lambda i: rare if i == 0 else common)


DIM = mostly(st.integers(0, 4), st.one_of(WEIRD, st.integers(-3, -1)))
STRIDE = mostly(st.integers(0, 3), st.one_of(WEIRD, st.integers(-3, -1), st.integers(4, 40)))
OFFSET = mostly(st.integers(0, 6), st.one_of(WEIRD, st.integers(7, 40)))


def reference(values: np.ndarray, offset, size, stride):
    """The tensor a (offset, size, stride) view of ``values`` is, element by element; None where an
    element lies outside ``values`` or a number is not a non-negative int."""
    nums = [offset, *size, *stride]
    if any(type(x) is not int or x < 0 for x in nums) or len(size) != len(stride):
        return None
    if np.prod([max(n, 1) for n in size], dtype=object) > 10**6:
        return None
    out = np.empty(size, values.dtype)
    for idx in np.ndindex(*size):
        j = offset + sum(i * s for i, s in zip(idx, stride))
        if not 0 <= j < len(values):
            return None
        out[idx] = values[j]
    return out


def stored_values(s: Storage) -> np.ndarray:
    dtype = DTYPE_OF_STORAGE[s.storage_type].newbyteorder("<")
    return np.frombuffer(s.data, dtype=dtype)


@st.composite
def random_checkpoints(draw):
    storages = []
    for i in range(draw(st.integers(1, 3))):
        stype = draw(st.sampled_from(STORAGE_TYPES))
        itemsize = DTYPE_OF_STORAGE[stype].itemsize
        n = draw(st.integers(0, 32))
        data = draw(st.binary(min_size=n * itemsize, max_size=n * itemsize))
        size = draw(mostly(st.none(), st.one_of(st.integers(0, 30), WEIRD)))       # None: the right size
        count = draw(mostly(st.none(), st.one_of(st.integers(-2, 30), st.just(2**62))))
        if size is not None and (type(size) is not int or not -2**63 <= size < 2**63) and count is None:
            count = n  # the file's int64 count must be writable
        storages.append(Storage(str(100 + i), data, size=size, count=count, storage_type=stype))
    tensors = OrderedDict()
    for j in range(draw(mostly(st.integers(1, 4), st.just(0)))):
        s = draw(st.sampled_from(storages))
        ndim = draw(st.integers(0, 3))
        size = tuple(draw(DIM) for _ in range(ndim))
        nstride = ndim + draw(mostly(st.just(0), st.sampled_from([1, -1] if ndim else [1]), n=15))
        stride = tuple(draw(STRIDE) for _ in range(nstride))
        tensors[f"t{j}"] = TensorRef(s, draw(OFFSET), size, stride)
    used = {id(t.storage) for t in tensors.values()}
    written = [s for s in storages if id(s) in used]  # torch writes the storages its tensors use
    how = draw(st.sampled_from(["ok"] * 12 + ["drop", "dup", "unused", "bogus", "shuffle"]))
    if how == "drop":
        written = written[1:]
    elif how == "dup":
        written = written + written[:1]
    elif how == "unused":
        written = written + [s for s in storages if id(s) not in used]
    elif how == "shuffle":
        written = written[::-1]
    keys = [s.key for s in written] + (["999"] if how == "bogus" else [])
    raw = craft_legacy({"state_dict": tensors, "arch": "random", "epoch": 1}, written, keys=keys)
    if draw(st.integers(0, 9)) == 0:
        raw = raw[:draw(st.integers(0, len(raw)))]
    elif draw(st.integers(0, 9)) == 0:
        raw += b"\0"
    return raw, tensors


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_checkpoints())
def test_random_legacy_checkpoints_load_exactly_or_raise(tmp_path_factory, case):
    raw, tensors = case
    path = tmp_path_factory.mktemp("rand") / "r.pth.tar"
    path.write_bytes(raw)
    out, peak = peak_bytes(lambda: read_legacy_checkpoint(path))
    assert peak < 2 * MiB + 50 * len(raw), peak
    if isinstance(out, Exception):
        assert isinstance(out, CheckpointError), repr(out)
        one_line(out)
        return
    got = out["state_dict"]
    assert list(got) == list(tensors)
    for name, t in tensors.items():
        values = stored_values(t.storage)
        assert t.storage.file_count == t.storage.pid_size == len(values)
        expected = reference(values, t.offset, t.size, t.stride)
        assert expected is not None, f"{name} was read although it does not fit its storage"
        assert got[name].dtype == expected.dtype and got[name].shape == expected.shape
        assert got[name].tobytes() == expected.tobytes()


@st.composite
def valid_checkpoints(draw):
    """Checkpoints that satisfy every documented rule: they must load, exactly."""
    storages = []
    for i in range(draw(st.integers(1, 3))):
        stype = draw(st.sampled_from(STORAGE_TYPES))
        itemsize = DTYPE_OF_STORAGE[stype].itemsize
        n = draw(st.integers(1, 24))
        storages.append(Storage(f"k{i}", draw(st.binary(min_size=n * itemsize, max_size=n * itemsize)),
                                storage_type=stype))
    tensors, refs = OrderedDict(), []
    for j in range(draw(st.integers(1, 5))):
        if refs and draw(st.integers(0, 4)) == 0:
            tensors[f"t{j}"] = draw(st.sampled_from(refs))  # the same tensor twice
            continue
        s = draw(st.sampled_from(storages))
        length = len(s.data) // s.itemsize
        size = tuple(draw(st.integers(0, 4)) for _ in range(draw(st.integers(0, 3))))
        stride, room = [], length - 1
        for n in size:
            k = draw(st.integers(0, room // (n - 1))) if n > 1 else draw(st.integers(0, 10**6))
            stride.append(k)
            room -= (n - 1) * k if n > 1 else 0
        numel = int(np.prod(size, dtype=np.int64))
        offset = draw(st.integers(0, room if numel else length))
        refs.append(TensorRef(s, offset, size, tuple(stride)))
        tensors[f"t{j}"] = refs[-1]
    used = {id(t.storage) for t in refs}
    raw = craft_legacy({"state_dict": tensors, "epoch": 7}, [s for s in storages if id(s) in used])
    distinct = {id(t): t for t in tensors.values()}.values()
    assume(sum(int(np.prod(t.size)) * t.storage.itemsize for t in distinct) <= len(raw))
    return raw, tensors


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(valid_checkpoints())
def test_valid_random_checkpoints_load_exactly(tmp_path_factory, case):
    raw, tensors = case
    path = tmp_path_factory.mktemp("valid") / "v.pth.tar"
    path.write_bytes(raw)
    out = read_legacy_checkpoint(path)
    got = out["state_dict"]
    assert out["epoch"] == 7 and list(got) == list(tensors)
    for name, t in tensors.items():
        expected = reference(stored_values(t.storage), t.offset, t.size, t.stride)
        assert got[name].dtype == expected.dtype and got[name].shape == expected.shape
        assert got[name].tobytes() == expected.tobytes()
    firsts = {}
    for name, t in tensors.items():  # a tensor referenced twice is one array
        assert got[name] is got[firsts.setdefault(id(t), name)]


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(valid_checkpoints(), st.data())
def test_corrupted_checkpoints_raise_only_checkpoint_errors(tmp_path_factory, case, data):
    raw = bytearray(case[0])
    for _ in range(data.draw(st.integers(1, 4))):
        raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    path = tmp_path_factory.mktemp("flip") / "f.pth.tar"
    path.write_bytes(bytes(raw))
    out, peak = peak_bytes(lambda: pushnet.load(path))
    assert peak < 2 * MiB + 50 * len(raw), peak
    assert isinstance(out, CheckpointError), repr(out)
    one_line(out)


@pytest.fixture(scope="module")
def nomem_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("net") / "nomem.pth.tar"
    write_random_network(path, "push_net_nomem", seed=5)
    return path


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(st.data())
def test_truncated_network_files_always_raise(nomem_file, tmp_path_factory, data):
    raw = nomem_file.read_bytes()
    n = data.draw(st.integers(0, len(raw) - 1))
    path = tmp_path_factory.mktemp("trunc") / "t.pth.tar"
    path.write_bytes(raw[:n])
    with pytest.raises(PokeplanError) as e:
        pushnet.load(path)
    one_line(e.value)


# --- the converted .safetensors reader -------------------------------------------------------------
def _safetensors(tensors: dict, meta) -> bytes:
    from safetensors.numpy import save

    return save(tensors, metadata=None if meta is None else {"pokeplan_pushnet": meta})


def _raw_safetensors(header: dict, payload: bytes) -> bytes:
    h = json.dumps(header).encode()
    return struct.pack("<Q", len(h)) + h + payload


GOOD_META = json.dumps({"variant": "push_net_nomem", "format_version": 1})


@pytest.mark.parametrize("make, match", [
    (lambda: np.random.default_rng(0).bytes(300), "neither a Push-Net checkpoint nor a converted model"),
    (lambda: b"", "neither"),
    (lambda: b"\xff" * 8, "neither"),
    (lambda: _safetensors({"a": np.zeros(3, np.float32)}, None), "not a converted Push-Net"),
    (lambda: _safetensors({"a": np.zeros(3, np.float32)}, "{not json"), "not a JSON object"),
    (lambda: _safetensors({"a": np.zeros(3, np.float32)}, "[" * 100000), "not a JSON object"),
    (lambda: _safetensors({"a": np.zeros(3, np.float32)}, "[1]"), "not a JSON object"),
    (lambda: _safetensors({"a": np.zeros(3, np.float32)}, "{}"), "names no Push-Net variant"),
    (lambda: _safetensors({"a": np.zeros(3, np.float32)}, '{"variant": "resnet"}'), "names no Push-Net variant"),
    (lambda: _safetensors({"a": np.zeros(3, np.float32)}, '{"variant": "push_net", "format_version": "1"}'),
     "format version is not a positive integer"),
    (lambda: _safetensors({"a": np.zeros(3, np.float32)}, '{"variant": "push_net", "format_version": 99}'),
     "format 99"),
    (lambda: _safetensors({"a": np.zeros(3, np.float32)}, GOOD_META), "do not fit push_net_nomem: missing"),
    (lambda: _safetensors(dict(random_weights("push_net_nomem"), extra=np.zeros(1, np.float32)), GOOD_META),
     "unexpected 'extra'"),
    (lambda: _safetensors({k: v.astype(np.float64) for k, v in random_weights("push_net_nomem").items()},
                          GOOD_META), "float64, not float32"),
    (lambda: _safetensors({k: v.astype(np.float16) for k, v in random_weights("push_net_nomem").items()},
                          GOOD_META), "float16, not float32"),
    (lambda: _safetensors({k: v.reshape(-1) for k, v in random_weights("push_net_nomem").items()},
                          GOOD_META), "has shape"),
    (lambda: _safetensors(random_weights("push_net_nomem"), json.dumps({"variant": "push_net", "format_version": 1})),
     "do not fit push_net: missing"),
    (lambda: _raw_safetensors({"a": {"dtype": "BF16", "shape": [2], "data_offsets": [0, 4]},
                               "__metadata__": {"pokeplan_pushnet": GOOD_META}}, b"\0" * 4), "neither"),
    (lambda: _raw_safetensors({"a": {"dtype": "F32", "shape": [10**9], "data_offsets": [0, 4]},
                               "__metadata__": {"pokeplan_pushnet": GOOD_META}}, b"\0" * 4), "neither"),
    (lambda: _raw_safetensors({"a": {"dtype": "F32", "shape": [1], "data_offsets": [0, 2**40]},
                               "__metadata__": {"pokeplan_pushnet": GOOD_META}}, b"\0" * 4), "neither"),
])
def test_converted_reader_raises_the_library_error(tmp_path, make, match):
    path = tmp_path / "m.safetensors"
    path.write_bytes(make())
    out, peak = peak_bytes(lambda: pushnet.load(path))
    assert isinstance(out, CheckpointError), repr(out)
    assert re.search(match, one_line(out)), str(out)
    assert peak < 16 * MiB
    res = CliRunner().invoke(main, ["pushnet", "evaluate", str(path), str(tmp_path / "none.npz")])
    assert res.exit_code == 2 and res.output.startswith("pokeplan: error:") and "Traceback" not in res.output


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=200), st.data())
def test_random_bytes_as_safetensors_raise_the_library_error(tmp_path_factory, blob, data):
    if data.draw(st.booleans()):  # a plausible header length in front
        blob = struct.pack("<Q", data.draw(st.integers(0, len(blob) + 4))) + blob
    path = tmp_path_factory.mktemp("st") / "x.safetensors"
    path.write_bytes(blob)
    with pytest.raises(PokeplanError) as e:
        pushnet.load(path)
    one_line(e.value)


# --- pushnet train --resume with foreign files --------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("train")
    res = CliRunner().invoke(main, ["pushnet", "collect", "--sequences", "2", "--steps", "2", "--out",
                                    str(d / "seq.npz"), "--seed", "3"])
    assert res.exit_code == 0, res.output
    from pokeplan.pushnet.training import TrainConfig, train

    train(d / "seq.npz", d / "own.safetensors", TrainConfig(variant="push_net_nomem", epochs=1, batch=2, pairs=1))
    return d


@pytest.fixture(scope="module")
def foreign_files(tiny_run):
    import torch

    d = tiny_run

    torch.save({"a": torch.zeros(2)}, d / "other.pt")
    torch.save({"model": {}, "optimizer": {}, "epoch": torch.tensor(0), "history": torch.zeros(1, 3)},
               d / "empty_model.pt")
    torch.save({"a": torch.zeros(2)}, d / "legacy.pt", _use_new_zipfile_serialization=False)
    good = torch.load(d / "own.safetensors.ckpt", weights_only=True)
    torch.save(dict(good, epoch=torch.tensor(-3)), d / "neg_epoch.pt")
    torch.save(dict(good, history=torch.zeros(2)), d / "bad_history.pt")
    bad_opt = dict(good)
    bad_opt["optimizer"] = {"state": {}, "param_groups": []}
    torch.save(bad_opt, d / "bad_opt.pt")
    (d / "random.bin").write_bytes(np.random.default_rng(1).bytes(500))
    return d


@pytest.mark.parametrize("name, variant, match", [
    ("random.bin", "push_net_nomem", "is not a pokeplan training checkpoint"),
    ("own.safetensors", "push_net_nomem", "is not a pokeplan training checkpoint"),
    ("legacy.pt", "push_net_nomem", "is not a pokeplan training checkpoint"),
    ("other.pt", "push_net_nomem", "lacks model"),
    ("empty_model.pt", "push_net_nomem", "its model is not a push_net_nomem"),
    ("own.safetensors.ckpt", "push_net", "it trains push_net_nomem, not push_net"),
    ("neg_epoch.pt", "push_net_nomem", "epoch is not a non-negative integer"),
    ("bad_history.pt", "push_net_nomem", "history"),
    ("bad_opt.pt", "push_net_nomem", "optimizer state does not fit"),
    ("missing.ckpt", "push_net_nomem", "does not exist"),
    ("published", "push_net_nomem", "is not a pokeplan training checkpoint"),
])
def test_resume_with_a_foreign_file_is_one_line(foreign_files, name, variant, match):
    tiny_run = foreign_files
    resume = SHARED / "push_net_nomem.pth.tar" if name == "published" else tiny_run / name
    if name == "published" and not resume.exists():
        pytest.skip("../shared/pushnet is not beside the project")
    from pokeplan.pushnet.training import TrainConfig, train

    with pytest.raises(CheckpointError, match=match) as e:
        train(tiny_run / "seq.npz", tiny_run / "again.safetensors",
              TrainConfig(variant=variant, epochs=2, batch=2, pairs=1), resume=resume)
    one_line(e.value)
    res = CliRunner().invoke(main, ["pushnet", "train", str(tiny_run / "seq.npz"), "--out",
                                    str(tiny_run / "again.safetensors"), "--variant", variant, "--epochs", "2",
                                    "--resume", str(resume)])
    assert res.exit_code == 2 and "Traceback" not in res.output
    assert [line for line in res.output.splitlines() if line.startswith("pokeplan: error:")], res.output


def test_resume_of_the_own_checkpoint_still_works(tiny_run):
    from pokeplan.pushnet.training import TrainConfig, train

    _, hist = train(tiny_run / "seq.npz", tiny_run / "more.safetensors",
                    TrainConfig(variant="push_net_nomem", epochs=2, batch=2, pairs=1),
                    resume=tiny_run / "own.safetensors.ckpt")
    assert [h[0] for h in hist] == [0, 1]
