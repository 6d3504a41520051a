"""Importing quadjax changes nothing global; configure() is the one explicit set-up."""

import json
import os
import subprocess
import sys

import numpy as np

from .conftest import SUITE_XLA_FLAGS


def python(code: str, **env_vars) -> str:
    """Run ``code`` in a fresh interpreter (JAX not started) and return its last line."""
    env = {k: v for k, v in os.environ.items() if k not in ("QUADJAX_CPU_DEVICES", "XLA_FLAGS")}
    env.pop("EQX_ON_ERROR", None)
    env.update(env_vars)
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.strip().splitlines()[-1]


SNAPSHOT = (
    "import os, jax; "
    "snap = lambda: {'env': dict(os.environ), 'x64': jax.config.jax_enable_x64, "
    "'cpus': jax.config.jax_num_cpu_devices, 'cache': jax.config.jax_compilation_cache_dir, "
    "'promotion': jax.config.jax_numpy_rank_promotion}; "
)


def test_import_leaves_jax_config_and_environment_as_they_were():
    code = SNAPSHOT + (
        "before = snap(); import quadjax, quadjax.cli, quadjax.api; after = snap(); "
        "import json; print(json.dumps([before == after, after['x64'], len(jax.devices())]))"
    )
    unchanged, x64, devices = json.loads(python(code))
    assert unchanged
    assert x64 is False and devices == 1  # JAX's own defaults


def test_configure_gives_64_bit_and_one_device_per_core():
    code = (
        "import jax, quadjax, jax.numpy as jnp; quadjax.configure(); "
        "print(jnp.zeros(1).dtype, len(jax.devices()))"
    )
    dtype, devices = python(code).split()
    assert dtype == "float64" and int(devices) == len(os.sched_getaffinity(0))


def test_configure_chooses_the_device_count_and_respects_xla_flags():
    code = "import jax, quadjax; quadjax.configure(cpu_devices=3); print(len(jax.devices()))"
    assert python(code) == "3"
    forced = python(code, XLA_FLAGS="--xla_force_host_platform_device_count=5")
    assert forced == "5"


def test_configure_after_jax_started_says_it_is_too_late():
    code = (
        "import jax, jax.numpy as jnp, quadjax; jnp.zeros(1).block_until_ready()\n"
        "try:\n    quadjax.configure(cpu_devices=3)\n"
        "except quadjax.ConfigureError as error:\n    print('refused:', error)\n"
    )
    line = python(code)
    assert line.startswith("refused: quadjax.configure: JAX has already started with 1 CPU")
    assert "before any JAX computation" in line
    # Asking for what JAX already has is fine, and switches precision.
    code = (
        "import jax, jax.numpy as jnp, quadjax; jnp.zeros(1).block_until_ready(); "
        "quadjax.configure(cpu_devices=1); print(jnp.zeros(1).dtype)"
    )
    assert python(code) == "float64"


def test_command_line_set_up_reads_the_environment(tmp_path):
    code = (
        "import jax; from quadjax.runtime import configure_from_environment; "
        "configure_from_environment(); print(len(jax.devices()), jax.config.jax_enable_x64)"
    )
    assert python(code, QUADJAX_CPU_DEVICES="3", QUADJAX_CACHE_DIR=str(tmp_path)) == "3 True"
    assert python(code, QUADJAX_X64="0", QUADJAX_CACHE_DIR=str(tmp_path)).endswith("False")


def test_the_suites_xla_option_moves_results_by_rounding_only():
    """The suite compiles with XLA options of its own (tests/conftest.py); users run XLA's defaults.

    The paper's closed loop, with noise, under both: its trajectory agrees to rounding.
    """
    code = (
        "import json, numpy as np, quadjax; quadjax.configure(cpu_devices=1); "
        "ds = quadjax.run(None, ['sim.t_final=2.0', 'metrics.transient=1.0']); "
        "print(json.dumps(np.asarray(ds['X'].values).ravel().tolist()))"
    )
    default = np.array(json.loads(python(code)))
    suite = np.array(json.loads(python(code, XLA_FLAGS=" ".join(SUITE_XLA_FLAGS))))
    assert default.shape == suite.shape and np.all(np.isfinite(default))
    np.testing.assert_allclose(suite, default, rtol=1e-9, atol=1e-12)
