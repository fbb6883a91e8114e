"""Tests of genusgrasp.quality: exact (Qhull) epsilon, LP cross-check, jittable estimate."""

from __future__ import annotations

import importlib.util
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import linprog
from scipy.stats import spearmanr

from genusgrasp import quality as q

#: The estimate as a tight bound: refined directions (the library's default is the swarm's
#: cheaper fixed-direction estimate, ``QualityConfig.refine_steps = 0``).
_refined_estimate = partial(q.epsilon_estimate, refine_starts=16, refine_steps=24)

LP_OPTIONS = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}


# ------------------------------------------------------------------------ synthetic contacts
def sphere_contacts(rng, p, radius=0.05):
    n = rng.standard_normal((p, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return radius * n, -n, radius


def cube_contacts(rng, p, half=0.04):
    axis = rng.integers(0, 3, p)
    sign = rng.choice([-1.0, 1.0], p)
    pts = rng.uniform(-half, half, (p, 3))
    pts[np.arange(p), axis] = sign * half
    normals = np.zeros((p, 3))
    normals[np.arange(p), axis] = -sign
    return pts, normals, half * np.sqrt(3.0)


def torus_contacts(rng, p, big=0.05, small=0.015):
    u = rng.uniform(0, 2 * np.pi, p)
    v = rng.uniform(0, 2 * np.pi, p)
    ring = np.stack([np.cos(u), np.sin(u), 0 * u], 1)
    out = np.cos(v)[:, None] * ring + np.sin(v)[:, None] * np.array([0.0, 0.0, 1.0])
    return big * ring + small * out, -out, big + small


SHAPES = (sphere_contacts, cube_contacts, torus_contacts)


def random_sets(seed, n, p_min=2, p_max=4):
    """n padded contact sets on the analytic shapes (centre of mass at the origin)."""
    rng = np.random.default_rng(seed)
    pts = np.zeros((n, p_max, 3))
    nrm = np.zeros((n, p_max, 3))
    nrm[..., 2] = 1.0
    mask = np.zeros((n, p_max), bool)
    radius = np.zeros(n)
    for i in range(n):
        p = int(rng.integers(p_min, p_max + 1))
        a, b, r = SHAPES[i % 3](rng, p)
        pts[i, :p], nrm[i, :p], mask[i, :p], radius[i] = a, b, True, r
    return pts, nrm, mask, radius


@pytest.fixture(scope="module")
def directions():
    return q.wrench_directions(512, seed=0)


@pytest.fixture(scope="module")
def estimate_one(directions):
    """Jitted single-set estimate: (points, normals, mask, com, max_radius) -> ()."""
    return jax.jit(lambda p, n, m, c, r: _refined_estimate(p, n, m, c, r, directions))


@pytest.fixture(scope="module")
def estimate_batch(directions):
    def one(p, n, m, r):
        return _refined_estimate(p, n, m, jnp.zeros(3), r, directions)

    return jax.jit(jax.vmap(one))


# ------------------------------------------------------------------------------- analytic
CUBE_HALF = 0.05
CUBE_POINTS = CUBE_HALF * np.array(
    [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=float
)
CUBE_NORMALS = -CUBE_POINTS / CUBE_HALF


def test_frictionless_contacts_never_force_closure():
    rng = np.random.default_rng(1)
    # On a sphere every frictionless wrench has zero torque: a 3-D set in 6-D.
    for p in (4, 8, 20):
        pts, nrm, r = sphere_contacts(rng, p)
        eps, fc = q.epsilon_exact(pts, nrm, np.zeros(3), r, friction=0.0)
        assert (eps, fc) == (0.0, False)
    # Any object: six or fewer frictionless contacts give at most 6 wrenches (< 7 needed).
    for shape in SHAPES:
        for p in (2, 6):
            pts, nrm, r = shape(rng, p)
            assert q.epsilon_exact(pts, nrm, np.zeros(3), r, friction=0.0) == (0.0, False)
    eps, fc = q.epsilon_exact(CUBE_POINTS, CUBE_NORMALS, np.zeros(3), 0.1, friction=0.0)
    assert (eps, fc) == (0.0, False)


@pytest.mark.parametrize("mu", [0.4, 1.0, 2.0])
def test_two_antipodal_contacts_on_sphere_not_force_closure(mu):
    """Two antipodal point contacts cannot resist a torque about the line joining them."""
    pts = np.array([[0.05, 0, 0], [-0.05, 0, 0]])
    eps, fc = q.epsilon_exact(pts, -pts / 0.05, np.zeros(3), 0.05, friction=mu)
    assert (eps, fc) == (0.0, False)


@pytest.mark.parametrize("mu", [0.2, 0.4, 1.0])
@pytest.mark.parametrize("radius_factor", [np.sqrt(3.0), 2.0])
def test_cube_face_centres_closed_form(mu, radius_factor):
    r"""Contacts at the six face centres of a cube: epsilon = mu (a / R) sqrt(2/3).

    Derivation.  Half side a, centre of mass at the centre, R = max_radius (a sqrt 3 for
    the cube's own vertices), rho = a / R.  The face with outward normal e has its contact
    at a e, inward normal -e, and friction edges f = -e + mu d, d running over the octagon
    O_e of 8 unit vectors perpendicular to e at 45 degree steps (GraspIt's frame puts the
    octagon on the two axes perpendicular to e and their diagonals).  Its torque is
    (a e) x f / R = mu rho (e x d).  So every wrench is

        w(e, d) = (-e + mu d,  mu rho s),   s = e x d,

    and s runs over S = {+-x, +-y, +-z} U {(+-1, +-1, 0)/sqrt2 and permutations}.

    Upper bound.  Take u* = (0, t) with t = (1, 1, 1)/sqrt3.  Then u*.w = mu rho t.s, and
    max over S of t.s is 2/sqrt6 = sqrt(2/3) (the diagonals with two positive entries;
    axes give 1/sqrt3).  So the hyperplane u*.w = c with c = mu rho sqrt(2/3) supports the
    hull; it touches the six wrenches with s in {(1,1,0), (1,0,1), (0,1,1)}/sqrt2, i.e.
    (e, d) = (z, (1,-1,0)/sqrt2), (-z, (-1,1,0)/sqrt2) and the analogues for x and y, which
    are affinely independent, so it is a facet and epsilon <= c.

    Lower bound.  Opposite faces pair up: w(e, d) and w(-e, -d) have the same torque
    mu rho s and opposite forces +-(-e + mu d), so for every direction u = (u_f, u_t)

        h(u) >= mu rho u_t.s + |u_f.(-e + mu d)|   for every (e, d).

    For pure torque directions h(u) >= mu rho max_s u_t.s >= c (the inradius of conv S,
    the cuboctahedron with the octahedron's tips, is sqrt(2/3), reached on its triangular
    faces); tilting u_t away from such a face by mixing in force only raises the bound,
    because the three force offsets -e + mu d of the active torque vertices are linearly
    independent for mu > 0.  Together with the cube's symmetry (the eight triangular faces
    are equivalent) the minimum of h over unit directions is c, the value of the eight
    torque facets; the test confirms it to 1e-6 and the LP test below checks the same
    machinery on random sets.  Hence epsilon = mu (a / R) sqrt(2/3); for R = a sqrt3 it is
    mu sqrt2 / 3.
    """
    big_r = CUBE_HALF * radius_factor
    expected = mu * (CUBE_HALF / big_r) * np.sqrt(2.0 / 3.0)
    eps, fc = q.epsilon_exact(CUBE_POINTS, CUBE_NORMALS, np.zeros(3), big_r, friction=mu)
    assert fc
    assert abs(eps - expected) < 1e-6


def test_cube_estimate_upper_bound_and_close(estimate_one):
    """Upper bound, within 10 % on this highly degenerate hull (many coplanar wrenches)."""
    big_r = CUBE_HALF * np.sqrt(3.0)
    exact = 0.4 * np.sqrt(2.0) / 3.0
    est = float(estimate_one(CUBE_POINTS, CUBE_NORMALS, np.ones(6, bool), np.zeros(3), big_r))
    assert exact - 1e-5 <= est <= exact * 1.10


def test_scaling_object_and_contacts_changes_nothing(estimate_one):
    pts, nrm, mask, radius = random_sets(7, 30, 3, 5)
    com = np.array([0.01, -0.02, 0.005])
    for k in (0.01, 1.0, 7.5):
        e0, f0 = q.epsilon_exact_batch(pts + com, nrm, mask, com, radius[0])
        e1, f1 = q.epsilon_exact_batch(k * (pts + com), nrm, mask, k * com, k * radius[0])
        np.testing.assert_array_equal(f0, f1)
        np.testing.assert_allclose(e0, e1, atol=1e-9)
    assert f0.any()
    # the estimate's wrenches are the same up to float32 rounding at every scale, but its
    # refinement is a local search from the best of the fixed directions: rounding can
    # start it elsewhere, and XLA's CPU code (the host's vector units, the optimisation
    # level) decides the rounding. On this set (exact 0.2019) the scales 0.1, 1, 3 and 10
    # have given 0.2140, 0.2140, 0.2131, 0.2140; 0.2140, 0.2131, 0.2105, 0.2140; and
    # 0.2070, 0.2131, 0.2140, 0.2140 (3.3 % apart) on three machines. What scaling must
    # not change is the estimate's accuracy: an upper bound within 10 % of the exact value.
    i = int(np.argmax(e0))
    est = [float(estimate_one(k * (pts[i] + com), nrm[i], mask[i], k * com, k * radius[0]))
           for k in (0.1, 1.0, 3.0, 10.0)]
    assert max(est) <= 1.10 * e0[i] and max(est) - min(est) <= 0.05 * max(est), est
    assert min(est) >= e0[i] - 1e-5  # and each is still an upper bound of the exact value


def test_permuting_contacts_changes_no_epsilon_and_keeps_the_estimate_a_bound(estimate_one):
    """The exact epsilon does not depend on the contacts' order. The estimate's descent
    does, through float32 rounding (its matrix products tile the permuted rows
    differently on some CPUs, and a near-tie then sends the descent elsewhere): in either
    order it must stay an upper bound, and agree on most sets."""
    pts, nrm, mask, radius = random_sets(8, 30, 3, 5)
    rng = np.random.default_rng(0)
    perm = rng.permutation(pts.shape[1])
    e0, f0 = q.epsilon_exact_batch(pts, nrm, mask, np.zeros(3), 0.06)
    e1, f1 = q.epsilon_exact_batch(pts[:, perm], nrm[:, perm], mask[:, perm], np.zeros(3), 0.06)
    np.testing.assert_array_equal(f0, f1)
    np.testing.assert_allclose(e0, e1, atol=1e-9)
    fc = np.flatnonzero(f0)
    assert len(fc) >= 10
    a = np.array([float(estimate_one(pts[i], nrm[i], mask[i], np.zeros(3), 0.06)) for i in fc])
    b = np.array([float(estimate_one(pts[i, perm], nrm[i, perm], mask[i, perm], np.zeros(3),
                                     0.06)) for i in fc])
    assert np.all(a >= e0[fc] - 1e-5) and np.all(b >= e0[fc] - 1e-5)
    assert np.median(np.abs(a - b) / e0[fc]) < 0.01


def test_masked_contacts_are_ignored(directions):
    f = jax.jit(lambda p, n, m: _refined_estimate(p, n, m, np.zeros(3), 0.06, directions))
    pts, nrm, mask, radius = random_sets(9, 10, 4, 4)
    junk = mask.copy()
    junk[:, -1] = False
    garbage = pts.copy()
    garbage[:, -1] = 5.0  # far away: would change everything if it counted
    e0, _ = q.epsilon_exact_batch(pts[:, :-1], nrm[:, :-1], mask[:, :-1], np.zeros(3), 0.06)
    e1, _ = q.epsilon_exact_batch(garbage, nrm, junk, np.zeros(3), 0.06)
    np.testing.assert_allclose(e0, e1, atol=1e-12)
    a = f(pts[0, :-1], nrm[0, :-1], mask[0, :-1])
    b = f(garbage[0], nrm[0], junk[0])
    assert abs(float(a) - float(b)) < 1e-5


def test_friction_edges_follow_graspit():
    """Unit normal component, tangential part of length mu, 8 edges at 45 degree steps."""
    n = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8], [1.0, 0.0, 0.0]])
    f = np.asarray(q.friction_edges(n, 0.4, 8, xp=np))
    assert f.shape == (3, 8, 3)
    np.testing.assert_allclose(np.einsum("pkc,pc->pk", f, n), 1.0, atol=1e-12)
    tang = f - n[:, None, :]
    np.testing.assert_allclose(np.linalg.norm(tang, axis=-1), 0.4, atol=1e-12)
    cosines = np.einsum("pc,pkc->pk", tang[:, 0], tang) / 0.16
    expected = np.broadcast_to(np.cos(np.arange(8) * np.pi / 4), cosines.shape)
    np.testing.assert_allclose(cosines, expected, atol=1e-12)
    # GraspIt frame: t1 = n x x_hat  (n x z_hat when n is along x)
    np.testing.assert_allclose(tang[0, 0] / 0.4, np.cross(n[0], [1, 0, 0]), atol=1e-12)
    np.testing.assert_allclose(tang[2, 0] / 0.4, np.cross(n[2], [0, 0, 1]), atol=1e-12)
    fj = np.asarray(q.friction_edges(jnp.asarray(n, jnp.float32), 0.4, 8))
    np.testing.assert_allclose(fj, f, atol=1e-6)


