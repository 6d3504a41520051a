"""References: derivatives up to 4th order come from JAX."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from quadjax.model.reference import FigureEight, Helix, SetPoint, reference_derivatives

from ..helpers import config


def params(kind):
    return config(f"reference.kind={kind}", "reference.yaw_rate=0.3").params().reference


def test_setpoint_derivatives_vanish():
    xi, psi = reference_derivatives(jnp.asarray(1.7), params("setpoint"), SetPoint())
    np.testing.assert_allclose(xi[0], [2, 2, 3])
    np.testing.assert_allclose(xi[1:], 0.0, atol=0)
    np.testing.assert_allclose(psi, [np.pi / 4, 0, 0], atol=0)


@pytest.mark.parametrize("t", [0.0, 0.9, 4.2])
def test_helix_derivatives_match_closed_form(t):
    p = params("helix")
    r, w, vz = float(p.radius), float(p.angular_rate), float(p.climb_rate)
    xi, psi = reference_derivatives(jnp.asarray(t), p, Helix())
    for n in range(5):
        # d^n/dt^n of r cos(wt), r sin(wt): rotate the phase by n quarter turns.
        phase = w * t + n * np.pi / 2
        expected = [r * w**n * np.cos(phase), r * w**n * np.sin(phase), 0.0]
        if n == 0:
            expected = np.add(expected, np.asarray(p.position) + [0, 0, vz * t])
        if n == 1:
            expected[2] = vz
        np.testing.assert_allclose(xi[n], expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(psi, [float(p.yaw) + 0.3 * t, 0.3, 0.0], atol=1e-12)


def test_figure8_fourth_derivative_by_finite_differences():
    p = params("figure8")
    third = jax.jit(lambda s: reference_derivatives(s, p, FigureEight())[0][3])
    fourth = reference_derivatives(jnp.asarray(1.3), p, FigureEight())[0][4]
    h = 1e-5
    fd = (third(jnp.asarray(1.3 + h)) - third(jnp.asarray(1.3 - h))) / (2 * h)
    np.testing.assert_allclose(fourth, fd, rtol=1e-6, atol=1e-8)
