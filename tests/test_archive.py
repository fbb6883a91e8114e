"""The stable-grasp archive: duplicates against a brute-force reference, candidate selection."""

from __future__ import annotations

import numpy as np
import pytest

from genusgrasp import archive


def _reference_duplicate(layout, archived, pose, thresholds):
    """Brute-force pose comparison with scipy rotations (the archive's reference)."""
    from scipy.spatial.transform import Rotation

    t, r, q = thresholds
    for j, a in enumerate(archived):
        dt = np.linalg.norm(a[layout.translation] - pose[layout.translation])
        da = (Rotation.from_rotvec(a[layout.rotation]).inv()
              * Rotation.from_rotvec(pose[layout.rotation])).magnitude()
        dq = np.abs(a[layout.dofs] - pose[layout.dofs]).max()
        if dt < t and da < r and dq < q:
            return j
    return -1


def test_archive_duplicates_match_brute_force(barrett):
    lay = barrett.layout
    rng = np.random.default_rng(0)
    base = rng.normal(size=(40, lay.size)) * np.asarray([0.01] * 3 + [0.0] * (lay.size - 3))
    base[:, lay.rotation] = rng.normal(size=(40, 3)) * 0.1
    arch = archive.StableArchive(lay)
    for p in base[:20]:
        arch.add(p, 0.1, None, None, None)
    # near copies (1 mm, 2 deg, 0.02 rad) of archived poses, and fresh random poses
    near = base[:20] + np.concatenate([rng.normal(size=(20, 3)) * 5e-4,
                                       rng.normal(size=(20, 3)) * 0.02,
                                       rng.normal(size=(20, 4)) * 0.01], axis=1)
    queries = np.concatenate([near, base[20:]])
    got = arch.duplicates(queries)
    ref = [_reference_duplicate(lay, arch.poses, q, arch.thresholds) for q in queries]
    np.testing.assert_array_equal(got, ref)
    assert (got[:20] >= 0).mean() > 0.5 and (got[20:] == -1).any()


def test_select_candidates_keeps_one_per_grasp_lowest_energy_first(barrett):
    lay = barrett.layout
    p0 = np.zeros(lay.size)
    p1 = p0.copy()
    p1[0] = 0.001  # 1 mm away: the same grasp as p0
    p2 = p0.copy()
    p2[0] = 0.02  # 2 cm away: another grasp
    p3 = p0.copy()
    p3[lay.dofs.start] = 0.3  # another finger posture
    poses = np.stack([p0, p1, p2, p3])
    arch = archive.StableArchive(lay)
    sel = archive.select_candidates(poses, np.array([5.0, 4.0, 6.0, np.inf]), arch, 10)
    assert list(sel) == [1, 2]  # p1 beats its twin p0; p3 has no finite energy
    assert list(archive.select_candidates(poses, np.array([5.0, 4.0, 6.0, 7.0]), arch, 1)) == [1]
    arch.add(p2, 0.05, None, None, None, energy=3.0)
    sel = archive.select_candidates(poses, np.array([5.0, 4.0, 6.0, 7.0]), arch, 10)
    assert list(sel) == [1, 3]  # p2 is archived with a lower energy
    sel = archive.select_candidates(poses, np.array([5.0, 4.0, 2.0, 7.0]), arch, 10)
    assert list(sel) == [2, 1, 3]  # ... unless it now comes with a lower one


def _reference_selection(layout, poses, energies, limit, thresholds):
    """Greedy leader clustering in energy order: each pose against every pose chosen
    before it (scipy rotations)."""
    from scipy.spatial.transform import Rotation

    t, r, q = thresholds
    order = [i for i in np.argsort(energies, kind="stable") if np.isfinite(energies[i])]
    chosen: list[int] = []
    for i in order:
        if chosen:
            c, p = poses[chosen], poses[i]
            dt = np.linalg.norm(c[:, layout.translation] - p[layout.translation], axis=1)
            da = (Rotation.from_rotvec(c[:, layout.rotation]).inv()
                  * Rotation.from_rotvec(p[layout.rotation])).magnitude()
            dq = np.abs(c[:, layout.dofs] - p[layout.dofs]).max(axis=1)
            if np.any((dt < t) & (da < r) & (dq < q)):
                continue
        chosen.append(int(i))
        if len(chosen) >= limit:
            break
    return chosen