def test_bad_input_messages():
    with pytest.raises(ValueError, match="points must have shape"):
        q.epsilon_exact(np.zeros((3, 2)), np.zeros((3, 2)), np.zeros(3), 1.0)
    with pytest.raises(ValueError, match="max_radius"):
        q.epsilon_exact(CUBE_POINTS, CUBE_NORMALS, np.zeros(3), 0.0)
    with pytest.raises(ValueError, match="finite"):
        q.epsilon_exact(CUBE_POINTS * np.nan, CUBE_NORMALS, np.zeros(3), 1.0)
    with pytest.raises(ValueError, match="mask must have shape"):
        q.epsilon_exact_batch(CUBE_POINTS[None], CUBE_NORMALS[None], np.ones((1, 5), bool))
    with pytest.raises(ValueError, match="friction"):
        q.QualityConfig(friction=-1.0)
    with pytest.raises(ValueError, match="n must be"):
        q.wrench_directions(0)


def test_wrench_directions_are_unit_spread_and_fixed():
    u = q.wrench_directions(256, seed=3)
    assert u.shape == (256, 6) and u.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1.0, atol=1e-6)
    np.testing.assert_array_equal(u, q.wrench_directions(256, seed=3))
    g = u @ u.T - 2 * np.eye(256)
    assert g.max() < 0.9  # no two directions within ~25 degrees


