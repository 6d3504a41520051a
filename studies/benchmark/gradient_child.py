"""Child of the ``tuning_gradient`` section: the gradients ``--names`` of the tuning objective
and the forward solve of the same trajectories, timed in this fresh process.

    python -m benchmark.gradient_child --names reverse64,reverse32 --batch 256 --horizon 10
        --tuning configs/tune_paper.yaml --repeats 4 [--passes]
        -> {"batch": ..., "horizon_s": ..., "peak_gb": ..., "gradients": {name: {...}}}

Each gradient is what ``quadjax tune`` runs: a kept module (:func:`quadjax.tuning.objective.kept`),
so that a filled compilation cache also skips tracing. With ``--passes`` each reverse gradient
is also timed as two programs: ``jax.vjp``'s forward pass, then its pullback.
"""

import time

START = time.perf_counter()

# name: (mode, bits of the adjoint's reverse pass); forward mode does not use its adjoint
GRADIENTS = {"reverse32": ("reverse", 32), "reverse64": ("reverse", 64), "forward": ("forward", 64)}


def timed(fn, *args):
    """Seconds of one call, and its result."""
    import jax

    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return time.perf_counter() - t0, out


def main(argv=None) -> None:
    import argparse
    import dataclasses

    import jax
    import jax.numpy as jnp

    from quadjax.runtime import configure_from_environment
    from quadjax.tuning.config import load_tuning
    from quadjax.tuning.objective import (
        ADJOINTS,
        Cost,
        Stream,
        compiler_options,
        evaluate,
        kept,
        objective,
        seed_block,
        value_and_gradient,
    )

    from .common import horizon_overrides, peak_gb, print_json

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--names", required=True, help="comma-separated keys of GRADIENTS")
    parser.add_argument("--batch", type=int, required=True)
    parser.add_argument("--horizon", type=float, required=True)
    parser.add_argument("--tuning", required=True)
    parser.add_argument("--repeats", type=int, default=4)
    parser.add_argument("--passes", action="store_true")
    args = parser.parse_args(argv)
    configure_from_environment()  # as `quadjax tune`: the compilation cache of QUADJAX_CACHE_DIR

    names, batch = args.names.split(","), args.batch
    tuning = load_tuning(args.tuning, horizon_overrides(args.horizon))
    stream = Stream.of(tuning.stream("train"))
    static = dict(gains=tuning.gains, spec=tuning.scenario.spec(),
                  cost=Cost.of(tuning.config.objective, tuning.config.smoothing))  # fmt: skip

    def how(name):
        mode, bits = GRADIENTS[name]
        return {"mode": mode, "adjoint": ADJOINTS[bits]}

    gradients = {name: kept(value_and_gradient, **static, **how(name)) for name in names}
    solve = kept(evaluate, **static)
    z = jnp.asarray(tuning.gains.coordinates(tuning.start_values()))
    seeds = jnp.asarray(seed_block(0, batch))
    rows = jnp.broadcast_to(z, (batch, z.shape[0]))
    out = {}
    for name, gradient in gradients.items():
        first, (value, grad, _) = timed(gradient, z, seeds, stream)
        out[name] = {"first_call_s": first, "first_gradient_from_start_s": time.perf_counter() - START,
                     "value": float(value), "gradient": [float(g) for g in grad]}  # fmt: skip
    peak = peak_gb()  # before the split below
    timed(solve, rows, seeds, stream)
    # This machine's speed varies by up to 2x within minutes: the solve and each gradient are
    # timed in turn, and each keeps its fastest call.
    solve_s, best = float("inf"), dict.fromkeys(names, float("inf"))
    for _ in range(args.repeats):
        solve_s = min(solve_s, timed(solve, rows, seeds, stream)[0])
        for name, gradient in gradients.items():
            best[name] = min(best[name], timed(gradient, z, seeds, stream)[0])
    for name in names:
        out[name].update(gradient_s=best[name], solve_s=solve_s, ratio=best[name] / solve_s)
    if args.passes:  # each reverse gradient as two programs: jax.vjp, then its pullback
        options = compiler_options(value_and_gradient)
        programs = {}
        for name in names:
            spec = dataclasses.replace(static["spec"], adjoint=how(name)["adjoint"])

            def vjp(z_, s, st, spec=spec):
                return jax.vjp(
                    lambda zz: objective(zz, s, st, static["gains"], spec, static["cost"])[0], z_
                )

            forward = jax.jit(vjp, compiler_options=options)
            pullback = jax.jit(lambda vjp_fn: vjp_fn(jnp.ones((), z.dtype))[0],
                               compiler_options=options)  # fmt: skip
            timed(pullback, timed(forward, z, seeds, stream)[1][1])
            programs[name] = forward, pullback
        for name in names:
            out[name].update(forward_pass_s=float("inf"), pullback_s=float("inf"))
        for _ in range(max(2, args.repeats - 1)):
            for name, (forward, pullback) in programs.items():
                t, (_, vjp_fn) = timed(forward, z, seeds, stream)
                out[name]["forward_pass_s"] = min(out[name]["forward_pass_s"], t)
                out[name]["pullback_s"] = min(out[name]["pullback_s"], timed(pullback, vjp_fn)[0])
    print_json({"batch": batch, "horizon_s": args.horizon, "peak_gb": peak, "gradients": out})


if __name__ == "__main__":
    main()