def test_select_candidates_equals_brute_force_greedy(barrett):
    """The k-d tree selection chooses exactly what the all-pairs greedy does, on a
    swarm-like set: 1,500 poses in 60 tight clusters (many within every threshold of each
    other, many near only one threshold) and some scattered ones."""
    lay = barrett.layout
    rng = np.random.default_rng(3)
    centres = rng.normal(size=(60, lay.size)) * 0.02
    centres[:, lay.rotation] = rng.normal(size=(60, 3))
    pick = rng.integers(0, 60, 1500)
    scale = np.concatenate([[0.003] * 3, [0.05] * 3, [0.03] * (lay.size - 6)])
    poses = centres[pick] + rng.normal(size=(1500, lay.size)) * scale
    poses[:100] = rng.normal(size=(100, lay.size)) * 0.05
    energies = rng.normal(size=1500)
    energies[rng.integers(0, 1500, 20)] = np.inf
    arch = archive.StableArchive(lay)
    for limit in (40, 2000):
        got = archive.select_candidates(poses, energies, arch, limit)
        ref = _reference_selection(lay, poses, energies, limit, arch.thresholds)
        assert list(got) == ref
    assert 100 < len(ref) < 1400  # the clusters collapse, but not to one grasp each


def _contacts(groups):
    """One contact set of (finger, inward normal) pairs -> (mask, normals, fingers)."""
    normals = np.asarray([n for _, n in groups], float)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return (np.ones((1, len(groups)), bool), normals[None],
            np.asarray([[f for f, _ in groups]]))


def test_grip_rule_rejects_a_hook_and_passes_a_wrap():
    up, down = [0, 0, 1.0], [0, 0, -1.0]
    wrap = [(k, [np.cos(a), np.sin(a), 0.0]) for k, a in enumerate(2 * np.pi * np.arange(3) / 3)]
    cases = {
        "hook: two fingers pulling from one side": ([(0, up), (1, up), (1, up)], False),
        "wrap of a cylinder: three fingers around it": (wrap, True),
        "pinch: two opposing fingers": ([(0, up), (1, down)], True),
        "one finger against the palm": ([(0, up), (-1, down)], False),
        "two fingers at 90 degrees": ([(0, up), (1, [1.0, 0, 0])], False),
        "two fingers and the opposing palm": ([(0, up), (1, up), (-1, down)], True),
    }
    for name, (groups, expected) in cases.items():
        assert archive.grip_rule(*_contacts(groups))[0] == expected, name
    mask, normals, fingers = _contacts([(0, up), (1, down)])
    mask[0, 1] = False  # a masked contact does not count
    assert not archive.grip_rule(mask, normals, fingers)[0]


def test_grip_rule_on_the_real_ring_wrap(barrett, ring, ring_grasp):
    """The Barrett fingers closed around the ring's tube: their real contacts pass."""
    import jax
    import jax.numpy as jnp

    from genusgrasp.collision import make_collision
    from genusgrasp.objects import object_arrays
    from genusgrasp.quality import QualityConfig

    qc = QualityConfig()
    find = jax.jit(make_collision(barrett).contacts, static_argnums=(2, 3, 4))
    con = find(object_arrays(ring), jnp.asarray(ring_grasp, jnp.float32),
               qc.contact_threshold, qc.contacts_per_primitive, qc.max_contacts)
    mask, geom = np.asarray(con.mask), np.asarray(con.geom)
    fingers = barrett.primitives.finger[geom]
    assert len(set(fingers[mask]) - {-1}) >= 2
    assert archive.grip_rule(mask[None], np.asarray(con.normals)[None], fingers[None])[0]


def _archived(barrett, n, seed=0):
    """``n`` poses of the Barrett hand spread around its rest pose, archived best-first."""
    from genusgrasp.hands import rest_pose

    rng = np.random.default_rng(seed)
    lay = barrett.layout
    base = np.asarray(rest_pose(barrett), np.float64)
    store = archive.StableArchive(lay)
    for k in range(n):
        p = base.copy()
        p[lay.translation] += [0.05 * k, 0.0, 0.0]
        p[lay.rotation] = rng.normal(0, 0.5, 3)
        p[lay.dofs] = np.clip(p[lay.dofs] + rng.normal(0, 0.3, len(barrett.dof_lower)),
                              barrett.dof_lower + 0.2, barrett.dof_upper - 0.2)
        store.add(p, 0.1 * (n - k), np.zeros((2, 3)), np.zeros((2, 3)), np.ones(2, bool))
    return store


