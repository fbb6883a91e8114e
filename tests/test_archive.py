"""The stable-grasp archive: duplicates against a brute-force reference, candidate selection."""

from __future__ import annotations

import numpy as np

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
