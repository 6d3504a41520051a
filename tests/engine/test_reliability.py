"""Reliability: fuzzed input, numerical faults end to end, kills, write errors, concurrency."""

import errno
import os
import random
import shutil
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
import xarray as xr
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from quadjax.config.files import ConfigError
from quadjax.config.scenario import load_scenario, valid_scenario_keys
from quadjax.config.study import StudyConfig, load_study
from quadjax.engine import store
from quadjax.engine.runner import run_sweep
from quadjax.simulation.divergence import DIVERGENCE_REASONS

from ..helpers import assert_same_dataset, config, run

# -- fuzzing the loaders -------------------------------------------------------------------

KEYS = valid_scenario_keys() + list(StudyConfig.model_fields) + ["axes", "observer.thetaa", "", "1"]
scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True),
    st.text(max_size=8), st.sampled_from([".nan", ".inf", "1e-6", "pi/4"]),
)  # fmt: skip
values = st.recursive(
    scalars,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.sampled_from(KEYS), inner, max_size=4)
    ),
    max_leaves=12,
)
documents = st.dictionaries(st.sampled_from(KEYS), values, max_size=6)


def only_config_errors(loader, text, tmp_path):
    path = tmp_path / "fuzz.yaml"
    path.write_text(text)
    try:
        loader(path)
    except ConfigError as exc:
        message = str(exc)
        assert message.startswith(f"{path}: ") and "\n" not in message
    except Exception as exc:  # noqa: BLE001 - the point of the test
        pytest.fail(f"{type(exc).__name__}: {exc}\n--- input ---\n{text}")


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(document=documents)
def test_fuzzed_scenarios_never_raise_anything_else(tmp_path, document):
    only_config_errors(load_scenario, yaml.safe_dump(document), tmp_path)


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(document=documents)
def test_fuzzed_studies_never_raise_anything_else(tmp_path, document):
    document.setdefault("name", "fuzz")
    document["scenario"] = {"sim.t_final": 0.05, "metrics.transient": 0.0}
    only_config_errors(load_study, yaml.safe_dump(document), tmp_path)


