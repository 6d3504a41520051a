"""Benchmark of quadjax on the paper's scenario (10 s horizon, noise on, output feedback).

    python studies/benchmark.py [--quick] [--out results/benchmark]      (or: quadjax bench)

Writes ``benchmark.json`` and ``benchmark.md`` into the output folder. Measures throughput
against batch size, cold compile and warm start (persistent compilation cache), peak memory of
sweeps, work-precision of the solver choices, the time of one gradient through the solve, and
baselines in the same run on the same machine: a SciPy ``solve_ivp`` loop, a vectorised NumPy
RK4 and the straightforward diffrax program (Tsit5, PID controller, ``jump_ts`` at the samples).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import platform
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import quadjax  # noqa: E402

# As the command line does: 64-bit unless QUADJAX_X64=0, one CPU device per core (or
# QUADJAX_CPU_DEVICES); the compilation cache only where a section measures it.
_devices = os.environ.get("QUADJAX_CPU_DEVICES")
quadjax.configure(
    x64=os.environ.get("QUADJAX_X64", "1") != "0", cpu_devices=int(_devices) if _devices else None
)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from quadjax import simulation as cl  # noqa: E402
from quadjax.engine import compile_per_device, in_sub_batches  # noqa: E402
from quadjax.tuning.config import TuneConfig  # noqa: E402

DEFAULT_ADJOINT_PRECISION = TuneConfig.model_fields["adjoint_precision"].default

HORIZON = ["sim.t_final=10", "metrics.transient=5"]


def paper(*overrides):
    scenario = quadjax.Scenario.from_mapping({}, "<benchmark>", [*HORIZON, *overrides])
    return scenario, scenario.params(), scenario.spec()


def broadcast(scenario, n):
    return jax.tree.map(lambda leaf: jnp.broadcast_to(leaf, (n, *jnp.shape(leaf))), scenario)


def device_runner(scenario, spec, batch, output=lambda result: result.metrics["iae_position"]):
    """``run(keys)`` over ``batch`` noise keys the way sweeps run: split over the local devices
    (at least 2 trajectories each), one compiled single-device program per device, in
    sub-batches of at most ``quadjax.engine.sub_batch_size()``."""

    devices = jax.local_devices()[: max(1, min(jax.local_device_count(), batch // 2))]
    size = -(-batch // len(devices))
    program = jax.jit(
        in_sub_batches(
            lambda keys: output(cl.simulate_batch(broadcast(scenario, len(keys)), keys, spec))
        )
    )
    example = jax.random.split(jax.random.key(0), size)
    executables = compile_per_device(program, (example,), devices)

    def run(keys):
        parts = [jax.device_put(keys[i * size : (i + 1) * size], d) for i, d in enumerate(devices)]
        return jnp.concatenate(
            [jax.device_get(x) for x in [f(p) for f, p in zip(executables, parts)]]
        )

    return run


def timed(fn, *args, repeats=1):
    """Best wall time of ``repeats`` calls (after one warm-up call)."""
    jax.block_until_ready(fn(*args))
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - start)
    return best


def throughput(batches):
    _, scenario, spec = paper()
    rows = []
    for batch in batches:
        run = device_runner(scenario, spec, batch)
        keys = jax.random.split(jax.random.key(0), batch)
        seconds = timed(run, keys, repeats=2 if batch <= 1024 else 1)
        rows.append({"batch": batch, "seconds": seconds, "trajectories_per_s": batch / seconds})
        print(f"  batch {batch:>6}: {batch / seconds:8.1f} trajectories/s", flush=True)
    return rows


DESIGNS = {
    # label: overrides of the paper's scenario (the rival designs of docs/designs.md)
    "paper (riccati + smc)": (),
    "super_twisting": ("controller.kind=super_twisting", "controller.switching=sign"),
    "integral": ("controller.kind=integral",),
    "high_gain": ("observer.kind=high_gain",),
    "ekf": ("observer.kind=ekf",),
    "limited rotors": ("plant.actuators=limited",),
    "lagged motors": ("plant.actuators=lagged",),
    "drag + Dryden gusts": (
        "plant.aerodynamics=linear", "plant.drag=0.1", "disturbance.gust_intensity=2",
    ),
}  # fmt: skip


def designs(batch=1024):
    """Throughput of each design at one batch size, and its compile time (empty in-memory
    cache, persistent cache off), on the same machine in one run."""
    rows = []
    for label, overrides in DESIGNS.items():
        scenario, params, spec = paper(*overrides)
        start = time.perf_counter()
        run = device_runner(params, spec, batch)
        compile_s = time.perf_counter() - start
        keys = jax.random.split(jax.random.key(0), batch)
        seconds = timed(run, keys, repeats=2)
        rows.append({"design": label, "overrides": list(overrides), "batch": batch,
                     "compile_s": compile_s, "trajectories_per_s": batch / seconds})  # fmt: skip
        print(f"  {label:>22}: {batch / seconds:8.1f} trajectories/s, compile {compile_s:.1f} s",
              flush=True)  # fmt: skip
    return rows


START_SCRIPT = """
import time
start = time.perf_counter()
import sys
from pathlib import Path
import quadjax
from quadjax.runtime import configure_from_environment
from quadjax.engine import run_sweep
configure_from_environment()  # what every quadjax command does first
first = []
run_sweep(quadjax.load_study(sys.argv[1]), Path(sys.argv[2]), progress=False,
          on_chunk=lambda chunk: first.append(time.perf_counter() - start))
