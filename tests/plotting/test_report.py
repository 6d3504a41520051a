"""`quadjax plot` on a real small sweep: every figure, its CSV, Theorem 1 and the report."""

import os
import re
import shutil
import subprocess
import sys
import textwrap

import matplotlib.image
import numpy as np
import pandas as pd
import pytest

import quadjax

STUDY = """
name: report
scenario: {sim.t_final: 2.0, metrics.transient: 1.0}
axes:
  observer.theta: [1.0, 2.0, 4.0]
  initial_error.magnitude: [0.05, 1.0]
n_seeds: 3
seed: 3
"""


def cli(*args, check=True, env=None):
    proc = subprocess.run(
        [sys.executable, "-m", "quadjax", *map(str, args)], capture_output=True, text=True,
        env=env, timeout=600,
    )  # fmt: skip
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


# One test worker runs this module, so that its module fixtures are made once.
pytestmark = pytest.mark.xdist_group("report")


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    (root / "s.yaml").write_text(textwrap.dedent(STUDY))
    cli("sweep", root / "s.yaml", "--out", root / "out")
    return root / "out"


@pytest.mark.slow
def test_plot_writes_every_figure_its_csv_theorem1_and_the_report(results):
    """On one CPU device per core, as a user runs it (Theorem 1's evaluation once hung there)."""
    env = dict(os.environ)
    env.pop("QUADJAX_CPU_DEVICES", None)
    proc = cli("plot", results, "--theorem1", "--metric", "position_rms_window", env=env)
    assert "report: " in proc.stdout
    figures = sorted((results / "figures").glob("*.png"))
    # one pair and two single axes, four quantities each
    assert len(figures) == 12
    for figure in figures:
        assert figure.with_suffix(".csv").exists()
        assert figure.stat().st_size > 10_000
    ds = quadjax.open_results(results)
    frame = pd.read_csv(
        results / "figures" / "success_by_observer.theta_x_initial_error.magnitude.csv"
    )
    expected = quadjax.success(ds).mean("seed").values.ravel()
    np.testing.assert_allclose(frame["success_rate"], expected)
    theorem = pd.read_csv(results / "theorem1.csv")
    assert list(theorem.columns[:6]) == [
        "observer.theta",
        "initial_error.magnitude",
        "gamma_theta",
        "G",
        "certified",
        "success_rate",
    ]
    assert len(theorem) == 6
    np.testing.assert_allclose(theorem["success_rate"], expected)
    # the certified points are outlined on the success heatmap: its CSV carries them
    np.testing.assert_array_equal(frame["certified"], theorem["certified"])
    html = (results / "report.html").read_text()
    assert html.count("<img ") == 12 and "data:image/png;base64," in html
    assert "Theorem 1 certifies" in html and "Divergence reasons" in html
    assert ds.attrs["study_hash"] in html


@pytest.mark.slow
def test_plot_in_svg_and_a_single_axis(results, tmp_path):
    copy = tmp_path / "out"
    shutil.copytree(results, copy)
    cli(
        "plot",
        copy,
        "--x",
        "observer.theta",
        "--where",
        "initial_error.magnitude=1.0",
        "--format",
        "svg",
    )
    assert sorted(p.name for p in (copy / "figures").glob("*.svg")) == [
        "diverged_by_observer.theta.svg",
        "success_by_observer.theta.svg",
    ]


@pytest.mark.slow
@pytest.mark.parametrize(
    "args, message",
    [
        (
            ["--x", "theta"],
            "unknown axis 'theta'; valid axes: initial_error.magnitude, observer.theta",
        ),
        (["--metric", "iae"], "unknown metric 'iae'; valid metrics: chattering, control_effort"),
        (["--where", "observer.theta=3"], "not a value of the axis; values: 1, 2, 4"),
        (["--where", "observer.theta"], "--where observer.theta: expected key=number"),
        (["--format", "gif"], "--format gif: expected png, svg or pdf"),
        (["--where", "observer.theta=1", "--where", "initial_error.magnitude=1"],
         "--where fixes every axis (observer.theta, initial_error.magnitude): no axis is left"),
    ],
)  # fmt: skip
def test_bad_axis_metric_or_where_is_one_line_and_exit_2(results, args, message):
    """Refused before anything is computed or written: the folder is left as it was."""
    before = {p: p.stat().st_mtime_ns for p in results.rglob("*")}
    proc = cli("plot", results, *args, check=False)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("quadjax: error: ") and message in lines[0], (
        proc.stderr
    )
    assert {p: p.stat().st_mtime_ns for p in results.rglob("*")} == before


def test_a_damaged_study_file_is_named_by_plot_theorem1(results, tmp_path):
    copy = tmp_path / "out"
    shutil.copytree(results, copy)
    (copy / "study.yaml").write_text("axes: {observer.theta: [1, 2\n")
    (copy / "theorem1.csv").unlink(missing_ok=True)
    proc = cli("plot", copy, "--theorem1", check=False)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"quadjax: error: {copy / 'study.yaml'}: YAML syntax error at line 2, column 1: "
        "expected ',' or ']', but got '<stream end>'"
    ]


def test_a_selection_off_the_grid_is_refused_whatever_the_study_shape(results):
    """On one axis as on two: a --where value off the grid, or one leaving nothing to draw."""
    from quadjax.plotting.heatmaps import plan_figures

    one_axis = quadjax.open_results(results).isel({"initial_error.magnitude": 0}, drop=True)
    with pytest.raises(quadjax.SelectionError, match="not a value of the axis; values: 1, 2, 4"):
        plan_figures(one_axis, where={"observer.theta": 3.0})
    with pytest.raises(quadjax.SelectionError, match="--where fixes every axis"):
        plan_figures(one_axis, where={"observer.theta": 2.0})
    assert [t.axes for t, _ in plan_figures(one_axis)] == [["observer.theta"]]
    ds = quadjax.open_results(results)
    for options, message in [
        ({"x": "observer.theta", "where": {"observer.theta": 2.0}},
         "--where observer.theta: fixes the axis observer.theta that the figure draws"),
        ({"levels": (1.5,)}, "level 1.5 must be between 0 and 1"),
        ({"confidence": 1.0}, "confidence 1.0 must be between 0 and 1"),
        ({"fmt": "gif"}, "--format gif: expected png, svg or pdf"),
    ]:  # fmt: skip
        with pytest.raises(quadjax.SelectionError, match=re.escape(message)):
            plan_figures(ds, **options)


def chromium():
    return shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.slow
@pytest.mark.skipif(
    chromium() is None and not os.environ.get("CI"), reason="no Chromium here (CI installs it)"
)
def test_report_renders_with_its_images_in_a_headless_browser(results, tmp_path):
    cli("plot", results)
    shot = tmp_path / "shot.png"
    subprocess.run(
        [chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
         f"--screenshot={shot}", "--window-size=1200,2400", f"file://{results / 'report.html'}"],
        capture_output=True, timeout=120, check=True,
    )  # fmt: skip
    pixels = matplotlib.image.imread(shot)[..., :3]
    # Decoded heatmaps fill the page with viridis colours; a broken image shows none.
    saturation = pixels.max(axis=-1) - pixels.min(axis=-1)
    assert float((saturation > 0.3).mean()) > 0.05
