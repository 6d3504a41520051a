"""Tuning end to end: both methods lower the cost, a killed run resumes to the same result, and
tuned.yaml is a scenario that quadjax run and quadjax sweep accept."""

import os
import shutil
import signal
import subprocess
import sys
import time

import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
import yaml

import quadjax
from quadjax.tuning.config import load_tuning
from quadjax.tuning.objective import Cost, Stream, evaluate, kept, seed_block

# Euler steps and a 1 s horizon keep the programs small; validation, test and a CMA-ES
# generation (4 candidates x 8 seeds) all evaluate 32 trajectories: one compilation.
TUNING = """\
name: small
base: paper.yaml
scenario: {sim.t_final: 1.0, metrics.transient: 0.5, sim.solver: euler, sim.dt: 0.01}
initial_error: {magnitude: {uniform: [0, 0.5]}}
randomize: {plant.m: {uniform: [0.9, 1.1], relative: true}}
free:
  observer.theta: [0.5, 8]
  controller.k_xi: [1, 100]
  controller.poles_xi: [-8, -0.25]
  controller.pole_psi: [-8, -0.25]
train: {n_seeds: 8}
validation: {n_seeds: 32, every: 2}
test: {n_seeds: 32}
optimizer: {learning_rate: 0.1}
baseline: cmaes
cmaes: {population: 4}
steps: 12
checkpoint_every: 2
"""

# One test worker runs this module, so that the tuning run below is made once.
pytestmark = pytest.mark.xdist_group("tune")


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tune")
    (folder / "small.yaml").write_text(TUNING)
    return folder, quadjax.tune(folder / "small.yaml", out=folder / "out")


@pytest.mark.slow
def test_both_methods_lower_the_training_and_validation_cost(tuned):
    _, result = tuned
    tuning = result.tuning
    stream = Stream.of(tuning.stream("train"))
    static = dict(gains=tuning.gains, spec=tuning.scenario.spec(),
                  cost=Cost.of(tuning.config.objective, tuning.config.smoothing))  # fmt: skip
    # the first four training minibatches, 32 trajectories: the program the tuning's
    # validation and test sets ran (kept, in this process)
    seeds = jnp.asarray(seed_block(0, 32))

    def training_cost(z):
        rows = jnp.broadcast_to(jnp.asarray(z), (32, tuning.gains.size))
        return float(jnp.mean(kept(evaluate, **static)(rows, seeds, stream)[0]))

    start = tuning.gains.coordinates(tuning.start_values())
    for method, run in result.runs.items():
        valid = [
            row["validation_cost"] for row in run.history if row["validation_cost"] is not None
        ]
        assert run.best_validation < valid[0], method
        assert training_cost(run.best_z) < training_cost(start), method
        assert run.skipped == 0
    assert result.runs["adam"].trajectories == 12 * 8
    assert result.runs["cmaes"].trajectories <= 12 * 8  # the same budget
    rows = {row["gains"]: row for row in result.table}
    assert set(rows) == {"paper", "start", "tuned (adam)", "tuned (cmaes)"}
    assert rows["tuned (adam)"]["mean_cost"] < rows["paper"]["mean_cost"]


