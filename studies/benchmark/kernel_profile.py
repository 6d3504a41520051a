"""Where the sweep kernel's time goes, on one CPU device: the whole kernel against the same
kernel with the integration of each period replaced by a scaling of the state (what is left is
the per-period work: the divergence checks, the measurement, the controller at the sample, the
observer's estimate, the metrics), at each method, step and precision, batch ``batch``; and
the vector field's evaluations per second that the difference implies."""

from __future__ import annotations

from .common import Setup, timed

SETTINGS = (
    ("rk4", 0.0025, 64),
    ("rk4", 0.01, 64),
    ("rk4", 0.0025, 32),
    ("rk4", 0.01, 32),
    ("heun", 0.01, 32),
)


def kernel_profile(setup: Setup, batch: int = 1024) -> list[dict]:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from quadjax.config.study import load_study
    from quadjax.engine.evaluator import TrajectoryEvaluator
    from quadjax.engine.kernel import make_kernel
    from quadjax.simulation import loop

    def per_period_only(state, inputs, params, held_output, spec, stage_loop=False):
        return jax.tree.map(lambda x: x * 0.999, state), jnp.ones(held_output.shape[-1:], bool)

    device = jax.local_devices()[:1]
    rows = []
    for solver, dt, bits in SETTINGS:
        study = load_study({
            "name": "profile", "base": "paper.yaml", "n_seeds": batch, "seed": 0,
            "scenario": {"sim.t_final": setup.horizon_s, "metrics.transient": setup.horizon_s / 2,
                         "sim.dt": dt, "sim.precision": bits, "sim.solver": solver},
        })  # fmt: skip
        evaluator = TrajectoryEvaluator(study, device, batch)
        args = jax.device_put(evaluator.inputs(np.zeros(batch, int), np.arange(batch)), device[0])
        whole = timed(make_kernel(study), *args, repeats=3)
        integrate = loop.integrate_period
        loop.integrate_period = per_period_only
        try:
            per_period = timed(make_kernel(study), *args, repeats=3)
        finally:
            loop.integrate_period = integrate
        spec = study.variant_spec(0)
        per_period_evaluations = spec.solver.tableau.evaluations(spec.substeps)
        evaluations = batch * (spec.n_samples - 1) * per_period_evaluations
        row = {
            "solver": solver, "dt_ms": dt * 1e3, "precision": bits, "batch": batch,
            "trajectories_per_s": batch / whole, "seconds": whole,
            "per_period_seconds": per_period, "per_period_share": per_period / whole,
            "field_evaluations_per_s": evaluations / max(whole - per_period, 1e-9),
        }  # fmt: skip
        print(
            f"  kernel {solver} {dt * 1e3:g} ms {bits}-bit: {row['trajectories_per_s']:.0f} trajectories/s "
            f"on one device; per-period work {row['per_period_share']:.0%}; "
            f"{row['field_evaluations_per_s'] / 1e6:.1f} M field evaluations/s",
            flush=True,
        )
        rows.append(row)
    return rows
