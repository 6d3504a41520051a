"""Batches of trajectories on the local devices: padding, sub-batches, splits over devices.

The one place where a batch is cut to the shapes the compiled programs take. Every caller (the
sweep runner, the tuning objective, the evaluation of certificates, the benchmark) uses these:

- :func:`in_sub_batches`: a function of a batch run as a sequence of sub-batches of at most
  :func:`sub_batch_size` trajectories (``lax.map``), inside one program;
- :func:`pad_rows`: a host batch padded to a size by repeating its last row;
- :class:`DeviceSplit`: a padded batch cut into equal slices, one per local device, each run
  by that device's copy of one compiled single-device program (:func:`compile_per_device`);
- :func:`over_devices`: a function of a batch split over the local devices inside one
  program (``shard_map``), for programs that must stay one function (the tuning's gradient).

Trajectories are independent, so none of this changes a result beyond rounding (the batch a
trajectory is computed in shapes XLA's vector loops; see :func:`quadjax.simulate_batch`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

# Trajectories integrated side by side on one device; larger batches run as a sequence of such
# sub-batches. On a CPU the loop's working set must stay in a core's cache (docs/performance.md
# gives the sizes tried); a GPU wants many, but its memory bounds them.
SUB_BATCH = {"cpu": 256}
SUB_BATCH_OTHER = 131_072

# At least this many trajectories per device: XLA compiles a batch of one as scalar code, whose
# rounding differs from the vectorised code used for every larger batch.
MIN_PER_DEVICE = 2


def sub_batch_size(platform: str | None = None) -> int:
    """Trajectories per sub-batch on ``platform`` (default: that of the local devices)."""
    return SUB_BATCH.get(platform or jax.local_devices()[0].platform, SUB_BATCH_OTHER)


def in_sub_batches(fn: Callable, max_batch: int | None = None) -> Callable:
    """``fn`` over a batch (leading axis of every argument), run ``max_batch`` at most at a time.

    The batch is cut into equal sub-batches (padded by repeating its last entry), evaluated one
    after the other by ``lax.map``. Trajectories are independent, so results do not change.
    """

    max_batch = max_batch or sub_batch_size()

    def batched(*args):
        n = jax.tree.leaves(args)[0].shape[0]
        count = math.ceil(n / max_batch)
        if count <= 1:
            return fn(*args)
        size = math.ceil(n / count)

        def split(leaf):
            pad = jnp.repeat(leaf[-1:], count * size - n, axis=0)
            return jnp.concatenate([leaf, pad]).reshape(count, size, *leaf.shape[1:])

        out = jax.lax.map(lambda chunk: fn(*chunk), jax.tree.map(split, args))
        return jax.tree.map(lambda leaf: leaf.reshape(count * size, *leaf.shape[2:])[:n], out)

    return batched


def pad_rows(tree, size: int):
    """Every leaf of a host PyTree (leading batch axis) padded to ``size`` rows by repeating its
    last row."""

    def pad(leaf):
        leaf = np.asarray(leaf)
        if len(leaf) == size:
            return leaf
        return np.concatenate([leaf, np.repeat(leaf[-1:], size - len(leaf), axis=0)])

    return jax.tree.map(pad, tree)


def per_device_count(batch: int, n_devices: int) -> int:
    """Trajectories each of ``n_devices`` takes of a batch of ``batch`` (at least
    :data:`MIN_PER_DEVICE`)."""
    return max(MIN_PER_DEVICE, math.ceil(batch / n_devices))


def compile_per_device(jitted: Callable, example_args: tuple, devices) -> list:
    """``jitted`` compiled for each device, for arguments shaped like ``example_args``.

    Tracing and lowering are shared; XLA compiles the copies in parallel threads. Every copy is
    the same single-device program, so a trajectory's result does not depend on its device.
    """
    from concurrent.futures import ThreadPoolExecutor

    from jax.sharding import SingleDeviceSharding

    shapes = tuple((np.shape(leaf), np.dtype(leaf.dtype)) for leaf in jax.tree.leaves(example_args))
    memo = (id(jitted), tuple(devices), shapes)
    if memo in _COMPILED and _COMPILED[memo][0] is jitted:  # compiled by this process already
        return _COMPILED[memo][1]

    def lowered(device):
        sharding = SingleDeviceSharding(device)
        specs = jax.tree.map(
            lambda leaf: jax.ShapeDtypeStruct(np.shape(leaf), leaf.dtype, sharding=sharding),
            example_args,
        )
        return jitted.trace(*specs).lower()

    lowerings = [lowered(device) for device in devices]
    with ThreadPoolExecutor(len(lowerings)) as pool:
        executables = list(pool.map(lambda lowering: lowering.compile(), lowerings))
    _COMPILED[memo] = (jitted, executables)  # the program is kept alive with its executables
    if len(_COMPILED) > 16:
        del _COMPILED[next(iter(_COMPILED))]
    return executables


_COMPILED: dict = {}  # (program, devices, shapes) -> (program, its executables), oldest first


class DeviceSplit:
    """A batch of ``per_device`` trajectories a device, cut over ``devices``: each device runs
    its slice through its own copy of one compiled program (dispatched asynchronously, so the
    devices work in parallel).

    ``program`` takes the flat list of a slice's arrays (``jax.tree.leaves``) and returns a
    PyTree of arrays with a leading batch axis; :meth:`compile` compiles it once per device.
    """

    def __init__(self, devices: Sequence, per_device: int):
        self.devices = list(devices)
        self.per_device = per_device

    @property
    def size(self) -> int:
        """The padded batch: ``per_device`` times the number of devices."""
        return self.per_device * len(self.devices)

    def slices(self, inputs) -> list:
        """``inputs`` (padded to :attr:`size`) cut into one slice per device."""
        size = self.per_device
        return [
            jax.tree.map(lambda leaf, i=i: leaf[i * size : (i + 1) * size], inputs)
            for i in range(len(self.devices))
        ]

    def compile(self, program: Callable, example_slice) -> list:
        """``program`` compiled for each device, for slices shaped like ``example_slice``."""
        return compile_per_device(program, jax.tree.leaves(example_slice), self.devices)

    def run(self, executables: list, inputs, n: int | None = None):
        """The outputs of ``inputs`` (padded to :attr:`size`), each device computing its slice,
        joined along the batch axis and cut to the first ``n`` rows (default: all)."""
        return self.collect(self.dispatch(executables, inputs), n)

    def dispatch(self, executables: list, inputs) -> list:
        """Start each device on its slice of ``inputs`` and return at once (JAX dispatches
        asynchronously): :meth:`collect` waits for the outputs."""
        return [
            executable(*jax.device_put(jax.tree.leaves(part), device))
            for executable, part, device in zip(executables, self.slices(inputs), self.devices)
        ]

    @staticmethod
    def collect(pending: list, n: int | None = None):
        """The outputs :meth:`dispatch` started, joined and cut to the first ``n`` rows."""
        parts = jax.device_get(pending)
        joined = jax.tree.map(lambda *leaves: np.concatenate(leaves), *parts)
        return joined if n is None else jax.tree.map(lambda leaf: leaf[:n], joined)


def over_devices(fn: Callable) -> Callable:
    """``fn`` over a batch (leading axis of every argument), split over the local devices with
    ``shard_map`` (padded to a multiple of their number by repeating the last row)."""
    devices = jax.local_devices()
    if len(devices) == 1:
        return fn
    from jax.sharding import Mesh, PartitionSpec

    mesh = Mesh(np.asarray(devices), ("batch",))
    sharded = jax.shard_map(
        fn,
        mesh=mesh,
        in_specs=PartitionSpec("batch"),
        out_specs=PartitionSpec("batch"),
        check_vma=False,  # the loop carries start unvarying (scan-vma); each shard is independent
    )

    def batched(*args):
        n = jax.tree.leaves(args)[0].shape[0]
        pad = -n % len(devices)
        if pad:
            args = jax.tree.map(lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], pad, 0)]), args)
        out = sharded(*args)
        return jax.tree.map(lambda a: a[:n], out)

    return batched
