"""The analytic quasi-static push model (pokeplan.physics): geometry, friction, integration, fitting."""

import json
import math

import numpy as np
import pytest

from pokeplan import se2
from pokeplan.errors import InvalidArgument
from pokeplan.objects import Contour, PushBounds, load_object
from pokeplan.physics import PARAM_NAMES, QuasiStaticModel, fit_physics, limit_surface_ratio

A, B = 0.05, 0.03  # half sides of the 10 x 6 cm box (m)
R = 0.01  # pusher radius (m)


def box(a=A, b=B):
    return Contour([[-a, -b], [a, -b], [a, b], [-a, b]])


def face_push(x, y, alpha, beta, d):
    return np.array([[x, y, alpha, beta, d]], dtype=float)


def pusher_in_final_frame(features, disp, r=R):
    """The pusher centre after the stroke, in the object frame after the push (m), (N, 2)."""
    f = np.atleast_2d(features)
    n = np.stack([np.cos(f[:, 2]), np.sin(f[:, 2])], axis=1)
    u = np.stack([np.cos(f[:, 2] + f[:, 3]), np.sin(f[:, 2] + f[:, 3])], axis=1)
    end = f[:, :2] - r * n + f[:, 4:5] * u
    return np.stack([se2.transform_points(se2.inverse(q), e) for q, e in zip(disp, end)])


def random_pushes(spec, n, seed):
    return spec.features(PushBounds().sample(np.random.default_rng(seed), n))


# --- geometry of the push -------------------------------------------------------------
@pytest.mark.parametrize("a,b", [(A, A), (A, B)])
@pytest.mark.parametrize("face", ["left", "bottom"])
def test_central_push_along_an_axis_translates_and_sticks(a, b, face):
    """A push through the centre (= COM) along a principal axis: no turn, and the object
    moves with the pusher (sticking, the pusher-object friction is never needed)."""
    m = QuasiStaticModel(box(a, b))
    d = 0.03
    if face == "left":
        f, u = face_push(-a, 0.0, 0.0, 0.0, d), np.array([1.0, 0.0])
    else:
        f, u = face_push(0.0, -b, math.pi / 2, 0.0, d), np.array([0.0, 1.0])
    disp = m.predict(f)[0]
    assert abs(disp[2]) < 1e-6
    assert np.allclose(disp[:2], d * u, atol=1e-9)


def test_off_centre_push_turns_away_from_the_contact():
    """Pushing +x on the face x = -a above the centre (y_p > 0): the force (f, 0) at
    p = (-a, y_p) has the moment p_x f_y - p_y f_x = -y_p f < 0 about the COM, so the box
    turns clockwise (dgamma < 0), the contact side lagging; below the centre it turns
    counter-clockwise. Both move forward by less than the pusher."""
    m = QuasiStaticModel(box())
    up, down = m.predict(np.vstack([face_push(-A, 0.02, 0.0, 0.0, 0.03), face_push(-A, -0.02, 0.0, 0.0, 0.03)]))
    assert up[2] < -0.05 and down[2] > 0.05
    assert 0.0 < up[0] < 0.03 and 0.0 < down[0] < 0.03
    # a larger lever arm turns it more
    far = m.predict(face_push(-A, 0.028, 0.0, 0.0, 0.03))[0]
    assert far[2] < up[2]


def test_push_through_an_offset_com_translates():
    """A COM off the centroid: a push whose line passes through the COM does not turn the
    object; the same push through the centroid does (towards the COM's side)."""
    com = (0.012, 0.0)
    m = QuasiStaticModel(box(), com=com)
    through_com = m.predict(face_push(com[0], -B, math.pi / 2, 0.0, 0.03))[0]
    assert abs(through_com[2]) < 1e-6 and np.allclose(through_com[:2], [0.0, 0.03], atol=1e-9)
    through_centre = m.predict(face_push(0.0, -B, math.pi / 2, 0.0, 0.03))[0]
    # force +y at x = 0, left of the COM: moment (0 - 0.012) * f < 0, clockwise
    assert through_centre[2] < -0.02