def test_perturb_grasps_is_seeded_opens_the_fingers_and_stays_in_bounds(barrett):
    from scipy.spatial.transform import Rotation

    lay, closing = barrett.layout, np.asarray(barrett.closing)
    poses = np.repeat(_archived(barrett, 1).arrays(2, lay.size)[0], 4000, axis=0)
    kw = dict(translation=0.005, rotation=0.08, dofs=0.05, opening=0.15, closing=closing,
              lower=barrett.dof_lower, upper=barrett.dof_upper)
    a = archive.perturb_grasps(lay, poses, np.random.default_rng(3), **kw)
    b = archive.perturb_grasps(lay, poses, np.random.default_rng(3), **kw)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, archive.perturb_grasps(lay, poses, np.random.default_rng(4), **kw))
    # wrist position: 5 mm per axis
    np.testing.assert_allclose((a - poses)[:, lay.translation].std(0), 0.005, rtol=0.05)
    # wrist rotation: the relative rotation's vector has 0.08 rad per component
    rel = (Rotation.from_rotvec(a[:, lay.rotation])
           * Rotation.from_rotvec(poses[:, lay.rotation]).inv()).as_rotvec()
    np.testing.assert_allclose(rel.std(0), 0.08, rtol=0.05)
    # DoFs: in bounds; the closing ones opened by 0.15 rad on average, the others not
    d = a[:, lay.dofs]
    assert np.all(d >= barrett.dof_lower) and np.all(d <= barrett.dof_upper)
    shift = (d - poses[:, lay.dofs]).mean(0)
    np.testing.assert_allclose(shift, -0.15 * closing, atol=0.005)
    # no perturbation, no opening: the same poses (the rotation through quaternions)
    zero = dict(kw, translation=0.0, rotation=0.0, dofs=0.0, opening=0.0)
    np.testing.assert_allclose(archive.perturb_grasps(lay, poses[:3], np.random.default_rng(0),
                                                      **zero), poses[:3], atol=1e-12)


def test_refined_states_cycle_through_the_archive_best_first(barrett):
    import jax.numpy as jnp

    lay = barrett.layout
    store = _archived(barrett, 3)
    best_first = store.arrays(2, lay.size)[0]
    fns = archive.ArchiveFns(check=None, contacts=None, close=None,
                             grip=lambda obj, x: x,  # auto-grasp: leave the pose as it is
                             energy=lambda obj, x, w: jnp.arange(len(x), dtype=jnp.float32))
    cfg = archive.ArchiveConfig(refine_translation=0.0, refine_rotation=0.0,
                                refine_dofs=0.0, refine_opening=0.0)
    kw = dict(config=cfg, closing=np.asarray(barrett.closing), lower=barrett.dof_lower,
              upper=barrett.dof_upper)
    for r, rows in ((0, [0, 1, 2, 0]), (1, [1, 2, 0, 1])):
        closed, e = archive.refined_states(fns, None, None, store, 4, r,
                                           np.random.default_rng(0), **kw)
        np.testing.assert_allclose(closed, best_first[rows], atol=1e-6)
        np.testing.assert_array_equal(e, [0, 1, 2, 3])
    # with perturbations: those of perturb_grasps with the same generator
    cfg = archive.ArchiveConfig()
    closed, _ = archive.refined_states(fns, None, None, store, 4, 0, np.random.default_rng(5),
                                       **dict(kw, config=cfg))
    want = archive.perturb_grasps(
        lay, best_first[[0, 1, 2, 0]], np.random.default_rng(5),
        translation=cfg.refine_translation, rotation=cfg.refine_rotation,
        dofs=cfg.refine_dofs, opening=cfg.refine_opening, closing=np.asarray(barrett.closing),
        lower=barrett.dof_lower, upper=barrett.dof_upper)
    np.testing.assert_allclose(closed, want, atol=1e-6)
    empty = archive.StableArchive(lay)
    assert archive.refined_states(fns, None, None, empty, 4, 0, np.random.default_rng(0),
                                  **kw)[0].shape == (0, lay.size)


def test_polished_states_climb_from_the_best_grasps(barrett):
    import jax.numpy as jnp

    lay = barrett.layout
    store = _archived(barrett, 3)
    best_first = store.arrays(2, lay.size)[0]
    fns = archive.ArchiveFns(check=None, contacts=None, close=None, grip=lambda obj, x: x,
                             energy=lambda obj, x, w: jnp.zeros(len(x), jnp.float32))
    zero = archive.ArchiveConfig(polish_top=2, polish_translation=0.0, polish_rotation=0.0,
                                 polish_dofs=0.0, polish_opening=0.0)
    kw = dict(closing=np.asarray(barrett.closing), lower=barrett.dof_lower,
              upper=barrett.dof_upper)
    # five neighbours of the two best grasps, three of the best, grouped; never the third
    closed, _ = archive.polished_states(fns, None, None, store, 5, np.random.default_rng(0),
                                        config=zero, **kw)
    np.testing.assert_allclose(closed, best_first[[0, 0, 0, 1, 1]], atol=1e-6)
    cfg = archive.ArchiveConfig(polish_top=2)
    closed, _ = archive.polished_states(fns, None, None, store, 5, np.random.default_rng(7),
                                        config=cfg, **kw)
    want = archive.perturb_grasps(
        lay, best_first[[0, 0, 0, 1, 1]], np.random.default_rng(7),
        translation=cfg.polish_translation, rotation=cfg.polish_rotation,
        dofs=cfg.polish_dofs, opening=cfg.polish_opening, **kw)
    np.testing.assert_allclose(closed, want, atol=1e-6)
    # the polish spreads are smaller than the refinement's
    assert cfg.polish_translation < cfg.refine_translation
    assert cfg.polish_rotation < cfg.refine_rotation and cfg.polish_dofs < cfg.refine_dofs


