"""Sequential decisions valid under repeated looks: the error rate stated in
quadjax.analysis.sequential holds on Bernoulli draws of known p, where re-checking a fixed-n
interval after every round does not."""

import math

import numpy as np
import pytest

from quadjax.analysis.cells import clopper_pearson, label_cells
from quadjax.analysis.sequential import look_confidence, refinement_looks, sequential_labels


def test_the_error_is_spent_across_looks_and_sums_to_alpha():
    assert look_confidence(0.95, 1) == pytest.approx(1 - 0.05 * 6 / math.pi**2)
    assert look_confidence(0.95, 3) == pytest.approx(1 - 0.05 / (1.5 * math.pi**2))
    spent = 1 - look_confidence(0.9, np.arange(1, 200_001))
    assert spent.sum() == pytest.approx(0.1, rel=1e-5)
    assert np.all(np.diff(spent[:1000]) < 0)
    with pytest.raises(ValueError):
        look_confidence(0.9, 0)


def test_looks_of_a_refinement_count_its_rounds():
    # base 8 seeds, 8 a round, the last round cut by a cap of 20
    assert refinement_looks([8, 16, 20, 24, 5], 8, 8).tolist() == [1, 2, 3, 3, 1]


def run_looks(p, level, confidence, labels_at, n_seeds=8, round_seeds=8, max_seeds=128,
              replications=4000, seed=0):  # fmt: skip
    """The rate of wrong decisions of a point with success probability p, looked at after the
    base seeds and each round until decided or at the cap."""
    rng = np.random.default_rng(seed)
    sizes = np.arange(n_seeds, max_seeds + 1, round_seeds)
    draws = rng.random((replications, max_seeds)) < p
    successes = np.cumsum(draws, axis=1)[:, sizes - 1]
    label = np.full(replications, "undecided", dtype=object)
    for j, n in enumerate(sizes, start=1):
        open_ = label == "undecided"
        label[open_] = labels_at(successes[open_, j - 1], n, j, level, confidence)
    truth = "holds" if p >= level else "fails"
    wrong = (label != "undecided") & (label != truth)
    return wrong.mean(), (label == "undecided").mean()


def fixed_n_labels(successes, n, look, level, confidence):
    low, high = clopper_pearson(successes, np.full(len(successes), n), confidence)
    return label_cells(low, high, level)


@pytest.mark.parametrize("level, p", [(0.5, 0.5), (0.5, 0.45), (0.5, 0.6), (0.9, 0.9),
                                      (0.9, 0.85), (0.9, 0.97)])  # fmt: skip
def test_wrong_decisions_stay_below_the_stated_rate(level, p):
    alpha = 0.1
    wrong, _ = run_looks(p, level, 1 - alpha, sequential_labels)
    monte_carlo = 3 * math.sqrt(alpha * (1 - alpha) / 4000)
    assert wrong <= alpha + monte_carlo, wrong


def test_re_checking_a_fixed_n_interval_breaks_the_rate_and_the_sequential_test_does_not():
    """At p on the level, 16 looks at a fixed 90 % interval decide wrongly far more often than
    10 %; the spent intervals stay below it (and still decide points far from the level)."""
    naive, _ = run_looks(0.5, 0.5, 0.9, fixed_n_labels)
    spent, _ = run_looks(0.5, 0.5, 0.9, sequential_labels)
    assert naive > 0.12 and spent < 0.1, (naive, spent)  # measured: 0.156 and 0.011
    wrong, undecided = run_looks(0.2, 0.5, 0.9, sequential_labels)
    assert wrong == 0 and undecided < 0.01
