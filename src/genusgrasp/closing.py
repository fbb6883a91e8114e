"""GraspIt's approach and auto-grasp: move a hand state straight until first contact.

:func:`make_closer` builds ``close(obj, pose) -> pose`` for one hand (the object's arrays
are its argument, so it compiles once per hand): retreat, open the fingers, aim the hand
(its grasp centre, :func:`grasp_centre`, where the fingers meet) at the object, approach
along the palm normal and close each finger until it touches, every move stopped at first
contact by the collision test, then curl each finger's outer joints on until they touch
too. The planner runs it on the swarm's lowest-energy particles before they are judged
(``archive``).

Closing groups (:func:`closing_groups`): the DoFs that close one finger, moved together
towards the bounds they close to. Both are read from the hand's model by
:func:`genusgrasp.hands.load_hand` (``Hand.closing``, ``Hand.closing_groups``): a DoF
closes when it moves its pads along their outward normals (:func:`hands.closing_signs`);
Barrett: each finger's flexion DoF; five-finger: the two flexion DoFs of each finger and
of the thumb.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from genusgrasp.collision import CollisionFns, free_prefix, free_prefixes, verdicts
from genusgrasp.geometry import quat_multiply, quat_to_rotvec, rotvec_to_matrix, rotvec_to_quat
from genusgrasp.hands import Hand, body_fingers, reference_kinematics, rest_pose
from genusgrasp.objects import ObjectArrays, closest
from genusgrasp.objects import sdf as objects_sdf

__all__ = ["closing_groups", "discrete_move", "discrete_moves", "grasp_centre",
           "make_closer"]

def closing_groups(hand: Hand) -> list[np.ndarray]:
    """DoF index groups that close a finger (``Hand.closing_groups``), each moved towards
    the bounds its DoFs close to (``Hand.closing``); see the module docstring."""
    return [np.asarray(g, int) for g in hand.closing_groups]


def _closing_bounds(hand: Hand) -> tuple[np.ndarray, np.ndarray]:
    """``(open, closed)`` (n_dofs,) float32: the bound each DoF opens to and closes to."""
    lower = np.asarray(hand.dof_lower, np.float32)
    upper = np.asarray(hand.dof_upper, np.float32)
    negative = np.asarray(hand.closing) < 0
    return np.where(negative, upper, lower), np.where(negative, lower, upper)


def discrete_move(check, obj: ObjectArrays, x, target, steps: int = 24, refine: int = 4):
    """``x`` moved towards ``target`` up to first contact: the collision-free prefix of
    ``steps`` equal samples of the move (:func:`collision.free_prefix`), refined by
    ``refine`` bisection steps. ``check(obj, pose) -> CollisionResult``."""
    ts = jnp.arange(1, steps + 1, dtype=jnp.float32) / steps
    lo = free_prefix(check, obj, x, target, ts)
    hi = jnp.minimum(lo + 1.0 / steps, 1.0)

    def body(_, c):
        lo, hi = c
        mid = 0.5 * (lo + hi)
        ok = ~check(obj, x + mid * (target - x)).colliding
        return jnp.where(ok, mid, lo), jnp.where(ok, hi, mid)

    lo, _ = jax.lax.fori_loop(0, refine, body, (lo, hi))
    return x + lo * (target - x)


def discrete_moves(label, obj: ObjectArrays, x, target, steps: int = 24, refine: int = 4):
    """:func:`discrete_move` of many states at once: ``x (n, size)`` towards ``target
    (n, size)``, every state's samples labelled in one batch by ``label(obj, poses (m,
    size)) -> colliding (m,)`` (``collision.CollisionFns.label_batch``'s first output),
    then ``refine`` bisection steps of one batch each. The same poses as a vmapped
    :func:`discrete_move` whose ``check`` gives the same verdicts."""
    ts = jnp.arange(1, steps + 1, dtype=jnp.float32) / steps
    lo = free_prefixes(label, obj, x, target, jnp.broadcast_to(ts, (len(x), steps)))
    hi = jnp.minimum(lo + 1.0 / steps, 1.0)

    def body(_, c):
        lo, hi = c
        mid = 0.5 * (lo + hi)
        ok = ~label(obj, x + mid[:, None] * (target - x))
        return jnp.where(ok, mid, lo), jnp.where(ok, hi, mid)

    lo, _ = jax.lax.fori_loop(0, refine, body, (lo, hi))
    return x + lo[:, None] * (target - x)


def grasp_centre(hand: Hand, closure: float = 0.5, fingers: bool = True) -> np.ndarray:
    """``(3,)`` float32, in the hand's base frame: the point the approach brings to the
    object.

    The palm centre (the mean of the pads on the palm body, ``Hand.palm_pads``, or the
    base origin) moved within the palm plane (normal +z) to where the fingers meet: the
    centre of the box around the fingers' pad centroids at ``closure`` of the closing
    range (``hands.rest_pose``). The box's centre, not the centroids' mean, so that one
    thumb opposing several fingers pulls as hard as they do. Barrett: the palm centre
    itself (its thumb opposes its two fingers across it); five-finger: 4 cm from the palm
    pads' centre, which sits near the thumb's base, towards the fingers, between the
    proximal phalanges and the thumb. ``fingers=False``: the palm centre.
    """
    pos = reference_kinematics(hand, rest_pose(hand, closure)).pad_pos  # C MuJoCo, float64
    palm = np.asarray(hand.palm_pads, int)
    centre = pos[palm].mean(axis=0) if len(palm) else np.zeros(3)
    if fingers:
        finger = body_fingers(hand.mj_model)[np.asarray(hand.pads.body)]
        means = [pos[finger == f].mean(axis=0) for f in np.unique(finger[finger >= 0])]
        if means:
            centre[:2] = 0.5 * (np.min(means, axis=0) + np.max(means, axis=0))[:2]
    return centre.astype(np.float32)


def _aim(hand: Hand, obj: ObjectArrays, x, rot, centre):
    """Turn the hand about its grasp centre (``centre``, world frame, :func:`grasp_centre`;
    ``rot`` the wrist's rotation matrix) so that the palm normal points at the object.

    The target is the object's surface point closest to the grasp centre; the turn is the
    smallest rotation taking the palm normal (+z of the base frame) onto the direction to
    it.
    """
    lay = hand.layout
    ti = np.arange(lay.translation.start, lay.translation.stop)
    ri = np.arange(lay.rotation.start, lay.rotation.stop)
    n = rot[:, 2]
    target, _ = closest(obj.field, centre[None])
    d = target[0] - centre
    d = d / jnp.maximum(jnp.linalg.norm(d), 1e-9)
    axis = jnp.cross(n, d)
    s, c = jnp.linalg.norm(axis), jnp.dot(n, d)
    angle = jnp.arctan2(s, c)
    axis = jnp.where(s > 1e-6, axis / jnp.maximum(s, 1e-9), rot[:, 0])
    q_turn = jnp.concatenate([jnp.cos(0.5 * angle)[None], jnp.sin(0.5 * angle) * axis])
    q_new = quat_multiply(q_turn, rotvec_to_quat(x[ri], jnp))
    r_turn = rotvec_to_matrix(angle * axis)
    t_new = centre + r_turn @ (x[ti] - centre)
    return x.at[ti].set(t_new).at[ri].set(quat_to_rotvec(q_new, jnp))


def _stage_table(hand: Hand, groups, retreat_distance: float, approach: bool, aim: bool,
                 curl: bool = True):
    """The closer's stages as arrays ``(mask (k, size), value (k, size), shift (k,),
    approach (k,), aim (k,))``: set the masked DoFs to ``value``, move the wrist along the
    palm normal by ``shift`` (plus the approach's reach where ``approach``), or aim."""
    lay = hand.layout
    size, offset = lay.size, lay.dofs.start
    opened, closed = _closing_bounds(hand)
    all_closing = np.concatenate(groups) if groups else np.zeros(0, int)
    rows = []

    def stage(dofs=(), value=None, shift=0.0, to_object=False, turn=False):
        m = np.zeros(size, bool)
        v = np.zeros(size, np.float32)
        idx = np.asarray(dofs, int)
        m[idx + offset] = True
        if len(idx):
            v[idx + offset] = value[idx]
        rows.append((m, v, shift, to_object, turn))

    if approach:
        stage(shift=-retreat_distance)
        if len(all_closing):
            stage(all_closing, opened)
        if aim:
            stage(turn=True)
        stage(shift=retreat_distance, to_object=True)
    for g in groups:
        stage(g, closed)
        if curl and len(g) > 1:
            stage(g[1:], closed)
    masks, values, shifts, to_obj, turns = zip(*rows, strict=True)
    return (jnp.asarray(np.asarray(masks)), jnp.asarray(np.asarray(values)),
            jnp.asarray(np.asarray(shifts, np.float32)), jnp.asarray(np.asarray(to_obj)),
            jnp.asarray(np.asarray(turns)))


def make_closer(hand: Hand, collision_fns: CollisionFns, *, retreat_distance: float,
                steps: int = 24, approach: bool = True, aim: bool = True, curl: bool = True,
                at_fingers: bool = True, batched: bool = False):
    """``close(obj: ObjectArrays, pose (size,)) -> pose``: GraspIt-style approach and
    auto-grasp. ``batched=True``: ``close_batch(obj, poses (n, size)) -> poses``, the same
    closer for many states at once, each stage's samples of all of them labelled in one
    batch (:func:`discrete_moves`, ``collision.CollisionFns.label_batch``: a broad phase
    settles the clearly free and clearly colliding samples); it equals the vmapped
    ``close``.

    Straight moves, each stopped at first contact: ``steps`` discrete samples of
    ``collision.check`` along the move (the collision-free prefix), refined by 4
    bisection steps (:func:`discrete_move`). A Barrett finger's tip travels ~0.2 m over its
    whole flexion range, so with 24 samples a step is ~9 mm, less than a link's thickness
    (21 mm) plus an object wall; the closed pose is checked again before it is kept:

    0. retreat: the wrist back along the palm normal by ``retreat_distance`` metres, so
       the fingers have room to open;
    1. open: every closing DoF (:func:`closing_groups`) to the bound it opens to;
    2. aim (``aim=True``): turn the hand about its grasp centre (:func:`grasp_centre`;
       ``at_fingers=False``: the palm centre) towards the pose whose palm normal points at
       the object point closest to it, stopped at first contact;
    3. approach: the wrist along the palm normal (+z of the hand's base frame) by at most
       ``retreat_distance`` + the grasp centre's distance to the surface + half the
       object's max radius;
    4. close: each finger group towards the bounds it closes to, one group at a time;
    5. curl (``curl=True``, groups of several DoFs): after its group, the group's DoFs
       beyond the first (in model order, so the outer joints of the chain) alone, on
       towards their closing bounds. A group moves its DoFs in proportion and stops when
       any of its links touches; when that is a proximal phalanx, the curl lets the outer
       phalanges wrap the object, as GraspIt's autoGrasp does (a link in contact stops its
       joint, the joints beyond it go on). On the five-finger hand it doubled the grasps
       that hold (mug, valve wheel, baby teether at a small budget: 9 to 19). Barrett's
       groups have one DoF each, so its closing is unchanged.

    With ``approach=False`` only stages 4 and 5 run (GraspIt's auto-grasp from the pose as
    it is).
    The stages are one ``lax.scan`` over a table of targets, so the collision test is
    compiled twice (sampled prefix, bisection) rather than once per stage.
    """
    lay = hand.layout
    ti = np.arange(lay.translation.start, lay.translation.stop)
    ri = np.arange(lay.rotation.start, lay.rotation.stop)
    centre_local = jnp.asarray(grasp_centre(hand, fingers=at_fingers))
    do_aim = bool(aim and approach)
    table = _stage_table(hand, closing_groups(hand), float(retreat_distance), approach, do_aim,
                         curl)
    check = collision_fns.check

    def reach(obj: ObjectArrays, centre):
        """How far the approach moves beyond the retreat: the grasp centre's (world frame)
        distance to the object's surface plus half its max radius (a particle far from
        the object still reaches it; the move stops at first contact)."""
        gap = objects_sdf(obj.field, centre[None])[0]
        return jnp.maximum(gap, 0.0) + 0.5 * obj.max_radius

    def stage_target(obj: ObjectArrays, x, row):
        mask, value, shift, to_object, turn = row
        rot = rotvec_to_matrix(x[ri])
        centre = x[ti] + rot @ centre_local  # the grasp centre, world frame
        shift = shift + jnp.where(to_object, reach(obj, centre), 0.0)
        target = jnp.where(mask, value, x).at[ti].add(shift * rot[:, 2])
        if do_aim:
            target = jnp.where(turn, _aim(hand, obj, x, rot, centre), target)
        return target

    def close(obj: ObjectArrays, pose):
        def body(x, row):
            return discrete_move(check, obj, x, stage_target(obj, x, row), steps=steps), None

        x, _ = jax.lax.scan(body, jnp.asarray(pose, jnp.float32), table)
        return x

    if not batched:
        return close

    label = verdicts(collision_fns)

    def close_batch(obj: ObjectArrays, poses):
        def body(x, row):
            target = jax.vmap(stage_target, in_axes=(None, 0, None))(obj, x, row)
            return discrete_moves(label, obj, x, target, steps=steps), None

        x, _ = jax.lax.scan(body, jnp.asarray(poses, jnp.float32), table)
        return x

    return close_batch
