"""The gradient of the tuning objective through the solve (section ``tuning_gradient``)."""

from __future__ import annotations

import tempfile
from pathlib import Path

from .common import TUNE_CONFIG, Setup, child_env, run_child


def default_adjoint_precision() -> int:
    """The bits of reverse mode's reverse pass that a tuning file gets by default."""
    from quadjax.tuning.config import TuneConfig

    return TuneConfig.model_fields["adjoint_precision"].default


def gradient_process(names, batch, horizon, env, repeats=4, passes=False) -> dict:
    """One fresh process timing the gradients ``names`` and the solve
    (:mod:`.gradient_child`): ``{name: {figures of the process, of that gradient}}``."""
    result, _ = run_child(
        "gradient_child", "--names", names, "--batch", batch, "--horizon", horizon,
        "--tuning", TUNE_CONFIG, "--repeats", repeats, *(["--passes"] if passes else []),
        env=env,
    )  # fmt: skip
    rows = result.pop("gradients")
    return {name: {**result, **row} for name, row in rows.items()}


def tuning_gradient(setup: Setup, batch=256, horizons=(2.5, 5.0, 10.0, 15.0), minibatches=8):
    """The gradient of the tuning objective (configs/tune_paper.yaml's free gains and cost)
    through the solve, each figure from a fresh process:

    - reverse mode (``jax.grad``, the default) with its reverse pass in 32 bits (the default)
      and in 64, and forward mode (``jax.jacfwd``) over ``batch`` trajectories of the setup's
      horizon: time against the forward solve of the same trajectories, first call with an
      empty compilation cache and with a filled one, peak memory, and how far the gradients
      differ;
    - where the reverse gradient's time goes: ``jax.vjp``'s forward pass and its pullback,
      timed as two programs, for each precision;
    - the spread of the gradient over ``minibatches`` minibatches of 64 seeds (in this process);
    - its norm against the horizon (64 seeds, the default precision)."""
    import numpy as np

    horizon = setup.horizon_s
    result = {"batch": batch, "horizon_s": horizon}
    with tempfile.TemporaryDirectory() as tmp:
        env = child_env(QUADJAX_CACHE_DIR=Path(tmp) / "cache")
        # each first call with an empty cache, in a process of its own
        for key, name, repeats in (
            ("reverse_cold", "reverse64", 4),
            ("reverse32_cold", "reverse32", 4),
            ("forward", "forward", 1),
        ):
            result[key] = gradient_process(name, batch, horizon, env, repeats)[name]
        # with the cache filled, both reverse gradients and the solve timed in turn
        warm = gradient_process("reverse64,reverse32", batch, horizon, env, 6, passes=True)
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
    result["minibatch"] = minibatch_spread(setup, minibatches)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        env = child_env(QUADJAX_CACHE_DIR=Path(tmp) / "cache")
        name = f"reverse{default_adjoint_precision()}"
        for h in horizons:
            r = gradient_process(name, 64, h, env, repeats=1)[name]
            norm = float(np.linalg.norm(r["gradient"]))
            rows.append({"horizon_s": h, "cost": r["value"], "gradient_norm": norm,
                         "gradient": r["gradient"]})  # fmt: skip
            print(f"  horizon {h:>5} s: cost {r['value']:.4g}, |gradient| {norm:.4g}", flush=True)
    result["horizon"] = rows
    return result


def minibatch_spread(setup: Setup, minibatches: int) -> dict:
    """The default reverse gradient over ``minibatches`` minibatches of 64 seeds, in this
    process (one compilation for all of them): mean, std and relative std per component."""
    import jax.numpy as jnp
    import numpy as np

    from quadjax.tuning.config import load_tuning
    from quadjax.tuning.objective import ADJOINTS, Cost, Stream, seed_block, value_and_gradient

    tuning = load_tuning(TUNE_CONFIG, setup.overrides)
    stream = Stream.of(tuning.stream("train"))
    static = dict(gains=tuning.gains, spec=tuning.scenario.spec(),
                  cost=Cost.of(tuning.config.objective, tuning.config.smoothing))  # fmt: skip
    adjoint = ADJOINTS[tuning.config.adjoint_precision]
    z = jnp.asarray(tuning.gains.coordinates(tuning.start_values()))
    grads = np.asarray([
        value_and_gradient(z, jnp.asarray(seed_block(64 * i, 64)), stream, **static,
                           mode="reverse", adjoint=adjoint)[1]
        for i in range(minibatches)
    ])  # fmt: skip
    mean, std = grads.mean(axis=0), grads.std(axis=0, ddof=1)
    print(f"  64-seed minibatches: |mean gradient| {np.linalg.norm(mean):.3g}, relative std per "
          f"component {np.round(std / np.abs(mean), 2).tolist()}", flush=True)  # fmt: skip
    return {
        "labels": tuning.gains.labels, "mean": mean.tolist(), "std": std.tolist(),
        "norm_mean": float(np.linalg.norm(mean)),
        "norm_std_over_minibatches": float(np.std(np.linalg.norm(grads, axis=1), ddof=1)),
        "relative_std": (std / np.maximum(np.abs(mean), 1e-300)).tolist(),
    }  # fmt: skip
