"""What importing the package does to the process (genusgrasp/__init__.py)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

FLAG = "--xla_cpu_experimental_ynn_fusion_type="


def _printed_after_import(code: str, env_extra: dict, drop=("XLA_FLAGS",)) -> str:
    """The last line ``code`` prints in a fresh interpreter whose environment lacks the
    variables ``drop`` and genusgrasp's opt-out, plus ``env_extra``."""
    env = {k: v for k, v in os.environ.items()
           if k not in (*drop, "GENUSGRASP_XLA_DEFAULTS")}
    env.update(env_extra)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, timeout=120, check=True)
    return out.stdout.strip().splitlines()[-1]


def _flags_after_import(env_extra: dict) -> str:
    return _printed_after_import("import os, genusgrasp; "
                                 "print(os.environ.get('XLA_FLAGS', '<unset>'))", env_extra)


@pytest.mark.parametrize("extra,expected", [
    ({}, FLAG),
    ({"XLA_FLAGS": "--xla_cpu_use_xnnpack=false"}, "--xla_cpu_use_xnnpack=false " + FLAG),
    ({"XLA_FLAGS": "--xla_cpu_experimental_ynn_fusion_type=eltwise"},
     "--xla_cpu_experimental_ynn_fusion_type=eltwise"),
    ({"GENUSGRASP_XLA_DEFAULTS": "0"}, "<unset>"),
])
def test_xla_cpu_flags_are_set_once_and_never_over_a_users(extra, expected):
    assert _flags_after_import(extra) == expected


def _async_dispatch_after_import(module: str, env_extra: dict) -> str:
    return _printed_after_import(
        f"import {module}, jax; jax.numpy.zeros(1).block_until_ready(); "
        "print(jax.config.read('jax_cpu_enable_async_dispatch'))", env_extra, drop=())


# the query's module, and the modules that compute with JAX without importing
# genusgrasp.geometry (which every other JAX module imports) first
@pytest.mark.parametrize("module", ["genusgrasp.grasps", "genusgrasp.objects",
                                    "genusgrasp.pso", "genusgrasp.quality"])
def test_cpu_computations_run_inline(module):
    assert _async_dispatch_after_import(module, {}) == "False"


def test_cpu_dispatch_is_jaxs_default_when_the_user_opts_out():
    assert _async_dispatch_after_import("genusgrasp.grasps",
                                        {"GENUSGRASP_XLA_DEFAULTS": "0"}) == "True"
