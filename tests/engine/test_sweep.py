"""The sweep engine end to end: dataset layout, determinism, resume, faults, scale-out."""

import os
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import time

import jax
import numpy as np
import pytest
import xarray as xr

import quadjax
from quadjax.config.study import load_study
from quadjax.engine import store
from quadjax.engine.evaluator import TrajectoryEvaluator
from quadjax.engine.kernel import make_kernel
from quadjax.engine.runner import run_sweep
from quadjax.simulation.divergence import DIVERGENCE_REASONS
from quadjax.simulation.metrics import METRIC_UNITS, SURVIVAL_METRICS

from ..helpers import assert_equal_to_rounding, assert_same_dataset, subprocess_env

STUDY = """
name: small
scenario:
  sim.t_final: 3.0
  metrics.transient: 2.0
  initial.X0: [2, 2, 3, 0, 0, 0, 0, 0, 0.7853981633974483, 0, 0, 0]
axes:
  initial_error.magnitude: [0.01, 1.5]
  sensor.noise_std: [0.0, 0.02]
n_seeds: 5
seed: 4
"""


@pytest.fixture(scope="module")
def study_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("study") / "small.yaml"
    path.write_text(textwrap.dedent(STUDY))
    return path


# The reference's chunk size: tests whose layout does not matter use it too, so that they run
# the program the reference compiled (from the session's compilation cache).
CHUNK = 6


@pytest.fixture(scope="module")
def reference_folder(study_file, tmp_path_factory):
    """The uninterrupted single-process run's results folder."""
    out = tmp_path_factory.mktemp("reference")
    run_sweep(load_study(study_file), out, chunk_size=CHUNK, progress=False)
    return out


@pytest.fixture(scope="module")
def reference(reference_folder):
    """The uninterrupted single-process run: other layouts reproduce it to rounding."""
    return xr.open_zarr(reference_folder / "results.zarr").load()


@pytest.fixture(scope="module")
def cli_env():
    return subprocess_env()


def cli(*args, env, check=True):
    proc = subprocess.run(
        [sys.executable, "-m", "quadjax", *map(str, args)], capture_output=True, text=True, env=env
    )
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def test_dataset_layout_and_success_direction(reference, study_file):
    ds = reference
    ok = quadjax.success(ds)
    assert list(ok.dims) == ["initial_error.magnitude", "sensor.noise_std", "seed"]
    assert ds["initial_error.magnitude"].values.tolist() == [0.01, 1.5]
    assert ds["sensor.noise_std"].values.tolist() == [0.0, 0.02]
    assert ds["seed"].values.tolist() == list(range(5))
    assert set(METRIC_UNITS) | set(SURVIVAL_METRICS) | {
        "noise_std",
        "diverged",
        "divergence_reason",
        "divergence_time",
    } == set(ds.data_vars)
    assert ds["divergence_reason"].attrs["flag_meanings"].split() == list(DIVERGENCE_REASONS)
    for key in ("study", "study_hash", "versions", "git_commit", "devices", "wall_time_s"):
        assert key in ds.attrs
    assert ds.attrs["study_hash"] == load_study(study_file).digest()
    # Starting at the set-point with a 1 cm estimate error and no noise: every run succeeds.
    success = ok.mean("seed")
    assert float(success.sel({"initial_error.magnitude": 0.01, "sensor.noise_std": 0.0})) == 1.0
    # A 1.5 norm initial error ruins the 3 s horizon: the rate drops.
    assert float(success.sel({"initial_error.magnitude": 1.5}).mean()) < 0.5
    # Seeds differ when there is noise, and are identical without it.
    rms = ds["estimation_rms_position"].sel({"initial_error.magnitude": 0.01})
    assert len(set(rms.sel({"sensor.noise_std": 0.02}).values.round(12))) == 5


def test_summary_and_resolved_study(reference, reference_folder, study_file):
    import pandas as pd

    out = reference_folder
    summary = pd.read_csv(out / "summary.csv")
    assert len(summary) == 4
    assert {"initial_error.magnitude", "sensor.noise_std", "success_rate", "n"} <= set(summary)
    assert {"position_rms_window_q05", "position_rms_window_q95"} <= set(summary)
    np.testing.assert_allclose(
        summary["success_rate"].values, quadjax.success(reference).mean("seed").values.ravel()
    )
    assert (out / "study.yaml").read_text().startswith("name: small")


# The sub-batch test runs the sweep's program of chunks of seven: one worker runs both.
shares_chunks_of_seven = pytest.mark.xdist_group("sweep-chunks-of-seven")


