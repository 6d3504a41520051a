"""The benchmark package (studies/benchmark) runs, stamps its one-run files, and imports cleanly.

Run as a script (``python -m tests.test_benchmark``, studies/ on PYTHONPATH) this module
imports every module of the package and prints JAX's global settings before and after, as JSON.
"""

import datetime
import json
import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
STUDIES = ROOT / "studies"
PACKAGE = STUDIES / "benchmark"


def _env():
    path = [str(STUDIES), *filter(None, [os.environ.get("PYTHONPATH")])]
    return dict(os.environ, PYTHONPATH=os.pathsep.join(path))


def _git(*args):
    """``git ARGS`` in the source tree; None where there is no git or no repository."""
    try:
        proc = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True)
    except OSError:
        return None
    return proc.stdout if proc.returncode == 0 else None


def test_a_benchmark_run_writes_stamped_files_of_that_run(tmp_path):
    proc = subprocess.run(
        [sys.executable, str(PACKAGE), "--only", "throughput", "--batches", "2",
         "--horizon", "1", "--out", str(tmp_path)],
        cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads((tmp_path / "benchmark.json").read_text())
    stamp = report["stamp"]
    head = _git("rev-parse", "HEAD")
    if head is None:  # not a git checkout
        assert stamp["commit"] is None and stamp["clean"] is None
    else:
        assert re.fullmatch(r"[0-9a-f]{40}", stamp["commit"])
        assert stamp["commit"] == head.strip()
        assert isinstance(stamp["clean"], bool)
    date = datetime.datetime.fromisoformat(stamp["date_utc"])
    assert date.utcoffset() == datetime.timedelta(0)
    assert abs(datetime.datetime.now(datetime.UTC) - date) < datetime.timedelta(hours=1)
    assert stamp["machine"]["cpu_model"]
    assert stamp["machine"]["logical_cores"] == os.cpu_count()
    import jax

    assert stamp["jax"] == jax.__version__
    assert stamp["backend"] == "cpu" and stamp["local_devices"] >= 1
    assert "--only throughput" in stamp["command"]
    assert report["settings"]["horizon_s"] == 1
    assert [row["batch"] for row in report["throughput"]] == [2]
    assert report["throughput"][0]["trajectories_per_s"] > 0
    assert report["sections"]["throughput"] == "run"
    assert "designs" in report["not_run"] and "compare" in report["not_run"]
    markdown = (tmp_path / "benchmark.md").read_text()
    assert markdown.startswith("# quadjax benchmark\n\n| run | |")
    assert f"| commit | `{stamp['commit']}`" in markdown.split("\n\n")[1]


def test_importing_the_package_changes_nothing_in_jax():
    proc = subprocess.run(
        [sys.executable, "-m", "tests.test_benchmark"],
        cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    names = {path.stem for path in PACKAGE.glob("*.py")}
    assert set(result["imported"]) == names
    assert result["after"] == result["before"]
    assert result["before"]["backends_started"] is False


def _jax_state():
    import jax
    from jax._src import xla_bridge

    names = ("jax_enable_x64", "jax_num_cpu_devices", "jax_compilation_cache_dir",
             "jax_platforms")  # fmt: skip
    state = {name: getattr(jax.config, name) for name in names}
    state["backends_started"] = xla_bridge.backends_are_initialized()
    return state


def _import_every_module():
    """Import each module of the package (studies/ on PYTHONPATH); JAX's state before and after."""
    import importlib

    before = _jax_state()
    imported = []
    for path in sorted(PACKAGE.glob("*.py")):
        name = "benchmark" if path.stem == "__init__" else f"benchmark.{path.stem}"
        importlib.import_module(name)
        imported.append(path.stem)
    print(json.dumps({"before": before, "after": _jax_state(), "imported": imported}))


if __name__ == "__main__":
    _import_every_module()
