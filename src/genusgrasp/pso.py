"""Particle swarm optimisation over any pure energy, with every move clamped at first contact.

This is Section IV-A of the paper ("we minimize the energy function ... using particle swarm
optimization" and "we use continuous collision detection to compute the first instance of
contact"), written the optax way: :func:`make_swarm` returns a :class:`Swarm` NamedTuple of
pure ``init`` / ``step`` functions over a :class:`SwarmState` pytree, and all coefficients
live in a :class:`PSOParams` array pytree (so they could be vmapped).

The update is written for ONE particle (:func:`particle_update`) and vmapped over the swarm;
one ``step`` is one ``jax.jit`` of that vmap, and :func:`run` strings steps together in a
``lax.scan`` between host syncs. With a batched clamp (``make_swarm(clamp_batch=...)``) the
step splits the same update in three: the vmapped :func:`propose`, one clamp of all the
moves together (the collision stage then labels every particle's sub-steps in one batch,
where a broad phase can skip the clear ones), and the vmapped :func:`finish`.
:func:`run_loop` is the slow reference: the same algorithm with a Python loop over
particles, one particle evaluated and moved at a time, drawing the same random numbers
(see "Random numbers" below), so the two can be compared exactly.

Algorithm (Clerc & Kennedy 2002, constriction form)::

    v' = chi * (v + c1 r1 (pbest - x) + c2 r2 (gbest - x))      r1, r2 ~ U[0, 1)^d
    v' = clip(v', -vmax, vmax)
    x* = clip(x + v', lower, upper)                              bounds (+-inf = unbounded)
    t  = clamp(x, x*)                                            t in [0, 1], first contact
    x' = x + t (x* - x)                                          never enters the object
    v' = x' - x                                                  velocity = move actually made
    e' = energy(x'); NaN -> +inf                                  before any comparison
    pbest <- x' where e' < pbest energy;  gbest = argmin over pbest

Constants: ``chi = 0.7298`` and ``c1 = c2 = 2.05`` are Clerc and Kennedy's constriction
coefficients (phi = c1 + c2 = 4.1, chi = 2 / |2 - phi - sqrt(phi^2 - 4 phi)|), the standard
choice that makes the swarm converge without an ad hoc inertia schedule. The velocity limit
defaults to 20 % of each dimension's range (:func:`make_params`), a common setting that stops a
single step from crossing the whole search box.

Random numbers: iteration ``i`` of a run with key ``key`` uses ``k_i = fold_in(key, i)``;
particle ``j`` uses ``jax.random.split(k_i, n)[j]``, split again into ``(k_r1, k_r2)`` for
``r1`` and ``r2``. ``init`` splits its key the same way for the initial velocities,
``uniform(k_j, (d,), minval=-vmax, maxval=vmax)``. Chunking therefore never changes a run.

Velocity after a clamp: the particle's new velocity is the displacement it really made, so a
particle that hit the object does not keep pushing into it; pbest / gbest keep pulling it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from genusgrasp import _jax  # noqa: F401  (JAX settings, before any computation)
from genusgrasp.errors import UserError

__all__ = [
    "CHI",
    "C1",
    "C2",
    "PSOParams",
    "SwarmState",
    "Swarm",
    "make_params",
    "make_swarm",
    "finish",
    "particle_update",
    "propose",
    "run",
    "run_loop",
    "step_keys",
]

CHI = 0.7298  # Clerc-Kennedy constriction factor for phi = 4.1
C1 = 2.05  # cognitive (personal best) acceleration
C2 = 2.05  # social (global best) acceleration

EnergyFn = Callable[[jax.Array, Any], jax.Array]  # (x (d,), args) -> () float
ClampFn = Callable[[jax.Array, jax.Array, Any], jax.Array]  # (x0, x1 (d,), args) -> t in [0, 1]


class PSOParams(NamedTuple):
    """Dynamic swarm coefficients (arrays, so a batch of them can be vmapped).

    Attributes:
        chi: () float, constriction factor.
        c1: () float, acceleration towards the personal best.
        c2: () float, acceleration towards the global best.
        lower: (d,) float, lower bound per dimension (``-inf`` = unbounded).
        upper: (d,) float, upper bound per dimension (``+inf`` = unbounded).
        vmax: (d,) float, largest speed per dimension (finite, > 0).
        args: any pytree, passed unchanged to the energy and clamp functions (the
            problem's data: energy weights, the object's arrays), so that a swarm compiled
            once serves every problem of the same shapes.
    """

    chi: jax.Array
    c1: jax.Array
    c2: jax.Array
    lower: jax.Array
    upper: jax.Array
    vmax: jax.Array
    args: Any = None


class SwarmState(NamedTuple):
    """State of a swarm of ``n`` particles in ``d`` dimensions."""

    positions: jax.Array  # (n, d) float32
    velocities: jax.Array  # (n, d) float32
    energies: jax.Array  # (n,) float32, energy at positions (NaN already replaced by +inf)
    best_positions: jax.Array  # (n, d) float32, personal best positions
    best_energies: jax.Array  # (n,) float32, personal best energies
    global_position: jax.Array  # (d,) float32, best position found by the swarm
    global_energy: jax.Array  # () float32, its energy
    iteration: jax.Array  # () int32, number of steps taken


class Swarm(NamedTuple):
    """Pure swarm functions (optax style).

    Attributes:
        init: ``init(key, particles (n, d), params) -> SwarmState``.
        step: ``step(key, state, params) -> (SwarmState, metrics dict of () arrays)``;
            jitted, one vmap over the swarm. ``key`` is the per-iteration key (see
            :func:`step_keys`).
        scan: ``scan(key, state, params, steps, length, trajectory) -> (SwarmState,
            metrics)``: the first ``steps`` (a traced int, ``<= length``) of ``length``
            steps in one jitted ``lax.scan`` (``length`` and ``trajectory`` static; the
            metrics of the skipped steps are zeros); see :func:`run`.
        energy_fn: the energy it was built with, ``(x (d,), args) -> ()``.
        clamp_fn: the first-contact function, ``(x0 (d,), x1 (d,), args) -> t ()``.
        energy_one, clamp_one: jitted one-particle energy (NaN -> +inf) and clamp, for the
            per-particle reference :func:`run_loop`.
    """

    init: Callable[..., SwarmState]
    step: Callable[..., tuple[SwarmState, dict]]
    scan: Callable[..., tuple[SwarmState, dict]]
    energy_fn: EnergyFn
    clamp_fn: ClampFn
    energy_one: Callable[[jax.Array, Any], jax.Array]
    clamp_one: Callable[[jax.Array, jax.Array, Any], jax.Array]


def make_params(
    lower,
    upper,
    *,
    vmax=None,
    vmax_fraction: float = 0.2,
    chi: float = CHI,
    c1: float = C1,
    c2: float = C2,
    args: Any = None,
) -> PSOParams:
    """Build :class:`PSOParams`, checking the inputs.

    Args:
        lower: (d,) lower bounds, ``-inf`` allowed.
        upper: (d,) upper bounds, ``+inf`` allowed, ``upper >= lower``.
        vmax: (d,) velocity limit; default ``vmax_fraction * (upper - lower)``, which needs
            finite bounds — give ``vmax`` explicitly for unbounded dimensions.
        vmax_fraction: fraction of each bound range used as the default velocity limit.
        chi, c1, c2: constriction coefficients (defaults: Clerc-Kennedy).
        args: pytree passed to the energy and clamp functions.
    """
    lower = np.asarray(lower, dtype=np.float32).reshape(-1)
    upper = np.asarray(upper, dtype=np.float32).reshape(-1)
    if lower.shape != upper.shape:
        raise UserError(
            f"lower {lower.shape} and upper {upper.shape} must have the same shape (d,)"
        )
    if np.any(np.isnan(lower)) or np.any(np.isnan(upper)) or np.any(upper < lower):
        raise UserError("bounds must not be NaN and must satisfy upper >= lower everywhere")
    if vmax is None:
        span = upper - lower
        if not np.all(np.isfinite(span)):
            raise UserError(
                "vmax can only default to a fraction of the bound range when every bound is "
                "finite; pass vmax=(d,) array for the unbounded dimensions"
            )
        vmax = vmax_fraction * span
    vmax = np.broadcast_to(np.asarray(vmax, dtype=np.float32), lower.shape).copy()
    if not np.all(np.isfinite(vmax)) or np.any(vmax <= 0):
        raise UserError("vmax must be finite and > 0 in every dimension")
    f32 = jnp.float32
    return PSOParams(
        chi=jnp.asarray(chi, f32),
        c1=jnp.asarray(c1, f32),
        c2=jnp.asarray(c2, f32),
        lower=jnp.asarray(lower),
        upper=jnp.asarray(upper),
        vmax=jnp.asarray(vmax),
        args=args,
    )


def _finite_energy(e: jax.Array) -> jax.Array:
    """NaN -> +inf, so a NaN energy can never win a best-so-far comparison."""
    e = jnp.asarray(e, jnp.float32)
    return jnp.where(jnp.isnan(e), jnp.inf, e)


def step_keys(key: jax.Array, iteration, n: int) -> jax.Array:
    """Per-particle keys for one iteration: ``split(fold_in(key, iteration), n)`` -> (n, 2)."""
    return jax.random.split(jax.random.fold_in(key, iteration), n)


def propose(key: jax.Array, x: jax.Array, v: jax.Array, best_x: jax.Array,
            global_x: jax.Array, params: PSOParams) -> jax.Array:
    """The intended move of one particle: its target ``x* = clip(x + v', lower, upper)``
    (``(d,)``), before the first-contact clamp (arguments as :func:`particle_update`)."""
    k1, k2 = jax.random.split(key)
    r1 = jax.random.uniform(k1, x.shape, dtype=x.dtype)
    r2 = jax.random.uniform(k2, x.shape, dtype=x.dtype)
    v_new = params.chi * (v + params.c1 * r1 * (best_x - x) + params.c2 * r2 * (global_x - x))
    v_new = jnp.clip(v_new, -params.vmax, params.vmax)
    return jnp.clip(x + v_new, params.lower, params.upper)


def finish(x: jax.Array, target: jax.Array, t: jax.Array, best_x: jax.Array,
           best_e: jax.Array, params: PSOParams, energy_fn: EnergyFn):
    """Make the clamped move ``x -> x + t (x* - x)`` of one particle and update its personal
    best: ``(x', v', e', best_x', best_e', t)`` (see :func:`particle_update`)."""
    x_new, v_new, t = _move(x, target, t)
    e_new = _finite_energy(energy_fn(x_new, params.args))
    return (x_new, v_new, e_new) + _keep_best(x_new, e_new, best_x, best_e) + (t,)


def _move(x, target, t):
    """``(x', v', t)``: the clamped move of :func:`finish` (``t`` clipped, NaN -> 0)."""
    t = jnp.clip(jnp.asarray(t, x.dtype), 0.0, 1.0)
    t = jnp.where(jnp.isnan(t), 0.0, t)  # an undecidable move is not made
    x_new = x + t * (target - x)
    return x_new, x_new - x, t


def _keep_best(x_new, e_new, best_x, best_e):
    """``(best_x', best_e')``: the personal best after a move to ``x_new`` of energy
    ``e_new``."""
    better = e_new < best_e
    return jnp.where(better, x_new, best_x), jnp.where(better, e_new, best_e)


def particle_update(
    key: jax.Array,
    x: jax.Array,
    v: jax.Array,
    best_x: jax.Array,
    best_e: jax.Array,
    global_x: jax.Array,
    params: PSOParams,
    energy_fn: EnergyFn,
    clamp_fn: ClampFn,
):
    """Move one particle (the function that is vmapped over the swarm).

    Args:
        key: this particle's key for this iteration.
        x, v: (d,) position and velocity.
        best_x: (d,) personal best position; best_e: () its energy.
        global_x: (d,) swarm best position.
        params: :class:`PSOParams`.
        energy_fn, clamp_fn: see :class:`Swarm`.

    Returns:
        ``(x', v', e', best_x', best_e', t)`` — new position, velocity, energy, personal best
        and the first-contact fraction ``t`` of the intended move that was made.
    """
    target = propose(key, x, v, best_x, global_x, params)
    t = clamp_fn(x, target, params.args)
    return finish(x, target, t, best_x, best_e, params, energy_fn)


def _global_best(best_x, best_e, old_x=None, old_e=None):
    i = jnp.argmin(best_e)
    gx, ge = best_x[i], best_e[i]
    if old_x is not None:
        keep = old_e <= ge  # never let the global best get worse
        gx = jnp.where(keep, old_x, gx)
        ge = jnp.where(keep, old_e, ge)
    return gx, ge


def make_swarm(energy_fn: EnergyFn, clamp_fn: ClampFn | None = None,
               clamp_batch: Callable[[jax.Array, jax.Array, Any], jax.Array] | None = None,
               energy_batch: Callable[[jax.Array, Any], jax.Array] | None = None) -> Swarm:
    """Build the swarm's pure ``init`` / ``step`` for an energy and a first-contact clamp.

    Args:
        energy_fn: pure ``(x (d,), args) -> ()``; NaN is treated as +inf.
        clamp_fn: pure ``(x0 (d,), x1 (d,), args) -> t ()``, the largest fraction of the
            straight move ``x0 -> x1`` that stays collision-free (``collision.make_clamp``).
            ``None``: no obstacles (``t = 1``).
        clamp_batch: optional pure ``(x0 (n, d), x1 (n, d), args) -> t (n,)``, the same
            clamp for the whole swarm at once (``collision.make_batch_clamp``, which
            labels every particle's sub-steps in one batch). ``step`` then proposes every
            move (vmapped :func:`propose`), clamps them together and finishes them
            (vmapped :func:`finish`); it must equal ``vmap(clamp_fn)``, which the
            per-particle reference :func:`run_loop` keeps using.
        energy_batch: optional pure ``(x (n, d), args) -> (n,)``, the energy of the whole
            swarm at once (``energy.EnergyFns.energy_batch``, which computes the epsilon
            estimate only where a state has contacts); it must give ``vmap(energy_fn)``'s
            values (to float32 rounding). Used with ``clamp_batch``, and by ``init``.

    Returns:
        :class:`Swarm`.
    """
    if clamp_fn is None:

        def clamp_fn(x0, x1, args):
            return jnp.ones((), x0.dtype)

    def energies(x, args):  # (n, d) -> (n,)
        if energy_batch is not None:
            return energy_batch(x, args)
        return jax.vmap(lambda p: energy_fn(p, args))(x)

    def init(key: jax.Array, particles, params: PSOParams) -> SwarmState:
        """``particles``: (n, d) starting positions (clipped to the bounds)."""
        x = jnp.clip(jnp.asarray(particles, jnp.float32), params.lower, params.upper)
        if x.ndim != 2 or x.shape[1] != params.lower.shape[0]:
            raise UserError(
                f"particles must be (n, {params.lower.shape[0]}), got {tuple(x.shape)}"
            )
        keys = jax.random.split(key, x.shape[0])
        v = jax.vmap(
            lambda k: jax.random.uniform(
                k, (x.shape[1],), jnp.float32, minval=-params.vmax, maxval=params.vmax
            )
        )(keys)
        e = _finite_energy(energies(x, params.args))
        gx, ge = _global_best(x, e)
        return SwarmState(x, v, e, x, e, gx, ge, jnp.zeros((), jnp.int32))

    def _step(key, state: SwarmState, params: PSOParams):
        keys = jax.random.split(key, state.positions.shape[0])
        if clamp_batch is None:
            x, v, e, bx, be, t = jax.vmap(
                particle_update, in_axes=(0, 0, 0, 0, 0, None, None, None, None)
            )(keys, state.positions, state.velocities, state.best_positions,
              state.best_energies, state.global_position, params, energy_fn, clamp_fn)
        else:
            target = jax.vmap(propose, in_axes=(0, 0, 0, 0, None, None))(
                keys, state.positions, state.velocities, state.best_positions,
                state.global_position, params)
            t = clamp_batch(state.positions, target, params.args)
            x, v, t = jax.vmap(_move)(state.positions, target, t)
            e = _finite_energy(energies(x, params.args))
            bx, be = jax.vmap(_keep_best)(x, e, state.best_positions, state.best_energies)
        gx, ge = _global_best(bx, be, state.global_position, state.global_energy)
        new = SwarmState(x, v, e, bx, be, gx, ge, state.iteration + 1)
        finite = jnp.isfinite(e)
        metrics = {
            "global_energy": ge,
            "mean_energy": jnp.sum(jnp.where(finite, e, 0.0)) / jnp.maximum(finite.sum(), 1),
            "clamped": jnp.mean((t < 1.0).astype(jnp.float32)),
            "non_finite": jnp.sum(~finite),
        }
        return new, metrics

    step = jax.jit(_step)  # traced once, shared by the scan's body and its metric shapes

    def _scan(key, state, params, steps, length: int, trajectory: bool):
        def active(s):
            s, m = step(jax.random.fold_in(key, s.iteration), s, params)
            if trajectory:
                m = {**m, "positions": s.positions, "energies": s.energies}
            return s, m

        shapes = jax.eval_shape(active, state)[1]
        idle = {k: jnp.zeros(v.shape, v.dtype) for k, v in shapes.items()}

        def body(s, i):
            # steps past ``steps`` leave the state as it is and skip the step's work
            # (a scalar cond runs one branch), so a shorter last chunk reuses this compile
            return jax.lax.cond(i < steps, active, lambda s: (s, idle), s)

        return jax.lax.scan(body, state, jnp.arange(length))

    return Swarm(init=jax.jit(init), step=step,
                 scan=jax.jit(_scan, static_argnames=("length", "trajectory")),
                 energy_fn=energy_fn, clamp_fn=clamp_fn,
                 energy_one=jax.jit(lambda p, a: _finite_energy(energy_fn(p, a))),
                 clamp_one=jax.jit(clamp_fn))


def run(
    swarm: Swarm,
    key: jax.Array,
    state: SwarmState,
    params: PSOParams,
    iterations: int,
    *,
    chunk: int = 25,
    callback: Callable[[SwarmState, dict], None] | None = None,
    trajectory: bool = False,
) -> tuple[SwarmState, dict]:
    """Run ``iterations`` steps in ``lax.scan`` chunks of ``chunk``, syncing with the host between.

    Iteration ``i`` uses the key ``fold_in(key, i)`` (so chunking never changes the result).

    Args:
        swarm: from :func:`make_swarm`.
        key: the run's key.
        state: from ``swarm.init``.
        params: :class:`PSOParams`.
        iterations: number of steps (>= 0).
        chunk: steps per host sync (>= 1). The last chunk may be shorter; it runs the same
            compiled scan with its extra steps skipped, so ``iterations`` that ``chunk`` does
            not divide compile nothing more.
        callback: called after every chunk as ``callback(state, metrics)`` with host
            (numpy) metrics of that chunk, each ``(chunk_len,)``.
        trajectory: also pass the callback every iteration's particles, as metrics
            ``"positions"`` ``(chunk_len, n, d)`` and ``"energies"`` ``(chunk_len, n)``
            (not kept in the returned metrics).

    Returns:
        ``(final state, metrics)``: metrics are numpy arrays of shape ``(iterations,)``.
    """
    if iterations < 0 or chunk < 1:
        raise UserError(f"need iterations >= 0 and chunk >= 1, got {iterations}, {chunk}")
    collected: list[dict] = []
    done = 0
    length = min(chunk, iterations)  # one compiled scan: a shorter last chunk skips steps
    while done < iterations:
        n = min(chunk, iterations - done)
        state, metrics = swarm.scan(key, state, params, jnp.int32(n), length=length,
                                    trajectory=bool(trajectory))
        metrics = {k: np.asarray(v)[:n] for k, v in metrics.items()}
        done += n
        if callback is not None:
            callback(state, metrics)
        collected.append({k: v for k, v in metrics.items()
                          if k not in ("positions", "energies")})
    if collected:
        out = {k: np.concatenate([m[k] for m in collected]) for k in collected[0]}
    else:
        out = {}
    return state, out


def run_loop(
    swarm: Swarm,
    key: jax.Array,
    init_key: jax.Array,
    particles,
    params: PSOParams,
    iterations: int,
    *,
    state: SwarmState | None = None,
) -> SwarmState:
    """Reference PSO: a Python loop over particles, one particle evaluated and moved at a time.

    Same algorithm and random numbers as ``swarm.init(init_key, ...)`` + :func:`run`
    ``(key, ...)``, but the arithmetic is NumPy float32 on the host, the energy and clamp
    are evaluated for a single particle at a time (``swarm.energy_one``, ``swarm.clamp_one``),
    and the global best is refreshed after the whole sweep (synchronous PSO, as in ``step``).
    Slow by design: it is the check for the vectorised path and the baseline of
    ``benchmarks/pso_loop_vs_vmap.py``.

    Args:
        swarm: from :func:`make_swarm` (its energy and clamp are used).
        key: the run's key (as for :func:`run`); init_key: the key of ``init``.
        particles: (n, d) starting positions.
        params: :class:`PSOParams`.
        iterations: number of steps.
        state: optional state to continue from (then ``init_key`` and ``particles`` are
            ignored and iteration numbering continues from ``state.iteration``).

    Returns:
        :class:`SwarmState` with NumPy arrays.
    """
    f32 = np.float32

    def e_one(p):
        return swarm.energy_one(p, params.args)

    chi, c1, c2 = (f32(np.asarray(a)) for a in (params.chi, params.c1, params.c2))
    lower, upper, vmax = (np.asarray(a, f32) for a in (params.lower, params.upper, params.vmax))
    if state is None:
        x = np.clip(np.asarray(particles, f32), lower, upper)
        n, d = x.shape
        init_keys = jax.random.split(init_key, n)
        v = np.stack([
            np.asarray(jax.random.uniform(init_keys[j], (d,), jnp.float32, minval=-vmax,
                                          maxval=vmax))
            for j in range(n)
        ])
        e = np.array([f32(e_one(x[j])) for j in range(n)], f32)
        bx, be = x.copy(), e.copy()
        g = int(np.argmin(be))
        gx, ge = bx[g].copy(), f32(be[g])
        start = 0
    else:
        x, v, e, bx, be = (np.array(a, f32) for a in state[:5])
        gx, ge = np.array(state.global_position, f32), f32(state.global_energy)
        n, d = x.shape
        start = int(state.iteration)
    for it in range(start, start + iterations):
        keys = step_keys(key, it, n)
        for j in range(n):
            k1, k2 = jax.random.split(keys[j])
            r1 = np.asarray(jax.random.uniform(k1, (d,), jnp.float32))
            r2 = np.asarray(jax.random.uniform(k2, (d,), jnp.float32))
            vj = chi * (v[j] + c1 * r1 * (bx[j] - x[j]) + c2 * r2 * (gx - x[j]))
            vj = np.clip(vj, -vmax, vmax)
            target = np.clip(x[j] + vj, lower, upper)
            t = f32(np.clip(np.asarray(swarm.clamp_one(x[j], target, params.args)), 0.0, 1.0))
            if np.isnan(t):
                t = f32(0.0)
            xj = x[j] + t * (target - x[j])
            v[j] = xj - x[j]
            x[j] = xj
            e[j] = f32(e_one(xj))
            if e[j] < be[j]:
                bx[j], be[j] = xj, e[j]
        g = int(np.argmin(be))
        if be[g] < ge:
            gx, ge = bx[g].copy(), f32(be[g])
    return SwarmState(x, v, e, bx, be, gx, np.float32(ge), np.int32(start + iterations))
