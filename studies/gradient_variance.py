"""How noisy the tuning gradient is through uncertain plants: its spread over minibatches
against the horizon and against k0, and what the clip does to it.

    python studies/gradient_variance.py [--tuning configs/tune_vehicle.yaml] [--minibatches 16]
        [--horizons 2 5 10 15] [--k0 1 3 10 30] [--out results/gradient_variance]

At the tuning's starting gains (the paper's), or at the free gains of ``--at`` (a tuned.yaml:
written to ``OUT/variance_<its folder>.csv``), on its training stream, each setting computes the
gradient of the objective (the program ``quadjax tune`` runs: reverse mode, the file's adjoint)
on ``--minibatches`` disjoint minibatches of ``train.n_seeds`` seeds, each seed its own drawn
plant. Per setting: the norm of the mean gradient, the mean of the per-minibatch norms, the
relative spread ``sqrt(mean |g_i - g_mean|^2) / |g_mean|`` (1: the noise is as large as the
signal), the worst entry's relative standard error, the share of minibatches whose norm
exceeds ``optimizer.clip`` (clipped to it by ``optax.clip_by_global_norm``), the cosine of each
clipped step with the mean gradient, and non-finite gradients. Horizons change the compiled
program (one per horizon); k0 is a traced gain (one program). Writes ``OUT/variance.csv``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from quadjax import Scenario
from quadjax.tuning.config import load_tuning
from quadjax.tuning.objective import ADJOINTS, Cost, Stream, kept, seed_block, value_and_gradient

ROOT = Path(__file__).resolve().parent.parent


def gradients(tuning, minibatches: int, k0: float | None, at=None):
    """Each minibatch's (value, gradient) at the starting gains, or at the free gains of the
    scenario ``at`` (k0 replaced if given)."""
    config = tuning.config
    stream = Stream.of(tuning.stream("train"))
    values = tuning.start_values() if at is None else tuning.gains.start(at)
    if k0 is not None and "controller.k0" in values:  # a free gain: its coordinate moves
        values["controller.k0"] = np.asarray([k0])
    elif k0 is not None:
        stream = eqx.tree_at(lambda s: s.params.controller.k0, stream, jnp.asarray(k0))
    program = kept(value_and_gradient, gains=tuning.gains, spec=tuning.scenario.spec(),
                   cost=Cost.of(config.objective, config.smoothing), mode=config.gradient,
                   adjoint=ADJOINTS[config.adjoint_precision])  # fmt: skip
    z = jnp.asarray(tuning.gains.coordinates(values))
    n = config.train.n_seeds
    values, grads = [], []
    for i in range(minibatches):
        value, grad, _ = jax.device_get(program(z, jnp.asarray(seed_block(i * n, n)), stream))
        values.append(float(value))
        grads.append(np.asarray(grad))
    return np.asarray(values), np.asarray(grads)


def spread(values, grads, clip: float | None) -> dict:
    finite = np.all(np.isfinite(grads), axis=1) & np.isfinite(values)
    g = grads[finite]
    mean = g.mean(axis=0)
    norms = np.linalg.norm(g, axis=1)
    relative = np.sqrt(np.mean(np.sum((g - mean) ** 2, axis=1))) / np.linalg.norm(mean)
    standard_error = g.std(axis=0, ddof=1) / np.sqrt(len(g)) / np.maximum(np.abs(mean), 1e-300)
    clipped = g * np.minimum(1.0, clip / norms)[:, None] if clip else g
    cosine = clipped @ mean / (np.linalg.norm(clipped, axis=1) * np.linalg.norm(mean))
    return {
        "minibatches": int(finite.sum()),
        "nonfinite": int((~finite).sum()),
        "mean_value": float(values[finite].mean()),
        "mean_gradient_norm": float(np.linalg.norm(mean)),
        "mean_of_norms": float(norms.mean()),
        "relative_spread": float(relative),
        "worst_entry_relative_se": float(standard_error.max()),
        "share_clipped": float(np.mean(norms > clip)) if clip else 0.0,
        "median_cosine_with_mean": float(np.median(cosine)),
        "min_cosine_with_mean": float(cosine.min()),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tuning", type=Path, default=ROOT / "configs" / "tune_vehicle.yaml")
    parser.add_argument("--minibatches", type=int, default=16)
    parser.add_argument("--horizons", type=float, nargs="*", default=[2.0, 5.0, 10.0, 15.0])
    parser.add_argument("--k0", type=float, nargs="*", default=[1.0, 3.0, 10.0, 30.0])
    parser.add_argument(
        "--at",
        type=Path,
        help="a scenario file (tuned.yaml) whose free gains "
        "the gradients are taken at (default: the tuning's start)",
    )
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "gradient_variance")
    args = parser.parse_args(argv)
    at = None if args.at is None else Scenario.from_yaml(args.at)
    rows = []
    base = load_tuning(args.tuning)
    clip = base.config.optimizer.clip
    settings = [("horizon", h, None) for h in args.horizons]
    settings += [("k0", base.scenario.sim.t_final, k0) for k0 in args.k0]
    for kind, horizon, k0 in settings:
        # the file's final window where the horizon holds it, else its second half
        transient = float(base.scenario.metrics.transient)
        transient = transient if transient < horizon else horizon / 2
        tuning = load_tuning(
            args.tuning, [f"sim.t_final={horizon}", f"metrics.transient={transient}"]
        )
        started = time.perf_counter()
        values, grads = gradients(tuning, args.minibatches, k0, at)
        row = {"at": "start" if args.at is None else str(args.at), "sweep": kind, "t_final": horizon, "transient": transient,
               "k0": float((at or tuning.scenario).controller.k0 if k0 is None else k0),
               **spread(values, grads, clip), "seconds": time.perf_counter() - started}  # fmt: skip
        rows.append(row)
        print(f"{kind:8s} t_final {horizon:5.1f} k0 {row['k0']:5.1f}: |mean g| "
              f"{row['mean_gradient_norm']:.3g}, spread {row['relative_spread']:.2f}, clipped "
              f"{row['share_clipped']:.2f}, median cos {row['median_cosine_with_mean']:.2f}, "
              f"nonfinite {row['nonfinite']}", flush=True)  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / ("variance.csv" if args.at is None else f"variance_{args.at.parent.name}.csv")
    pd.DataFrame(rows).to_csv(path, index=False)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
