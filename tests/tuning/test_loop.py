"""The optimisation loop on a stand-in objective (no simulation): a step with a non-finite
gradient is skipped and counted, early stopping keeps the best validated point, and the
optimiser decreases a quadratic."""

import jax.numpy as jnp
import numpy as np
import pytest

from quadjax.tuning import optimize
from quadjax.tuning.config import load_tuning

TUNING = {
    "name": "loop",
    "free": {"observer.theta": [0.5, 8], "controller.k_xi": [1, 100]},
    "train": {"n_seeds": 4},
    "validation": {"n_seeds": 4, "every": 1},
    "optimizer": {"learning_rate": 0.2},
    "steps": 12,
}
TARGET = np.array([0.7, -0.4])


def quadratic(z):
    return float(np.sum((np.asarray(z) - TARGET) ** 2))


@pytest.fixture
def session(tmp_path, monkeypatch):
    def make(nan_steps=(), validation=quadratic, changes=None):
        calls = []

        def fake_gradient(z, seeds, stream, **static):
            step = int(seeds[0]) // 4  # step i uses seeds 4i .. 4i + 3
            calls.append(step)
            grad = 2 * (np.asarray(z) - TARGET)
            if step in nan_steps:
                grad = grad * np.nan
            return jnp.asarray(quadratic(z)), jnp.asarray(grad), {}

        monkeypatch.setattr(optimize, "value_and_gradient", fake_gradient)
        # No compilation: the stand-in is called with its static arguments bound, as `kept` does.
        monkeypatch.setattr(optimize, "kept", lambda fn, **static: lambda *a: fn(*a, **static))
        monkeypatch.setattr(optimize.HeldOut, "cost", lambda self, z: validation(z))
        tuning = load_tuning({**TUNING, **(changes or {})})
        return optimize.Session(tuning, tmp_path / "out", progress=False), calls

    return make


def test_a_non_finite_gradient_is_skipped_and_counted(session):
    s, calls = session(nan_steps={3})
    start = s.tuning.gains.coordinates(s.tuning.start_values())
    run = s.run_gradient()
    assert calls == list(range(12)) and run.step == 12 and run.skipped == 1
    rows = run.history
    assert [i for i, r in enumerate(rows) if r["skipped"]] == [3]
    gains = [(r["observer.theta"], r["controller.k_xi"]) for r in rows]
    assert gains[4] == gains[3] and gains[3] != gains[2]  # the skipped step did not move it
    assert np.all(np.isfinite(run.z)) and quadratic(run.z) < 0.5 * quadratic(start)


def test_early_stopping_keeps_the_best_validated_point(session):
    """Validation improves until the 4th evaluation (step 3), then worsens: with patience 2 the
    method stops two evaluations later, at step 5, and keeps the point of step 3."""
    evaluations = []

    def validation(z):
        evaluations.append(np.asarray(z))
        return abs(len(evaluations) - 4.0)

    s, calls = session(
        validation=validation, changes={"validation": {"n_seeds": 4, "every": 1, "patience": 2}}
    )
    run = s.run_gradient()
    assert run.stopped_early and run.step == 5 and calls == list(range(5))
    assert run.best_step == 3 and run.best_validation == 0.0
    np.testing.assert_array_equal(run.best_z, evaluations[3])