print({"first_result_s": first[0], "total_s": time.perf_counter() - start})
"""


def compile_times(n_trajectories=64):
    """Cold start (empty cache) and warm start (cache filled) of a sweep in fresh processes:
    seconds from process start to the first computed chunk of 64 trajectories, and to the
    written dataset (what ``quadjax sweep`` runs)."""
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        study = tmp / "start.yaml"
        study.write_text(
            f"name: start\nscenario: {{sim.t_final: 10, metrics.transient: 5}}\n"
            f"n_seeds: {n_trajectories}\n"
        )
        env = dict(os.environ, QUADJAX_CACHE_DIR=str(tmp / "cache"))
        results = {}
        for name in ("cold", "warm"):
            proc = subprocess.run(
                [sys.executable, "-c", START_SCRIPT, str(study), str(tmp / name)],
                env=env, check=True, capture_output=True, text=True,
            )  # fmt: skip
            results[name] = eval(proc.stdout.strip().splitlines()[-1])  # noqa: S307 (our own dict)
        start = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import quadjax.cli"], env=env, check=True)
        results["import_s"] = time.perf_counter() - start
    print(
        f"  cold start {results['cold']['first_result_s']:.1f} s; warm start "
        f"{results['warm']['first_result_s']:.1f} s (import alone {results['import_s']:.1f} s)"
    )
    return results


def sweep_memory(n_trajectories, horizon_s, chunk_size=1024):
    """``quadjax sweep`` over n noise seeds in fresh processes: peak resident memory (GB) and
    wall time with an empty compilation cache, then the wall time again with the cache filled
    (the sustained rate: compilation is paid once per study). Wall times are of the whole
    process, from its start (imports included) to its exit."""
    with tempfile.TemporaryDirectory() as tmp:
        study = Path(tmp) / "memory.yaml"
        study.write_text(
            textwrap.dedent(
                f"""
                name: memory
                scenario: {{sim.t_final: {horizon_s}, metrics.transient: {horizon_s / 2}}}
                n_seeds: {n_trajectories}
                """
            )
        )
        code = (
            "import resource, sys, time; from quadjax.cli import main; "
            "sys.argv = ['quadjax', 'sweep', sys.argv[1], '--out', sys.argv[2], "
            f"'--chunk-size', '{chunk_size}']; t = time.perf_counter()\n"
            "try: main()\nexcept SystemExit: pass\n"
            "print({'peak_gb': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20, "
            "'wall_s': time.perf_counter() - t})"
        )
        env = dict(os.environ, QUADJAX_CACHE_DIR=str(Path(tmp) / "cache"))
        runs = []
        for out in ("cold", "warm"):
            start = time.perf_counter()
            proc = subprocess.run(
                [sys.executable, "-c", code, str(study), str(Path(tmp) / out)],
                capture_output=True, text=True, env=env,
            )  # fmt: skip
            run = eval(proc.stdout.strip().splitlines()[-1])  # noqa: S307 (our own dict)
            run["wall_s"] = time.perf_counter() - start  # the whole process, imports included
            runs.append(run)
    cold, warm = runs
    result = {
        "n_trajectories": n_trajectories,
        "horizon_s": horizon_s,
        "peak_gb": max(cold["peak_gb"], warm["peak_gb"]),
        "wall_s": cold["wall_s"],
        "trajectories_per_s": n_trajectories / cold["wall_s"],
        "warm_wall_s": warm["wall_s"],
        "warm_trajectories_per_s": n_trajectories / warm["wall_s"],
    }
    print(
        f"  {n_trajectories} trajectories ({horizon_s} s): peak {result['peak_gb']:.2f} GB; "
        f"{cold['wall_s']:.0f} s cold ({result['trajectories_per_s']:.0f} trajectories/s), "
        f"{warm['wall_s']:.0f} s warm ({result['warm_trajectories_per_s']:.0f} trajectories/s)"
    )
    return result


def final_positions(scenario, spec, keys):
    run = device_runner(scenario, spec, len(keys), lambda result: result.final_state.X[:, :3])
    return run, run(keys)


STEPS = (0.01, 0.005, 0.01 / 3, 0.0025)


@functools.cache
def reference_final_positions(batch):
    """Final positions of seeds ``key(1)`` split ``batch`` ways, by Dopri8 at dt = 0.01/128."""
    _, scenario, spec = paper()
    keys = jax.random.split(jax.random.key(1), batch)
    tight = dataclasses.replace(spec, solver="dopri8", dt=0.01 / 128)
    return keys, np.asarray(final_positions(scenario, tight, keys)[1])


def work_precision(batch=64):
    _, scenario, spec = paper()
    keys, reference = reference_final_positions(batch)
    rows = []
    for solver in ("heun", "bosh3", "rk4", "tsit5", "dopri5"):
        for dt in STEPS:
            run, x = final_positions(
                scenario, dataclasses.replace(spec, solver=solver, dt=dt), keys
            )
            seconds = timed(run, keys, repeats=3)
            errors = np.asarray(jnp.linalg.norm(x - reference, axis=1))
            rows.append({"solver": solver, "dt": dt, "seeds": batch,
                         "max_final_position_error_m": float(errors.max()),
                         "median_final_position_error_m": float(np.median(errors)),
                         "trajectories_per_s": batch / seconds})  # fmt: skip
            print(
                f"  {solver:6} dt={dt:<7.5f} error max {errors.max():.1e} m, median "
                f"{np.median(errors):.1e} m  {batch / seconds:7.1f} traj/s"
            )
    return rows


FLOAT32_SCRIPT = """
import json, sys, time
sys.path.insert(0, {here!r})
import jax, numpy as np
from benchmark import device_runner, final_positions, paper, timed
_, scenario, spec = paper()
x = np.asarray(final_positions(scenario, spec, jax.random.split(jax.random.key(1), {batch}))[1])
big = jax.random.split(jax.random.key(0), 1024)
run_big = device_runner(scenario, spec, 1024)
print(json.dumps({{"final_positions": x.tolist(), "trajectories_per_s": 1024 / timed(run_big, big)}}))
"""


def float32_mode(batch=64):
    """The default solver in 32-bit floats (QUADJAX_X64=0): speed, and error against 64 bits."""
    _, reference = reference_final_positions(batch)
    script = FLOAT32_SCRIPT.format(here=str(HERE), batch=batch)
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True,
        env=dict(os.environ, QUADJAX_X64="0"),
    )  # fmt: skip
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    errors = np.linalg.norm(np.asarray(result.pop("final_positions")) - reference, axis=1)
    result.update(max_final_position_error_m=float(errors.max()),
                  median_final_position_error_m=float(np.median(errors)))  # fmt: skip
    print(
        f"  float32: {result['trajectories_per_s']:.0f} trajectories/s, error max "
        f"{errors.max():.1e} m, median {np.median(errors):.1e} m"
    )
    return result


GRADIENT_SCRIPT = """
import json, resource, sys, time
start = time.perf_counter()
import jax, jax.numpy as jnp
from quadjax.runtime import configure_from_environment
configure_from_environment()
from quadjax.tuning.config import load_tuning
from quadjax.tuning.objective import Cost, Stream, evaluate, kept, seed_block, value_and_gradient
GRADIENTS = {"reverse32": ("reverse", 32), "reverse64": ("reverse", 64), "forward": ("forward", 64)}
names, batch, horizon = sys.argv[1].split(","), int(sys.argv[2]), float(sys.argv[3])  # of GRADIENTS
repeats, split = int(sys.argv[5]), sys.argv[6] == "passes"
tuning = load_tuning(sys.argv[4], [f"sim.t_final={horizon}", f"metrics.transient={horizon / 2}"])
stream = Stream.of(tuning.stream("train"))
static = dict(gains=tuning.gains, spec=tuning.scenario.spec(),
              cost=Cost.of(tuning.config.objective, tuning.config.smoothing))
