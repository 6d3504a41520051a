"""The local certificate: the noise-free one-period map at the reference, linearised by autodiff,
checked against finite differences, against the decay of a separate noise-free run, and
against a design it must refuse."""

import dataclasses

import equinox as eqx
import jax
import numpy as np
import pytest

import quadjax
from quadjax.engine.certificates import (
    certificate_spec,
    local_certificate_table,
    local_not_applicable,
)
from quadjax.engine.kernel import stacked_params
from quadjax.simulation import floquet
from quadjax.simulation.loop import simulate_batch_jit, simulate_jit

# A design whose slowest mode is simple and known: the position surfaces' slowest pole, -0.5
# (the observer, at Theta = 4, and the other poles are faster).
BASE = {"name": "c", "n_seeds": 1, "pilot": False, "axes": {"observer.theta": [4.0]},
        "scenario": {"controller": {"poles_xi": [-0.5, -2.0, -3.0], "pole_psi": -3.0}}}  # fmt: skip
SLOWEST_POLE = -0.5


@pytest.fixture(scope="module")
def paper_point():
    study = quadjax.load_study(BASE)
    spec = certificate_spec(study.variant_spec(0))
    params = jax.tree.map(lambda leaf: leaf[0], stacked_params(study))
    # the engine's program, as local_certificate_table runs it (settle 10 s): compiled once here
    batch = jax.tree.map(lambda leaf: leaf[None], params)
    found = jax.device_get(floquet.linearise_batch(batch, spec, 1000))
    return study, spec, params, jax.tree.map(lambda leaf: leaf[0], found)


def test_the_equilibrium_is_at_the_reference_and_the_symmetric_coordinates_round_trip(paper_point):
    _, spec, params, found = paper_point
    assert found.residual < 1e-10 and found.reference_offset < 1e-12
    x = floquet.flatten_state(found.state)
    back = floquet.unflatten_state(x, found.state)
    for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(found.state)):
        np.testing.assert_array_equal(a, b)
    P = found.state.observer.P_lateral
    np.testing.assert_array_equal(P, P.T)
    assert len(x) == 12 + 12 + 10 + 3 + 2  # X, Z_hat, the upper triangles of P, (u1, u1')


def test_the_jacobian_is_the_finite_difference_of_the_one_period_map(paper_point):
    _, spec, params, found = paper_point
    F = jax.jit(floquet.map_of_flat(params, spec, found.state))
    x = np.asarray(floquet.flatten_state(found.state))
    h = 1e-6 * np.maximum(1.0, np.abs(x))
    columns = [(np.asarray(F(x + h[i] * e)) - np.asarray(F(x - h[i] * e))) / (2 * h[i])
               for i, e in enumerate(np.eye(len(x)))]  # fmt: skip
    np.testing.assert_allclose(np.stack(columns, axis=1), found.jacobian, rtol=1e-5, atol=1e-7)


def test_the_spectral_radius_is_the_decay_of_a_noise_free_run(paper_point):
    """ln(rho)/T is the slowest pole of the sliding dynamics, and a separate simulation
    (simulate_batch, noise off) from a small offset at the reference decays at that rate once
    the faster modes have died out."""
    study, spec, params, found = paper_point
    rho = np.max(np.abs(np.linalg.eigvals(found.jacobian)))
    reference = np.asarray(found.state.X)
    X0 = reference + 1e-4 * np.r_[1, -1, 1, 0, 0, 0, 0, 0, 0.5, 0, 0, 0]
    run = dataclasses.replace(spec, t_final=30.0, save_trajectory=True)  # 64 bits, noise off
    quiet = np.zeros_like(params.noise_std)
    start = eqx.tree_at(lambda p: (p.X0, p.X_hat0, p.noise_std, p.attitude_noise_std), params,
                        (X0, X0 + 1e-4, quiet, quiet))  # fmt: skip
    batch = jax.tree.map(lambda leaf: np.asarray(leaf)[None], start)
    result = simulate_batch_jit(batch, jax.random.split(jax.random.key(0), 1), run)
    distance = np.linalg.norm(np.asarray(result.trajectory["X"][0]) - reference, axis=-1)
    t = np.arange(len(distance)) * spec.period
    tail = (t >= 15) & (t <= 30)
    slope = np.polyfit(t[tail], np.log(distance[tail]), 1)[0]
    np.testing.assert_allclose(np.log(rho) / spec.period, SLOWEST_POLE, rtol=1e-6)
    np.testing.assert_allclose(slope, np.log(rho) / spec.period, rtol=1e-3)


