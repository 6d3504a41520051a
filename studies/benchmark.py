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

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import quadjax  # noqa: E402
from quadjax import closed_loop as cl  # noqa: E402

HORIZON = ["sim.t_final=10", "metrics.transient=5"]


def paper(*overrides):
    cfg = quadjax.load_scenario(None, [*HORIZON, *overrides])
    return cfg, cfg.to_scenario(), cfg.to_spec()


def timed(fn, *args, repeats=1):
    """Best wall time of ``repeats`` calls (after one warm-up call)."""
    jax.block_until_ready(fn(*args))
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - start)
    return best


def batched_metrics(scenario, spec):
    return jax.jit(jax.vmap(lambda key: cl.simulate(scenario, key, spec).metrics["iae_position"]))


def throughput(batches):
    _, scenario, spec = paper()
    run = batched_metrics(scenario, spec)
    rows = []
    for batch in batches:
        keys = jax.random.split(jax.random.key(0), batch)
        seconds = timed(run, keys, repeats=2 if batch <= 1024 else 1)
        rows.append({"batch": batch, "seconds": seconds, "trajectories_per_s": batch / seconds})
        print(f"  batch {batch:>6}: {batch / seconds:8.1f} trajectories/s", flush=True)
    return rows


COMPILE_SCRIPT = """
import time
start = time.perf_counter()
import jax, quadjax
from quadjax import closed_loop as cl
jax.config.update("jax_compilation_cache_dir", {cache!r})
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
cfg = quadjax.load_scenario(None, {horizon!r})
scenario, spec = cfg.to_scenario(), cfg.to_spec()
run = jax.jit(jax.vmap(lambda k: cl.simulate(scenario, k, spec).metrics["iae_position"]))
keys = jax.random.split(jax.random.key(0), 64)
t0 = time.perf_counter()
compiled = run.lower(keys).compile()
t1 = time.perf_counter()
jax.block_until_ready(compiled(keys))
print({{"import_s": t0 - start, "compile_s": t1 - t0, "first_result_s": time.perf_counter() - start}})
"""


def compile_times():
    """Cold compile (empty cache) and warm start (cache filled), each in a fresh process."""
    with tempfile.TemporaryDirectory() as cache:
        script = COMPILE_SCRIPT.format(cache=cache, horizon=HORIZON)
        results = []
        for _ in range(2):
            proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
            results.append(eval(proc.stdout.strip().splitlines()[-1]))  # noqa: S307 (our own dict)
    cold, warm = results
    print(f"  cold compile {cold['compile_s']:.1f} s; warm start {warm['first_result_s']:.1f} s")
    return {"cold": cold, "warm": warm}


def sweep_memory(n_trajectories, horizon_s, chunk_size=1024):
    """Peak resident memory (GB) of ``quadjax sweep`` over n noise seeds, in a fresh process."""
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
        proc = subprocess.run(
            [sys.executable, "-c", code, str(study), str(Path(tmp) / "out")],
            capture_output=True, text=True,
        )  # fmt: skip
        result = eval(proc.stdout.strip().splitlines()[-1])  # noqa: S307 (our own dict)
    result.update(n_trajectories=n_trajectories, horizon_s=horizon_s)
    print(f"  {n_trajectories} trajectories ({horizon_s} s): peak {result['peak_gb']:.2f} GB")
    return result


def final_positions(scenario, spec, keys):
    run = jax.jit(jax.vmap(lambda key: cl.simulate(scenario, key, spec).final_state.X[:3]))
    return run, run(keys)


def work_precision(batch=32):
    import dataclasses

    _, scenario, spec = paper()
    keys = jax.random.split(jax.random.key(1), batch)
    reference = final_positions(
        scenario, dataclasses.replace(spec, solver="dopri8", dt=0.01 / 128), keys
    )[1]
    rows = []
    for solver in ("heun", "bosh3", "rk4", "tsit5", "dopri5"):
        for dt in (0.01, 0.005, 0.0025):
            run, x = final_positions(
                scenario, dataclasses.replace(spec, solver=solver, dt=dt), keys
            )
            seconds = timed(run, keys)
            errors = np.asarray(jnp.linalg.norm(x - reference, axis=1))
            rows.append({"solver": solver, "dt": dt, "max_final_position_error_m": float(errors.max()),
                         "median_final_position_error_m": float(np.median(errors)),
                         "trajectories_per_s": batch / seconds})  # fmt: skip
            print(
                f"  {solver:6} dt={dt:<7} error max {errors.max():.1e} m, median "
                f"{np.median(errors):.1e} m  {batch / seconds:7.1f} traj/s"
            )
    return rows


