"""Uncertain plants drawn per seed (randomize:): the distributions, the streams, the nominal
model, the records, and a clear answer for each bad section."""

import jax
import numpy as np
import pytest
from scipy import stats

import quadjax
from quadjax.config.files import ConfigError
from quadjax.config.study import load_study
from quadjax.engine.kernel import stacked_params
from quadjax.engine.randomness import trajectory_setup

BASE = {"name": "plants", "n_seeds": 4, "axes": {"observer.theta": [1.0, 2.0]}}
N_DRAWS = 4000


def draws_of(study, point: int, n: int = N_DRAWS):
    """The drawn parameters and noise keys of seeds 0..n-1 at grid point ``point``."""
    params = jax.tree.map(lambda leaf: leaf[point], stacked_params(study))
    setup = jax.jit(jax.vmap(trajectory_setup(study), in_axes=(None, None, 0)))
    return setup(params, study.error_bounds[point], np.arange(n))


def test_distributions_have_their_stated_laws():
    """Kolmogorov-Smirnov against scipy's uniform, truncated normal and truncated log-normal
    laws (an independent implementation of the same distributions)."""
    study = load_study({**BASE, "randomize": {
        "plant.m": {"uniform": [0.5, 0.6]},
        "disturbance.force_x": {"normal": [0.1, 0.05], "bounds": [0.0, 0.15]},
        "plant.motor_tau": {"lognormal": [0.02, 0.3], "bounds": [0.012, 0.05]},
        "disturbance.force_y": {"normal": [0.0, 0.2]},
        "disturbance.force_z": {"normal": [0.0, 0.1], "bounds": [None, 0.05]},
    }})  # fmt: skip
    params, _ = draws_of(study, 0)
    m = np.asarray(params.plant.m)
    assert stats.kstest(m, stats.uniform(0.5, 0.1).cdf).pvalue > 1e-3
    fx = np.asarray(params.disturbance.force_x)
    assert fx.min() >= 0.0 and fx.max() <= 0.15
    law = stats.truncnorm((0.0 - 0.1) / 0.05, (0.15 - 0.1) / 0.05, loc=0.1, scale=0.05)
    assert stats.kstest(fx, law.cdf).pvalue > 1e-3
    tau = np.asarray(params.plant.motor_tau)
    assert tau.min() >= 0.012 and tau.max() <= 0.05
    log_law = stats.truncnorm(*((np.log([0.012, 0.05]) - np.log(0.02)) / 0.3),
                              loc=np.log(0.02), scale=0.3)  # fmt: skip
    assert stats.kstest(np.log(tau), log_law.cdf).pvalue > 1e-3
    assert (
        stats.kstest(np.asarray(params.disturbance.force_y), stats.norm(0, 0.2).cdf).pvalue > 1e-3
    )
    fz = np.asarray(params.disturbance.force_z)
    assert np.all(np.isfinite(fz)) and fz.max() <= 0.05
    upper = stats.truncnorm(-np.inf, 0.5, loc=0.0, scale=0.1)
    assert stats.kstest(fz, upper.cdf).pvalue > 1e-3


def test_a_seed_is_one_plant_at_every_point_and_keys_draw_apart():
    """Common random numbers: seed s draws the same plant at every grid point; a relative draw
    multiplies the point's value; adding a key leaves the other keys' draws and the noise key as
    they were; another study seed draws other plants."""
    one = {"plant.m": {"uniform": [0.9, 1.1], "relative": True}}
    two = {**one, "plant.Ix": {"uniform": [0.9, 1.1], "relative": True}}
    axes = {"axes": {"plant.m": [0.5, 0.6]}}
    study_one = load_study({**BASE, **axes, "randomize": one})
    study_two = load_study({**BASE, **axes, "randomize": two})
    plain = load_study({**BASE, **axes})
    (p0, k0), (p1, _) = draws_of(study_one, 0, 64), draws_of(study_one, 1, 64)
    np.testing.assert_allclose(np.asarray(p1.plant.m) / 0.6, np.asarray(p0.plant.m) / 0.5,
                               rtol=1e-12)  # fmt: skip
    factor = np.asarray(p0.plant.m) / 0.5
    assert factor.min() >= 0.9 and factor.max() <= 1.1 and np.unique(factor).size == 64
    q0, q_key = draws_of(study_two, 0, 64)
    assert np.array_equal(np.asarray(q0.plant.m), np.asarray(p0.plant.m))
    assert not np.allclose(np.asarray(q0.plant.Ix), 0.0142)
    unrandomized, plain_key = draws_of(plain, 0, 64)
    for key in (k0, q_key):
        assert np.array_equal(jax.random.key_data(key), jax.random.key_data(plain_key))
    assert np.all(np.asarray(unrandomized.plant.m) == 0.5)
    other_seed = load_study({**BASE, **axes, "randomize": one, "seed": 7})
    assert not np.allclose(
        np.asarray(draws_of(other_seed, 0, 64)[0].plant.m), np.asarray(p0.plant.m)
    )


