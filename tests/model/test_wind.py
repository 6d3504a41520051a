"""Dryden gusts (disturbance.gust_*) and the yaw measurement's own noise (sensor.attitude_noise_std).

The oracles are MIL-F-8785C's spectra and correlation functions written out here, SciPy's
Welch estimate of long sampled draws, and the plant's drag in a known wind.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import signal

import quadjax
from quadjax.model import plant as pl
from quadjax.model import wind
from quadjax.simulation import loop as cl

from ..helpers import config, run

SIGMA, LENGTH, AIRSPEED = 1.5, 5.0, 10.0  # time scale L/V = 0.5 s
PERIOD = 0.01
GUSTY = ("plant.aerodynamics=linear", "plant.drag=0.1", "disturbance.gust_intensity=2",
         "sim.solver=euler")  # fmt: skip


def spectra(omega, sigma=SIGMA, T=LENGTH / AIRSPEED):
    """MIL-F-8785C, one-sided in omega (rad/s): longitudinal and transverse."""
    x = (T * omega) ** 2
    return (
        sigma**2 * 2 * T / np.pi / (1 + x),
        sigma**2 * T / np.pi * (1 + 3 * x) / (1 + x) ** 2,
    )


def sampled_spectra(omega, period=PERIOD):
    """The spectra of the process sampled every ``period``: the continuous ones folded."""
    omega_s = 2 * np.pi / period
    shifts = omega_s * np.arange(-200, 201)
    folded = [sum(parts) for parts in zip(*(spectra(np.abs(omega + s)) for s in shifts))]
    return folded


def draws(n_trajectories=256, n_samples=4096):
    keys = jax.random.split(jax.random.key(7), n_trajectories)
    return np.asarray(
        jax.vmap(
            lambda k: wind.gust_sequence(k, SIGMA, LENGTH, AIRSPEED, PERIOD, n_samples, jnp.float64)
        )(keys)
    )


def test_dryden_spectra_integrate_to_the_variance():
    omega = np.linspace(0, 2e4, 2_000_001)
    for phi in spectra(omega):
        assert np.trapezoid(phi, omega) == pytest.approx(SIGMA**2, rel=2e-3)
    got = wind.dryden_spectra(jnp.asarray(omega[:50]), SIGMA, LENGTH, AIRSPEED)
    for a, b in zip(got, spectra(omega[:50])):
        np.testing.assert_allclose(a, b, rtol=1e-12)


def test_discretised_filters_have_the_dryden_correlations():
    """Exactly: the stationary covariance is invariant under one step, and the sampled
    correlations are sigma^2 e^{-tau/T} (x) and sigma^2 e^{-tau/T} (1 - tau/2T) (y, z)."""
    d = wind.dryden_discretisation(
        jnp.asarray(SIGMA), jnp.asarray(LENGTH), jnp.asarray(AIRSPEED), PERIOD
    )
    a, coupling = float(d.decay), float(d.coupling)
    A = np.array([[a, 0.0], [coupling, a]])

    def covariance(cholesky):
        l11, l21, l22 = (float(v) for v in cholesky)
        L = np.array([[l11, 0.0], [l21, l22]])
        return L @ L.T

    P, Q = covariance(d.stationary_cholesky), covariance(d.noise_cholesky)
    np.testing.assert_allclose(A @ P @ A.T + Q, P, rtol=1e-12)
    transverse = float(d.transverse_gain) * np.array([np.sqrt(3), 1 - np.sqrt(3)])
    T = LENGTH / AIRSPEED
    for k in (0, 1, 10, 50, 200):
        tau = k * PERIOD
        longitudinal = float(d.longitudinal_gain) ** 2 * a**k * P[0, 0]
        assert longitudinal == pytest.approx(SIGMA**2 * np.exp(-tau / T), rel=1e-12)
        got = transverse @ np.linalg.matrix_power(A, k) @ P @ transverse
        assert got == pytest.approx(SIGMA**2 * np.exp(-tau / T) * (1 - tau / (2 * T)), rel=1e-10)


def test_sample_spectrum_of_long_draws_matches_the_model():
    """Welch's estimate over 256 draws of 41 s: within 10 % in every band, 3 % on average."""
    gusts = draws()
    f, density = signal.welch(gusts, fs=1 / PERIOD, nperseg=1024, axis=1)
    density = density.mean(axis=0) / (2 * np.pi)  # per rad/s, (frequency, component)
    omega = 2 * np.pi * f
    band = (omega > 1.5) & (omega < 150)
    longitudinal, transverse = sampled_spectra(omega[band])
    expected = np.stack([longitudinal, transverse, transverse], axis=1)
    ratio = density[band] / expected
    assert np.all(np.abs(ratio - 1) < 0.10), np.abs(ratio - 1).max()
    assert np.all(np.abs(ratio.mean(axis=0) - 1) < 0.03), ratio.mean(axis=0)
    assert np.std(gusts, axis=(0, 1)) == pytest.approx([SIGMA] * 3, rel=0.03)


