"""JAX settings of genusgrasp that JAX takes from its config only, not the environment.

Every genusgrasp module that computes with JAX imports this one (directly, or through
``geometry``) before its first computation; the settings then hold for the process.

* **Inline CPU execution** (``jax_cpu_enable_async_dispatch = False``). JAX's CPU client
  runs each computation on a worker thread by default, and the caller waits for it. On our
  2-core machines every call then pays a cross-core wake-up of 60-80 us: most of a
  nearest-grasp query, which takes 100 us over 1,000 grasps that way and 35 us inline.
  Large batched calls are neither faster nor slower inline (the collision test's rate, a
  swarm step and a small plan's time agree within the machines' noise; the per-particle
  loop is 10-15 % faster). JAX reads the setting when it starts its CPU backend, so it
  holds unless JAX computed something before genusgrasp was imported.
  ``GENUSGRASP_XLA_DEFAULTS=0`` keeps JAX's default, as it does for the XLA flags set in
  ``genusgrasp/__init__.py``.
"""

from __future__ import annotations

import os

import jax

if os.environ.get("GENUSGRASP_XLA_DEFAULTS", "1") != "0":
    jax.config.update("jax_cpu_enable_async_dispatch", False)
