"""The stamp of a run: which tree, when, on what machine, with which versions, by what command."""

from __future__ import annotations

import datetime
import os
import platform
import shlex
import subprocess
import sys

from .common import ROOT


def _git(*args) -> str | None:
    try:
        proc = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return proc.stdout if proc.returncode == 0 else None


def cpu_model() -> str:
    """The first "model name" of ``/proc/cpuinfo`` (else what :mod:`platform` says)."""
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("model name"):
                    return line.partition(":")[2].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def stamp() -> dict:
    """The run's stamp. Starts JAX (its backend and device count): call it after
    :func:`quadjax.configure`."""
    import jax
    import jaxlib

    commit = _git("rev-parse", "HEAD")
    status = _git("status", "--porcelain")
    return {
        "commit": commit.strip() if commit is not None else None,
        "clean": status.strip() == "" if status is not None else None,
        "date_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "machine": {
            "cpu_model": cpu_model(),
            "logical_cores": os.cpu_count(),
            "platform": platform.platform(),
        },
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "backend": jax.default_backend(),
        "local_devices": jax.local_device_count(),
        "device_kind": jax.local_devices()[0].device_kind,
        "x64": bool(jax.config.jax_enable_x64),
        "command": shlex.join(getattr(sys, "orig_argv", sys.argv)),
    }