def test_zero_intensity_gives_no_gust():
    g = wind.gust_sequence(jax.random.key(0), 0.0, LENGTH, AIRSPEED, PERIOD, 100, jnp.float64)
    assert np.array_equal(np.asarray(g), np.zeros((100, 3)))


def test_the_vehicle_feels_the_gust_through_its_drag():
    """At rest in a wind w: acceleration D w / m; moving with the air: no drag at all."""
    p = config("plant.aerodynamics=linear", "plant.drag=0.3").params().plant
    hover = jnp.array([p.m * p.g, 0.0, 0.0, 0.0])
    w = jnp.array([1.0, -2.0, 0.5])
    X = jnp.zeros(12)
    accel = pl.plant_vector_field(X, hover, p, None, p.drag, w)[3:6]
    np.testing.assert_allclose(accel, 0.3 * np.asarray(w) / float(p.m), atol=1e-14)
    X = X.at[3:6].set(w)
    np.testing.assert_allclose(
        pl.plant_vector_field(X, hover, p, None, p.drag, w)[3:6], 0, atol=1e-14
    )


def _batch(cfgs, seeds):
    """One batch: trajectory i with scenario cfgs[i] and noise key seeds[i]."""
    params = jax.tree.map(lambda *leaves: jnp.stack(leaves), *(c.params() for c in cfgs))
    keys = jax.vmap(jax.random.key)(jnp.asarray(seeds))
    out = cl.simulate_batch_jit(params, keys, cfgs[0].spec(save_trajectory=True))
    return np.asarray(out.trajectory["gust"]), out.metrics


def test_same_seed_gives_the_same_gust_everywhere_and_the_gust_moves_the_vehicle():
    """The gust depends on the noise key alone: not on the batch, the place in it, the vehicle
    or the controller's gains. Calm air (intensity 0) gives none."""
    gusty = config(*GUSTY, "sim.t_final=10", "metrics.transient=5")  # 10 s: shorter, same check
    calm = gusty.replace({"disturbance.gust_intensity": 0.0})
    other = gusty.replace({"plant.drag": 0.2, "plant.m": 0.6, "controller.k_xi": 20.0})
    a, metrics = _batch([gusty, gusty, calm], [0, 1, 0])
    b, _ = _batch([other, gusty, gusty], [2, 0, 2])
    assert np.array_equal(a[0], b[1]) and np.array_equal(b[0], b[2])
    assert not np.array_equal(a[0], a[1])
    direct = cl.trajectory_gust(
        jax.random.key(1), gusty.params().disturbance, gusty.spec(), jnp.float64
    )
    np.testing.assert_allclose(a[1], np.asarray(direct), rtol=1e-10, atol=1e-13)  # outside jit
    assert np.array_equal(a[2], np.zeros_like(a[2]))
    final_error = np.asarray(metrics["final_position_error"])
    assert final_error[0] > 5 * final_error[2], final_error


def test_gusts_need_the_drag_that_carries_them():
    with pytest.raises(quadjax.ConfigError, match="disturbance.gust_intensity: gusts act through"):
        quadjax.Scenario.from_mapping({"disturbance.gust_intensity": 1.0}, "x.yaml")
    with pytest.raises(quadjax.ConfigError, match="gust_intensity"):
        quadjax.Scenario.from_mapping(
            {"disturbance.gust_intensity": 1.0, "plant.aerodynamics": "linear"}, "x.yaml"
        )


def test_attitude_noise_has_its_own_std():
    """psi's noise: noise_std by default (the same draws), its own std when given."""
    short = ("sim.t_final=2", "metrics.transient=1", "sim.solver=euler")
    default = run(config(*short), save=True).trajectory
    same = run(config(*short, "sensor.attitude_noise_std=0.2"), save=True).trajectory
    exact_yaw = run(config(*short, "sensor.attitude_noise_std=0"), save=True).trajectory
    assert np.array_equal(np.asarray(default["y_meas"]), np.asarray(same["y_meas"]))
    X, y = np.asarray(exact_yaw["X"]), np.asarray(exact_yaw["y_meas"])
    np.testing.assert_array_equal(y[:, 3], X[:, 8])
    position_noise = y[:, :3] - X[:, :3]
    assert np.std(position_noise) == pytest.approx(0.2, rel=0.1)
    default_noise = np.asarray(default["y_meas"])[:, :3] - np.asarray(default["X"])[:, :3]
    np.testing.assert_allclose(position_noise, default_noise, atol=1e-12)  # the same draws
