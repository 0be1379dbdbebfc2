"""Property-based tests of the readers that take files from outside: object TOML, scene TOML and
model files. Each reader either returns a valid object or raises the library's error, never
anything else. (Legacy Push-Net checkpoints: tests/test_checkpoint_safety.py.)"""

from __future__ import annotations

import json
import math
import struct
import tempfile
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from pokeplan.errors import PokeplanError  # noqa: E402
from pokeplan.model import ForwardModel, ModelError, default_models_dir  # noqa: E402
from pokeplan.objects import ObjectSpec, ObjectSpecError, load_object  # noqa: E402
from pokeplan.scene import Scene, SceneError, load_scene  # noqa: E402

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# --- a small TOML writer for generated documents ------------------------------------------------
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string is a JSON string for these characters
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(v)


def _toml(doc: dict) -> str:
    lines, tables = [], []
    for k, v in doc.items():
        if isinstance(v, dict):
            tables.append((k, v))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            tables += [(f"[{k}]", x) for x in v]
        else:
            lines.append(f"{k} = {_toml_value(v)}")
    for name, t in tables:
        lines.append(f"[{name}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in t.items()]
    return "\n".join(lines) + "\n"


numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                    st.integers(min_value=-10**6, max_value=10**6),
                    st.floats(min_value=-0.2, max_value=0.2))
scalars = st.one_of(numbers, st.booleans(), st.text(alphabet="abcxyz_./ ", max_size=12))
values = st.one_of(scalars, st.lists(scalars, max_size=5), st.lists(st.lists(numbers, min_size=2, max_size=2),
                                                                     min_size=0, max_size=8))

OBJECT_KEYS = ["shape", "name", "size", "mass", "friction", "com_offset", "points", "height", "file", "scale",
               "description", "colour"]
object_docs = st.dictionaries(st.sampled_from(OBJECT_KEYS), values, max_size=8)
def mostly(good):
    """Mostly plausible values, sometimes any number."""
    return st.sampled_from([0, 1, 2, 3]).flatmap(lambda i: numbers if i == 0 else good)


def _ring(angles, r):
    return [[r * math.cos(a), r * math.sin(a)] for a in sorted(angles)]



common = {"mass": mostly(st.floats(0.01, 5.0)), "friction": mostly(st.floats(0.0, 1.5))}
optional = {"com_offset": st.lists(st.floats(-0.06, 0.06), min_size=2, max_size=2),
            "name": mostly(st.text(alphabet="ab_1", min_size=1, max_size=10).map(lambda t: "o" + t)).map(str)}
plausible_objects = st.one_of(
    st.fixed_dictionaries({"shape": st.just("box"), **common,
                           "size": st.lists(mostly(st.floats(-0.01, 0.3)), min_size=3, max_size=3)},
                          optional=optional),
    st.fixed_dictionaries({"shape": st.just("polygon"), **common, "height": mostly(st.floats(0.0, 0.2)),
                           "points": st.one_of(
                               st.builds(_ring, st.lists(st.floats(0, 2 * math.pi), min_size=3, max_size=8,
                                                         unique=True), st.floats(0.0, 0.2)),
                               st.lists(st.lists(st.floats(-0.1, 0.1), min_size=2, max_size=2), max_size=8))},
                          optional=optional),
)


def _load_file(content: str | bytes, name: str, loader, error):
    """``loader`` on a file holding ``content``: its result, or None when it raised ``error``
    (any other exception fails the test)."""
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / name
        (p.write_bytes if isinstance(content, bytes) else p.write_text)(content)
        try:
            return loader(p)
        except error:
            return None


def _check_object(text: str | bytes):
    spec = _load_file(text, "o.toml", load_object, ObjectSpecError)
    if spec is None:
        return
    assert isinstance(spec, ObjectSpec)
    assert np.all(np.isfinite(spec.contour.vertices)) and spec.mass > 0 and spec.height > 0
    assert spec.contour.contains(np.array([spec.com_offset]))[0]


@SETTINGS
@given(object_docs)
def test_random_object_files_load_or_raise_the_library_error(doc):
    _check_object(_toml(doc))


@SETTINGS
@given(plausible_objects)
def test_nearly_valid_object_files_load_or_raise_the_library_error(doc):
    _check_object(_toml(doc))


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_as_object_files(raw):
    _check_object(b'shape = "box"\n' + raw)


# --- scenes -------------------------------------------------------------------------------------
obstacle = st.fixed_dictionaries({"type": st.one_of(st.sampled_from(["box", "cylinder", "polygon", "mesh"]), scalars)},
                                 optional={"center": values, "size": values, "radius": values, "points": values,
                                           "height": values, "yaw": values, "name": values, "file": values,
                                           "scale": values, "colour": values})
