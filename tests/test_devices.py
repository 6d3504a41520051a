"""CPU devices: one per core by default, so that sweeps keep every core busy."""

import os
import subprocess
import sys


def local_device_count(**env_vars):
    env = {k: v for k, v in os.environ.items() if k not in ("QUADJAX_CPU_DEVICES", "XLA_FLAGS")}
    env.update(env_vars)
    code = "import quadjax, jax; print(jax.local_device_count())"
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return int(proc.stdout)


def test_one_cpu_device_per_core_by_default():
    assert local_device_count() == len(os.sched_getaffinity(0))


def test_cpu_device_count_can_be_chosen():
    assert local_device_count(QUADJAX_CPU_DEVICES="3") == 3
    # A device count asked of XLA directly is left alone.
    assert local_device_count(XLA_FLAGS="--xla_force_host_platform_device_count=5") == 5