def test_the_table_marks_what_it_cannot_certify():
    study = quadjax.load_study({**BASE,
                                "variants": [{"name": "paper"},
                                             {"name": "sign", "controller.switching": "sign"},
                                             {"name": "mismatch", "model.m": 0.6}]})  # fmt: skip
    table = local_certificate_table(study, settle_seconds=10.0, level_sets=False)
    paper, sign, mismatch = (table[table["variant"] == name].iloc[0] for name in
                             ("paper", "sign", "mismatch"))  # fmt: skip
    assert paper["locally_stable"] and paper["not_applicable"] == ""
    np.testing.assert_allclose(paper["decay_rate"], SLOWEST_POLE, rtol=1e-6)
    assert sign["not_applicable"].startswith("sign switching") and not sign["locally_stable"]
    assert mismatch["not_applicable"].startswith("no equilibrium at the reference")
    spec = study.variant_spec(0)
    assert local_not_applicable(dataclasses.replace(spec, rtol=1e-6, atol=1e-8)).startswith(
        "adaptive"
    )


def test_a_sliding_mode_outside_the_solvers_stability_region_is_found_unstable():
    """With tanh(k0 s) the surfaces' linearised law is s' = -k k0 s, which RK4 at step h maps
    by its stability function R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24 at z = -k k0 h, and a sensor
    period of n steps by R(z)^n. At k_xi k0 h = 4 the three position surfaces' multiplier is
    R(-4)^n = 5^n: the equilibrium at the reference exists, the simulated loop leaves it
    (rounding grows along the mode), and the certificate must find it there and call it
    unstable, not miss it."""

    def stability_function(z):
        return 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24

    k_xi, k_psi = 160.0, 10.0
    study = quadjax.load_study({**BASE, "axes": {"controller.k_xi": [k_xi]},
                                "scenario": {**BASE["scenario"], "observer.theta": 4.0}})  # fmt: skip
    spec, params = study.variant_spec(0), study.scenarios[0].params()
    z_xi = -k_xi * params.controller.k0 * spec.dt
    z_psi = -k_psi * params.controller.k0 * spec.dt
    n = round(spec.period / spec.dt)
    assert z_xi == pytest.approx(-4.0) and n == 4
    row = local_certificate_table(study, settle_seconds=10.0, level_sets=False).iloc[0]
    assert row["not_applicable"] == "" and not row["locally_stable"]
    assert row["reference_offset"] < 1e-12
    np.testing.assert_allclose(row["spectral_radius"], stability_function(z_xi) ** n, rtol=1e-9)
    np.testing.assert_allclose(row["decay_rate"], n * np.log(5.0) / spec.period, rtol=1e-9)
    # the yaw surface's multiplier, R(-0.25)^n, inside the region
    batch = jax.tree.map(lambda leaf: np.asarray(leaf)[None], params)
    found = jax.device_get(floquet.linearise_batch(batch, certificate_spec(spec), 4000, True))
    multipliers = np.linalg.eigvals(found.jacobian[0])
    assert np.min(np.abs(multipliers - stability_function(z_psi) ** n)) < 1e-9


def test_a_riccati_state_past_the_state_bound_is_not_a_divergence():
    """At Theta = 16 the stationary Riccati P has entries near 3e6 (they grow like Theta^7): past
    metrics.state_bound, which bounds the estimate but not P; noise-free from the paper's start
    the loop converges."""
    scenario = quadjax.Scenario.model_validate({"observer": {"theta": 16.0},
                                                "sensor": {"noise_std": 0.0,
                                                           "attitude_noise_std": 0.0}})  # fmt: skip
    result = jax.device_get(simulate_jit(scenario.params(), jax.random.key(0),
                                                 scenario.spec(save_trajectory=True)))  # fmt: skip
    P = np.asarray(result.trajectory["observer"].P_lateral)
    assert np.abs(P).max() > 1e6 and not result.metrics["diverged"]
    assert result.metrics["final_position_error"] < 1e-3