pair = st.lists(mostly(st.floats(-0.4, 0.4)), min_size=2, max_size=2)
plausible_obstacle = st.one_of(
    st.fixed_dictionaries({"type": st.just("box"), "center": pair,
                           "size": st.lists(mostly(st.floats(0.0, 0.3)), min_size=2, max_size=2)},
                          optional={"yaw": mostly(st.floats(-4, 4)), "height": mostly(st.floats(0.0, 0.3))}),
    st.fixed_dictionaries({"type": st.just("cylinder"), "center": pair, "radius": mostly(st.floats(0.0, 0.2))}),
    st.fixed_dictionaries({"type": st.just("polygon"),
                           "points": st.builds(_ring, st.lists(st.floats(0, 2 * math.pi), min_size=3, max_size=8,
                                                               unique=True), st.floats(0.0, 0.2))}),
)
workspace = st.fixed_dictionaries({}, optional={"x": st.one_of(pair, values), "y": st.one_of(pair, values)})
scene_docs = st.fixed_dictionaries({}, optional={
    "workspace": st.sampled_from([0, 1, 2, 3]).flatmap(lambda i: scalars if i == 0 else workspace),
    "obstacles": st.sampled_from([0, 1, 2, 3]).flatmap(
        lambda i: st.lists(scalars, max_size=3) if i == 0 else st.lists(obstacle, max_size=3) if i == 1
        else st.lists(plausible_obstacle, max_size=4)),
})


def _check_scene(text: str | bytes):
    scene = _load_file(text, "s.toml", load_scene, SceneError)
    if scene is None:
        return
    assert isinstance(scene, Scene)
    x0, x1, y0, y1 = scene.workspace
    assert x0 < x1 and y0 < y1
    assert all(np.all(np.isfinite(o.footprint)) for o in scene.obstacles)


@SETTINGS
@given(scene_docs)
def test_random_scene_files_load_or_raise_the_library_error(doc):
    try:
        text = _toml(doc)
    except TypeError:
        return
    _check_scene(text)


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_as_scene_files(raw):
    _check_scene(b"[workspace]\n" + raw)


# --- model files --------------------------------------------------------------------------------
SHIPPED = default_models_dir() / "box_uniform.safetensors"


def _split_safetensors(data: bytes):
    n = struct.unpack("<Q", data[:8])[0]
    return json.loads(data[8:8 + n]), data[8 + n:]


def _join_safetensors(header: dict, body: bytes) -> bytes:
    h = json.dumps(header).encode()
    return struct.pack("<Q", len(h)) + h + body


def _check_model(data: bytes):
    model = _load_file(data, "m.safetensors", ForwardModel.load, ModelError)
    if model is None:
        return
    out = model.predict(np.array([[0.05, 0.0, math.pi, 0.1, 0.03]]))
    assert out.shape == (1, 3) and np.all(np.isfinite(out))


json_values = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(-5, 300), st.floats(allow_nan=False),
                                     st.text(max_size=6)),
                           lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                   st.dictionaries(st.text(max_size=5), inner, max_size=3)),
                           max_leaves=8)
META_PATHS = ["format_version", "layers", "object", "config", "config.hidden", "config.activation", "config.eta",
              "config.learning_rate", "config.batch_size", "object.contour", "object.mass", "object.name",
              "object.com_offset", "object.shape"]


@SETTINGS
@given(st.lists(st.tuples(st.sampled_from(META_PATHS), json_values), min_size=1, max_size=3))
def test_model_metadata_with_wrong_values_loads_or_raises_model_error(changes):
    header, body = _split_safetensors(SHIPPED.read_bytes())
    meta = json.loads(header["__metadata__"]["pokeplan_model"])
    for path, value in changes:
        *outer, key = path.split(".")
        target = meta
        for o in outer:
            if not isinstance(target.get(o), dict):
                target[o] = {}
            target = target[o]
        target[key] = value
    header["__metadata__"]["pokeplan_model"] = json.dumps(meta)
    _check_model(_join_safetensors(header, body))


@SETTINGS
@given(st.lists(st.tuples(st.integers(0, 3000), st.integers(0, 255)), min_size=1, max_size=6))
def test_model_files_with_changed_bytes_load_or_raise_model_error(edits):
    raw = bytearray(SHIPPED.read_bytes())
    for pos, byte in edits:
        raw[pos % len(raw)] = byte
    _check_model(bytes(raw))


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 4000))
def test_truncated_model_files_raise_model_error(n):
    raw = SHIPPED.read_bytes()
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "m.safetensors"
        p.write_bytes(raw[:min(n, len(raw) - 1)])
        with pytest.raises(ModelError):
            ForwardModel.load(p)


def test_the_library_errors_are_pokeplan_errors():
    assert issubclass(ObjectSpecError, PokeplanError) and issubclass(SceneError, PokeplanError)
    assert issubclass(ModelError, PokeplanError)