# ------------------------------------------------------------- independent LP cross-check
def _ray_lp(w, a):
    """max t s.t. t a in conv(w): variables (lambda (m,), t); the boundary along a."""
    m = len(w)
    c = np.zeros(m + 1)
    c[-1] = -1.0
    a_eq = np.zeros((7, m + 1))
    a_eq[:6, :m] = w.T
    a_eq[:6, -1] = -a
    a_eq[6, :m] = 1.0
    b_eq = np.zeros(7)
    b_eq[6] = 1.0
    res = linprog(c, A_eq=a_eq, b_eq=b_eq, bounds=[(0, None)] * m + [(None, None)],
                  method="highs", options=LP_OPTIONS)
    assert res.status == 0, res.message
    return -res.fun


def _interior_lp(w):
    """max s s.t. sum lambda_k w_k = 0, sum lambda = 1, lambda_k >= s."""
    m = len(w)
    c = np.zeros(m + 1)
    c[-1] = -1.0
    a_eq = np.zeros((7, m + 1))
    a_eq[:6, :m] = w.T
    a_eq[6, :m] = 1.0
    b_eq = np.zeros(7)
    b_eq[6] = 1.0
    a_ub = np.zeros((m, m + 1))
    a_ub[:, :m] = -np.eye(m)
    a_ub[:, -1] = 1.0
    res = linprog(c, A_ub=a_ub, b_ub=np.zeros(m), A_eq=a_eq, b_eq=b_eq,
                  bounds=[(0, None)] * m + [(None, None)], method="highs", options=LP_OPTIONS)
    if res.status == 2:  # infeasible: the origin is outside conv(w)
        return -np.inf
    assert res.status == 0, res.message
    return -res.fun


