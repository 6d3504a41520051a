"""Adaptive seeds: only undecided cells get more, within the budget, deterministically."""

import math
import textwrap

import numpy as np
import pytest

import quadjax
from quadjax.config.study import load_study
from quadjax.engine.refine import next_round
from quadjax.engine.runner import run_sweep

from ..helpers import assert_equal_to_rounding, assert_same_dataset

STUDY = """
name: refine
scenario:
  sim.t_final: 2.0
  metrics.transient: 1.0
  sensor.noise_std: 0.05
  initial.X0: [2, 2, 3, 0, 0, 0, 0, 0, 0.7853981633974483, 0, 0, 0]
axes:
  observer.theta: [1.0, 3.0]
  initial_error.magnitude: [0.05, 1.2]
n_seeds: 8
seed: 2
refine: {levels: [0.5], round_seeds: 8, max_seeds: 24}
"""


def decision_study(**refine):
    return load_study({"name": "d", "axes": {"observer.theta": [1.0, 2.0, 3.0]}, "n_seeds": 8,
                       "refine": {"levels": [0.5], **refine}})  # fmt: skip


def test_only_undecided_cells_get_seeds_up_to_the_limits():
    study = decision_study(round_seeds=4, max_seeds=16)
    n, k = np.array([8, 8, 8]), np.array([0, 4, 8])  # fails, undecided, holds at 95 %
    points, counts = next_round(study, n, k, spent=0)
    assert points.tolist() == [1] and counts.tolist() == [4]
    assert (
        next_round(study, np.array([8, 16, 8]), np.array([0, 8, 8]), spent=8) is None
    )  # max seeds
    budget = decision_study(round_seeds=4, max_seeds=16, budget=6)
    assert next_round(budget, n, k, spent=4) is None  # 4 more would pass the budget of 6
    assert next_round(budget, n, k, spent=2)[0].tolist() == [1]


# One test worker runs this module, so that its module fixtures are made once.
pytestmark = pytest.mark.xdist_group("refine")


@pytest.fixture(scope="module")
def study_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("refine") / "refine.yaml"
    path.write_text(textwrap.dedent(STUDY))
    return path


@pytest.fixture(scope="module")
def refined(study_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("refined")
    run_sweep(load_study(study_file), out, chunk_size=8, progress=False)
    return out, quadjax.open_results(out)


def test_refined_cells_are_the_undecided_ones_and_use_the_same_draws(refined, study_file, tmp_path):
    out, ds = refined
    n = ds["n"].values
    assert n.min() == 8 and n.max() <= 24
    assert (n > 8).any() and (n == 8).any()  # some cells refined, some decided at once
    study = load_study(study_file)
    # The cells that got seeds were undecided after the base seeds, the others were decided, at
    # the first look's share of the error: 0.05 * 6 / pi^2 (quadjax.analysis.sequential).
    base = quadjax.success(ds.isel(seed=slice(0, 8))).sum("seed").values
    from quadjax.analysis.cells import clopper_pearson

    low, high = clopper_pearson(base, 8, 1 - 0.05 * 6 / math.pi**2)
    np.testing.assert_array_equal(n > 8, (low < 0.5) & (high >= 0.5))
    # Seed index s of a refined cell is the same draw as seed s of a plain, larger study.
    plain = quadjax.sweep(load_study(study_file, ["n_seeds=24", "refine=null"]), chunk_size=8)
    valid = ds["valid"].values
    for name in ("ise_position", "estimation_rms_position", "survival_time"):
        np.testing.assert_allclose(ds[name].values[valid], plain[name].values[valid], rtol=1e-11)
    assert study.refine_limits == (8, 24, None)


def test_refinement_is_deterministic_and_resumes_after_a_kill(refined, study_file, tmp_path):
    out, ds = refined

    def kill_at_the_first_round(index):
        if index == 0:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(load_study(study_file), tmp_path, chunk_size=8, progress=False,
                  on_chunk=lambda c: kill_at_the_first_round(c) if (tmp_path / "parts" / "refine-0000.npz").exists() else None)  # fmt: skip
    assert not (tmp_path / "results.zarr").exists()
    run_sweep(load_study(study_file), tmp_path, chunk_size=8, progress=False)
    assert_same_dataset(quadjax.open_results(tmp_path), ds)


def test_thresholds_are_part_of_a_refined_study_hash(study_file):
    study = load_study(study_file)
    assert load_study(study_file, ["metrics.position_tol=0.2"]).digest() != study.digest()
    plain = load_study(study_file, ["refine=null"])
    assert (
        load_study(study_file, ["refine=null", "metrics.position_tol=0.2"]).digest()
        == plain.digest()
    )


def test_refined_folder_plots_with_counts_per_cell(refined, tmp_path):
    import shutil

    out, ds = refined
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    made = quadjax.api.plot(copy, x="observer.theta", y="initial_error.magnitude")
    import pandas as pd

    frame = pd.read_csv(
        copy / "figures" / "success_by_observer.theta_x_initial_error.magnitude.csv"
    )
    np.testing.assert_array_equal(frame["n"].values, ds["n"].values.ravel())
    assert made["report"].exists()
    assert_equal_to_rounding(ds, quadjax.open_results(copy))
