"""Shared test helpers."""

import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np

import quadjax
from quadjax.simulation import loop as cl

STATE_SCALES = np.array([3, 3, 3, 2, 2, 2, 0.6, 0.6, 3, 1.5, 1.5, 1.5])


def random_states(seed: int, n: int, scale=STATE_SCALES):
    """States with |phi|, |theta| < 0.6 rad and moderate rates (inside Phi's domain)."""
    rng = np.random.default_rng(seed)
    return jnp.asarray(rng.uniform(-1, 1, size=(n, 12)) * scale)


def random_inputs(seed: int, n: int):
    rng = np.random.default_rng(seed)
    u = rng.uniform(-0.05, 0.05, size=(n, 4))
    u[:, 0] = rng.uniform(2.0, 9.0, size=n)
    return jnp.asarray(u)


def subprocess_env(**env_vars) -> dict:
    """The test process's environment for a child process, less any forced CPU device count
    in ``XLA_FLAGS`` (so that ``QUADJAX_CPU_DEVICES`` decides); the suite's other XLA options
    stay, so that the child compiles the programs the parent does."""
    env = dict(os.environ)
    flags = [f for f in env.get("XLA_FLAGS", "").split() if "force_host_platform" not in f]
    env["XLA_FLAGS"] = " ".join(flags)
    env.update(env_vars)
    return env


def config(*overrides: str):
    """The paper's scenario with ``dotted.key=value`` overrides."""
    return quadjax.load_scenario(None, list(overrides))


def run(cfg, seed=0, save=False, **spec_changes):
    spec = dataclasses.replace(cfg.spec(save_trajectory=save), **spec_changes)
    return cl.simulate_jit(cfg.params(), jax.random.key(seed), spec)


def assert_same_dataset(a, b):
    """Two result datasets hold the same variables with bit-identical values."""
    assert set(a.data_vars) == set(b.data_vars)
    for name in a.data_vars:
        assert np.array_equal(a[name].values, b[name].values, equal_nan=True), name


def assert_equal_to_rounding(a, b, rtol=1e-11):
    """Two result datasets of different batch layouts (chunk size, sub-batch, device count).

    Floating-point values agree to rounding, everything else exactly: the batch a trajectory
    is computed in shapes the compiled vector loops and their fused multiply-adds, hence the
    last bits (differences seen: 6e-14 relative).
    """
    assert set(a.data_vars) == set(b.data_vars)
    for name in a.data_vars:
        x, y = a[name].values, b[name].values
        if np.issubdtype(x.dtype, np.floating):
            np.testing.assert_allclose(x, y, rtol=rtol, atol=1e-300, equal_nan=True, err_msg=name)
        else:
            assert np.array_equal(x, y), name


def tree_allclose(a, b, rtol=1e-10, atol=1e-12):
    leaves_a, leaves_b = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(leaves_a) == len(leaves_b) and all(
        np.allclose(x, y, rtol=rtol, atol=atol, equal_nan=True) for x, y in zip(leaves_a, leaves_b)
    )