def test_qhull_epsilon_matches_linear_programs():
    r"""1,000 random contact sets (2-4 contacts): Qhull epsilon against linear programs.

    Formulation.  With K = conv(W) and the origin inside, the inradius around the origin is
    r = min over unit u of rho(u), where rho(u) = max{t : t u in K} is the distance to the
    boundary along u (every boundary point is rho(u) u).  rho(u) is a linear program in the
    wrench weights (``_ray_lp``), independent of Qhull.  For the nearest Qhull facet (unit
    normal a, distance eps) the foot of the perpendicular eps a satisfies every facet
    inequality (a_j . eps a <= eps <= -b_j), so it lies in K on its boundary: rho(a) = eps
    exactly.  So we check

    1. force closure: Qhull's decision equals the LP's (max s with sum lambda_k w_k = 0,
       sum lambda = 1, lambda >= s: s > 0 iff the origin is in the relative interior; with
       rank 6 that is the interior) wherever the LP margin is clear of round-off;
    2. value: rho(a) from the LP equals Qhull's eps within 1e-6 (so eps is attained: the
       boundary really is at distance eps along a, and the Qhull facet is a real
       supporting plane, max_k a.w_k = eps);
    3. no nearer boundary: on every 10th set, rho(u) >= eps - 1e-6 along 10 random
       directions and 6 directions jittered around a (each LP is an upper bound of r).
    """
    pts, nrm, mask, radius = random_sets(2024, 1000)
    rng = np.random.default_rng(5)
    n_fc = 0
    for i in range(len(pts)):
        mu = 0.4 if i % 2 else float(rng.uniform(0.2, 1.0))
        p, n = pts[i][mask[i]], nrm[i][mask[i]]
        eps, fc, a = q._epsilon_with_facet(p, n, np.zeros(3), radius[i], mu, 8)
        w = q.contact_wrenches(p, n, np.zeros(3), radius[i], friction=mu, xp=np).reshape(-1, 6)
        s = _interior_lp(w)
        full_rank = np.linalg.matrix_rank(w, tol=1e-9) == 6
        lp_fc = s > 0 and full_rank
        if abs(s) > 1e-7 and eps > 1e-7 or not fc:
            assert fc == lp_fc or (not fc and s < 1e-7), (i, eps, s)
        if not fc:
            assert eps == 0.0
            continue
        n_fc += 1
        assert abs(np.max(w @ a) - eps) < 1e-6
        assert abs(_ray_lp(w, a) - eps) < 1e-6, i
        if i % 10 == 0:
            dirs = rng.standard_normal((16, 6))
            dirs[10:] = a + 0.05 * dirs[10:]
            dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
            for u in dirs:
                assert _ray_lp(w, u) >= eps - 1e-6
    assert n_fc >= 150, n_fc  # enough force-closure cases for the value check to bite


