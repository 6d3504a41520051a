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
