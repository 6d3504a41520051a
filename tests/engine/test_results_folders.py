"""Results folders are recognised on open: what a folder holds is said in one line, and a damaged
store is named with its variable and the remedy (``quadjax sweep RESULTS --repair``)."""

import json
import subprocess
import sys

import pytest

import quadjax
from quadjax.api import folder_kind, open_sweep


def make(folder, *names, manifest=None):
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        path = folder / name
        if name.endswith("/"):
            path.mkdir()
        else:
            path.write_text("")
    if manifest is not None:
        (folder / "manifest.json").write_text(json.dumps(manifest))
        (folder / "parts").mkdir(exist_ok=True)
    return folder


@pytest.mark.parametrize(
    "names, manifest, kind, message",
    [
        (["trajectory.nc", "metrics.json"], None, "run",
         "holds one run of a scenario (trajectory.nc), not a sweep"),
        (["tune.yaml", "checkpoints/"], None, "tuning",
         "holds a tuning run (tune.yaml), not simulation results"),
        (["study.yaml"], {"n_trajectories": 24, "chunk_size": 4}, "unfinished sweep",
         "an unfinished sweep (0 of 6 chunks done): finish it with quadjax sweep"),
        (["notes.txt"], None, "other", "holds no quadjax results"),
    ],
)  # fmt: skip
def test_a_folder_that_holds_no_sweep_says_what_it_holds(tmp_path, names, manifest, kind, message):
    folder = make(tmp_path / "f", *names, manifest=manifest)
    assert folder_kind(folder) == kind
    with pytest.raises(quadjax.ResultsError) as info:
        open_sweep(folder)
    assert str(info.value).startswith(f"{folder}: ") and message in str(info.value)
    assert "\n" not in str(info.value)
    if kind != "run":  # a run's folder opens as a run's dataset, but not as a sweep
        with pytest.raises(quadjax.ResultsError, match=message.split("(")[0][:20]):
            quadjax.open_results(folder)


def test_missing_folder_and_a_file_of_another_kind(tmp_path):
    assert folder_kind(tmp_path / "nope") == "missing"
    with pytest.raises(quadjax.ResultsError, match="no such results file or folder"):
        quadjax.open_results(tmp_path / "nope")
    (tmp_path / "table.csv").write_text("a,b\n")
    with pytest.raises(quadjax.ResultsError, match="not a results store"):
        quadjax.open_results(tmp_path / "table.csv")


def test_plot_of_a_run_folder_is_one_line_exit_2_and_writes_nothing(tmp_path):
    folder = make(tmp_path / "run", "trajectory.nc", "metrics.json")
    before = sorted(p.name for p in folder.iterdir())
    proc = subprocess.run([sys.executable, "-m", "quadjax", "plot", str(folder)],
                          capture_output=True, text=True)  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"quadjax: error: {folder}: holds one run of a scenario (trajectory.nc), not a sweep: "
        "quadjax plot draws a sweep's results (quadjax run wrote this run's figures beside it)"
    ]
    assert sorted(p.name for p in folder.iterdir()) == before