def how(name):
    return dict(zip(("mode", "adjoint_precision"), GRADIENTS[name]))
# What `quadjax tune` runs: kept modules, so that a filled cache also skips tracing.
gradients = {name: kept(value_and_gradient, **static, **how(name)) for name in names}
evaluate = kept(evaluate, **static)
z = jnp.asarray(tuning.gains.coordinates(tuning.start_values()))
seeds = jnp.asarray(seed_block(0, batch))
rows = jnp.broadcast_to(z, (batch, z.shape[0]))
def timed(fn, *args):  # seconds of one call, and its result
    t0 = time.perf_counter(); out = jax.block_until_ready(fn(*args)); return time.perf_counter() - t0, out
out = {}
for name, gradient in gradients.items():
    first, (value, grad, _) = timed(gradient, z, seeds, stream)
    out[name] = {"first_call_s": first, "first_gradient_from_start_s": time.perf_counter() - start,
                 "value": float(value), "gradient": [float(g) for g in grad]}
peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # before the split below
timed(evaluate, rows, seeds, stream)
# This machine's speed varies by up to 2x within minutes: the solve and each gradient are timed
# in turn, and each keeps its fastest call.
solve_s, best = float("inf"), dict.fromkeys(names, float("inf"))
for _ in range(repeats):
    solve_s = min(solve_s, timed(evaluate, rows, seeds, stream)[0])
    for name, gradient in gradients.items():
        best[name] = min(best[name], timed(gradient, z, seeds, stream)[0])
