"""Adaptive maps: points placed on the boundary, decided sequentially, resumable, queryable."""

import math
import subprocess
import sys
import textwrap

import numpy as np
import pandas as pd
import pytest
import yaml
from scipy import stats

import quadjax
from quadjax.config.adaptive import to_unit
from quadjax.config.files import ConfigError
from quadjax.config.study import load_study
from quadjax.engine.adaptive import MapState, initial_unit, plan_round
from quadjax.engine.certificates import local_certificate_table
from quadjax.engine.runner import run_sweep

from ..helpers import subprocess_env

# The scenario of the sweep tests (tests/engine/test_sweep.py), so that both run one kernel.
STUDY = """
name: small_map
scenario:
  sim.t_final: 3.0
  metrics.transient: 2.0
  initial.X0: [2, 2, 3, 0, 0, 0, 0, 0, 0.7853981633974483, 0, 0, 0]
adaptive:
  axes:
    initial_error.magnitude: {bounds: [0.005, 0.5], scale: log}
    sensor.noise_std: {bounds: [0.0, 0.05]}
  budget: 200
  initial: 8
  batch: 4
  resolution: 0.05
n_seeds: 4
seed: 4
"""
CHUNK = 6  # the sweep tests' chunk size: the same compiled program


@pytest.fixture(scope="module")
def study_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("map") / "small_map.yaml"
    path.write_text(textwrap.dedent(STUDY))
    return path