def test_a_study_beside_its_twin_plots_its_recovery_and_certificate(tmp_path):
    """End to end as a user runs it: a sweep with the twin, then quadjax plot --certificate."""
    study = {**BASE, "n_seeds": 2, "seed": 5,  # the paper's poles: faster than BASE's
             "axes": {**BASE["axes"], "initial_state.magnitude": [0.2, 1.0]},
             "initial_state": {"weights": [1, 1, 1] + [0] * 9},
             "scenario": {"sim": {"t_final": 1.0}, "metrics": {"transient": 0.5},
                          "controller": {"state_feedback_twin": True}}}  # fmt: skip
    ds = quadjax.sweep(study, out=tmp_path)
    assert ds["twin_diverged"].dtype == bool and ds["twin_divergence_reason"].dtype == np.int8
    assert ds["twin_divergence_reason"].attrs["flag_meanings"].startswith("none ")
    assert ds["recovery_position_error"].attrs["units"] == "m"
    assert ds["twin_ise_position"].attrs["units"] == ds["ise_position"].attrs["units"]
    twin_cost = ds["twin_ise_position"].values  # the drawn plant offset reaches the twin too
    assert np.isfinite(twin_cost).all() and not np.allclose(twin_cost[0, 0], twin_cost[0, 1])
    made = quadjax.plot(tmp_path, certificate=True)
    table = made["certificate"]
    assert list(table.columns[:2]) == ["observer.theta", "initial_state.magnitude"]
    # the offset is an initial condition: both cells share the certificate of Theta = 4
    assert table["locally_stable"].all() and table["not_applicable"].eq("").all()
    # the triple pole -2 of the paper's surfaces (a Jordan block: its eigenvalues split by ~1e-3)
    np.testing.assert_allclose(table["decay_rate"], -2.0, rtol=2e-3)
    assert (table["level_set_radius"] > 0).all()
    assert (tmp_path / "certificate.csv").is_file() and (tmp_path / "recovery.csv").is_file()
    assert (tmp_path / "figures" / "recovery.png").is_file()
    assert "Local certificate" in made["report"].read_text()


def test_the_level_set_runs_from_the_first_level_that_passes_to_the_first_failure_after_it():
    """A map that contracts V by 4 between two levels and doubles every offset outside them (as
    rounding does below a floor, and the nonlinearity above a radius): the estimate is the last
    level below the top, the floor the first above the bottom; nothing passing gives (0, 0)."""
    x_star, plant = np.zeros(3), np.array([0, 1])
    S = 4.0 / 3.0 * np.eye(3)  # M^T S M - S = -I for M = I / 2
    radii = np.geomspace(1e-5, 10.0, 37)
    levels = radii**2 * 4.0 / 3.0

    def between(low, high):
        def batched(rows):
            c = np.einsum("ni,ij,nj->n", rows, S, rows)[:, None]
            return np.where((c > low) & (c <= high), 0.5 * rows, 2.0 * rows)

        return batched

    low, high = levels[4] * 1.001, levels[30] * 1.001  # levels 5..30 pass
    c, r, floor = floquet.level_set_estimate(between(low, high), x_star, S, plant, radii, 16)
    assert (c, r, floor) == (pytest.approx(levels[30]), radii[30], radii[5])
    # from the smallest: unchanged where the first level passes
    c, r, floor = floquet.level_set_estimate(between(0.0, high), x_star, S, plant, radii, 16)
    assert (r, floor) == (radii[30], radii[0])
    nothing = floquet.level_set_estimate(between(1.0, 0.0), x_star, S, plant, radii, 16)
    assert nothing[:2] == (0.0, 0.0) and np.isnan(nothing[2])