def _octahedron_fns(n_contacts: int = 6):
    """Fake archive functions: every pose is free and touches a 5 cm sphere at its six
    axis points (inward normals, one finger each), a force-closure grasp."""
    import jax.numpy as jnp

    from genusgrasp.collision import CollisionResult, GeomContacts

    axes = np.concatenate([np.eye(3), -np.eye(3)])
    pts, nrm = 0.05 * axes, -axes

    def check(obj, x):
        n = len(x)
        zeros = jnp.zeros(n)
        return CollisionResult(jnp.zeros(n, bool), zeros, zeros, zeros, jnp.zeros(n, bool))

    def contacts(obj, x):
        n = len(x)
        tile = lambda a: jnp.broadcast_to(jnp.asarray(a, jnp.float32), (n, *a.shape))  # noqa: E731
        return GeomContacts(tile(pts), tile(nrm), jnp.ones((n, n_contacts), bool),
                            jnp.broadcast_to(jnp.arange(n_contacts), (n, n_contacts)))

    return archive.ArchiveFns(check=check, contacts=contacts, close=None, grip=None,
                              energy=None)


def test_judging_lets_a_better_duplicate_replace_its_grasp(barrett):
    """A neighbour within the duplicate thresholds of an archived grasp, with a larger exact
    epsilon but no lower energy: :func:`collect_stable` skips it, :func:`judge_states` (the
    polish) replaces the grasp by it."""
    from types import SimpleNamespace

    from genusgrasp.quality import QualityConfig, epsilon_exact_batch

    lay = barrett.layout
    fns = _octahedron_fns()
    sphere = SimpleNamespace(center_of_mass=np.zeros(3), max_radius=0.05)
    cfg, quality = archive.ArchiveConfig(archive_candidates=4), QualityConfig()
    fingers = np.arange(6)
    eps = float(epsilon_exact_batch(
        0.05 * np.concatenate([np.eye(3), -np.eye(3)])[None],
        -np.concatenate([np.eye(3), -np.eye(3)])[None], np.ones((1, 6), bool), np.zeros(3),
        0.05, friction=quality.friction, n_edges=quality.n_edges)[0][0])
    assert eps > 0.1
    store = _archived(barrett, 2)  # epsilon 0.2 and 0.1
    j = 1
    low = store.poses[j].copy()
    store.energy[j] = 1.0
    neighbour = low.copy()
    neighbour[lay.translation] += 0.001  # a duplicate: 1 mm away
    args = (fns, None, sphere, neighbour[None], np.array([1.0]), store)
    kw = dict(fingers=fingers, config=cfg, quality=quality)
    assert archive.collect_stable(*args, **kw) == archive.Harvest(0, 0)
    assert store.epsilon[j] == 0.1 and np.allclose(store.poses[j], low)
    found = archive.judge_states(*args, **kw)
    assert found == archive.Harvest(1, 0) and len(store) == 2
    assert store.epsilon[j] == pytest.approx(eps, rel=1e-6)
    np.testing.assert_allclose(store.poses[j], neighbour.astype(np.float32), atol=1e-7)
    # a pose far from both is a new grasp; more poses than archive_candidates are refused
    far = low.copy()
    far[lay.translation] += 0.2
    assert archive.judge_states(fns, None, sphere, far[None], np.array([1.0]), store,
                                **kw) == archive.Harvest(1, 1)
    with pytest.raises(ValueError, match="at most archive_candidates"):
        archive.judge_states(fns, None, sphere, np.repeat(far[None], 5, 0), np.ones(5),
                             store, **kw)


def test_refinement_settings_are_checked():
    from genusgrasp.errors import UserError

    with pytest.raises(UserError, match="refine_rounds"):
        archive.ArchiveConfig(refine_rounds=-1)
    with pytest.raises(UserError, match="refine_translation"):
        archive.ArchiveConfig(refine_translation=float("nan"))
    with pytest.raises(UserError, match="polish_rounds"):
        archive.ArchiveConfig(polish_rounds=-1)
    with pytest.raises(UserError, match="polish_top"):
        archive.ArchiveConfig(polish_top=0)
    with pytest.raises(UserError, match="polish_rotation"):
        archive.ArchiveConfig(polish_rotation=-0.1)