def test_separated_sets_are_outside_force_closure_and_the_batch_keeps_every_epsilon():
    """``separated`` on 1,500 random sets (2-6 contacts, some with no contact): no set it
    calls separated is in force closure by Qhull, and it finds most of those that are not
    (87 %; the batch then skips their hulls); ``epsilon_exact_batch`` gives every set the
    epsilon and verdict of its own ``epsilon_exact``, bit for bit."""
    pts, nrm, mask, radius = random_sets(77, 1500, 2, 6)
    mask[::50] = False  # a few sets without contacts
    r = 0.06
    sep = q.separated(pts, nrm, mask, np.zeros(3), r)
    one = [q._epsilon_with_facet(pts[i][mask[i]], nrm[i][mask[i]], np.zeros(3), r, 0.4, 8)
           for i in range(len(pts))]
    eps = np.array([e for e, _, _ in one])
    fc = np.array([f for _, f, _ in one])
    assert 300 < fc.sum() < 1200
    assert not np.any(sep & fc)
    assert sep[~fc].mean() > 0.8, sep[~fc].mean()
    assert sep[::50].all()
    got_eps, got_fc = q.epsilon_exact_batch(pts, nrm, mask, np.zeros(3), r)
    np.testing.assert_array_equal(got_fc, fc)
    np.testing.assert_array_equal(got_eps, eps)


