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


def test_a_second_evaluator_of_the_same_kernel_reuses_its_compiled_code():
    """One process, two sweeps of one study (a resumed or repaired sweep, the pilot's reference
    run): the kept program and its per-device executables are made once; another study's kernel
    is its own."""
    import jax
    import numpy as np

    from quadjax.config.study import load_study
    from quadjax.engine.evaluator import TrajectoryEvaluator

    study = {"name": "reuse", "scenario": {"sim.t_final": 0.5, "metrics.transient": 0.25},
             "axes": {"observer.theta": [1.0, 2.0]}, "n_seeds": 2, "pilot": False}  # fmt: skip
    first = TrajectoryEvaluator(load_study(study), jax.local_devices(), 4, False)
    outcome = first.evaluate(0, 4)
    second = TrajectoryEvaluator(load_study(study), jax.local_devices(), 4, False)
    again = second.evaluate(0, 4)
    assert second.executables[0] is first.executables[0]
    for name, values in outcome.items():
        np.testing.assert_array_equal(values, again[name])
    other = {**study, "scenario": {**study["scenario"], "controller.switching": "sign"}}
    third = TrajectoryEvaluator(load_study(other), jax.local_devices(), 4, False)
    third.evaluate(0, 4)
    assert third.executables[0] is not first.executables[0]