def test_the_model_stays_nominal_unless_it_is_drawn_too():
    plant_only = load_study({**BASE, "randomize": {"plant.m": {"uniform": [0.5, 0.6]}}})
    params, _ = draws_of(plant_only, 0, 16)
    assert np.all(np.asarray(params.model.m) == 0.56)
    assert np.unique(np.asarray(params.plant.m)).size == 16
    both = load_study({**BASE, "randomize": {"plant.m": {"uniform": [0.5, 0.6]},
                                             "model.m": {"uniform": [0.55, 0.57]}}})  # fmt: skip
    params, _ = draws_of(both, 0, 16)
    model_m = np.asarray(params.model.m)
    assert model_m.min() >= 0.55 and model_m.max() <= 0.57
    assert not np.allclose(model_m, np.asarray(params.plant.m))
    assert np.all(np.asarray(params.plant.Ix) == 0.0142) and np.all(
        np.asarray(params.model.Ix) == 0.0142
    )


def test_a_sweep_records_each_trajectorys_drawn_values(tmp_path):
    study = {
        **BASE, "pilot": False, "n_seeds": 3, "keep_trajectories": 2,
        "scenario": {"sim.t_final": 0.2, "metrics.transient": 0.1, "sim.solver": "euler",
                     "sim.dt": 0.01},
        "randomize": {"plant.m": {"uniform": [0.9, 1.1], "relative": True},
                      "disturbance.gust_intensity": {"lognormal": [0.2, 0.5], "bounds": [0.05, 1]}},
    }  # fmt: skip
    quadjax.sweep(study, out=tmp_path / "out", progress=False)
    ds = quadjax.open_results(tmp_path / "out")
    expected, _ = draws_of(load_study(study), 0, 3)
    for point in range(2):
        np.testing.assert_array_equal(
            ds["drawn_plant_m"].values[point], np.asarray(expected.plant.m)
        )
    assert ds["drawn_disturbance_gust_intensity"].dims == ("observer.theta", "seed")
    assert (
        ds["drawn_plant_m"].attrs["key"] == "plant.m"
        and "(kg)" in ds["drawn_plant_m"].attrs["long_name"]
    )
    import xarray as xr

    with xr.open_dataset(tmp_path / "out" / "trajectories.nc") as kept:  # the same draws
        np.testing.assert_array_equal(
            kept["drawn_plant_m"].values, ds["drawn_plant_m"].values[:, :2]
        )


def test_a_tuning_draws_other_plants_for_training_validation_and_test():
    from quadjax.tuning.config import load_tuning
    from quadjax.tuning.objective import Stream

    tuning = load_tuning({"free": {"controller.k_xi": [1, 100]},
                          "randomize": {"plant.m": {"uniform": [0.5, 0.6]}}})  # fmt: skip
    masses = []
    for part in ("train", "validation", "test"):
        study = tuning.stream(part)
        assert Stream.of(study).draws == study.draws and len(study.draws) == 1
        masses.append(np.asarray(draws_of(study, 0, 32)[0].plant.m))
    assert not np.allclose(masses[0], masses[1]) and not np.allclose(masses[1], masses[2])


@pytest.mark.parametrize("section, message", [
    ({"plant.mass": {"uniform": [0.5, 0.6]}}, "randomize.plant.mass: not a number that can be drawn"),
    ({"sim.dt": {"uniform": [0.001, 0.002]}}, "randomize.sim.dt: not a number that can be drawn"),
    ({"plant.m": {"uniform": [0.5, 0.6], "normal": [0.5, 0.1]}}, "give exactly one of"),
    ({"plant.m": {}}, "give exactly one of"),
    ({"plant.m": {"uniform": [0.6, 0.5]}}, "randomize.plant.m.uniform: expected [low, high]"),
    ({"plant.m": {"lognormal": [-0.5, 0.1]}}, "the median must be positive"),
    ({"plant.m": {"normal": [0.5, 0.0]}}, "the std must be positive"),
    ({"plant.m": {"uniform": [0.5, 0.6], "bounds": [0.4, 0.7]}}, "bounded by its own range"),
    ({"plant.m": {"normal": [0.5, 0.1]}}, "randomize.plant.m: the draw can reach [-inf, inf], but "
                                          "the value must be > 0"),
    ({"plant.m": {"uniform": [0.5, 0.6], "scale": 2}}, "randomize.plant.m.scale"),
    ({"plant.drag": {"uniform": [0.9, 1.1], "relative": True}}, "relative to a nominal value of 0"),
    ({"plant.motor_tau": {"uniform": [0.001, 0.03]}}, "must be at least sim.dt = 0.0025 s"),
    ({"observer.theta": {"uniform": [1.5, 2.5]}}, "randomize.observer.theta: not a number"),
])  # fmt: skip
def test_a_bad_randomize_section_is_one_line_naming_the_key(section, message):
    study = {"name": "bad", "n_seeds": 1, "randomize": section}
    if "plant.motor_tau" in section:
        study["scenario"] = {"plant.actuators": "lagged"}
    with pytest.raises(ConfigError) as caught:
        load_study(study)
    assert message in str(caught.value) and "\n" not in str(caught.value), str(caught.value)


def test_an_absolute_draw_of_an_axis_key_is_refused():
    with pytest.raises(ConfigError, match=r"randomize.plant.m: also an axis"):
        load_study({**BASE, "axes": {"plant.m": [0.5, 0.6]},
                    "randomize": {"plant.m": {"uniform": [0.5, 0.6]}}})  # fmt: skip
