"""The sweep engine: a study's kernel, its compilation, batching, the runner, assembly, the store.

- :mod:`~quadjax.engine.randomness`: a trajectory's draws from (study seed, seed index);
- :mod:`~quadjax.engine.kernel`: the jit-compiled kernel of a study;
- :mod:`~quadjax.engine.batching`: padding, sub-batches and splits over the local devices;
- :mod:`~quadjax.engine.compile`: kept ``jax.export`` kernels;
- :mod:`~quadjax.engine.evaluator`: any set of a study's trajectories on the local devices;
- :mod:`~quadjax.engine.runner`: chunks over devices and processes, resumable;
- :mod:`~quadjax.engine.certificates`: Theorem 1 along a study's trajectories;
- :mod:`~quadjax.engine.assemble`: parts into ``results.zarr``, ``summary.csv``,
  ``trajectories.nc``;
- :mod:`~quadjax.engine.store`: the output folder (manifest, atomic parts, locks).

Its building blocks for running batches the way sweeps do are public here.
"""

from .batching import DeviceSplit, compile_per_device, in_sub_batches, over_devices, sub_batch_size
from .runner import SweepReport, run_sweep

__all__ = [
    "DeviceSplit",
    "SweepReport",
    "compile_per_device",
    "in_sub_batches",
    "over_devices",
    "run_sweep",
    "sub_batch_size",
]