# ------------------------------------------------------------------- estimate vs exact
def _agreement(est, exact):
    decided = (est > 0) == (exact > 0)
    rho = spearmanr(np.maximum(est, 0.0), exact).statistic
    return float(decided.mean()), float(rho)


def test_estimate_is_upper_bound_and_agrees_on_synthetic_sets(estimate_batch):
    pts, nrm, mask, radius = random_sets(11, 300, 2, 6)
    exact = np.array([q.epsilon_exact(pts[i][mask[i]], nrm[i][mask[i]], np.zeros(3),
                                      radius[i])[0] for i in range(len(pts))])
    est = np.asarray(estimate_batch(pts.astype(np.float32), nrm.astype(np.float32), mask,
                                    radius.astype(np.float32)))
    fc = exact > 0
    assert np.all(est[fc] >= exact[fc] - 1e-5)  # upper bound (float32 slack)
    agree, rho = _agreement(est, exact)
    assert agree >= 0.95, agree
    assert rho >= 0.9, rho


def test_estimate_is_jittable_vmappable_and_differentiable(directions):
    pts, nrm, mask, radius = random_sets(12, 4, 4, 4)
    f = jax.jit(jax.vmap(lambda p, n, m: _refined_estimate(p, n, m, jnp.zeros(3), 0.06,
                                                            directions)))
    out = f(jnp.asarray(pts, jnp.float32), jnp.asarray(nrm, jnp.float32), jnp.asarray(mask))
    assert out.shape == (4,)
    g = jax.jit(jax.grad(lambda p: _refined_estimate(p, nrm[0], mask[0], jnp.zeros(3), 0.06,
                                                      directions)))
    g = g(jnp.asarray(pts[0], jnp.float32))
    assert g.shape == (4, 3) and bool(jnp.all(jnp.isfinite(g)))
    none = f(jnp.asarray(pts[:1], jnp.float32), jnp.asarray(nrm[:1], jnp.float32),
             jnp.zeros((1, 4), bool))
    assert float(none[0]) == -np.inf


# ---------------------------------------------------------------------- hand contacts
def _sphere_field(radius=0.05, spacing=0.004):
    from genusgrasp.objects import make_field

    ax = np.arange(-0.08, 0.08 + 1e-9, spacing)
    g = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1)
    values = np.linalg.norm(g, axis=-1) - radius
    return make_field(values, [ax[0]] * 3, spacing)


needs_objects = pytest.mark.skipif(importlib.util.find_spec("genusgrasp.objects") is None,
                                   reason="genusgrasp.objects not available")


@needs_objects
def test_hand_contacts_on_sphere_field():
    from typing import NamedTuple

    class Frames(NamedTuple):
        pad_pos: jax.Array

    field = _sphere_field()
    dirs = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.6, 0.8, 0], [0, 0, -1]], float)
    dist = np.array([0.0015, -0.0001, 0.01, -0.003, 0.0])  # in, in, out, too deep, in
    frames = Frames(pad_pos=jnp.asarray(dirs * (0.05 + dist)[:, None], jnp.float32))
    c = jax.jit(q.hand_contacts, static_argnums=2)(field, frames, 0.002)
    np.testing.assert_array_equal(np.asarray(c.mask), [True, True, False, False, True])
    m = np.asarray(c.mask)
    np.testing.assert_allclose(np.asarray(c.points)[m], dirs[m] * 0.05, atol=3e-4)
    np.testing.assert_allclose(np.asarray(c.normals)[m], -dirs[m], atol=6e-2)  # trilinear, 4 mm
    batched = jax.jit(jax.vmap(q.hand_contacts, in_axes=(None, 0)))(
        field, Frames(pad_pos=jnp.stack([frames.pad_pos] * 3)))
    assert batched.mask.shape == (3, 5)


