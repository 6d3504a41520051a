"""Baselines in the same run on the same machine: a SciPy ``solve_ivp`` loop and a vectorised
NumPy RK4 (both from ``studies/baselines.py``), and the straightforward diffrax program."""

from __future__ import annotations

import importlib.util
import time

from .common import STUDIES, Setup, timed


def studies_baselines():
    """``studies/baselines.py`` (the NumPy / SciPy closed loop, also a test oracle)."""
    spec = importlib.util.spec_from_file_location("baselines", STUDIES / "baselines.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def straightforward_diffrax(setup: Setup, batch: int) -> dict:
    """What a diffrax user writes first: one adaptive Tsit5 solve, jump_ts at the samples."""
    import diffrax
    import jax
    import jax.numpy as jnp

    from quadjax.simulation.loop import closed_loop_vector_field, initial_state, sensor_noise
    from quadjax.simulation.spec import FieldArgs

    _, params, spec = setup.paper()
    times = jnp.arange(spec.n_samples) * spec.period
    dtype = jnp.result_type(float)

    def one(key):
        noise = sensor_noise(key, params.output_noise_std, spec.n_samples, dtype)

        def field(t, state, args):
            k = jnp.clip(jnp.floor(t * spec.rate_hz).astype(int), 0, spec.n_samples - 1)
            # the observer sees Y(t) + n_k (no sample and hold): the held output is not read
            return closed_loop_vector_field(t, state, FieldArgs(params, None, noise[k], None), spec)

        solution = diffrax.diffeqsolve(
            diffrax.ODETerm(field), diffrax.Tsit5(), 0.0, spec.t_final, spec.dt,
            initial_state(params, spec),
            stepsize_controller=diffrax.PIDController(rtol=1e-6, atol=1e-8, jump_ts=times),
            max_steps=100_000,
        )  # fmt: skip
        return solution.ys.X[-1, :3]

    run = jax.jit(jax.vmap(one))
    keys = jax.random.split(jax.random.key(0), batch)
    seconds = timed(run, keys)
    return {"batch": batch, "trajectories_per_s": batch / seconds}


def baselines(setup: Setup) -> dict:
    base = studies_baselines()
    params = base.paper_params()
    _, _, spec = setup.paper()
    quick = setup.quick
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
    out["diffrax_straightforward"] = straightforward_diffrax(setup, batch)
    for name, row in out.items():
        print(f"  {name:24} {row['trajectories_per_s']:9.2f} trajectories/s", flush=True)
    return out