def test_sticking_push_keeps_the_contact_point_with_an_offset_com():
    """A sticking push (high pusher friction), off-centre, with the COM off the centroid. The
    object's contact point moves with the pusher, which translates without turning; as the
    face turns by dgamma under the disc, the disc's centre rolls along the face by r * dgamma
    (its contact point runs round the disc). So in the final object frame the pusher centre is
    the start plus r * dgamma along the face tangent t = (0, 1), on the surface. The
    centroid-frame conversion of the COM twist must be right for this to hold."""
    m = QuasiStaticModel(box(), com=(0.01, -0.008), pusher_friction=2.0, steps=32)
    f = face_push(-A, 0.015, 0.0, 0.2, 0.05)
    disp = m.predict(f)
    assert abs(disp[0, 2]) > 0.1  # it turned
    start = f[0, :2] - R * np.array([1.0, 0.0])
    end = pusher_in_final_frame(f, disp)[0]
    assert np.allclose(end, start + [0.0, R * disp[0, 2]], atol=2e-5)
    assert box().boundary_distance(end[None])[0] == pytest.approx(R, abs=2e-5)


@pytest.mark.parametrize("steps,tol", [(8, 5e-4), (32, 5e-5)])
def test_pusher_does_not_penetrate(steps, tol):
    """After any push the pusher centre is outside the object, at least r from the surface
    up to the integration error (second order in the substep: 0.3 mm at 8 steps)."""
    spec = load_object("box_uniform")
    m = QuasiStaticModel.from_spec(spec, steps=steps)
    f = random_pushes(spec, 300, seed=1)
    ends = pusher_in_final_frame(f, m.predict(f))
    assert not spec.contour.contains(ends).any()
    assert spec.contour.boundary_distance(ends).min() > R - tol


# --- friction: sticking and sliding ----------------------------------------------------
def slip(m, f):
    """Slip (m) of the pusher along the face x = -a (tangent +y): its drift in the object
    frame less the rolling drift r * dgamma of a sticking contact."""
    start = f[0, :2] - R * np.array([np.cos(f[0, 2]), np.sin(f[0, 2])])
    disp = m.predict(f)
    return (pusher_in_final_frame(f, disp)[0] - start)[1] - R * disp[0, 2]


def test_push_outside_the_motion_cone_slides():
    """An oblique push at the centre of the face x = -a, u = (cos b, sin b). The sticking force
    (J A J^T)^-1 u = (cos b, sin b / (1 + a^2/c^2)) has to lie in the friction cone, so at the
    first instant the contact sticks iff tan b <= mu_p (1 + a^2 / c^2): the motion cone is
    wider than the friction cone by the factor (1 + a^2 / c^2). Beyond it the pusher slides
    along the face towards +y (the side the push leans to) and the object moves less along the
    tangent than the pusher; below it (or with more friction) it follows the pusher."""
    mu = 0.1
    m = QuasiStaticModel(box(), pusher_friction=mu, steps=32)
    threshold = math.atan(mu * (1 + A**2 / m.c**2))
    assert threshold > math.atan(mu) + 0.1
    tiny = 2e-4  # a short stroke: the first instant's contact mode
    above = face_push(-A, 0.0, 0.0, threshold + 0.02, tiny)
    below = face_push(-A, 0.0, 0.0, threshold - 0.02, tiny)
    assert slip(m, above) > 1e-3 * tiny
    assert abs(slip(m, below)) < 1e-9
    # a full push beyond the friction cone: slides with mu_p = 0.1, sticks with mu_p = 1
    f = face_push(-A, 0.0, 0.0, 0.45, 0.04)
    slid, stuck = m.predict(f)[0], m.with_params([1.0, 1.0, 0.0, 0.0]).predict(f)[0]
    assert slip(m, f) > 2e-3
    assert abs(slip(m.with_params([1.0, 1.0, 0.0, 0.0]), f)) < 1e-5
    # sliding: less motion along the tangent (y) than the sticking push
    assert slid[1] < stuck[1] - 1e-3
    assert np.linalg.norm(slid - stuck) > 2e-3