@pytest.mark.parametrize("chunk_size", [1, pytest.param(7, marks=shares_chunks_of_seven), 64])
def test_chunk_size_does_not_change_results(reference, study_file, tmp_path, chunk_size):
    run_sweep(load_study(study_file), tmp_path, chunk_size=chunk_size, progress=False)
    assert_equal_to_rounding(xr.open_zarr(tmp_path / "results.zarr").load(), reference)


@shares_chunks_of_seven
def test_sub_batches_do_not_change_results(study_file):
    study = load_study(study_file)
    index = np.arange(7)
    point, seed = index // study.config.n_seeds, index % study.config.n_seeds
    evaluator = TrajectoryEvaluator(study, jax.local_devices()[:1], 7)
    # The whole batch in one go: the sweep's own program for chunks of seven (the chunk-size
    # test's), against the same kernel run in sub-batches of three.
    whole = evaluator.evaluate_pairs(point, seed)
    inputs = evaluator.inputs(point, seed)
    in_threes = jax.device_get(make_kernel(study, sub_batch=3)(*inputs))  # 3 + 3 + 1 (+2 pad)
    for name in whole:
        np.testing.assert_allclose(in_threes[name], whole[name], rtol=1e-11, err_msg=name)


@pytest.mark.slow
def test_device_count_does_not_change_results(reference, study_file, tmp_path, cli_env):
    env = dict(cli_env, QUADJAX_CPU_DEVICES="2")
    cli("sweep", study_file, "--out", tmp_path / "two", "--chunk-size", 8, env=env)
    two = xr.open_zarr(tmp_path / "two" / "results.zarr").load()
    assert "cpu:1" in two.attrs["devices"]
    assert_equal_to_rounding(two, reference)
    # One SPMD program sharded over the devices agrees closely too.
    cli("sweep", study_file, "--out", tmp_path / "spmd", "--chunk-size", 8, "--spmd", env=env)
    spmd = xr.open_zarr(tmp_path / "spmd" / "results.zarr").load()
    for name in ("iae_position", "estimation_rms_position"):
        np.testing.assert_allclose(spmd[name], reference[name], rtol=1e-10)


@pytest.mark.slow
def test_killed_sweep_resumes_to_the_same_dataset(reference, study_file, tmp_path, cli_env):
    out = tmp_path / "out"
    args = [sys.executable, "-m", "quadjax", "sweep", study_file, "--out", out, "--chunk-size", 2]
    proc = subprocess.Popen(list(map(str, args)), env=cli_env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)  # fmt: skip
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list((out / "parts").glob("chunk-*.npz"))) < 2:
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done_before = len(list((out / "parts").glob("chunk-*.npz")))
    assert 2 <= done_before < 10 and not (out / "results.zarr").exists()
    result = cli("sweep", study_file, "--out", out, "--chunk-size", 2, env=cli_env)
    assert f"({20 - 2 * done_before} computed now" in result.stdout
    run_sweep(load_study(study_file), tmp_path / "uninterrupted", chunk_size=2, progress=False)
    uninterrupted = xr.open_zarr(tmp_path / "uninterrupted" / "results.zarr").load()
    resumed = xr.open_zarr(out / "results.zarr").load()
    assert_same_dataset(resumed, uninterrupted)  # same layout: bit for bit
    assert_equal_to_rounding(resumed, reference)
    assert len(list((out / "parts").glob("chunk-*.npz"))) == 10
    assert not list(out.glob(".*tmp*")) and not list((out / "parts").glob(".*"))


def test_changed_study_is_refused_then_forced(study_file, tmp_path, cli_env):
    out = tmp_path / "out"
    run_sweep(load_study(study_file), out, chunk_size=CHUNK, progress=False)
    changed = ["--set", "n_seeds=3", "--chunk-size", CHUNK]
    proc = cli("sweep", study_file, "--out", out, *changed, env=cli_env, check=False)
    assert proc.returncode == 2
    assert proc.stderr.startswith(f"quadjax: error: {out}: holds a different study")
    assert len(proc.stderr.strip().splitlines()) == 1
    cli("sweep", study_file, "--out", out, *changed, "--force", env=cli_env)
    assert xr.open_zarr(out / "results.zarr").sizes["seed"] == 3


def test_busy_output_folder_is_refused(study_file, tmp_path, cli_env):
    out = tmp_path / "out"
    with store.lock(out):
        proc = cli("sweep", study_file, "--out", out, env=cli_env, check=False)
    assert proc.returncode == 2
    assert "another quadjax sweep" in proc.stderr and "Traceback" not in proc.stderr