def gradient_time(batch=64):
    import equinox as eqx

    _, scenario, spec = paper()
    keys = jax.random.split(jax.random.key(2), batch)

    def cost(gains):
        k_xi, theta = gains
        s = eqx.tree_at(lambda t: (t.controller.k_xi, t.observer.theta), scenario, (k_xi, theta))
        per_trajectory = jax.vmap(lambda key: cl.simulate(s, key, spec).metrics["ise_position"])
        return jnp.mean(per_trajectory(keys))

    grad = jax.jit(jax.grad(cost))
    gains = (jnp.asarray(10.0), jnp.asarray(2.0))
    start = time.perf_counter()
    jax.block_until_ready(grad(gains))
    compile_and_first = time.perf_counter() - start
    seconds = timed(grad, gains)
    print(
        f"  gradient over {batch} trajectories: {seconds:.2f} s (first call {compile_and_first:.1f} s)"
    )
    return {"batch": batch, "seconds": seconds, "first_call_s": compile_and_first}


def straightforward_diffrax(batch):
    """What a diffrax user writes first: one adaptive Tsit5 solve, jump_ts at the samples."""
    import diffrax

    _, scenario, spec = paper()
    times = jnp.arange(spec.n_samples) * spec.period

    def one(key):
        noise = scenario.noise_std * jax.random.normal(key, (spec.n_samples, 4))

        def field(t, state, args):
            k = jnp.clip(jnp.floor(t * spec.rate_hz).astype(int), 0, spec.n_samples - 1)
            return cl.closed_loop_vector_field(t, state, (scenario, None, noise[k], spec))

        solution = diffrax.diffeqsolve(
            diffrax.ODETerm(field), diffrax.Tsit5(), 0.0, spec.t_final, spec.dt,
            cl.initial_state(scenario),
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
    noise = base.noise_samples(0, batch, spec.n_samples, params.noise_std)
    start = time.perf_counter()
    base.simulate_numpy_rk4(params, noise, spec.dt, spec.t_final, spec.rate_hz)
    out["numpy_rk4"] = {"batch": batch, "trajectories_per_s": batch / (time.perf_counter() - start)}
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
    lines = [
        "# quadjax benchmark",
        "",
        f"Machine: {report['machine']}. Paper scenario, 10 s horizon, noise on, output feedback, "
        f"RK4 with dt = 5 ms, 64-bit.",
        "",
        "| batch | trajectories/s |",
        "|---|---|",
    ]
    lines += [f"| {r['batch']} | {r['trajectories_per_s']:.1f} |" for r in report["throughput"]]
    c = report["compile"]
    lines += ["", f"Cold compile: {c['cold']['compile_s']:.1f} s. Warm start with the persistent "
              f"cache (fresh process, import to first result): {c['warm']['first_result_s']:.1f} s.", ""]  # fmt: skip
    if report.get("memory"):
        lines += ["| sweep | horizon | peak memory | wall |", "|---|---|---|---|"]
        lines += [f"| {m['n_trajectories']} | {m['horizon_s']} s | {m['peak_gb']:.2f} GB | {m['wall_s']:.0f} s |"
                  for m in report["memory"]]  # fmt: skip
    lines += ["", "Final-position error against Dopri8 at dt = 0.01/128 on the same noise:", "",
              "| solver | dt | max error | median error | trajectories/s |", "|---|---|---|---|---|"]  # fmt: skip
    lines += [f"| {r['solver']} | {r['dt']} | {r['max_final_position_error_m']:.1e} m | "
              f"{r['median_final_position_error_m']:.1e} m | {r['trajectories_per_s']:.1f} |"
              for r in report["work_precision"]]  # fmt: skip
    g = report["gradient"]
    lines += ["", f"Gradient of the mean tracking cost with respect to (kξ, Θ) through the solve, "
              f"{g['batch']} trajectories: {g['seconds']:.2f} s.", ""]  # fmt: skip
    if report.get("baselines"):
        best = max(r["trajectories_per_s"] for r in report["throughput"])
        lines += ["| program | trajectories/s | quadjax is faster by |", "|---|---|---|"]
        lines += [f"| quadjax (best batch) | {best:.1f} | 1 |"]
        lines += [f"| {name} | {row['trajectories_per_s']:.2f} | {best / row['trajectories_per_s']:.1f}× |"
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
    report = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.platform()}, "
        f"jax {jax.__version__} on {jax.default_backend()}",
    }
    sections = {
        "throughput": lambda: throughput(batches),
        "compile": compile_times,
        "memory": lambda: (
            [sweep_memory(1000, 10.0)]
            if args.quick
            else [sweep_memory(10_000, 10.0), sweep_memory(100_000, 1.0)]
        ),
        "work_precision": lambda: work_precision(8 if args.quick else 32),
        "gradient": lambda: gradient_time(8 if args.quick else 64),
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
