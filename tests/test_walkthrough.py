"""The walk-through in studies/ runs end to end, as a user runs it."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
import xarray as xr

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_walkthrough_runs(tmp_path):
    env = dict(os.environ)
    env.pop("QUADJAX_CPU_DEVICES", None)  # as a user runs it: one device per core
    proc = subprocess.run(
        [sys.executable, str(ROOT / "studies" / "walkthrough.py"), "--out", str(tmp_path), "--seeds", "3"],
        capture_output=True, text=True, env=env, cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "success rate, stricter position tolerance:" in proc.stdout
    for name in ("paper_summary.png", "success_vs_theta.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    with xr.open_zarr(tmp_path / "sweep" / "results.zarr") as ds:
        assert dict(ds.sizes) == {"observer.theta": 3, "initial_error.magnitude": 3, "seed": 3}