def test_diverging_grid_point_is_flagged_and_spares_its_neighbours(tmp_path):
    text = textwrap.dedent(
        """
        name: diverge
        scenario:
          sim.t_final: 3.0
          metrics.transient: 2.0
        axes:
          observer.theta: [2.0, 1000.0, 3.0]   # Theta = 1000: a stiff blow-up for RK4 at 5 ms
        n_seeds: 3
        """
    )
    (tmp_path / "s.yaml").write_text(text)
    run_sweep(load_study(tmp_path / "s.yaml"), tmp_path / "all", chunk_size=4, progress=False)
    ds = xr.open_zarr(tmp_path / "all" / "results.zarr").load()
    bad = ds.sel({"observer.theta": 1000.0})
    assert bool(bad["diverged"].all()) and not bool(quadjax.success(bad).any())
    # Diverged runs keep a finite cost signal: the time survived and the error up to it.
    np.testing.assert_array_equal(bad["survival_time"], bad["divergence_time"])
    assert bool(np.isfinite(bad["ise_position_survived"]).all())
    assert bool((bad["ise_position_survived"] > 0).all())
    assert all(DIVERGENCE_REASONS[int(r)] != "none" for r in bad["divergence_reason"].values)
    assert bool(((bad["divergence_time"] > 0) & (bad["divergence_time"] < 3)).all())
    assert bool(np.isnan(bad["iae_position"]).all())  # invalid metrics are NaN, never silent
    good = ds.drop_sel({"observer.theta": 1000.0})
    assert not bool(good["diverged"].any())
    (tmp_path / "g.yaml").write_text(text.replace("[2.0, 1000.0, 3.0]", "[2.0, 3.0]"))
    run_sweep(load_study(tmp_path / "g.yaml"), tmp_path / "good", chunk_size=4, progress=False)
    alone = xr.open_zarr(tmp_path / "good" / "results.zarr").load()
    assert_equal_to_rounding(good, alone)


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("localhost", 0))
        return sock.getsockname()[1]


@pytest.mark.slow
def test_two_processes_split_the_work(reference, study_file, tmp_path, cli_env):
    out, port = tmp_path / "out", free_port()
    common = ["sweep", study_file, "--out", out, "--chunk-size", CHUNK,
              "--coordinator", f"localhost:{port}", "--num-processes", 2]  # fmt: skip
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "quadjax", *map(str, common), "--process-id", str(i)],
            env=cli_env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        for i in range(2)
    ]
    outputs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outputs
    ds = xr.open_zarr(out / "results.zarr").load()
    assert '"process_count": 2' in ds.attrs["devices"]
    assert sorted(p.name for p in out.glob("timing-*.json")) == ["timing-0.json", "timing-1.json"]
    assert_equal_to_rounding(ds, reference)


@pytest.mark.slow
def test_kept_kernel_is_reused_and_a_damaged_one_rebuilt(reference, study_file, tmp_path, cli_env):
    # A cache folder of its own, which starts with the session's compiled programs but none of
    # its kept kernels: the kernel is kept here by the first sweep, and XLA compiles nothing
    # (the sweeps run in the reference's chunks, whose program the session compiled).
    cache = tmp_path / "cache"
    shutil.copytree(os.environ["QUADJAX_CACHE_DIR"], cache,
                    ignore=shutil.ignore_patterns("quadjax-kernels"))  # fmt: skip
    assert not (cache / "quadjax-kernels").exists()
    env = dict(cli_env, QUADJAX_CACHE_DIR=str(cache))
    chunks = ["--chunk-size", CHUNK]
    cli("sweep", study_file, "--out", tmp_path / "first", *chunks, env=env)
    kernels = list((cache / "quadjax-kernels").iterdir())
    assert len(kernels) == 1 and kernels[0].stat().st_size > 1000
    kernels[0].write_bytes(b"not a serialized module")
    cli("sweep", study_file, "--out", tmp_path / "second", *chunks, env=env)
    assert kernels[0].stat().st_size > 1000  # rebuilt
    cli("sweep", study_file, "--out", tmp_path / "third", *chunks, env=env)  # from the kept kernel
    first, second, third = (
        xr.open_zarr(tmp_path / name / "results.zarr").load()
        for name in ("first", "second", "third")
    )
    assert_same_dataset(first, second)
    assert_same_dataset(first, third)
    assert_equal_to_rounding(first, reference)