@pytest.mark.slow
def test_outputs_and_tuned_yaml_round_trip_through_run_and_sweep(tuned, tmp_path):
    folder, result = tuned
    out = folder / "out"
    history = pd.read_csv(out / "history.csv")
    assert {"method", "step", "trajectories", "train_cost", "validation_cost", "gradient_norm",
            "observer.theta", "controller.poles_xi[2]"} <= set(history.columns)  # fmt: skip
    assert "<img" in (out / "report.html").read_text()
    trajectories = pd.read_csv(out / "test_trajectories.csv")
    assert len(trajectories) == 4 * 32  # paper, start and both tuned sets on the 32 test seeds
    assert {"gains", "seed", "cost", "success", "diverged", "drawn_plant_m"} <= set(trajectories)
    drawn = trajectories.pivot(index="seed", columns="gains", values="drawn_plant_m")
    assert drawn.nunique(axis=1).eq(1).all()  # every gain set flies the same test plants
    assert 0.9 * 0.56 <= drawn.min().min() and drawn.max().max() <= 1.1 * 0.56
    assert (
        "Plants drawn per seed: plant.m uniform [0.9, 1.1] x nominal"
        in (out / "report.html").read_text()
    )
    tuned_values = result.tuning.gains.values(jnp.asarray(result.runs["adam"].best_z))
    scenario = quadjax.Scenario.from_yaml(out / "tuned.yaml")
    assert scenario.observer.theta == pytest.approx(float(tuned_values["observer.theta"][0]))
    assert scenario.controller.poles_xi == pytest.approx(
        np.asarray(tuned_values["controller.poles_xi"]).tolist()
    )
    env = {**os.environ, "QUADJAX_CPU_DEVICES": "1"}
    run = subprocess.run(
        [sys.executable, "-m", "quadjax", "run", str(out / "tuned.yaml"), "--out", str(tmp_path / "run")],
        capture_output=True, text=True, env=env,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    study = tmp_path / "study.yaml"
    study.write_text(yaml.safe_dump({
        "name": "around-tuned", "base": str(out / "tuned.yaml"),
        "axes": {"sensor.noise_std": [0.1, 0.2]}, "n_seeds": 2,
    }))  # fmt: skip
    sweep = subprocess.run(
        [sys.executable, "-m", "quadjax", "sweep", str(study), "--out", str(tmp_path / "sweep")],
        capture_output=True, text=True, env=env,
    )  # fmt: skip
    assert sweep.returncode == 0, sweep.stderr
    ds = quadjax.open_results(tmp_path / "sweep")
    assert ds.sizes["seed"] == 2
    swept = yaml.safe_load(ds.attrs["study"])["scenario"]
    assert swept["observer"]["theta"] == scenario.observer.theta
    assert swept["controller"]["poles_xi"] == scenario.controller.poles_xi


@pytest.mark.slow
def test_a_killed_run_resumes_to_the_uninterrupted_result(tuned, tmp_path):
    folder, _ = tuned
    out = tmp_path / "killed"
    command = [
        sys.executable,
        "-m",
        "quadjax",
        "tune",
        str(folder / "small.yaml"),
        "--out",
        str(out),
    ]
    # Both processes share a copy of the session's compilation cache, which holds the programs
    # of the fixture's run: a process killed while writing a cache entry damages only the copy.
    cache = tmp_path / "cache"
    shutil.copytree(os.environ["QUADJAX_CACHE_DIR"], cache)
    env = {**os.environ, "QUADJAX_CPU_DEVICES": "1", "QUADJAX_CACHE_DIR": str(cache)}
    # Killed twice: once after the first checkpoint, once after a later one (resumed in between).
    checkpoint = out / "checkpoints" / "adam.pkl"
    for kill in range(2):
        seen = checkpoint.stat().st_mtime_ns if checkpoint.exists() else None
        proc = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)  # fmt: skip
        deadline = time.monotonic() + 300
        while (
            proc.poll() is None
            and time.monotonic() < deadline
            and (not checkpoint.exists() or checkpoint.stat().st_mtime_ns == seen)
        ):
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        assert checkpoint.exists() and not (out / "tuned.yaml").exists(), f"kill {kill}: too late"
    done = subprocess.run(command, env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    resumed = pd.read_csv(out / "history.csv")
    uninterrupted = pd.read_csv(folder / "out" / "history.csv")
    # every column but the wall time, which grows over each method's rows on resumption too
    for history in (resumed, uninterrupted):
        for _, rows in history.groupby("method"):
            assert rows["seconds"].is_monotonic_increasing
    pd.testing.assert_frame_equal(resumed.drop(columns="seconds"),
                                  uninterrupted.drop(columns="seconds"))  # fmt: skip
    assert (out / "tuned.yaml").read_text() == (folder / "out" / "tuned.yaml").read_text()
    assert (out / "heldout.csv").read_text() == (folder / "out" / "heldout.csv").read_text()


def test_a_folder_of_another_tuning_run_is_refused(tuned, tmp_path):
    folder, _ = tuned
    other = tmp_path / "other.yaml"
    other.write_text(TUNING.replace("steps: 12", "steps: 13"))
    proc = subprocess.run(
        [sys.executable, "-m", "quadjax", "tune", str(other), "--out", str(folder / "out")],
        capture_output=True, text=True,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "holds another tuning run" in proc.stderr and "--force" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert load_tuning(folder / "out" / "tune.yaml").config.steps == 12


def test_a_gradient_never_finite_stops_the_tuning_with_one_line(tuned, tmp_path, monkeypatch):
    """Every step's gradient non-finite: each is skipped and counted, and after
    ``nonfinite_limit`` in a row the tuning stops, saying so, with nothing tuned."""
    from quadjax.tuning import optimize

    folder, _ = tuned
    real_kept = optimize.kept

    def kept(fn, **static):
        if fn is not optimize.value_and_gradient:
            return real_kept(fn, **static)
        return lambda z, seeds, stream: (np.nan, np.full(np.shape(z), np.nan), {})

    monkeypatch.setattr(optimize, "kept", kept)
    out = tmp_path / "nan"
    with pytest.raises(optimize.TuneError) as info:
        quadjax.tune(folder / "small.yaml", out=out, overrides=["nonfinite_limit=3",
                                                                 "baseline=null"])  # fmt: skip
    assert str(info.value).startswith(
        f"{out}: adam: the training cost or its gradient was not finite for 3 steps in a row "
        "(steps 1-3; nonfinite_limit: 3); the tuning stopped with nothing tuned"
    )
    assert not (out / "tuned.yaml").exists()
    run = optimize.Session(load_tuning(out / "tune.yaml"), out, False).load("adam")
    assert run.step == 3 and run.skipped == 3
    assert [row["skipped"] for row in run.history[:3]] == [True, True, True]
