"""Child: the JAX devices this machine offers, printed first by studies/benchmark_gpu.sh.

python -m benchmark.devices  -> jax.devices(), then {"backend": ..., "devices": [...]}
"""


def main() -> None:
    import jax

    import quadjax

    from .common import jax_settings, print_json

    quadjax.configure(**jax_settings())  # as the benchmark: its CPU devices, where no GPU
    devices = jax.devices()
    print(devices, flush=True)
    print_json({"backend": jax.default_backend(), "devices": [str(d) for d in devices]})


if __name__ == "__main__":
    main()
