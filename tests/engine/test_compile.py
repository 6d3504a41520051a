"""Kept kernels are keyed by every source file of the package."""

import shutil

from quadjax.engine import compile as compile_module


def test_source_digest_covers_every_subpackage(tmp_path, monkeypatch):
    copy = tmp_path / "quadjax"
    shutil.copytree(
        compile_module.PACKAGE_ROOT, copy, ignore=shutil.ignore_patterns("__pycache__", "configs")
    )
    monkeypatch.setattr(compile_module, "PACKAGE_ROOT", copy)
    original = compile_module.source_digest()
    assert original == compile_module.source_digest()
    for module in ("model/observer.py", "simulation/loop.py", "engine/kernel.py", "cli.py"):
        path = copy / module
        text = path.read_text()
        path.write_text(text + "\n# changed\n")
        assert compile_module.source_digest() != original, module
        path.write_text(text)
    assert compile_module.source_digest() == original


def test_a_kept_program_and_its_executables_are_made_once_a_process():
    """A second sweep of the same kernel in one process (a resumed or repaired sweep, the
    pilot's reference run) gets the same program and the same per-device executables; another
    identity or shape is its own."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from quadjax.engine.batching import compile_per_device

    built = []

    def build():
        built.append(1)
        return lambda x, y: {"z": jnp.sin(x) * y}

    example = (np.ones(3), np.ones(3))
    first = compile_module.kept_module(build, example, ("reuse-test", 1))
    assert compile_module.kept_module(build, example, ("reuse-test", 1)) is first
    other = compile_module.kept_module(build, example, ("reuse-test", 2))
    wider = compile_module.kept_module(build, (np.ones(4), np.ones(4)), ("reuse-test", 1))
    assert other is not first and wider is not first
    devices = jax.local_devices()
    executables = compile_per_device(first, list(example), devices)
    assert compile_per_device(first, list(example), devices) is executables
    assert compile_per_device(other, list(example), devices) is not executables
    np.testing.assert_allclose(executables[0](*example)["z"], np.sin(1.0))