# ---------------------------------------------- acceptance: random near-surface hand states
def _hand_modules_ready():
    try:
        from genusgrasp import hands, objects
    except Exception:  # noqa: BLE001 - sibling modules may be missing or mid-edit
        return False
    return all(hasattr(hands, n) for n in ("load_hand", "make_kinematics")) and hasattr(
        objects, "load_object")


def _rotation_taking_z_to(v, roll):
    """(3, 3) rotation matrix mapping +z to the unit vector v, then rolled about v."""
    from scipy.spatial.transform import Rotation

    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, v)
    s, c = np.linalg.norm(axis), float(np.dot(z, v))
    rv = axis / s * np.arctan2(s, c) if s > 1e-9 else (np.array([np.pi, 0, 0]) if c < 0 else z * 0)
    return Rotation.from_rotvec(v * roll) * Rotation.from_rotvec(rv)


def _hand_contact_sets(hand_name, obj, n, seed, reach=0.015, standoff=0.06, closed=0.0):
    """Contact sets of random near-surface states: palm facing a random surface point."""
    from genusgrasp import hands

    hand = hands.load_hand(hand_name)
    fk = hands.batched_kinematics(hand)
    lay = hand.layout
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(obj.surface_points), n)
    poses = np.zeros((n, lay.size))
    for k, i in enumerate(idx):
        inward = -obj.surface_normals[i]
        rot = _rotation_taking_z_to(inward, rng.uniform(0, 2 * np.pi))
        gap = rng.uniform(0.0, standoff)
        poses[k, lay.translation] = obj.surface_points[i] - inward * gap
        poses[k, lay.rotation] = rot.as_rotvec()
        low = hand.dof_lower + closed * (hand.dof_upper - hand.dof_lower)
        poses[k, lay.dofs] = rng.uniform(low, hand.dof_upper)
    frames = fk(jnp.asarray(poses, jnp.float32))
    contacts = jax.jit(jax.vmap(q.hand_contacts, in_axes=(None, 0, None)))(obj.field, frames,
                                                                            reach)
    return (np.asarray(contacts.points, np.float64), np.asarray(contacts.normals, np.float64),
            np.asarray(contacts.mask))


@pytest.mark.skipif(not _hand_modules_ready(), reason="hands/objects modules not available")
def test_estimate_agrees_with_exact_on_hand_states(directions):
    """300 contact sets from random near-surface Barrett and five-finger states.

    Uniform states rarely touch, so the states are biased towards contact: the palm faces a
    random surface sample of the mug from a stand-off of 0-5 cm, joints uniform in the upper
    half of their range (closing), and pads within 5 cm of the surface count, projected onto
    it by ``hand_contacts`` (about half of the sets are then in force closure).  Decision
    agreement and the Spearman correlation use the estimate clipped at 0 (negative = "no
    force closure", the exact measure's 0).
    """
    from genusgrasp import objects

    obj = objects.load_object("mug")
    com, big_r = obj.center_of_mass, float(obj.max_radius)
    exact, est = [], []
    for seed, name in enumerate(("barrett", "five_finger")):
        pts, nrm, mask = _hand_contact_sets(name, obj, 150, seed, reach=0.05, standoff=0.05,
                                            closed=0.5)
        e, _ = q.epsilon_exact_batch(pts, nrm, mask, com, big_r)
        f = jax.jit(jax.vmap(lambda p, n, m: _refined_estimate(p, n, m, com, big_r,
                                                                directions)))
        exact.append(e)
        est.append(np.asarray(f(jnp.asarray(pts, jnp.float32), jnp.asarray(nrm, jnp.float32),
                                mask)))
    exact, est = np.concatenate(exact), np.concatenate(est)
    n_fc = int((exact > 0).sum())
    assert n_fc >= 60, f"only {n_fc} force-closure cases; bias the sampling more"
    agree, rho = _agreement(est, exact)
    assert agree >= 0.95, agree
    assert rho >= 0.9, rho
