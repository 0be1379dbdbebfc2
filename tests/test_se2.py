import numpy as np
import pytest

from pokeplan import se2


def random_poses(rng, n):
    return np.column_stack([rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(-np.pi, np.pi, n)])


def test_wrap_angle_range_and_boundaries():
    a = np.linspace(-20, 20, 1001)
    w = se2.wrap_angle(a)
    assert np.all(w >= -np.pi) and np.all(w < np.pi)
    assert np.allclose(np.sin(w), np.sin(a)) and np.allclose(np.cos(w), np.cos(a))
    assert se2.wrap_angle(np.pi) == pytest.approx(-np.pi)
    assert se2.wrap_angle(-np.pi) == pytest.approx(-np.pi)
    assert se2.angle_difference(np.pi - 0.1, -np.pi + 0.1) == pytest.approx(-0.2)


def test_compose_inverse_is_identity(rng):
    a = random_poses(rng, 100)
    ident = se2.compose(a, se2.inverse(a))
    assert np.allclose(ident, 0.0, atol=1e-12)
    assert np.allclose(se2.compose(se2.inverse(a), a), 0.0, atol=1e-12)


def test_relative_undoes_compose(rng):
    a, b = random_poses(rng, 50), random_poses(rng, 50)
    assert np.allclose(se2.relative(a, se2.compose(a, b)), b, atol=1e-12)


def test_compose_is_associative(rng):
    a, b, c = random_poses(rng, 20), random_poses(rng, 20), random_poses(rng, 20)
    lhs = se2.compose(se2.compose(a, b), c)
    rhs = se2.compose(a, se2.compose(b, c))
    d = lhs - rhs
    d[:, 2] = se2.wrap_angle(d[:, 2])
    assert np.allclose(d, 0.0, atol=1e-12)


def test_known_values():
    a = np.array([1.0, 2.0, np.pi / 2])
    b = np.array([1.0, 0.0, 0.0])
    assert np.allclose(se2.compose(a, b), [1.0, 3.0, np.pi / 2])
    assert np.allclose(se2.relative(a, [1.0, 3.0, 0.0]), [1.0, 0.0, -np.pi / 2])
    assert np.allclose(se2.transform_points(a, [[1.0, 0.0]]), [[1.0, 3.0]])


def test_vectorised_equals_scalar(rng):
    a, b = random_poses(rng, 30), random_poses(rng, 30)
    pts = rng.normal(size=(4, 2))
    for fn in (se2.compose, se2.relative):
        batch = fn(a, b)
        loop = np.array([fn(a[i], b[i]) for i in range(30)])
        assert np.allclose(batch, loop)
    assert np.allclose(se2.distance(a, b, 0.3), [se2.distance(a[i], b[i], 0.3) for i in range(30)])
    assert np.allclose(se2.transform_points(a, pts), np.array([se2.transform_points(a[i], pts) for i in range(30)]))
    # broadcasting one pose against a batch
    assert np.allclose(se2.compose(a[0], b), np.array([se2.compose(a[0], b[i]) for i in range(30)]))


def test_distance_orientation_weight():
    a = np.array([0.0, 0.0, 0.1])
    b = np.array([0.3, 0.4, -0.1])
    assert se2.distance(a, b, 0.0) == pytest.approx(0.5)
    assert se2.distance(a, b, 2.0) == pytest.approx(0.9)
    # the angle part wraps: 3.1 and -3.1 are 0.083 apart, not 6.2
    assert se2.distance([0, 0, 3.1], [0, 0, -3.1], 1.0) == pytest.approx(2 * np.pi - 6.2)


def test_bad_shape_is_rejected():
    with pytest.raises(ValueError):
        se2.compose(np.zeros(2), np.zeros(3))