def test_frictionless_pusher_pushes_along_the_normal():
    """mu_p = 0: the contact force is normal. A centred oblique push starts by moving the box
    along the normal only, at the normal speed cos(beta); the pusher slides up the face, the
    force acts above the centre and the box then turns clockwise."""
    m = QuasiStaticModel(box(), pusher_friction=0.0)
    start = m.predict(face_push(-A, 0.0, 0.0, 0.3, 1e-4))[0]
    assert abs(start[1]) < 1e-9 and abs(start[2]) < 1e-5  # both second order in the stroke
    assert start[0] == pytest.approx(1e-4 * math.cos(0.3), rel=1e-4)
    full = m.predict(face_push(-A, 0.0, 0.0, 0.3, 0.04))[0]
    assert full[2] < -0.01
    assert slip(m, face_push(-A, 0.0, 0.0, 0.3, 0.04)) > 0.005


def test_mirrored_push_gives_the_mirrored_displacement():
    """Reflecting a push about the x axis (y_p, alpha, beta negated) on a shape and COM
    symmetric about it reflects the displacement: dx the same, dy and dgamma negated."""
    spec = load_object("box_uniform")
    m = QuasiStaticModel(spec.contour, com=(0.01, 0.0), pusher_friction=0.4)
    f = random_pushes(spec, 200, seed=2)
    g = f * np.array([1.0, -1.0, -1.0, -1.0, 1.0])
    p, q = m.predict(f), m.predict(g)
    assert np.abs(p).max() > 0.01
    assert np.allclose(q, p * np.array([1.0, -1.0, -1.0]), atol=1e-9)


def test_no_motion_without_contact_or_when_pulling_away():
    m = QuasiStaticModel(box())
    away = face_push(-A, 0.0, 0.0, 0.0, -0.03)  # the pusher moves back along -u
    tangent = face_push(-A, 0.0, 0.0, math.pi / 2, 0.03)  # slides along the face, no normal push
    assert np.all(m.predict(np.vstack([away, tangent])) == 0.0)
    # starting 1 cm off the face (the contact point outside the box): the pusher first travels
    # that centimetre, then pushes the rest
    gap = m.predict(face_push(-A - 0.01, 0.0, 0.0, 0.0, 0.03))[0]
    assert gap[0] == pytest.approx(0.02, abs=0.03 / m.steps)
    short = m.predict(face_push(-A - 0.01, 0.0, 0.0, 0.0, 0.008))[0]
    assert np.all(short == 0.0)


# --- limit surface -------------------------------------------------------------------------
def test_limit_surface_ratio_of_a_disk_and_of_a_moved_com():
    radius = 0.05
    th = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    disk = Contour(np.c_[radius * np.cos(th), radius * np.sin(th)])
    c = limit_surface_ratio(disk)
    assert c == pytest.approx(2 * radius / 3, rel=0.01)
    moved = limit_surface_ratio(disk, com=(0.02, 0.01))
    assert moved < 0.95 * c  # the load shifts towards the COM: shorter lever arms about it
    assert limit_surface_ratio(disk, com=(0.02, 0.01), samples=48) == pytest.approx(moved, rel=0.005)


def test_limit_surface_ratio_matches_a_fine_grid_for_a_linear_pressure():
    """Rectangle 10 x 6 cm, COM (5, 3) mm: the pressure 1 + g.r with g = A I^-1 com stays
    positive; c = ∫|r - com| p / ∫p on a fine midpoint grid agrees."""
    com = np.array([0.005, 0.003])
    x = (np.arange(1000) + 0.5) / 1000 * 2 * A - A
    y = (np.arange(600) + 0.5) / 600 * 2 * B - B
    X, Y = np.meshgrid(x, y)
    g = com / np.array([A**2 / 3, B**2 / 3])  # A I^-1 for a rectangle: diag(3/a^2, 3/b^2)
    p = 1 + g[0] * X + g[1] * Y
    assert p.min() > 0
    assert np.sum(p * X) / np.sum(p) == pytest.approx(com[0], rel=1e-6)
    ref = np.sum(p * np.hypot(X - com[0], Y - com[1])) / np.sum(p)
    assert limit_surface_ratio(box(), com) == pytest.approx(ref, rel=0.003)
    uniform = np.mean(np.hypot(X, Y))
    assert limit_surface_ratio(box()) == pytest.approx(uniform, rel=0.003)


def test_ls_scale_scales_the_ratio_and_the_turning():
    m = QuasiStaticModel(box())
    big = QuasiStaticModel(box(), ls_scale=2.0)
    assert big.c == pytest.approx(2 * m.c)
    f = face_push(-A, 0.02, 0.0, 0.0, 0.03)
    # a larger moment capacity resists turning
    assert abs(big.predict(f)[0, 2]) < abs(m.predict(f)[0, 2])


