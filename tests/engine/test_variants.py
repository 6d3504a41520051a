"""Variants: several designs in one study, compared on the same draws."""

import numpy as np
import pytest

import quadjax
from quadjax.analysis.cells import SelectionError, cell_table, select
from quadjax.config.choices import choice_names
from quadjax.config.files import ConfigError
from quadjax.config.study import load_study
from quadjax.engine.runner import run_sweep

from ..helpers import assert_equal_to_rounding, assert_same_dataset

BASE = {
    "name": "variants",
    "base": "paper.yaml",
    "scenario": {"sim.t_final": 2.0, "metrics.transient": 1.0},
    "axes": {"sensor.noise_std": [0.0, 0.1]},
    "initial_error": {"magnitude": 0.5},
    "n_seeds": 3,
    "seed": 7,
}
VARIANTS = [{"name": "paper"}, {"controller.kind": "integral", "controller.k_xi": 12.0}]


def study(**changes):
    return load_study({**BASE, **changes})


def test_variant_dimension_labels_and_grid():
    s = study(variants=VARIANTS)
    assert s.shape == (2, 2)
    assert [d.name for d in s.dimensions] == ["variant", "sensor.noise_std"]
    labels = list(s.dimensions[0].values["variant"])
    assert labels == ["paper", "controller.kind=integral,controller.k_xi=12.0"]
    kinds = [choice_names(sc.spec())["controller.kind"] for sc in s.scenarios]
    assert kinds == ["smc", "smc", "integral", "integral"]
    assert s.scenarios[2].controller.k_xi == 12.0 and s.scenarios[0].controller.k_xi == 10.0


@pytest.mark.parametrize(
    "variants, message",
    [
        ([{"controller.kindd": "integral"}], "variants[0].controller.kindd: not a scenario key; did you mean 'controller.kind'?"),
        ([{"sensor.noise_std": 0.3}], "variants[0].sensor.noise_std: already an axis of the study"),
        ([{"controller.kind": "pid"}], "variants[0].controller.kind:"),
        ([{"name": "a"}, {"name": "a", "controller.kind": "integral"}], "variants[1]: label 'a' repeats variant 0"),
    ],
)  # fmt: skip
def test_bad_variants_get_one_line(variants, message):
    with pytest.raises(ConfigError) as info:
        study(variants=variants)
    text = str(info.value)
    assert message in text and "\n" not in text


def test_two_variants_equal_two_single_studies_and_resume(tmp_path):
    """Each variant's cells hold the numbers of a study of that design alone (same seeds, same
    draws), a sweep stopped after its first chunk resumes to the uninterrupted dataset, and the
    kept trajectories start from the same draws in every variant."""
    out = tmp_path / "both"
    both = study(variants=VARIANTS, keep_trajectories=1)

    class Stop(Exception):
        pass

    def stop(chunk):
        raise Stop

    with pytest.raises(Stop):
        run_sweep(both, out, chunk_size=5, progress=False, on_chunk=stop)  # chunk 1 spans both
    run_sweep(both, out, chunk_size=5, progress=False)
    together = quadjax.open_results(out)
    assert list(together["variant"].values) == list(both.dimensions[0].values["variant"])
    assert_same_dataset(together, quadjax.sweep(study(variants=VARIANTS), chunk_size=5))
    for i, overrides in enumerate(VARIANTS):
        inline = {**BASE["scenario"], **{k: v for k, v in overrides.items() if k != "name"}}
        alone = quadjax.sweep({**BASE, "scenario": inline}, chunk_size=5)
        assert_equal_to_rounding(together.isel(variant=i).drop_vars("variant"), alone)
    summary = (out / "summary.csv").read_text().splitlines()
    assert summary[0].startswith("variant,sensor.noise_std,")
    assert summary[1].startswith("paper,0.0,")
    kept = quadjax.open_results(out, trajectories=True)
    x_hat = kept["X_hat"]
    first, later = x_hat.isel(time=0), x_hat.isel(time=-1)
    np.testing.assert_array_equal(first.isel(variant=0).values, first.isel(variant=1).values)
    assert not np.allclose(later.isel(variant=0).values, later.isel(variant=1).values)
    # Figures: one per variant for each axis, and the variant as a categorical axis; never pooled.
    names = {path.stem for path in quadjax.plot(out)["figures"]}
    assert {"success_by_sensor.noise_std__paper", "success_by_variant",
            "success_by_variant_x_sensor.noise_std"} <= names  # fmt: skip
    assert any(
        name.startswith("success_by_sensor.noise_std__controller.kind=integral") for name in names
    )
    with pytest.raises(SelectionError, match="not pooled"):
        cell_table(together, ["sensor.noise_std"])
    paper_only, _ = select(together, {"variant": "paper"})
    cells = cell_table(paper_only, ["sensor.noise_std"]).cells
    assert int(cells["n"].sum()) == 2 * BASE["n_seeds"]


def test_refinement_across_variants_equals_each_variant_refined_alone(tmp_path):
    """Undecided cells of every variant get their extra seeds, the same draws as each design's
    study refined alone (three seeds decide no cell at the level 0.5: all get three more)."""
    refine = {"levels": [0.5], "round_seeds": 3, "max_seeds": 6}
    out = tmp_path / "refined"
    run_sweep(study(variants=VARIANTS, refine=refine), out, chunk_size=5, progress=False)
    together = quadjax.open_results(out)
    assert (together["n"].values == 6).all()
    for i, overrides in enumerate(VARIANTS):
        inline = {**BASE["scenario"], **{k: v for k, v in overrides.items() if k != "name"}}
        alone = quadjax.sweep({**BASE, "scenario": inline, "refine": refine}, chunk_size=5)
        assert_equal_to_rounding(together.isel(variant=i).drop_vars("variant"), alone)


def test_variants_see_the_same_gusts_and_a_calm_variant_drops_the_gust_record(tmp_path):
    """Common random numbers extend to the gusts: two designs in the same gusts keep the same
    gust record; with a variant that draws none, the kept trajectories leave the record out."""
    gusty = {**BASE["scenario"], "sim.solver": "euler", "plant.aerodynamics": "linear",
             "plant.drag": 0.1, "disturbance.gust_intensity": 1.0}  # fmt: skip
    two = [{"name": "paper"}, {"name": "k20", "controller.k_xi": 20.0}]
    calm = {"name": "calm", "plant.aerodynamics": "none", "disturbance.gust_intensity": 0.0}
    kept = {}
    for label, variants in (("same", two), ("mixed", [two[0], calm])):
        out = tmp_path / label
        run_sweep(study(scenario=gusty, variants=variants, keep_trajectories=1), out,
                  chunk_size=5, progress=False)  # fmt: skip
        kept[label] = quadjax.open_results(out, trajectories=True)
    gust = kept["same"]["gust"]
    np.testing.assert_array_equal(gust.isel(variant=0).values, gust.isel(variant=1).values)
    assert float(np.abs(gust).max()) > 0.1
    assert "gust" not in kept["mixed"] and "u_delivered" in kept["mixed"]