for name in names:
    out[name].update(gradient_s=best[name], solve_s=solve_s, ratio=best[name] / solve_s)
if split:  # each reverse gradient as two programs: jax.vjp, then its pullback
    from quadjax.tuning.objective import compiler_options, objective, reverse_spec
    options = compiler_options(value_and_gradient)
    programs = {}
    for name in names:
        spec = reverse_spec(static["spec"], how(name)["adjoint_precision"])
        forward = jax.jit(lambda z_, s, st, spec=spec: jax.vjp(
            lambda zz: objective(zz, s, st, static["gains"], spec, static["cost"])[0], z_),
            compiler_options=options)
        pullback = jax.jit(lambda vjp_fn: vjp_fn(jnp.ones((), z.dtype))[0],
                           compiler_options=options)
        timed(pullback, timed(forward, z, seeds, stream)[1][1])
        programs[name] = forward, pullback
    for name in names:
        out[name].update(forward_pass_s=float("inf"), pullback_s=float("inf"))
    for _ in range(max(2, repeats - 1)):
        for name, (forward, pullback) in programs.items():
            t, (_, vjp_fn) = timed(forward, z, seeds, stream)
            out[name]["forward_pass_s"] = min(out[name]["forward_pass_s"], t)
            out[name]["pullback_s"] = min(out[name]["pullback_s"], timed(pullback, vjp_fn)[0])
