import math

import numpy as np
import pytest
from scipy import stats

from pokeplan import se2
from pokeplan.errors import ObjectSpecError, PokeplanError
from pokeplan.objects import Contour, PushBounds, builtin_object_names, load_object


def test_builtins_load():
    names = builtin_object_names()
    assert {"box_uniform", "box_biased"} <= set(names)
    assert sum(load_object(n).shape == "polygon" for n in names) >= 2
    box = load_object("box_uniform")
    assert box.contour.perimeter == pytest.approx(0.32)
    assert box.contour.area == pytest.approx(0.006)
    biased = load_object("box_biased")
    assert biased.com_offset != (0.0, 0.0)


def test_polygon_recentred_on_centroid():
    tri = load_object("triangle")
    v = tri.contour.vertices
    assert np.allclose(v.mean(axis=0), 0.0, atol=1e-12)  # a triangle's centroid is its vertex mean


def test_contacts_uniform_along_perimeter(rng):
    """Uniform s puts contacts on each edge in proportion to its length (chi-square)."""
    spec = load_object("pentagon_biased")
    c = spec.contour
    controls = PushBounds().sample(rng, 20000)
    pts, _ = c.point_at(controls[:, 0])
    # which edge is each point on: distance to each edge's line ~ 0
    rel = pts[:, None, :] - c.vertices[None]
    off = np.abs(np.einsum("nmk,mk->nm", rel, c.edge_normals))
    edge = np.argmin(off, axis=1)
    assert np.max(np.min(off, axis=1)) < 1e-12
    counts = np.bincount(edge, minlength=len(c.vertices))
    expected = 20000 * c.edge_lengths / c.perimeter
    assert stats.chisquare(counts, expected).pvalue > 1e-3
    # and within an edge, positions are uniform (KS on the longest edge)
    e = int(np.argmax(c.edge_lengths))
    t = np.einsum("nk,k->n", pts[edge == e] - c.vertices[e], c.edge_dirs[e]) / c.edge_lengths[e]
    assert stats.kstest(t, "uniform").pvalue > 1e-3


def test_control_bounds(rng):
    b = PushBounds(beta_max=0.3, d_min=0.02, d_max=0.05)
    u = b.sample(rng, 5000)
    assert np.all((u[:, 0] >= 0) & (u[:, 0] < 1))
    assert np.all(np.abs(u[:, 1]) < 0.3)
    assert np.all((u[:, 2] >= 0.02) & (u[:, 2] <= 0.05))
    assert u[:, 1].min() < -0.29 and u[:, 1].max() > 0.29


@pytest.mark.parametrize("bad,match", [(dict(beta_max=0.0), "beta_max must be > 0"),
                                       (dict(beta_max=2.0), "beta_max must be < 1.5708"),
                                       (dict(d_min=-0.01), "d_min must be >= 0.001 m"),
                                       (dict(d_max=float("inf")), "d_max must be a finite number"),
                                       (dict(d_min=0.05, d_max=0.02), "d_min <= d_max")])
def test_bad_bounds_rejected(bad, match):
    with pytest.raises(PokeplanError, match=match):
        PushBounds(**bad)


def test_box_normals_point_inward():
    box = load_object("box_uniform")
    # edges 0.10, 0.06, 0.10, 0.06 m from (-0.05, -0.03), counter-clockwise: their middles
    pts, alpha = box.contour.point_at(np.array([0.05, 0.13, 0.21]) / 0.32)
    assert np.allclose(pts[0], [0.0, -0.03])
    assert alpha[0] == pytest.approx(math.pi / 2)
    assert np.allclose(pts[1], [0.05, 0.0]) and abs(abs(alpha[1]) - math.pi) < 1e-12
    assert np.allclose(pts[2], [0.0, 0.03]) and alpha[2] == pytest.approx(-math.pi / 2)


def test_corner_normal_is_bisector():
    box = load_object("box_uniform")
    # s = 0 is the first vertex (-0.05, -0.03); its inward bisector points to +x +y
    pts, alpha = box.contour.point_at(np.array([0.0, 0.1 / 0.32]))
    assert np.allclose(pts[0], [-0.05, -0.03])
    assert alpha[0] == pytest.approx(math.pi / 4)
    assert np.allclose(pts[1], [0.05, -0.03]) and alpha[1] == pytest.approx(3 * math.pi / 4)