# --- integration -------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["box_uniform", "box_corner", "triangle"])
def test_integration_converges_with_steps(name):
    """Doubling the substeps changes typical predictions by well under 1 % of their size."""
    spec = load_object(name)
    f = random_pushes(spec, 200, seed=3)
    size_w = np.array([1.0, 1.0, 0.05])

    def rel_change(s1, s2):
        p = QuasiStaticModel.from_spec(spec, steps=s1).predict(f)
        q = QuasiStaticModel.from_spec(spec, steps=s2).predict(f)
        size = np.linalg.norm(q * size_w, axis=1)
        return np.linalg.norm((p - q) * size_w, axis=1) / size

    default = rel_change(QuasiStaticModel(spec.contour).steps, 2 * QuasiStaticModel(spec.contour).steps)
    assert np.median(default) < 0.003 and np.percentile(default, 90) < 0.01
    fine = rel_change(32, 64)
    assert np.percentile(fine, 99) < 0.01
    assert np.median(fine) < np.median(default) / 3  # second order: about 4x per doubling


def test_scalar_and_array_paths_agree():
    """Small batches take a scalar path, large ones the array path: the same numbers."""
    spec = load_object("triangle")
    m = QuasiStaticModel.from_spec(spec, pusher_friction=0.6)
    f = random_pushes(spec, 40, seed=4)
    batch = m.predict(f)
    one_by_one = np.vstack([m.predict(f[i:i + 1]) for i in range(len(f))])
    assert np.abs(batch - one_by_one).max() < 1e-12
    assert m.predict(np.zeros((0, 5))).shape == (0, 3)


# --- parameters, serialisation, input checks -----------------------------------------
def test_params_with_params_and_dict_round_trip():
    spec = load_object("box_biased")
    m = QuasiStaticModel.from_spec(spec, ls_scale=1.3, pusher_friction=0.25)
    assert np.allclose(m.com, spec.com_offset)
    assert np.allclose(m.params, [1.3, 0.25, *spec.com_offset]) and len(PARAM_NAMES) == 4
    m2 = m.with_params([2.0, 0.5, 0.0, 0.0])
    assert np.allclose(m2.params, [2.0, 0.5, 0.0, 0.0]) and np.allclose(m.params, [1.3, 0.25, *spec.com_offset])
    back = QuasiStaticModel.from_dict(json.loads(json.dumps(m.to_dict())))
    f = random_pushes(spec, 30, seed=5)
    assert np.array_equal(back.predict(f), m.predict(f))
    assert back.steps == m.steps and back.pusher_radius == m.pusher_radius


def test_bad_input_raises_invalid_argument():
    m = QuasiStaticModel(box())
    for bad in (np.zeros((3, 4)), np.zeros(5), np.array([[0.0, 0.0, 0.0, np.nan, 0.03]]),
                np.array([[np.inf, 0.0, 0.0, 0.0, 0.03]])):
        with pytest.raises(InvalidArgument):
            m.predict(bad)
    with pytest.raises(InvalidArgument, match="outside"):
        QuasiStaticModel(box(), com=(0.06, 0.0))
    with pytest.raises(InvalidArgument):
        QuasiStaticModel(box(), ls_scale=0.0)
    with pytest.raises(InvalidArgument):
        QuasiStaticModel(box(), pusher_friction=5.5)
    with pytest.raises(InvalidArgument):
        m.with_params([1.0, 0.3, 0.0])
    with pytest.raises(InvalidArgument):
        limit_surface_ratio(box(), com=(0.0, 0.04))
    with pytest.raises(InvalidArgument):
        QuasiStaticModel.from_dict({"vertices": [[0, 0]]})
    with pytest.raises(InvalidArgument):
        fit_physics(box(), np.zeros((4, 5)), np.zeros((3, 3)))
    with pytest.raises(InvalidArgument):
        fit_physics(box(), np.zeros((4, 5)), np.zeros((4, 3)), fit=("mass",))


# --- fitting ---------------------------------------------------------------------------------
TRUTH = np.array([1.5, 0.5, 0.01, -0.006])


