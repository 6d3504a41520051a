"""Explicit set-up of JAX for quadjax: precision, CPU devices, compilation cache.

Importing quadjax changes nothing global. The command line calls :func:`configure` with
64-bit floats and one CPU device per core before JAX starts; a notebook or script does the
same with one call at its top.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax


class ConfigureError(RuntimeError):
    """:func:`configure` was called too late for what it was asked."""


def _backends_started() -> bool:
    from jax._src import xla_bridge  # JAX has no public query for this

    return xla_bridge.backends_are_initialized()


def default_cache_dir() -> Path:
    """``$QUADJAX_CACHE_DIR``, else ``$XDG_CACHE_HOME/quadjax/jax`` (``~/.cache/quadjax/jax``)."""
    default = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "quadjax" / "jax"
    return Path(os.environ.get("QUADJAX_CACHE_DIR", default))


def configure(
    x64: bool = True,
    cpu_devices: int | None = None,
    compilation_cache: bool | str | Path = False,
) -> None:
    """Set JAX up the way quadjax's command line does. Call it before any JAX computation.

    **Arguments:**

    - ``x64``: compute in 64-bit floats (the default, and what the shipped results use);
      False selects 32 bits (faster, and as accurate at the default step: docs/performance.md).
    - ``cpu_devices``: how many CPU devices JAX exposes; None means one per available core,
      so that sweeps run one single-threaded program per core, which keeps every core busy. Left alone when ``XLA_FLAGS`` already sets
      ``--xla_force_host_platform_device_count``.
    - ``compilation_cache``: True for JAX's persistent compilation cache in
      :func:`default_cache_dir`, or a folder; sweeps then also keep their traced kernels there.

    **Raises:**

    :class:`ConfigureError` when JAX has already started with another CPU device count:
    devices are fixed at JAX's first computation, so call ``configure`` first (at the top of
    the notebook, before other JAX code runs).
    """
    jax.config.update("jax_enable_x64", bool(x64))
    forced = "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", "")
    if not forced:
        count = cpu_devices if cpu_devices is not None else len(os.sched_getaffinity(0))
        count = max(int(count), 1)
        if _backends_started():
            have = len(jax.devices("cpu"))
            if have != count:
                raise ConfigureError(
                    f"quadjax.configure: JAX has already started with {have} CPU device(s), "
                    f"so {count} cannot be set now; call quadjax.configure() before any JAX "
                    "computation (at the top of the script or notebook, or restart the kernel)"
                )
        else:
            jax.config.update("jax_num_cpu_devices", count)
    if compilation_cache:
        cache_dir = default_cache_dir() if compilation_cache is True else Path(compilation_cache)
        try:
            cache_dir.mkdir(parents=True, exist_ok=True)
        except OSError:
            return  # an unwritable cache only costs compile time
        jax.config.update("jax_compilation_cache_dir", str(cache_dir))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def configure_from_environment() -> None:
    """The command line's set-up: 64-bit unless ``QUADJAX_X64=0``, ``QUADJAX_CPU_DEVICES``
    CPU devices (default one per core), and the persistent compilation cache."""
    requested = os.environ.get("QUADJAX_CPU_DEVICES")
    configure(
        x64=os.environ.get("QUADJAX_X64", "1") != "0",
        cpu_devices=int(requested) if requested else None,
        compilation_cache=True,
    )


def precision(spec=None) -> str:
    """``float64`` or ``float32``: what quadjax computes in under the current JAX settings (and
    the ``sim.precision`` of ``spec``, when given)."""
    if spec is not None and spec.precision == 32:
        return "float32"
    return "float64" if jax.config.jax_enable_x64 else "float32"