@pytest.fixture(scope="module")
def map_folder(study_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("map-out")
    run_sweep(load_study(study_file), out, chunk_size=CHUNK, progress=False)
    return out


def assert_same_dataset(a, b):
    """The same variables, bit for bit (labels compared as strings)."""
    assert set(a.data_vars) == set(b.data_vars)
    for name in a.data_vars:
        x, y = a[name].values, b[name].values
        floating = np.issubdtype(x.dtype, np.floating)
        assert np.array_equal(x, y, equal_nan=floating), name


def spent_confidence(confidence, look):
    return 1 - (1 - confidence) * 6 / (math.pi**2 * look**2)


def test_a_map_stores_its_points_seeds_successes_and_sequential_decisions(map_folder):
    ds = quadjax.open_results(map_folder)
    study = load_study(map_folder / "study.yaml")
    n, k = ds["n"].values, ds["successes"].values
    # every point's seeds are 0..n-1, and its successes are those of its stored outcomes
    valid = ds["valid"].values
    assert all(valid[i, : n[i]].all() and not valid[i, n[i] :].any() for i in range(len(n)))
    assert np.array_equal(quadjax.success(ds).sum("seed").values, k)
    # the budget holds, whole looks only: a point's seeds double from n_seeds, to the cap
    assert n.sum() <= 200
    assert set(n) <= {4, 8, 16, 32, 64}
    assert ds.sizes["point"] > 8  # points were added beyond the initial design
    # the interval and labels of each point are Clopper-Pearson at its look's spent confidence
    look = 1 + np.log2(n / 4)
    alpha = 1 - spent_confidence(0.95, look)
    low = np.where(k > 0, stats.beta.ppf(alpha / 2, k, n - k + 1), 0.0)
    high = np.where(k < n, stats.beta.ppf(1 - alpha / 2, k + 1, n - k), 1.0)
    np.testing.assert_allclose(ds["ci_low"].values, low, rtol=1e-9)
    np.testing.assert_allclose(ds["ci_high"].values, high, rtol=1e-9)
    for level in (0.5, 0.9):
        expected = np.where(low >= level, "holds", np.where(high < level, "fails", "undecided"))
        assert np.array_equal(ds[f"label_{level:g}"].values, expected)
    # no added point is closer than the resolution (0.05 of the box, every axis) to another
    unit = to_unit(study.adaptive, {key: ds[key].values for key in study.adaptive.axes})
    for i in range(8, len(unit)):
        gap = np.abs(unit[:i] - unit[i]).max(axis=1)
        assert gap.min() >= 0.05 - 1e-12
    table = pd.read_csv(map_folder / "points.csv")
    assert list(table.columns) == [
        "initial_error.magnitude", "sensor.noise_std", "n", "successes", "success_rate",
        "ci_low", "ci_high", "label_0.5", "label_0.9", "round",
    ]  # fmt: skip
    assert np.array_equal(table["n"], n) and np.allclose(table["success_rate"], k / n)


def test_a_points_trajectories_are_those_of_a_grid_study_at_its_values(map_folder, tmp_path):
    """Same kernel, same seeds (common random numbers): a grid study through three of the map's
    points computes the same metrics."""
    ds = quadjax.open_results(map_folder)
    picks = [0, 9, int(ds.sizes["point"]) - 1]
    magnitudes = [float(ds["initial_error.magnitude"][i]) for i in picks]
    noises = [float(ds["sensor.noise_std"][i]) for i in picks]
    doc = textwrap.dedent(STUDY).split("adaptive:")[0] + textwrap.dedent(f"""
        axes:
          initial_error.magnitude: {magnitudes}
          sensor.noise_std: {noises}
        link: [[initial_error.magnitude, sensor.noise_std]]
        n_seeds: 4
        seed: 4
        pilot: false
    """)
    path = tmp_path / "grid.yaml"
    path.write_text(doc)
    run_sweep(load_study(path), tmp_path / "grid", chunk_size=CHUNK, progress=False)
    grid = quadjax.open_results(tmp_path / "grid")
    for j, i in enumerate(picks):
        for name in ("position_rms_window", "estimation_rms_position", "peak_tilt"):
            np.testing.assert_allclose(ds[name].values[i, :4],
                                       grid[name].values[j], rtol=1e-11)  # fmt: skip


def test_an_interrupted_map_resumes_to_the_same_result(study_file, map_folder, tmp_path):
    calls = []

    def interrupt(index):
        calls.append(index)
        if len(calls) == 8:  # the 6 chunks of the initial design, then 2 rounds
            raise KeyboardInterrupt

    out = tmp_path / "map"
    with pytest.raises(KeyboardInterrupt):
        run_sweep(load_study(study_file), out, chunk_size=CHUNK, progress=False,
                  on_chunk=interrupt)  # fmt: skip
    assert not (out / "results.zarr").exists()
    report = run_sweep(load_study(study_file), out, chunk_size=CHUNK, progress=False)
    assert 0 < report.computed < 200
    assert_same_dataset(quadjax.open_results(out), quadjax.open_results(map_folder))


@pytest.mark.slow
def test_two_processes_run_the_rounds_together(study_file, map_folder, tmp_path):
    """Each round's chunks are split over the processes (jax.distributed); process 0 plans."""
    import socket

    with socket.socket() as sock:
        sock.bind(("localhost", 0))
        port = sock.getsockname()[1]
    env = subprocess_env()
    out = tmp_path / "out"
    common = ["sweep", study_file, "--out", out, "--chunk-size", CHUNK,
              "--coordinator", f"localhost:{port}", "--num-processes", 2]  # fmt: skip
    procs = [
        subprocess.Popen([sys.executable, "-m", "quadjax", *map(str, common), "--process-id",
                          str(i)], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)  # fmt: skip
        for i in range(2)
    ]
    outputs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outputs
    ds, alone = quadjax.open_results(out), quadjax.open_results(map_folder)
    assert '"process_count": 2' in ds.attrs["devices"]
    assert len(list((out / "parts").glob("adaptive-0000-0001.npz"))) == 1  # process 1's chunk
    for name in alone.data_vars:
        x, y = ds[name].values, alone[name].values
        if np.issubdtype(x.dtype, np.floating):
            np.testing.assert_allclose(x, y, rtol=1e-11, equal_nan=True, err_msg=name)
        else:
            assert np.array_equal(x, y), name


def test_region_predicts_labels_anywhere_in_the_box(map_folder):
    ds = quadjax.open_results(map_folder)
    estimate = quadjax.region(map_folder, level=0.5)
    decided = ds["label_0.5"].values != "undecided"
    at_points = estimate.predict({key: ds[key].values for key in estimate.keys})
    assert at_points["label"].shape == (ds.sizes["point"],)
    # where a point is decided, the model agrees with its decision
    assert np.array_equal(at_points["label"][decided], ds["label_0.5"].values[decided])
    grid = estimate.predict({"initial_error.magnitude": np.full((3, 2), 0.01),
                             "sensor.noise_std": np.zeros((3, 2))})  # fmt: skip
    assert grid["probability"].shape == (3, 2)
    with pytest.raises(KeyError, match="missing sensor.noise_std"):
        estimate.predict({"initial_error.magnitude": [0.1]})
    grid_like = ds.copy()
    del grid_like.attrs["adaptive"]
    with pytest.raises(quadjax.ResultsError, match="not an adaptive map"):
        quadjax.region(grid_like)


def test_plot_draws_a_map_and_its_report(map_folder):
    made = quadjax.plot(map_folder)
    names = sorted(p.name for p in made["figures"])
    assert names == ["region_0.5.png", "region_0.9.png", "seeds_by_distance.png"]
    for name in ("region_0.5.csv", "region_0.9.csv", "seeds_by_distance.csv"):
        assert (map_folder / "figures" / name).exists()
    seeds = pd.read_csv(map_folder / "figures" / "seeds_by_distance.csv")
    total = int(quadjax.open_results(map_folder)["n"].sum())
    assert seeds.groupby("level")["seeds"].sum().tolist() == [total, total]
    page = made["report"].read_text()
    assert "Adaptive map: the budget and where it went" in page
    with pytest.raises(quadjax.SelectionError, match="--where sensor.noise_std=0.3: outside"):
        quadjax.plot(map_folder, where={"sensor.noise_std": 0.3})


def test_the_certificate_of_a_map_is_that_of_a_grid_point_at_its_values(map_folder):
    """Neither axis (the initial-error size, the noise) is read by the certificate, so every
    point of the map shares the certificate of the design itself: that of a one-point grid
    study of the same scenario, to rounding."""
    made = quadjax.plot(map_folder, certificate=True)
    table = made["certificate"]
    ds = quadjax.open_results(map_folder)
    assert len(table) == ds.sizes["point"] and table["locally_stable"].all()
    np.testing.assert_allclose(table["initial_error.magnitude"], ds["initial_error.magnitude"])
    assert (table["successes"] == ds["successes"].values).all()
    doc = yaml.safe_load(textwrap.dedent(STUDY))
    grid = load_study({"name": "one", "scenario": doc["scenario"], "n_seeds": 1, "pilot": False,
                       "axes": {"sensor.noise_std": [0.0]}})  # fmt: skip
    row = local_certificate_table(grid, level_sets=False).iloc[0]
    np.testing.assert_allclose(table["spectral_radius"], row["spectral_radius"], rtol=1e-12)
    assert (map_folder / "certificate.csv").is_file()
    assert "The local certificate (no level sets) holds at" in made["report"].read_text()


# -- the planner on synthetic outcomes (no simulation) ------------------------------------------


def synthetic_run(study, probability, rng, rounds=60):
    """The planner's rounds with Bernoulli outcomes of ``probability(unit)``."""
    unit = initial_unit(study)
    n0 = study.config.n_seeds
    p = probability(unit)
    state = MapState(unit, np.full(len(unit), n0), rng.binomial(n0, p), np.zeros(len(unit), int),
                     len(unit) * n0)  # fmt: skip
    plans = []
    for r in range(rounds):
        plan = plan_round(study, state, r)
        if plan.done:
            break
        plans.append(plan)
        m = len(plan.new_unit)
        state.unit = np.concatenate([state.unit, plan.new_unit])
        state.n = np.concatenate([state.n, np.zeros(m, int)])
        state.k = np.concatenate([state.k, np.zeros(m, int)])
        state.added = np.concatenate([state.added, np.full(m, r + 1)])
        # the seeds of each point continue from its last one, with no repeats
        for i in np.unique(plan.point):
            seeds = np.sort(plan.seed[plan.point == i])
            assert np.array_equal(seeds, np.arange(state.n[i], state.n[i] + len(seeds)))
        ok = rng.random(len(plan.point)) < probability(state.unit[plan.point])
        state.k += np.bincount(plan.point, ok, state.size).astype(int)
        state.n += np.bincount(plan.point, minlength=state.size)
        state.spent += len(plan.point)
    return state, plans


def box_study(tmp_path, **adaptive):
    settings = {"budget": 3000, "initial": 16, "batch": 8, "resolution": 0.02, **adaptive}
    doc = {
        "name": "synthetic",
        "scenario": {"sim.t_final": 3.0, "metrics.transient": 2.0},
        "adaptive": {"axes": {"observer.theta": {"bounds": [0.5, 16], "scale": "log"},
                              "sensor.noise_std": {"bounds": [0, 0.1]}}, **settings},
        "n_seeds": 8,
    }  # fmt: skip
    return load_study(doc)


def test_the_planner_puts_its_points_on_the_boundary_within_budget(tmp_path):
    study = box_study(tmp_path, levels=[0.5])
    boundary = 0.4  # success (97 %) where the first unit coordinate is below 0.4, else 3 %

    def probability(unit):
        return np.where(unit[:, 0] < boundary, 0.97, 0.03)

    state, plans = synthetic_run(study, probability, np.random.default_rng(0))
    assert state.spent <= 3000 and len(plans) > 3
    assert plan_round(study, state, len(plans)).reason.startswith("every point decided")
    added = state.added > 0
    gap = np.abs(state.unit[:, 0] - boundary)
    assert np.median(gap[added]) < 0.05 < np.median(gap[~added])
    # more than half the seeds went within 0.1 of the boundary (a fifth of the box)
    assert state.n[gap < 0.1].sum() > 0.5 * state.n.sum()
    # the model built from them labels the box right away from the boundary
    from quadjax.analysis.region import RateModel

    model = RateModel(state.unit, state.k, state.n)
    probe = np.random.default_rng(1).random((2000, 2))
    far = np.abs(probe[:, 0] - boundary) > 0.05
    truth = probe[far, 0] < boundary
    assert np.mean((model.probability(probe[far], 0.5) > 0.5) == truth) > 0.97


def test_a_level_near_the_rate_inside_the_region_takes_more_seeds(tmp_path):
    """Deciding p = 1 against 0.9 takes many seeds: looks double a point's seeds, 8, 16, 32,
    ... up to the cap of 16 n_seeds, and the budget is spent whole looks at a time."""
    study = box_study(tmp_path)

    def probability(unit):
        return np.where(unit[:, 0] < 0.4, 1.0, 0.0)

    state, plans = synthetic_run(study, probability, np.random.default_rng(0))
    assert set(state.n) <= {8, 16, 32, 64, 128} and state.n.max() == 128
    assert 3000 - 128 < state.spent <= 3000


def test_the_planner_is_deterministic_and_stops_when_nothing_is_uncertain(tmp_path):
    study = box_study(tmp_path, budget=100_000, initial=16)

    def everywhere(unit):
        return np.ones(len(unit))

    state, plans = synthetic_run(study, everywhere, np.random.default_rng(0))
    last = plan_round(study, state, len(plans))
    assert last.done and "every point decided" in last.reason
    assert (state.n >= 64).all()  # 0.9 is decided for p = 1 only with enough seeds
    again, plans_again = synthetic_run(study, everywhere, np.random.default_rng(0))
    assert len(plans) == len(plans_again)
    assert all(np.array_equal(a.new_unit, b.new_unit) and np.array_equal(a.point, b.point)
               for a, b in zip(plans, plans_again))  # fmt: skip


def test_the_rate_model_recovers_a_known_success_probability():
    """On a 12 x 12 grid of 200 Bernoulli draws each of p(x) = logistic(8 (x0 + x1 - 1)), the
    model's rate is within 0.04 of p everywhere, and P(p >= h) is on the right side of 1/2
    wherever p is 0.1 away from h."""
    from quadjax.analysis.region import RateModel, logit_observations

    k, var = logit_observations(np.array([3]), np.array([10]))
    assert np.isclose(k[0], np.log(3.5 / 7.5)) and np.isclose(var[0], 1 / (11 * 3.5 / 11 * 7.5 / 11))

    def truth(unit):
        return 1 / (1 + np.exp(-8 * (unit[:, 0] + unit[:, 1] - 1)))

    rng = np.random.default_rng(3)
    side = (np.arange(12) + 0.5) / 12
    unit = np.stack(np.meshgrid(side, side), -1).reshape(-1, 2)
    n = np.full(len(unit), 200)
    model = RateModel(unit, rng.binomial(n, truth(unit)), n)
    probe = rng.random((500, 2))
    mean, _ = model.latent(probe)
    assert np.abs(1 / (1 + np.exp(-mean)) - truth(probe)).max() < 0.04
    for level in (0.5, 0.9):
        clear = np.abs(truth(probe) - level) > 0.1
        above = model.probability(probe[clear], level) > 0.5
        assert np.array_equal(above, truth(probe[clear]) >= level)


# -- bad input --------------------------------------------------------------------------------


def study_with(**changes):
    doc = {
        "name": "bad",
        "adaptive": {"axes": {"observer.theta": {"bounds": [0.5, 16], "scale": "log"},
                              "sensor.noise_std": {"bounds": [0, 0.1]}}, "budget": 1000},
        "n_seeds": 8,
    }  # fmt: skip
    for key, value in changes.items():
        section = doc["adaptive"] if key != "top" else doc
        section.update(value) if key == "top" else section.__setitem__(key, value)
    return doc


@pytest.mark.parametrize("changes, message", [
    ({"axes": {"observer.theta": {"bounds": [16, 0.5]}, "sensor.noise_std": {"bounds": [0, 1]}}},
     "adaptive.axes.observer.theta.bounds: must be [low, high] with low < high"),
    ({"axes": {"observer.theta": {"bounds": [0, 16], "scale": "log"},
               "sensor.noise_std": {"bounds": [0, 1]}}},
     "adaptive.axes.observer.theta.bounds: a log axis needs positive bounds"),
    ({"levels": [0.5, 1.0]}, "adaptive.levels"),
    ({"budget": 100}, "adaptive.budget: 100 trajectories is less than the initial design"),
    ({"axes": {"sim.solver": {"bounds": [1, 2]}, "sensor.noise_std": {"bounds": [0, 1]}}},
     "adaptive.axes.sim.solver: cannot be swept: it changes the compiled program"),
    ({"axes": {"observer.theta": {"bounds": [1, 2]}}}, "adaptive.axes: needs 2 to 5 axes"),
    ({"axes": {"observer.theta": {"bounds": [-1, 2]}, "sensor.noise_std": {"bounds": [0, 1]}}},
     "adaptive.axes.observer.theta.bounds"),
    ({"top": {"axes": {"plant.m": [0.5, 0.6]}}}, "axes: an adaptive study places its own points"),
])  # fmt: skip
def test_bad_adaptive_sections_are_one_line_naming_the_key(changes, message):
    with pytest.raises(ConfigError) as caught:
        load_study(study_with(**changes))
    assert message in str(caught.value) and "\n" not in str(caught.value)


def test_the_command_line_refuses_a_bad_box_with_exit_2_and_writes_nothing(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(
        textwrap.dedent("""
        name: bad
        adaptive:
          axes:
            observer.theta: {bounds: [4, 1], scale: log}
            sensor.noise_std: {bounds: [0, 0.1]}
          budget: 1000
        n_seeds: 8
    """)
    )
    proc = subprocess.run([sys.executable, "-m", "quadjax", "sweep", str(path), "--out",
                           str(tmp_path / "out")], capture_output=True, text=True)  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0
    assert "adaptive.axes.observer.theta.bounds" in proc.stderr
    assert not (tmp_path / "out").exists()
