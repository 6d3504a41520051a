"""The sweep engine: a study's kernel, its compilation, the chunk runner, assembly, the store.

- :mod:`~quadjax.engine.randomness`: a trajectory's draws from (study seed, seed index);
- :mod:`~quadjax.engine.kernel`: the jit-compiled kernel, evaluated in sub-batches;
- :mod:`~quadjax.engine.compile`: kept ``jax.export`` kernels, one executable per device;
- :mod:`~quadjax.engine.runner`: chunks over devices and processes, resumable;
- :mod:`~quadjax.engine.assemble`: parts into ``results.zarr``, ``summary.csv``,
  ``trajectories.nc``;
- :mod:`~quadjax.engine.store`: the output folder (manifest, atomic parts, locks).

Its building blocks for running batches the way sweeps do are public here.
"""

from .compile import compile_per_device
from .kernel import in_sub_batches, sub_batch_size
from .runner import SweepReport, run_sweep

__all__ = ["SweepReport", "compile_per_device", "in_sub_batches", "run_sweep", "sub_batch_size"]