@pytest.mark.parametrize("name", ["box_uniform", "box_biased", "triangle", "hexagon", "pentagon_biased"])
def test_stroke_round_trip(name, rng):
    spec = load_object(name)
    controls = PushBounds().sample(rng, 300)
    pose = np.array([0.12, -0.07, 2.4])
    st = spec.stroke(pose, controls, pusher_radius=0.01, clearance=0.005)
    back = spec.controls_from_stroke(pose, st.start, st.end, pusher_radius=0.01)
    ds = np.abs(se2.wrap_angle(2 * np.pi * (back[:, 0] - controls[:, 0])))
    assert np.max(ds) < 1e-9
    assert np.allclose(back[:, 1:], controls[:, 1:], atol=1e-9)
    # geometry of the stroke: unit direction, end = start + d u, prepush clearance behind
    assert np.allclose(np.linalg.norm(st.direction, axis=1), 1.0)
    assert np.allclose(st.end, st.start + controls[:, 2:3] * st.direction)
    assert np.allclose(np.linalg.norm(st.start - st.prepush, axis=1), 0.005)
    # the pusher at contact touches the contour and the pre-push point is clear of the object
    local = se2.transform_points(se2.inverse(pose), st.prepush)
    assert not np.any(spec.contour.contains(local))
    assert np.allclose(np.linalg.norm(st.start - st.contact, axis=1), 0.01)
    # the push direction is within beta of the inward normal
    feats = spec.features(controls)
    u_obj = se2.rotate(st.direction, -pose[2])
    cosang = u_obj[:, 0] * np.cos(feats[:, 2]) + u_obj[:, 1] * np.sin(feats[:, 2])
    assert np.allclose(cosang, np.cos(controls[:, 1]))


def write(tmp_path, text, name="obj.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_polygon_and_mesh_specs(tmp_path):
    import trimesh

    p = write(tmp_path, 'shape = "polygon"\npoints = [[0,0],[0.1,0],[0.1,0.05],[0,0.05]]\nheight = 0.03\n'
                        'mass = 0.2\nfriction = 0.5\n')
    spec = load_object(p)
    assert spec.name == "obj" and spec.contour.area == pytest.approx(0.005)
    mesh = trimesh.creation.cylinder(radius=0.04, height=0.05, sections=24)
    mesh.export(tmp_path / "cyl.stl")
    p = write(tmp_path, 'shape = "mesh"\nfile = "cyl.stl"\nmass = 0.2\nfriction = 0.5\n', "cyl.toml")
    spec = load_object(p)
    assert spec.height == pytest.approx(0.05)
    assert spec.contour.area == pytest.approx(np.pi * 0.04**2, rel=0.03)
    assert np.allclose(spec.contour.vertices.mean(axis=0), 0, atol=1e-3)


@pytest.mark.parametrize("text,msg", [
    ('shape = "box"\nsize = [0.1, 0.1\n', "malformed TOML"),
    ('shape = "box"\nsize = [0.1, 0.1, 0.1]\nmass = 1\nfriction = 0.5\ncolour = 1\n', "unknown field"),
    ('shape = "box"\nsize = [0.1, -0.1, 0.1]\nmass = 1\nfriction = 0.5\n', "must be positive"),
    ('shape = "box"\nsize = [0.1, 0.1, 0.1]\nmass = -1\nfriction = 0.5\n', "'mass' must be positive"),
    ('shape = "sphere"\n', "'shape' must be one of"),
    ('shape = "polygon"\npoints = [[0,0],[0.1,0],[0.02,0.02],[0,0.1]]\nheight = 0.03\nmass = 1\nfriction = 0.5\n',
     "not convex"),
    ('shape = "polygon"\npoints = [[0,0],[0.1,0],[0.2,0]]\nheight = 0.03\nmass = 1\nfriction = 0.5\n', "degenerate"),
    ('shape = "box"\nsize = [0.1, 0.1, 0.1]\nmass = 1\nfriction = 0.5\ncom_offset = [0.2, 0]\n', "outside the contour"),
    ('shape = "mesh"\nfile = "missing.obj"\nmass = 1\nfriction = 0.5\n', "does not exist"),
    ('shape = "mesh"\nfile = "junk.obj"\nmass = 1\nfriction = 0.5\n', "has no usable vertices"),
])
def test_bad_specs(tmp_path, text, msg):
    (tmp_path / "junk.obj").write_text("this is not\na mesh\n")
    with pytest.raises(ObjectSpecError, match=msg):
        load_object(write(tmp_path, text))


def test_unknown_builtin():
    with pytest.raises(ObjectSpecError, match="unknown object 'sphere'"):
        load_object("sphere")


def test_spec_round_trips_through_dict():
    spec = load_object("pentagon_biased")
    from pokeplan.objects import ObjectSpec

    again = ObjectSpec.from_dict(spec.to_dict())
    assert again.fingerprint() == spec.fingerprint()
    assert np.allclose(again.contour.vertices, spec.contour.vertices)


def test_contour_rejects_star():
    star = [[1, 0], [-0.8, 0.6], [0.3, -0.95], [0.3, 0.95], [-0.8, -0.6]]
    with pytest.raises(ObjectSpecError):
        Contour(np.array(star) * 0.05)
