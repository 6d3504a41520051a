"""The plain NumPy / SciPy re-implementation (studies/baselines.py) as an oracle for quadjax.

Both run the paper scenario with noise on, on the same noise samples: quadjax draws them from a
key as ``noise_std`` times 32-bit standard normals, and the baselines get that array.
"""

import dataclasses

import jax
import numpy as np
import pytest

from quadjax.simulation import loop as cl
from studies import baselines

from .helpers import config

KEYS = (0, 1, 2)


def jax_noise(scenario, spec, seed):
    shape = (spec.n_samples, 4)
    normals = jax.random.normal(jax.random.key(seed), shape, np.float32)
    return float(scenario.noise_std) * np.asarray(normals, np.float64)


def quadjax_final_X(scenario, spec, seed):
    return np.asarray(cl.simulate_jit(scenario, jax.random.key(seed), spec).final_state.X)


@pytest.fixture(scope="module")
def params():
    return baselines.paper_params()


@pytest.fixture(scope="module")
def loop_2s():
    """Paper scenario over 2 s: scenario, spec, noise (3, n_samples, 4), quadjax's final X."""
    cfg = config("sim.t_final=2.0", "metrics.transient=1.0")
    scenario, spec = cfg.params(), cfg.spec()
    noise = np.stack([jax_noise(scenario, spec, seed) for seed in KEYS])
    final = np.stack([quadjax_final_X(scenario, spec, seed) for seed in KEYS])
    return scenario, spec, noise, final


@pytest.fixture(scope="module")
def scipy_2s(params, loop_2s):
    """SciPy (DOP853, rtol 1e-10, atol 1e-12) final X of the first trajectory."""
    _, spec, noise, _ = loop_2s
    return baselines.simulate_scipy(params, noise[0], spec.t_final, spec.rate_hz, 1e-10, 1e-12)


def test_paper_params_are_the_paper_scenario(params):
    assert params.model.m == params.plant.m == 0.56
    assert params.lambda_xi == (8.0, 12.0, 6.0) and params.lambda_psi == 2.0
    assert np.allclose(params.position, [2.0, 2.0, 3.0]) and params.yaw == pytest.approx(np.pi / 4)


def test_noise_samples_are_seeded_normal():
    a = baselines.noise_samples(3, 8, 1001, 0.2)
    assert a.shape == (8, 1001, 4)
    assert np.array_equal(a, baselines.noise_samples(3, 8, 1001, 0.2))
    assert abs(a.std() - 0.2) < 0.005 and abs(a.mean()) < 0.005


def test_numpy_rk4_matches_quadjax_over_uniformly_stepped_periods(params):
    """Same method, steps and noise: equal to round-off (observed ~2e-16).

    The horizon stops at 0.12 s: from there on quadjax's step grid is not uniform (see below).
    """
    cfg = config("sim.t_final=0.12", "metrics.transient=0.05")
    scenario, spec = cfg.params(), cfg.spec()
    noise = np.stack([jax_noise(scenario, spec, seed) for seed in KEYS])
    expected = np.stack([quadjax_final_X(scenario, spec, seed) for seed in KEYS])
    got = baselines.simulate_numpy_rk4(params, noise, spec.dt, spec.t_final, spec.rate_hz)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)


def test_numpy_rk4_matches_quadjax_over_2s(params, loop_2s):
    """The brief's oracle: 3 trajectories, 2 s, noise on, RK4 at dt = 0.005."""
    _, spec, noise, expected = loop_2s
    got = baselines.simulate_numpy_rk4(params, noise, spec.dt, spec.t_final, spec.rate_hz)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9)


def test_scipy_matches_quadjax_within_rk4_error(loop_2s, scipy_2s):
    """quadjax's RK4 at dt = 0.005 is within its truncation error (observed 1.1e-3 on vy)."""
    np.testing.assert_allclose(loop_2s[3][0], scipy_2s, rtol=0, atol=2.5e-3)


def test_scipy_matches_quadjax_at_small_step(loop_2s, scipy_2s):
    """With dt = 0.0005 the RK4 error drops by ~1e4 (observed 2.7e-7)."""
    scenario, spec, _, _ = loop_2s
    fine = quadjax_final_X(scenario, dataclasses.replace(spec, dt=0.0005), KEYS[0])
    np.testing.assert_allclose(fine, scipy_2s, rtol=0, atol=2e-6)


def test_scipy_methods_agree(params, loop_2s):
    """RK45 and DOP853 at tight tolerances give the same trajectory (0.3 s)."""
    noise = loop_2s[2][1]
    a, b = (
        baselines.simulate_scipy(params, noise, 0.3, 100.0, 1e-10, 1e-12, method)
        for method in ("RK45", "DOP853")
    )
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-8)
