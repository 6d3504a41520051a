"""Child of the ``float32`` section, run with ``QUADJAX_X64=0``: the final positions of seeds
``key(1)`` split ``--batch`` ways, and the throughput at ``--speed-batch`` trajectories.

    python -m benchmark.float32_child --batch 64 --speed-batch 1024 --horizon 10
        -> {"final_positions": [[x, y, z], ...], "trajectories_per_s": ..., "precision": ...}
"""


def main(argv=None) -> None:
    import argparse

    import jax
    import numpy as np

    import quadjax
    from quadjax.runtime import precision

    from .common import Setup, device_runner, final_positions, jax_settings, print_json, timed

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--speed-batch", type=int, default=1024)
    parser.add_argument("--horizon", type=float, default=10.0)
    args = parser.parse_args(argv)
    quadjax.configure(**jax_settings())

    _, params, spec = Setup(args.horizon).paper()
    keys = jax.random.split(jax.random.key(1), args.batch)
    x = np.asarray(final_positions(params, spec, keys)[1])
    big = jax.random.split(jax.random.key(0), args.speed_batch)
    run_big = device_runner(params, spec, args.speed_batch)
    print_json({
        "final_positions": x.tolist(),
        "trajectories_per_s": args.speed_batch / timed(run_big, big),
        "precision": precision(),
    })  # fmt: skip


if __name__ == "__main__":
    main()