def synthetic(n, seed, noise=None):
    spec = load_object("box_uniform")
    f = random_pushes(spec, n, seed)
    y = QuasiStaticModel(spec.contour).with_params(TRUTH).predict(f)
    if noise is not None:
        y = y + np.random.default_rng(seed + 100).normal(0.0, noise, y.shape)
    return spec, f, y


def test_fit_recovers_known_parameters():
    spec, f, y = synthetic(200, seed=6)
    model, info = fit_physics(spec.contour, f, y, init=[1.0, 0.3, 0.0, 0.0])
    assert np.allclose(model.params, TRUTH, rtol=1e-3, atol=1e-5)
    assert info["n_samples"] == 200 and info["translation_error_m"] < 1e-5 and info["angle_error_rad"] < 1e-4
    assert set(info["params"]) == set(PARAM_NAMES) and info["nfev"] > 1
    json.dumps(info)
    # deterministic
    again, _ = fit_physics(spec.contour, f, y, init=[1.0, 0.3, 0.0, 0.0])
    assert np.array_equal(again.params, model.params)


def test_fit_with_noise_and_a_robust_loss():
    """2 mm / 0.02 rad noise on 200 pushes: close to the truth, the mean error near the noise."""
    spec, f, y = synthetic(200, seed=7, noise=[0.002, 0.002, 0.02])
    model, info = fit_physics(spec.contour, f, y, loss="soft_l1")
    assert abs(model.ls_scale - TRUTH[0]) < 0.1 and abs(model.pusher_friction - TRUTH[1]) < 0.06
    assert np.linalg.norm(model.com - TRUTH[2:]) < 0.002
    assert info["translation_error_m"] < 0.004


def test_fit_only_some_parameters_keeps_the_others():
    spec, f, y = synthetic(100, seed=8)
    model, _ = fit_physics(spec.contour, f, y, init=[1.0, 0.5, 0.01, -0.006], fit=("ls_scale",))
    assert model.params[1:] == pytest.approx([0.5, 0.01, -0.006])
    assert model.ls_scale == pytest.approx(TRUTH[0], rel=1e-3)


def test_fit_with_a_prior_and_three_samples_moves_towards_the_truth():
    """Online adaptation: 3 pushes and a prior at the default parameters. The fit stays within
    a few prior sigmas of the prior and ends nearer the truth than the prior (in sigmas)."""
    spec, f, y = synthetic(3, seed=9, noise=[0.002, 0.002, 0.02])
    prior = np.array([1.0, 0.3, 0.0, 0.0])
    sigma = np.array([0.3, 0.15, 0.01, 0.01])
    model, info = fit_physics(spec.contour, f, y, init=prior, prior=prior, prior_sigma=sigma)
    z_prior = np.abs(model.params - prior) / sigma
    assert z_prior.max() < 3
    assert np.linalg.norm((model.params - TRUTH) / sigma) < 0.8 * np.linalg.norm((prior - TRUTH) / sigma)
    # a very tight prior pins the parameters; no samples at all returns the prior
    pinned, _ = fit_physics(spec.contour, f, y, init=prior, prior_sigma=1e-6)
    assert np.allclose(pinned.params, prior, atol=1e-4)
    empty, _ = fit_physics(spec.contour, np.zeros((0, 5)), np.zeros((0, 3)), init=prior, prior_sigma=sigma)
    assert np.allclose(empty.params, prior, atol=1e-6)


def test_fit_on_a_triangle_keeps_the_com_inside():
    """The COM's bounds are the bounding box; a COM the optimiser proposes outside the
    triangle is clamped inside it. An ObjectSpec gives the contour and the init COM."""
    spec = load_object("pentagon_biased")
    truth = np.array([1.2, 0.4, *spec.com_offset])
    f = random_pushes(spec, 150, seed=10)
    y = QuasiStaticModel(spec.contour).with_params(truth).predict(f)
    model, _ = fit_physics(spec, f, y)
    assert np.allclose(model.params, truth, rtol=1e-3, atol=1e-5)
    tri = load_object("triangle")
    f = random_pushes(tri, 60, seed=11)
    y = QuasiStaticModel(tri.contour, com=(0.03, 0.0)).predict(f) + [0.0, 0.02, 0.0]  # pulls the COM out
    model, _ = fit_physics(tri.contour, f, y, fit=("com",))
    assert tri.contour.contains(model.com[None])[0]