@settings(
    max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(text=st.text(alphabet=st.sampled_from(list("{}[]:,- \n\t'\"#&*!|>%@`abc1.=")), max_size=60))
def test_fuzzed_yaml_text_never_raises_anything_else(tmp_path, text):
    only_config_errors(load_scenario, text, tmp_path)


def test_run_into_unwritable_output_is_refused_with_nothing_written(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    proc = subprocess.run(
        [sys.executable, "-m", "quadjax", "run", "configs/paper.yaml", "--out", str(blocker / "out")],
        capture_output=True, text=True,
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.startswith(
        f"quadjax: error: {blocker / 'out'}: output folder is not writable"
    )
    assert len(proc.stderr.strip().splitlines()) == 1


# -- numerical faults end to end -------------------------------------------------------------


def reason(metrics):
    return DIVERGENCE_REASONS[int(metrics["divergence_reason"])]


def test_vanishing_thrust_is_flagged():
    cfg = config(
        "reference.position=[0, 0, -20]", "controller.k_xi=100", "metrics.thrust_min_fraction=0.5",
        "sensor.noise_std=0", "sim.t_final=4", "metrics.transient=2",
    )  # fmt: skip
    metrics = run(cfg).metrics
    assert reason(metrics) == "thrust_singular" and 0 < float(metrics["divergence_time"]) < 4
    assert np.isnan(float(metrics["control_effort"])) and bool(metrics["diverged"])


def test_stiff_blow_up_at_large_theta_is_flagged_early():
    metrics = run(config("observer.theta=1000", "sim.t_final=3", "metrics.transient=2")).metrics
    assert reason(metrics) in ("state_bound", "non_finite")
    assert float(metrics["divergence_time"]) < 0.5


# -- interruptions, write errors, concurrency --------------------------------------------------

STUDY = """
name: reliable
scenario: {sim.t_final: 2.0, metrics.transient: 1.0}
axes:
  observer.theta: [1.5, 3.0]
n_seeds: 12
seed: 9
"""


@pytest.fixture(scope="module")
def study_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("reliable") / "reliable.yaml"
    path.write_text(textwrap.dedent(STUDY))
    return path


@pytest.fixture(scope="module")
def uninterrupted(study_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("uninterrupted")
    run_sweep(load_study(study_file), out, chunk_size=2, progress=False)
    return xr.open_zarr(out / "results.zarr").load()


@pytest.mark.slow
def test_repeated_sigkill_and_resume(study_file, uninterrupted, tmp_path):
    """Kill the sweep process at random moments, several times; the resumed dataset is exact."""
    out = tmp_path / "out"
    # The processes share a copy of the session's compilation cache, which holds the program of
    # the uninterrupted run: a process killed while writing a cache entry damages only the copy.
    shutil.copytree(os.environ["QUADJAX_CACHE_DIR"], tmp_path / "cache")
    env = dict(os.environ, QUADJAX_CACHE_DIR=str(tmp_path / "cache"))
    command = [sys.executable, "-m", "quadjax", "sweep", str(study_file), "--out", str(out),
               "--chunk-size", "2"]  # fmt: skip
    rng = random.Random(1)
    kills = 0
    for _ in range(4):
        proc = subprocess.Popen(
            command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        before = len(list((out / "parts").glob("*.npz"))) if (out / "parts").exists() else 0
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            done = len(list((out / "parts").glob("*.npz"))) if (out / "parts").exists() else 0
            if done > before:
                break
            time.sleep(0.005)
        time.sleep(rng.uniform(0.0, 0.3))
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            kills += 1
        proc.wait()
    assert kills >= 2
    finished = subprocess.run(command, env=env, capture_output=True, text=True)
    assert finished.returncode == 0, finished.stderr
    parts = sorted(p.name for p in (out / "parts").iterdir())
    assert parts == [f"chunk-{i:06d}.npz" for i in range(12)]  # none missing, none extra
    assert_same_dataset(xr.open_zarr(out / "results.zarr").load(), uninterrupted)


def test_temporary_file_of_a_killed_writer_is_removed(study_file, uninterrupted, tmp_path):
    run_sweep(load_study(study_file), tmp_path, chunk_size=2, progress=False)
    stale = tmp_path / "parts" / ".chunk-000003.npz.tmp-99999"
    stale.write_bytes(b"half a part")
    run_sweep(load_study(study_file), tmp_path, chunk_size=2, progress=False)  # nothing to compute
    assert not stale.exists()
    assert_same_dataset(xr.open_zarr(tmp_path / "results.zarr").load(), uninterrupted)


def test_write_error_keeps_no_half_written_part(study_file, uninterrupted, tmp_path, monkeypatch):
    out = tmp_path / "out"
    real_open = open
    written = []

    def failing_open(path, mode="r", *args, **kwargs):
        if "parts" in str(path) and "w" in mode:
            written.append(path)
            if len(written) == 3:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_open(path, mode, *args, **kwargs)

    monkeypatch.setattr("builtins.open", failing_open)
    with pytest.raises(store.StoreError, match="No space left on device"):
        run_sweep(load_study(study_file), out, chunk_size=2, progress=False)
    monkeypatch.undo()
    assert sorted(p.name for p in (out / "parts").iterdir()) == [
        "chunk-000000.npz",
        "chunk-000001.npz",
    ]
    run_sweep(load_study(study_file), out, chunk_size=2, progress=False)
    assert_same_dataset(xr.open_zarr(out / "results.zarr").load(), uninterrupted)


def test_damaged_part_is_recomputed(study_file, uninterrupted, tmp_path):
    out = tmp_path / "out"
    run_sweep(load_study(study_file), out, chunk_size=2, progress=False)
    (out / "parts" / "chunk-000004.npz").write_bytes(b"PK\x03\x04 truncated")
    report = run_sweep(load_study(study_file), out, chunk_size=2, progress=False)
    assert report.computed == 2
    assert_same_dataset(xr.open_zarr(out / "results.zarr").load(), uninterrupted)


def test_second_process_on_the_same_folder_is_refused(study_file, tmp_path):
    out = tmp_path / "out"
    env = dict(os.environ, QUADJAX_CACHE_DIR=str(tmp_path / "cache"))
    command = [sys.executable, "-m", "quadjax", "sweep", str(study_file), "--out", str(out)]
    first = subprocess.Popen(command + ["--chunk-size", "2"], env=env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)  # fmt: skip
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (out / "manifest.json").exists():
        time.sleep(0.01)
    second = subprocess.run(command, env=env, capture_output=True, text=True)
    first.wait()
    assert first.returncode == 0
    assert second.returncode == 2, second.stderr
    assert "another quadjax sweep (pid" in second.stderr and "Traceback" not in second.stderr


def test_same_study_twice_is_bit_identical_and_records_provenance(
    study_file, uninterrupted, tmp_path
):
    run_sweep(load_study(study_file), tmp_path, chunk_size=2, progress=False)
    again = xr.open_zarr(tmp_path / "results.zarr").load()
    assert_same_dataset(again, uninterrupted)
    resolved = yaml.safe_load(again.attrs["study"])
    assert resolved["seed"] == 9 and resolved["n_seeds"] == 12
    assert resolved["scenario"]["observer"]["S0"] == 1.0  # every default is recorded
    assert "jax" in again.attrs["versions"] and again.attrs["git_commit"]


def test_a_damaged_store_is_named_and_repaired_from_its_parts(study_file, uninterrupted, tmp_path):
    """A chunk of one variable overwritten: opening names the store, the variable and the
    remedy; --repair rebuilds the store and recomputes only the damaged part."""
    import quadjax

    out = tmp_path / "out"
    run_sweep(load_study(study_file), out, chunk_size=2, progress=False)
    chunk = next(p for p in (out / "results.zarr" / "final_position_error").iterdir()
                 if not p.name.startswith("."))  # fmt: skip
    chunk.write_bytes(os.urandom(64))
    with pytest.raises(quadjax.ResultsError) as info:
        quadjax.open_results(out)
    assert str(info.value).startswith(f"{out / 'results.zarr'}: variable 'final_position_error' ")
    assert str(info.value).endswith(
        f"rebuild it from the sweep's parts with quadjax sweep {out} --repair"
    )
    (out / "parts" / "chunk-000003.npz").write_bytes(b"PK\x03\x04 truncated")
    report = run_sweep(load_study(out / "study.yaml"), out, chunk_size=2, progress=False,
                       repair=True)  # fmt: skip
    assert report.computed == 2  # one chunk of two trajectories, not the other eleven
    assert report.repaired == [
        "parts: 1 of 12 damaged or missing, recomputed now (2 trajectories)",
        "results.zarr: variable 'final_position_error' damaged; rebuilt from the parts",
    ]
    assert_same_dataset(quadjax.open_results(out), uninterrupted)
    again = run_sweep(load_study(out / "study.yaml"), out, chunk_size=2, progress=False,
                      repair=True)  # fmt: skip
    assert again.computed == 0
    assert again.repaired == ["parts: all 12 sound", "results.zarr: sound"]


def test_repair_needs_a_sweep_and_refuses_force(study_file, tmp_path):
    with pytest.raises(store.StoreError, match="holds no sweep to repair"):
        run_sweep(load_study(study_file), tmp_path / "empty", repair=True, progress=False)
    assert not (tmp_path / "empty").exists()