print(json.dumps({"batch": batch, "horizon_s": horizon, "peak_gb": peak_gb, "gradients": out}))
"""

TUNE_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "tune_paper.yaml"


def _gradient_process(names, batch, horizon, env, repeats=4, passes=False):
    """One fresh process timing the gradients ``names`` (see GRADIENT_SCRIPT) and the solve."""
    proc = subprocess.run(
        [sys.executable, "-c", GRADIENT_SCRIPT, names, str(batch), str(horizon), str(TUNE_CONFIG),
         str(repeats), "passes" if passes else "-"],
        env=env, capture_output=True, text=True,
    )  # fmt: skip
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-2000:])
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    rows = result.pop("gradients")
    return {name: {**result, **row} for name, row in rows.items()}


def tuning_gradient(batch=256, horizons=(2.5, 5.0, 10.0, 15.0), minibatches=8):
    """The gradient of the tuning objective (configs/tune_paper.yaml's free gains and cost)
    through the solve, each figure from a fresh process:

    - reverse mode (``jax.grad``, the default) with its reverse pass in 32 bits (the default)
      and in 64, and forward mode (``jax.jacfwd``) over ``batch`` ten-second trajectories: time
      against the forward solve of the same trajectories, first call with an empty compilation
      cache and with a filled one, peak memory, and how far the gradients differ;
    - where the reverse gradient's time goes: ``jax.vjp``'s forward pass and its pullback,
      timed as two programs, for each precision;
    - the spread of the gradient over ``minibatches`` minibatches of 64 seeds;
    - its norm against the horizon (64 seeds, the default precision)."""
    result = {"batch": batch}
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, QUADJAX_CACHE_DIR=str(Path(tmp) / "cache"))
        # each first call with an empty cache, in a process of its own
        for key, name, repeats in (
            ("reverse_cold", "reverse64", 4),
            ("reverse32_cold", "reverse32", 4),
            ("forward", "forward", 1),
        ):
            result[key] = _gradient_process(name, batch, 10.0, env, repeats)[name]
        # with the cache filled, both reverse gradients and the solve timed in turn
        warm = _gradient_process("reverse64,reverse32", batch, 10.0, env, 6, passes=True)
        result["reverse_warm"], result["reverse32_warm"] = warm["reverse64"], warm["reverse32"]
    for key in ("reverse_cold", "reverse32_cold", "forward", "reverse_warm", "reverse32_warm"):
        r = result[key]
        print(
            f"  {key}: gradient {r['gradient_s']:.2f} s = {r['ratio']:.1f}x the solve "
            f"({r['solve_s']:.2f} s); first call {r['first_call_s']:.1f} s; process peak "
            f"{r['peak_gb']:.2f} GB",
            flush=True,
        )
    for key, name in (("reverse_warm", "passes"), ("reverse32_warm", "passes32")):
        rw = result[key]
        result[name] = {
            "forward_pass_s": rw["forward_pass_s"],
            "pullback_s": rw["pullback_s"],
            "pullback_ratio": rw["pullback_s"] / rw["solve_s"],
        }
        print(
            f"  {key} as two programs: forward pass {rw['forward_pass_s']:.2f} s, pullback "
            f"{rw['pullback_s']:.2f} s = {result[name]['pullback_ratio']:.1f}x the solve",
            flush=True,
        )
    forward, reverse64, reverse = (
        np.asarray(result[key]["gradient"]) for key in ("forward", "reverse_warm", "reverse32_warm")
    )
    result["forward_reverse_max_rel_diff"] = float(
        np.max(np.abs(forward - reverse64)) / np.max(np.abs(forward))
    )
    # the 32-bit reverse pass against the 64-bit one: per component, and over the largest
    result["adjoint32_component_rel_diff"] = (
        np.abs(reverse - reverse64) / np.abs(reverse64)
    ).tolist()
    result["adjoint32_max_rel_diff"] = float(
        np.max(np.abs(reverse - reverse64)) / np.max(np.abs(reverse64))
    )
    print(
        f"  32- against 64-bit reverse pass: {result['adjoint32_max_rel_diff']:.1e} of the largest "
        f"component, at most {max(result['adjoint32_component_rel_diff']):.1e} of a component",
        flush=True,
    )
    # Spread over minibatches, in this process (one compilation for all of them).
    from quadjax.tuning.config import load_tuning
    from quadjax.tuning.objective import Cost, Stream, seed_block, value_and_gradient

    tuning = load_tuning(TUNE_CONFIG, [*(f"{k}={v}" for k, v in
                                         (item.split("=") for item in HORIZON))])  # fmt: skip
    stream = Stream.of(tuning.stream("train"))
    static = dict(gains=tuning.gains, spec=tuning.scenario.spec(),
                  cost=Cost.of(tuning.config.objective, tuning.config.smoothing))  # fmt: skip
    z = jnp.asarray(tuning.gains.coordinates(tuning.start_values()))
    grads = np.asarray([
        value_and_gradient(z, jnp.asarray(seed_block(64 * i, 64)), stream, **static, mode="reverse",
                           adjoint_precision=tuning.config.adjoint_precision)[1]
        for i in range(minibatches)
    ])  # fmt: skip
    mean, std = grads.mean(axis=0), grads.std(axis=0, ddof=1)
    result["minibatch"] = {
        "labels": tuning.gains.labels, "mean": mean.tolist(), "std": std.tolist(),
        "norm_mean": float(np.linalg.norm(mean)),
        "norm_std_over_minibatches": float(np.std(np.linalg.norm(grads, axis=1), ddof=1)),
        "relative_std": (std / np.maximum(np.abs(mean), 1e-300)).tolist(),
    }  # fmt: skip
    print(f"  64-seed minibatches: |mean gradient| {np.linalg.norm(mean):.3g}, relative std per "
          f"component {np.round(std / np.abs(mean), 2).tolist()}", flush=True)  # fmt: skip
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, QUADJAX_CACHE_DIR=str(Path(tmp) / "cache"))
        for horizon in horizons:
            name = f"reverse{DEFAULT_ADJOINT_PRECISION}"
            r = _gradient_process(name, 64, horizon, env, repeats=1)[name]
            norm = float(np.linalg.norm(r["gradient"]))
            rows.append({"horizon_s": horizon, "cost": r["value"], "gradient_norm": norm,
                         "gradient": r["gradient"]})  # fmt: skip
            print(
                f"  horizon {horizon:>5} s: cost {r['value']:.4g}, |gradient| {norm:.4g}",
                flush=True,
            )
    result["horizon"] = rows
    return result


def straightforward_diffrax(batch):
    """What a diffrax user writes first: one adaptive Tsit5 solve, jump_ts at the samples."""
    import diffrax

    _, scenario, spec = paper()
    times = jnp.arange(spec.n_samples) * spec.period

    def one(key):
        noise = cl.sensor_noise(key, scenario.noise_std, spec.n_samples, jnp.float64)

        def field(t, state, args):
            k = jnp.clip(jnp.floor(t * spec.rate_hz).astype(int), 0, spec.n_samples - 1)
            return cl.closed_loop_vector_field(t, state, (scenario, None, noise[k], spec))

        solution = diffrax.diffeqsolve(
            diffrax.ODETerm(field), diffrax.Tsit5(), 0.0, spec.t_final, spec.dt,
            cl.initial_state(scenario, spec),
            stepsize_controller=diffrax.PIDController(rtol=1e-6, atol=1e-8, jump_ts=times),
            max_steps=100_000,
        )  # fmt: skip
        return solution.ys.X[-1, :3]

    run = jax.jit(jax.vmap(one))
    keys = jax.random.split(jax.random.key(0), batch)
    seconds = timed(run, keys)
    return {"batch": batch, "trajectories_per_s": batch / seconds}


def baselines(quick):
    import baselines as base

    params = base.paper_params()
    _, _, spec = paper()
    out = {}
    batch = 64 if quick else 256
    rows = []
    for numpy_batch in (batch,) if quick else (256, 2048):  # its best batch is reported
        noise = base.noise_samples(0, numpy_batch, spec.n_samples, params.noise_std)
        start = time.perf_counter()
        base.simulate_numpy_rk4(params, noise, spec.dt, spec.t_final, spec.rate_hz)
        rows.append({"batch": numpy_batch,
                     "trajectories_per_s": numpy_batch / (time.perf_counter() - start)})  # fmt: skip
    out["numpy_rk4"] = max(rows, key=lambda row: row["trajectories_per_s"])
    noise = base.noise_samples(0, batch, spec.n_samples, params.noise_std)
    n_scipy = 1 if quick else 3  # a few trajectories, scaled: the loop's cost is linear
    start = time.perf_counter()
    for i in range(n_scipy):
        base.simulate_scipy(
            params, noise[i], spec.t_final, spec.rate_hz, rtol=1e-6, atol=1e-8, method="RK45"
        )
    out["scipy_loop"] = {
        "trajectories": n_scipy,
        "trajectories_per_s": n_scipy / (time.perf_counter() - start),
    }
    out["diffrax_straightforward"] = straightforward_diffrax(batch)
    for name, row in out.items():
        print(f"  {name:24} {row['trajectories_per_s']:9.2f} trajectories/s")
    return out


def markdown(report) -> str:
    settings = report["settings"]
    lines = [
        "# quadjax benchmark",
        "",
        f"Machine: {report['machine']}. Paper scenario, 10 s horizon, noise on, output feedback, "
        f"{settings['solver']} with dt = {settings['dt'] * 1e3:.2f} ms (the default), 64-bit. "
        f"Batches are split over {settings['devices']} CPU device(s), one per core.",
        "",
    ]
    if report.get("throughput"):
        lines += ["Throughput of the solve (one metric kept, as the baselines keep only the final "
                  "state):", "", "| batch | trajectories/s |", "|---|---|"]  # fmt: skip
        lines += [f"| {r['batch']} | {r['trajectories_per_s']:.1f} |" for r in report["throughput"]]
    if report.get("designs"):
        base = report["designs"][0]["trajectories_per_s"]
        lines += ["", f"Each design (docs/designs.md) at batch {report['designs'][0]['batch']}, "
                  "against the paper's in the same run; compilation with the persistent cache off:",
                  "", "| design | trajectories/s | relative to the paper's | compilation |",
                  "|---|---|---|---|"]  # fmt: skip
        lines += [f"| {r['design']} | {r['trajectories_per_s']:.1f} | "
                  f"{r['trajectories_per_s'] / base:.2f} | {r['compile_s']:.1f} s |"
                  for r in report["designs"]]  # fmt: skip
    if report.get("compile"):
        c = report["compile"]
        lines += ["", f"A sweep of 64 trajectories in a fresh process, from process start to the first "
                  f"computed results (to the written dataset): cold, empty cache "
                  f"{c['cold']['first_result_s']:.1f} s ({c['cold']['total_s']:.1f} s); warm, persistent "
                  f"cache filled {c['warm']['first_result_s']:.1f} s ({c['warm']['total_s']:.1f} s). "
                  f"Importing quadjax alone takes {c['import_s']:.1f} s.", ""]  # fmt: skip
    if report.get("memory"):
        lines += ["| `quadjax sweep`, all metrics | horizon | peak memory | wall, empty cache | "
                  "wall, cache filled (sustained) |", "|---|---|---|---|---|"]  # fmt: skip
        lines += [f"| {m['n_trajectories']} | {m['horizon_s']} s | {m['peak_gb']:.2f} GB | "
                  f"{m['wall_s']:.0f} s ({m['trajectories_per_s']:.0f} trajectories/s) | "
                  f"{m['warm_wall_s']:.0f} s ({m['warm_trajectories_per_s']:.0f} trajectories/s) |"
                  for m in report["memory"]]  # fmt: skip
    if report.get("work_precision"):
        n = report["work_precision"][0].get("seeds", "")
        lines += ["", f"Final-position error over {n} seeds against Dopri8 at dt = 0.01/128 on the same noise:", "",
                  "| solver | dt | max error | median error | trajectories/s |", "|---|---|---|---|---|"]  # fmt: skip
        lines += [f"| {r['solver']} | {r['dt'] * 1e3:.2f} ms | {r['max_final_position_error_m']:.1e} m | "
                  f"{r['median_final_position_error_m']:.1e} m | {r['trajectories_per_s']:.1f} |"
                  for r in report["work_precision"]]  # fmt: skip
    if report.get("float32"):
        f = report["float32"]
        lines += ["", f"32-bit floats (`QUADJAX_X64=0`), same solver and step: {f['trajectories_per_s']:.0f} "
                  f"trajectories/s at batch 1024; final-position error against the 64-bit reference: "
                  f"max {f['max_final_position_error_m']:.1e} m, median {f['median_final_position_error_m']:.1e} m."]  # fmt: skip
    if report.get("tuning_gradient"):
        g = report["tuning_gradient"]
        fw = g["forward"]
        reverse_rows = [(f"reverse (`grad`), {pass_}{note}", g[f"{key}_cold"], g[f"{key}_warm"])
                        for key, bits, pass_ in (("reverse", 64, "64-bit checkpointed loop"),
                                                 ("reverse32", 32, "32-bit pass from kept stage inputs"))
                        for note in [" (default)" if bits == DEFAULT_ADJOINT_PRECISION else ""]
                        if f"{key}_warm" in g]  # fmt: skip
        rw = reverse_rows[0][2]
        compile_forward = fw["first_call_s"] - fw["gradient_s"]
        lines += ["", f"Gradient of the tuning objective (configs/tune_paper.yaml: "
                  f"{len(g['minibatch']['labels'])} free values, mean ISE cost) over {g['batch']} "
                  f"ten-second trajectories. Each first call with an empty compilation cache ran "
                  "in a process of its own (the peak memory is that process's); with the cache "
                  "filled, one process timed the solve and both reverse gradients in turn, each "
                  "keeping its fastest call, since this machine's speed varies within minutes. "
                  f"The forward solve of the same trajectories ran at "
                  f"{g['batch'] / rw['solve_s']:.0f} trajectories/s there. Compilation is the "
                  "first call less one gradient's time (the forward mode's with the cache filled "
                  "by the reverse mode's runs, which it does not share):", "",
                  "| mode | gradient | forward solve | ratio | compilation, empty cache | "
                  "compilation, cache filled | peak memory |", "|---|---|---|---|---|---|---|"]  # fmt: skip
        lines += [f"| {name} | {w['gradient_s']:.2f} s | {w['solve_s']:.2f} s | {w['ratio']:.1f}x | "
                  f"{c['first_call_s'] - c['gradient_s']:.1f} s | {w['first_call_s'] - w['gradient_s']:.1f} s | "
                  f"{c['peak_gb']:.2f} GB |" for name, c, w in reverse_rows]  # fmt: skip
        lines += [f"| forward (`jacfwd`) | {fw['gradient_s']:.2f} s | {fw['solve_s']:.2f} s | "
                  f"{fw['ratio']:.1f}x | {compile_forward:.1f} s | | {fw['peak_gb']:.2f} GB |", "",
                  f"Forward mode and the 64-bit reverse pass agree to {g['forward_reverse_max_rel_diff']:.1e} "
                  "(largest difference over the largest component)."]  # fmt: skip
        if "adjoint32_max_rel_diff" in g:
            lines[-1] += (f" The 32-bit reverse pass differs from the 64-bit one by "
                          f"{g['adjoint32_max_rel_diff']:.1e} of the largest component, and by at most "
                          f"{max(g['adjoint32_component_rel_diff']):.1e} of a component.")  # fmt: skip
        lines.append("")
        if g.get("passes"):
            ps = g["passes"]
            text = ("Each reverse gradient split into two programs, `jax.vjp`'s forward pass and "
                    f"its pullback: the forward pass (stages looped, one carry kept a period) takes "
                    f"{ps['forward_pass_s']:.2f} s and the pullback (each period recomputed, then "
                    f"its stages transposed) {ps['pullback_s']:.2f} s, "
                    f"{ps['pullback_ratio']:.1f}x the solve by itself")  # fmt: skip
            if g.get("passes32"):
                p32 = g["passes32"]
                text += (f"; with the 32-bit pass, {p32['forward_pass_s']:.2f} s (stages "
                         f"looped, every stage's input kept) and {p32['pullback_s']:.2f} s "
                         f"(the stages transposed from them), {p32['pullback_ratio']:.1f}x")  # fmt: skip
            lines += [text + " (docs/performance.md).", ""]
        mb = g["minibatch"]
        lines += ["Spread of the gradient over 64-seed minibatches (std / |mean| per component): "
                  + ", ".join(f"{label} {r:.2f}" for label, r in zip(mb["labels"], mb["relative_std"]))
                  + ".", "", "| horizon | cost | gradient norm |", "|---|---|---|"]  # fmt: skip
        lines += [f"| {r['horizon_s']} s | {r['cost']:.4g} | {r['gradient_norm']:.4g} |"
                  for r in g["horizon"]]  # fmt: skip
        lines.append("")
    if report.get("baselines") and report.get("throughput"):
        best = max(r["trajectories_per_s"] for r in report["throughput"])
        lines += [
            "| program | trajectories/s | quadjax (best batch) is faster by |",
            "|---|---|---|",
        ]
        lines += [f"| quadjax (best batch) | {best:.1f} | 1 |"]
        lines += [f"| {name} (batch {row.get('batch', row.get('trajectories'))}) | "
                  f"{row['trajectories_per_s']:.2f} | {best / row['trajectories_per_s']:.1f}× |"
                  for name, row in report["baselines"].items()]  # fmt: skip
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (a smoke test)")
    parser.add_argument("--out", type=Path, default=Path("results/benchmark"))
    parser.add_argument("--skip", nargs="*", default=[], help="sections to skip")
    parser.add_argument("--batches", nargs="*", type=int, help="batch sizes for throughput")
    args = parser.parse_args(argv)
    batches = args.batches or ([1, 16, 64] if args.quick else [1, 16, 64, 256, 1024, 4096, 16384])
    _, _, spec = paper()
    report = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.platform()}, "
        f"jax {jax.__version__} on {jax.default_backend()}",
        "settings": {"solver": spec.solver, "dt": spec.dt, "devices": jax.local_device_count()},
    }
    sections = {
        "throughput": lambda: throughput(batches),
        "designs": lambda: designs(64 if args.quick else 1024),
        "compile": compile_times,
        "memory": lambda: (
            [sweep_memory(1000, 10.0)]
            if args.quick
            else [sweep_memory(10_000, 10.0), sweep_memory(100_000, 1.0)]
        ),
        "work_precision": lambda: work_precision(8 if args.quick else 64),
        "float32": lambda: float32_mode(8 if args.quick else 64),
        "tuning_gradient": lambda: (
            tuning_gradient(16, (1.0, 2.0), 2) if args.quick else tuning_gradient()
        ),
        "baselines": lambda: baselines(args.quick),
    }
    for name, section in sections.items():
        if name in args.skip:
            continue
        print(f"{name}:", flush=True)
        report[name] = section()
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "benchmark.json").write_text(json.dumps(report, indent=2) + "\n")
    (args.out / "benchmark.md").write_text(markdown(report))
    print(f"wrote {args.out}/benchmark.json and benchmark.md")


if __name__ == "__main__":
    main()
