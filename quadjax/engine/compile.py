"""Compiling the kernel: kept as a ``jax.export`` module, compiled once per device.

A kept module is keyed by everything the kernel depends on, including a hash of every source
file of quadjax, so that a warm start skips tracing and lowering and a code change never reuses
a stale kernel. Compiling it once per device is :func:`quadjax.engine.batching.compile_per_device`.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

import jax
import numpy as np

from ..config.study import Study
from . import store
from .batching import sub_batch_size
from .kernel import make_kernel, outcome_names

PACKAGE_ROOT = Path(__file__).resolve().parent.parent


def source_digest() -> str:
    """Hash of every quadjax source file (all subpackages): a kept kernel is valid only for the
    code that made it."""
    digest = hashlib.sha256()
    for path in sorted(PACKAGE_ROOT.rglob("*.py")):
        digest.update(str(path.relative_to(PACKAGE_ROOT)).encode() + path.read_bytes())
    return digest.hexdigest()


def kept_module(
    build: Callable[[], Callable], example_args: tuple, identity, compiler_options=None
) -> Callable:
    """``build()``, a function of arguments shaped like ``example_args``, as a ``jax.export``
    module over their flat list of arrays: ``program(*jax.tree.leaves(args))``, compiled with
    XLA's ``compiler_options`` (a dict; None: XLA's defaults).

    When JAX's persistent compilation cache is on (the CLI turns it on), the serialized module is
    kept beside it, keyed by ``identity`` (what the function depends on beyond its inputs'
    shapes), the devices, the package versions and every quadjax source file, so that a warm
    start skips tracing and lowering as well as compiling. Cold or warm, the same module runs.
    """
    leaves, treedef = jax.tree.flatten(example_args)
    avals = [jax.ShapeDtypeStruct(np.shape(leaf), leaf.dtype) for leaf in leaves]
    devices = jax.local_devices()
    key = repr((
        identity, devices[0].platform, len(devices), jax.config.jax_enable_x64,
        store.package_versions(), source_digest(), str(treedef), [str(a) for a in avals],
    ))  # fmt: skip
    digest = hashlib.sha256(key.encode()).hexdigest()
    memo = (digest, repr(sorted((compiler_options or {}).items())))
    if memo in _KEPT:  # this process made it already: the same jitted program, compiled once
        _KEPT.move_to_end(memo)
        return _KEPT[memo]
    program = _kept_program(build, avals, treedef, digest, compiler_options)
    _KEPT[memo] = program
    if len(_KEPT) > KEPT_IN_MEMORY:
        _KEPT.popitem(last=False)
    return program


# Kept programs of this process, newest last: a second sweep of the same kernel (a resumed or
# repaired sweep, the pilot's reference run, a notebook's repeated call) reuses its compiled code.
KEPT_IN_MEMORY = 16
_KEPT: OrderedDict = OrderedDict()


def _kept_program(build, avals, treedef, digest: str, compiler_options) -> Callable:
    cache_dir = jax.config.jax_compilation_cache_dir
    path = Path(cache_dir) / "quadjax-kernels" / digest if cache_dir else None
    exported = None
    if path is not None and path.exists():
        try:
            exported = jax.export.deserialize(bytearray(path.read_bytes()))
        except Exception:  # noqa: BLE001 (a damaged or foreign file is rebuilt)
            exported = None
    if exported is None:
        fn = build()
        flat = jax.jit(lambda *flat_args: fn(*jax.tree.unflatten(treedef, flat_args)))
        exported = jax.export.export(flat)(*avals)
        if path is not None:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                store.atomic_write_bytes(path, bytes(exported.serialize()))
            except (OSError, ImportError):
                pass  # an unwritable cache only costs time
    if exported.nr_devices == 1:
        return jax.jit(exported.call, compiler_options=compiler_options)
    # A module that spans several devices (shard_map inside) is called on as many.
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    mesh = Mesh(np.asarray(jax.local_devices()[: exported.nr_devices]), ("devices",))
    replicated = NamedSharding(mesh, PartitionSpec())
    return jax.jit(
        exported.call,
        in_shardings=replicated,
        out_shardings=replicated,
        compiler_options=compiler_options,
    )


def exported_kernel(
    study: Study, example_args: tuple, variant: int = 0, compiler_options: dict | None = None
) -> Callable:
    """The kernel of the study's ``variant`` as a kept ``jax.export`` module (:func:`kept_module`):
    ``program(*jax.tree.leaves(args))`` computes ``kernel(*args)``, compiled with XLA's
    ``compiler_options`` (None: XLA's defaults)."""
    config = study.config
    weights = config.initial_error.weights if config.initial_error is not None else None
    state_weights = config.initial_state.weights if config.initial_state is not None else None
    identity = (
        study.variant_spec(variant),
        outcome_names(study),
        weights,
        *([state_weights] if state_weights is not None else []),  # older kept kernels stay valid
        *([study.draws] if study.draws else []),
        config.seed,
        sub_batch_size(),
    )
    return kept_module(
        lambda: make_kernel(study, variant=variant), example_args, identity, compiler_options
    )
