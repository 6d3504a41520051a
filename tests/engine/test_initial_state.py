"""The plant's initial state drawn per seed (initial_state:), beside the initial estimate error."""

import jax
import numpy as np
import pytest

from quadjax.config.files import ConfigError
from quadjax.config.study import load_study
from quadjax.engine.kernel import stacked_params
from quadjax.engine.randomness import trajectory_setup

BASE = {"name": "offsets", "axes": {"initial_error.magnitude": [0.3]}, "n_seeds": 3}


def drawn(study, point: int, seed: int):
    params = jax.tree.map(lambda leaf: leaf[point], stacked_params(study))
    return trajectory_setup(study)(params, study.error_bounds[point], seed)


def test_the_offset_leaves_every_other_draw_as_it_was():
    """Same noise key and same estimate error with or without the section: existing studies'
    trajectories do not move; the offset has the drawn norm and moves the estimate with it."""
    without = load_study(BASE)
    offsets = load_study({**BASE, "axes": {**BASE["axes"], "initial_state.magnitude": [0.0, 0.5]}})
    assert offsets.error_bounds.tolist() == [[0.3, 0.3, 0.0, 0.0], [0.3, 0.3, 0.5, 0.5]]
    for seed in range(3):
        (plain, plain_key), (zero, zero_key) = drawn(without, 0, seed), drawn(offsets, 0, seed)
        moved, moved_key = drawn(offsets, 1, seed)
        for key in (zero_key, moved_key):
            assert np.array_equal(jax.random.key_data(key), jax.random.key_data(plain_key))
        assert np.array_equal(zero.X0, plain.X0) and np.array_equal(zero.X_hat0, plain.X_hat0)
        offset = np.asarray(moved.X0 - plain.X0)
        np.testing.assert_allclose(np.linalg.norm(offset), 0.5, rtol=1e-6)
        np.testing.assert_allclose(moved.X_hat0 - moved.X0, plain.X_hat0 - plain.X0, atol=1e-12)
    # seeds see different offsets, and a point sees the same offset direction at every size
    first, second = drawn(offsets, 1, 0)[0].X0, drawn(offsets, 1, 1)[0].X0
    assert not np.allclose(first, second)


def test_weights_choose_the_states_offset_and_a_range_draws_the_size():
    weights = [1, 1, 1] + [0] * 9  # position only
    study = load_study({**BASE, "initial_state": {"magnitude": {"uniform": [0.2, 0.4]},
                                                  "weights": weights}})  # fmt: skip
    plain = load_study(BASE)
    sizes = []
    for seed in range(3):
        offset = np.asarray(drawn(study, 0, seed)[0].X0 - drawn(plain, 0, seed)[0].X0)
        assert np.all(offset[3:] == 0)
        sizes.append(np.linalg.norm(offset) / np.linalg.norm(np.asarray(weights, float)))
    assert len(set(np.round(sizes, 9))) == 3
    # |w ∘ d| <= |w|_inf |d| = 1: each size is at most the drawn magnitude, at most 0.4
    assert all(0 < size <= 0.4 for size in sizes)


def test_without_an_estimate_error_the_scenarios_estimate_moves_with_the_plant():
    study = load_study({"name": "s", "initial_state": {"magnitude": 1.0}, "n_seeds": 1})
    params = jax.tree.map(lambda leaf: leaf[0], stacked_params(study))
    moved = trajectory_setup(study)(params, study.error_bounds[0], 0)[0]
    np.testing.assert_allclose(moved.X_hat0 - moved.X0, params.X_hat0 - params.X0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(moved.X0 - params.X0), 1.0, rtol=1e-6)


@pytest.mark.parametrize("section, message", [
    ({"initial_state": {"magnitude": -1}}, "initial_state.magnitude"),
    ({"initial_state": {"weights": [1, 1]}}, "initial_state.weights"),
    ({"axes": {"initial_state.magnitud": [1]}}, "did you mean 'initial_state.magnitude'"),
])  # fmt: skip
def test_a_bad_initial_state_is_one_line_naming_the_key(section, message):
    with pytest.raises(ConfigError) as caught:
        load_study({"name": "bad", "n_seeds": 1, **section})
    assert message in str(caught.value) and "\n" not in str(caught.value)
