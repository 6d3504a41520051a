"""The pilot that chooses a study's step, method and precision: its statistics, its candidates,
its spread of points, and a sweep that runs, records, reuses and reports its choice."""

import json
import math

import numpy as np
import pytest
import xarray as xr
import yaml

from quadjax.config.files import ConfigError
from quadjax.config.study import Numerics, Pilot, load_study
from quadjax.engine import pilot
from quadjax.engine.runner import run_sweep
from quadjax.simulation.solvers import Heun

# Two grid points of 64 seeds on a 1 s horizon; the pilot takes a quarter of the 128
# trajectories as pairs: both points, 16 seeds each (pilot_size). The cheapest candidate, Heun
# at 10 ms in 64 bits, is accepted there, which keeps the programs to compile to two (the
# reference's and Heun's), shared with the sweeps below through the chunk size.
CHUNK = 32
STUDY = {
    "name": "piloted",
    "scenario": {"metrics.transient": 0.5},
    "axes": {"initial_error.magnitude": [0.1, 1.0]},
    "n_seeds": 64,
    "seed": 3,
    "pilot": {
        "step_factors": [4],
        "precisions": [64],
        "solvers": ["heun"],
        "share": 0.25,
        "min_pairs": 32,
    },
}
SHORT = ["sim.t_final=1.0"]  # the horizon, given as a user's --set would give it


def study(**changes):
    doc = {**STUDY, **changes}
    return load_study(doc, SHORT)


# --- the statistics --------------------------------------------------------------------------


def test_mcnemar_p_value_is_the_exact_two_sided_binomial_tail():
    assert pilot.mcnemar_p_value(0, 0) == 1.0
    assert pilot.mcnemar_p_value(0, 5) == pytest.approx(2 / 32)
    # min(b, c) = 1 of 10: 2 * (C(10, 0) + C(10, 1)) / 2^10
    assert pilot.mcnemar_p_value(9, 1) == pytest.approx(2 * 11 / 1024)
    assert pilot.mcnemar_p_value(1, 9) == pilot.mcnemar_p_value(9, 1)
    assert pilot.mcnemar_p_value(5, 5) == 1.0  # capped: the two tails overlap


def _outcomes(position_rms, diverged=None):
    position_rms = np.asarray(position_rms, float)
    shape = position_rms.shape
    diverged = np.zeros(shape, bool) if diverged is None else np.asarray(diverged)
    return {
        "position_rms_window": position_rms,
        "yaw_rms_window": np.full(shape, 0.01),
        "estimation_rms_position": np.full(shape, 0.01),
        "peak_tilt": np.full(shape, 0.1),
        "diverged": diverged,
    }


DEFAULTS = Pilot()


def _compare(ok_ref, ok_cand, ref=None, cand=None, settings=DEFAULTS):
    ok_ref, ok_cand = np.asarray(ok_ref, bool), np.asarray(ok_cand, bool)
    ref = _outcomes(np.full(ok_ref.shape, 0.05)) if ref is None else ref
    cand = _outcomes(np.full(ok_ref.shape, 0.05)) if cand is None else cand
    n = Numerics(0.01, 32)
    return pilot.compare("base", Numerics(0.0025, 64), n, 0.3, ref, cand, ok_ref, ok_cand,
                         settings)  # fmt: skip


def test_compare_accepts_identical_outcomes_and_counts_the_pairs():
    ok = np.zeros((4, 50), bool)
    ok[:2] = True
    row = _compare(ok, ok)
    assert row.accepted and row.reasons == []
    assert (row.pairs, row.ref_only, row.candidate_only, row.flip_rate) == (200, 0, 0, 0.0)
    assert row.boundary_points == 0 and math.isnan(row.worst_point_shift)


def test_compare_rejects_a_one_sided_bias_that_mcnemar_detects():
    ok_ref = np.ones((4, 100), bool)
    ok_cand = ok_ref.copy()
    ok_cand[:, :2] = False  # 8 pairs lost at the candidate, none gained: p = 2 / 2^8
    row = _compare(ok_ref, ok_cand)
    assert (row.ref_only, row.candidate_only) == (8, 0)
    assert row.p_value == pytest.approx(2 / 256)
    assert not row.accepted and any("McNemar" in r for r in row.reasons)


def test_compare_accepts_balanced_flips_but_not_a_moved_boundary_point():
    # balanced flips at a point away from the boundary: no bias, no point near the boundary
    ok_ref = np.zeros((2, 100), bool)
    ok_ref[0, :50] = True  # point 0: rate 0.5, near the boundary
    ok_ref[1, :] = True  # point 1: rate 1
    ok_cand = ok_ref.copy()
    ok_cand[1, :3] = False
    ok_cand[0, 50:53] = True  # point 0 gains 3 seeds: its rate moves by 0.03 > 0.02
    row = _compare(ok_ref, ok_cand)
    assert row.p_value == 1.0 and row.rate_shift == 0.0
    assert row.boundary_points == 1 and row.worst_point_shift == pytest.approx(0.03)
    assert row.reasons == ["a boundary point's rate moved by 0.030"]
    # one seed of 100 is within the tolerance
    ok_cand[0, 51:53] = False
    ok_cand[1, 1:3] = True
    assert _compare(ok_ref, ok_cand).accepted


def test_compare_rejects_extra_divergences_and_metric_shifts():
    ok = np.ones((2, 10), bool)
    cand = _outcomes(np.full((2, 10), 0.05), diverged=np.eye(2, 10, dtype=bool))
    row = _compare(ok, ok, cand=cand)
    assert row.extra_divergences == 2 and "2 extra divergences" in row.reasons
    # a 3 % shift of every pair's position RMS: above the median's 1 % tolerance
    cand = _outcomes(np.full((2, 10), 0.05 * 1.03))
    row = _compare(ok, ok, cand=cand)
    assert row.metric_shifts["position_rms_window"] == pytest.approx([0.03, 0.03])
    assert not row.accepted and "position_rms_window" in row.reasons[0]
    # below its floor (1 mm) a shift counts as absolute: 1e-5 m of 1e-4 m is 1 % of the floor
    ref = _outcomes(np.full((2, 10), 1e-4))
    cand = _outcomes(np.full((2, 10), 1.1e-4))
    row = _compare(ok, ok, ref=ref, cand=cand)
    assert row.metric_shifts["position_rms_window"][0] == pytest.approx(0.01)


# --- what the pilot tries, and where ---------------------------------------------------------


def test_candidates_are_divisors_of_the_period_cheapest_first():
    plain = load_study({"name": "c", "base": "paper.yaml", "axes": {"observer.theta": [1, 2]}})
    assert {n.solver for n in pilot.candidates(plain, 0)} == {"rk4"}  # other methods: opt-in
    paper = load_study({**plain.config.model_dump(exclude={"pilot", "numerics"}),
                        "pilot": {"solvers": ["heun"]}})  # fmt: skip
    options = pilot.candidates(paper, 0)
    reference = paper.scenario_numerics(0)
    assert reference == Numerics(0.0025, 64, "rk4")
    costs = [pilot.relative_cost(n, reference, 0.01) for n in options]
    assert costs == sorted(costs) and max(costs) < 1.0
    # per period: (evaluations + 4 for the per-period work) x 0.6 in 32 bits, against RK4's
    # (4 x 4 + 4) at 2.5 ms: Heun at 10 ms (2 + 4) x 0.6 / 20, then RK4 at 10 ms (4 + 4) x 0.6
    # / 20, which ties with Heun at 5 ms and goes first (the coarser step)
    assert options[:3] == [Numerics(0.01, 32, "heun"), Numerics(0.01, 32, "rk4"),
                           Numerics(0.005, 32, "heun")]  # fmt: skip
    assert costs[:2] == [pytest.approx(0.18), pytest.approx(0.24)]
    assert {n.dt for n in options} == {0.01, 0.005, 0.0025}
    assert {n.solver for n in options} == {"rk4", "heun"}
    assert reference not in options
    # a step that does not divide the sensor period is not tried
    odd = load_study({**paper.config.model_dump(exclude={"pilot", "numerics"}),
                      "pilot": {"step_factors": [3]}})  # fmt: skip
    assert {n.dt for n in pilot.candidates(odd, 0)} == {0.0025}


def test_keys_the_study_fixes_are_not_piloted():
    base = {"name": "f", "base": "paper.yaml", "axes": {"observer.theta": [1, 2]},
            "pilot": {"solvers": ["heun"]}}  # fmt: skip
    step_fixed = load_study(base, ["sim.dt=0.005"])
    assert step_fixed.fixed == [frozenset({"sim.dt"})]
    assert {n.dt for n in pilot.candidates(step_fixed, 0)} == {0.005}
    assert {n.solver for n in pilot.candidates(step_fixed, 0)} == {"rk4"}  # with its method
    both = load_study(base, ["sim.dt=0.005", "sim.precision=64"])
    assert not both.needs_pilot
    # a fixed method leaves the step and the precision to the pilot
    method_fixed = load_study(base, ["sim.solver=rk4"])
    assert method_fixed.piloted_keys(0) == {"sim.dt", "sim.precision"}
    assert {n.solver for n in pilot.candidates(method_fixed, 0)} == {"rk4"}
    assert {n.dt for n in pilot.candidates(method_fixed, 0)} == {0.01, 0.005, 0.0025}
    assert not load_study({**base, "pilot": False}).needs_pilot
    # a variant that fixes its step; the other is piloted
    variants = load_study({**base, "variants": [{"name": "fine", "sim.dt": 0.00125}, {}]})
    assert variants.fixed[0] == frozenset({"sim.dt"}) and variants.fixed[1] == frozenset()
    assert {n.dt for n in pilot.candidates(variants, 0)} == {0.00125}


def test_lagged_motors_keep_the_step_at_or_below_their_time_constant():
    lagged = load_study({"name": "m", "base": "paper.yaml", "axes": {"observer.theta": [1, 2]},
                         "scenario": {"plant.actuators": "lagged", "plant.motor_tau": 0.005}})  # fmt: skip
    assert max(n.dt for n in pilot.candidates(lagged, 0)) == 0.005


def test_a_step_that_leaves_a_sliding_mode_unstable_is_not_tried():
    """tanh(k0 sigma) linearises the reaching law to sigma' = -k k0 sigma: RK4 amplifies it once
    k k0 h passes 2.785 (its real stability limit), so k_xi = 40, k0 = 10 refuses 10 ms (4.0)
    and keeps 5 ms (2.0); the margin 0.9 refuses k_xi = 27 at 10 ms (2.7 > 2.51), margin 1
    keeps it. Sign switching has no linear reaching mode; super-twisting with tanh has
    +-i sqrt(k2 k0) on each surface; the Riccati observer's error poles sit at -Theta."""
    base = {"name": "s", "base": "paper.yaml", "axes": {"controller.k_xi": [10.0, 40.0]}}
    stiff = load_study({**base, "pilot": {"solvers": ["heun"]}})
    assert pilot.fast_modes(stiff, 0) == {"position surfaces (k_xi k0)": -400,
                                          "yaw surface (k_psi k0)": -100,
                                          "observer error (Theta)": -2}  # fmt: skip
    integrations, refused = pilot.candidate_integrations(stiff, 0)
    assert integrations == [("rk4", 0.0025), ("rk4", 0.005), ("heun", 0.0025)]
    assert list(refused) == [("rk4", 0.01), ("heun", 0.01), ("heun", 0.005)]
    assert refused["rk4", 0.01] == [
        "position surfaces (k_xi k0): h|lambda| = 4 > 0.9 x RK4's stability limit 2.79"
    ]
    # Heun's real stability interval is [-2, 0]: 400 x 5 ms = 2 > 1.8
    assert refused["heun", 0.005] == [
        "position surfaces (k_xi k0): h|lambda| = 2 > 0.9 x Heun's stability limit 2"
    ]
    assert {(n.solver, n.dt) for n in pilot.candidates(stiff, 0)} == set(integrations)
    near = {**base, "axes": {"controller.k_xi": [27.0]}}
    assert ("rk4", 0.01) in pilot.candidate_integrations(load_study(near), 0)[1]
    loose = load_study({**near, "pilot": {"stability_margin": 1.0}})
    assert ("rk4", 0.01) in pilot.candidate_integrations(loose, 0)[0]
    sign = load_study(base, ["controller.switching=sign"])
    assert list(pilot.fast_modes(sign, 0)) == ["observer error (Theta)"]
    twisting = load_study(base, ["controller.kind=super_twisting", "controller.k2_xi=40"])
    modes = pilot.fast_modes(twisting, 0)
    assert modes["position surfaces (k2_xi k0)"] == pytest.approx(20j)
    assert modes["yaw surface (k2_psi k0)"] == pytest.approx(10j)
    # an adaptive box is judged at its corners, not only at its initial design
    box = load_study({"name": "a", "base": "paper.yaml", "n_seeds": 4, "pilot": {"solvers": ["heun"]}, "adaptive": {
        "axes": {"controller.k_xi": {"bounds": [3, 60], "scale": "log"},
                 "observer.theta": {"bounds": [0.5, 8], "scale": "log"}},
        "initial": 4, "budget": 64}})  # fmt: skip
    assert pilot.fast_modes(box, 0)["position surfaces (k_xi k0)"] == pytest.approx(-600)
    assert pilot.candidate_integrations(box, 0)[0] == [("rk4", 0.0025), ("heun", 0.0025)]


def test_refused_steps_are_in_the_pilots_table_without_a_trajectory():
    """With the only cheaper step refused and the precision fixed, nothing is run: the table
    says which candidate was left out and why, and the variant keeps its reference."""
    doc = {"name": "r", "base": "paper.yaml", "axes": {"controller.k_xi": [10.0, 40.0]},
           "n_seeds": 256, "pilot": {"step_factors": [4], "precisions": [64], "solvers": []}}  # fmt: skip
    result = pilot.run_pilot(load_study(doc), devices=None, chunk_size=64, log=lambda line: None)
    assert result.trajectories == 0
    assert result.numerics == {"base": {"sim.dt": 0.0025, "sim.precision": 64, "sim.solver": "rk4"}}
    assert result.reasons["base"] == "no cheaper step resolves the loop's fast modes"
    (row,) = result.rows
    assert (row.solver, row.dt, row.pairs, row.accepted) == ("rk4", 0.01, 0, False)
    assert "position surfaces" in row.reasons[0]
    assert "rk4 10 ms 64-bit, cost 0.40: not tried (position surfaces" in result.lines()[0]
    assert row.reasons[0] in result.csv()


def test_a_bad_pilot_setting_or_numerics_label_is_named_in_one_line():
    base = {"name": "b", "axes": {"observer.theta": [1, 2]}}
    with pytest.raises(
        ConfigError, match=r"pilot\.pointz: unknown key; did you mean 'pilot\.points'"
    ):
        load_study({**base, "pilot": {"pointz": 3}})
    with pytest.raises(ConfigError, match=r"pilot\.share: "):
        load_study({**base, "pilot": {"share": 0.5}})
    with pytest.raises(ConfigError, match="numerics.foo: not a variant; variants: base"):
        load_study({**base, "numerics": {"foo": {"dt": 0.01, "precision": 32}}})
    with pytest.raises(
        ConfigError, match=r"pilot\.solvers\[0\]: input should be .*'rk4'.* \(got 'rk5'\)"
    ):
        load_study(base, ["pilot.solvers=[rk5]"])


def test_set_reaches_the_pilots_settings():
    base = {"name": "b", "axes": {"observer.theta": [1, 2]}}
    offered = load_study(base, ["pilot.solvers=[heun]", "pilot.metric_tolerance.median=0.005"])
    assert offered.config.pilot.solvers == ["heun"]
    assert offered.config.pilot.metric_tolerance.median == 0.005
    assert {n.solver for n in pilot.candidates(offered, 0)} == {"rk4", "heun"}
    off = load_study({**base, "pilot": False}, ["pilot.solvers=[heun]"])  # stays off
    assert not off.config.pilot.enabled and off.config.pilot.solvers == ["heun"]
    assert not load_study(base, ["pilot=false"]).needs_pilot


def test_pilot_points_take_the_corners_then_spread_out():
    grid = load_study({"name": "g", "axes": {"observer.theta": [1, 2, 3, 4, 5],
                                             "sensor.noise_std": [0.0, 0.01, 0.02, 0.03]}})  # fmt: skip
    points = pilot.pilot_points(grid, 0, 6)
    assert len(set(points)) == 6
    theta_index, noise_index = np.unravel_index(points, grid.shape)
    corners = {(0, 0), (0, 3), (4, 0), (4, 3)}
    assert corners <= set(zip(theta_index.tolist(), noise_index.tolist(), strict=True))
    assert 2 in theta_index  # the next points fill the middle
    np.testing.assert_array_equal(points, pilot.pilot_points(grid, 0, 6))
    one_d = load_study({"name": "g", "axes": {"observer.theta": [1, 2, 3, 4, 5]}})
    np.testing.assert_array_equal(pilot.pilot_points(one_d, 0, 3), [0, 2, 4])
    # each variant's points lie in that variant's block of the grid
    two = load_study({**one_d.config.model_dump(exclude={"numerics"}),
                      "variants": [{"sensor.noise_std": 0.0}, {"sensor.noise_std": 0.01}]})  # fmt: skip
    np.testing.assert_array_equal(pilot.pilot_points(two, 1, 3), [5, 7, 9])


@pytest.mark.parametrize(
    ("n_seeds", "size"),
    [(500, (16, 12)), (5000, (16, 64)), (40, (16, 4)), (12, (16, 0))],
)
def test_the_pilot_takes_a_share_of_the_trajectories_within_its_bounds(n_seeds, size):
    # 20 points: 2 % of the trajectories as pairs, at least 64 and at most 1024, on 16 points;
    # none when 64 pairs would be more than a quarter of the study
    grid = load_study({"name": "s", "n_seeds": n_seeds,
                       "axes": {"observer.theta": [1, 2, 3, 4, 5], "sensor.noise_std": [0, 0.01, 0.02, 0.03]}})  # fmt: skip
    assert pilot.pilot_size(grid, 0) == size


def test_a_study_smaller_than_its_pilot_runs_at_its_reference(tmp_path):
    small = study(n_seeds=4)
    assert pilot.pilot_size(small, 0) == (2, 0)
    report = run_sweep(small, tmp_path / "small", chunk_size=CHUNK, progress=False)
    assert report.pilot.trajectories == 0 and report.pilot.rows == []
    assert "too small for its pilot" in report.pilot.reasons["base"]
    assert report.pilot.numerics["base"] == {"sim.dt": 0.0025, "sim.precision": 64,
                                             "sim.solver": "rk4"}  # fmt: skip


# --- a piloted sweep end to end --------------------------------------------------------------


# the tests of one piloted sweep run on one worker, which runs it once
shares_the_sweep = pytest.mark.xdist_group("pilot")


@pytest.fixture(scope="module")
def piloted(tmp_path_factory):
    out = tmp_path_factory.mktemp("piloted")
    lines = []
    report = run_sweep(study(), out, chunk_size=CHUNK, progress=False, log=lines.append)
    return out, report, lines


def _devices():
    import jax

    return jax.local_devices()[:1]


@shares_the_sweep
def test_the_pilot_pairs_the_studys_own_trajectories(piloted, tmp_path):
    """The pilot's run of a point and seed at a setting is the study's own trajectory at that
    setting (same draws, same program): its pairs are the study's."""
    out, report, _ = piloted
    (row,) = report.pilot.rows
    assert (row.pairs, row.solver, row.dt, row.precision, row.chosen) == (
        32,
        "heun",
        0.01,
        64,
        True,
    )
    assert report.pilot.trajectories == 64
    full = study()
    points = pilot.pilot_points(full, 0, 2)
    np.testing.assert_array_equal(points, [0, 1])
    heun = Numerics(0.01, 64, "heun")
    ours = pilot._evaluate(full, points, 16, heun, _devices(), CHUNK, candidate=True)
    at_10ms = load_study(STUDY, [*SHORT, "sim.dt=0.01", "sim.precision=64", "sim.solver=heun"])
    run_sweep(at_10ms, tmp_path / "10ms", chunk_size=CHUNK, progress=False)
    swept = xr.open_zarr(tmp_path / "10ms" / "results.zarr").load()
    for name in ("position_rms_window", "peak_tilt", "diverged"):
        np.testing.assert_array_equal(ours[name], swept[name].values[:, :16])


@shares_the_sweep
def test_the_reference_compiles_with_the_pilots_options_and_agrees_to_rounding(piloted):
    """The pilot's reference run is compiled with XLA options of its own (it is never the
    sweep's program); its outcomes agree with the same run compiled as the sweep's."""
    from quadjax.engine import compile as kept

    full = study()
    reference = full.scenario_numerics(0)
    points = pilot.pilot_points(full, 0, 2)
    options = repr(sorted(pilot.COMPILER_OPTIONS["cpu"].items()))
    fast = pilot._evaluate(full, points, 16, reference, _devices(), CHUNK, candidate=False)
    assert any(memo[1] == options for memo in kept._KEPT)  # a program of the pilot's options
    default = pilot._evaluate(full, points, 16, reference, _devices(), CHUNK, candidate=True)
    assert np.array_equal(fast["diverged"], default["diverged"])
    for name in ("position_rms_window", "estimation_rms_position", "peak_tilt"):
        np.testing.assert_allclose(fast[name], default[name], rtol=1e-9, err_msg=name)


@shares_the_sweep
def test_the_choice_is_what_ran_and_is_recorded(piloted, tmp_path):
    out, report, lines = piloted
    chosen = report.pilot.numerics["base"]
    resolved = yaml.safe_load((out / "study.yaml").read_text())
    recorded = {"dt": chosen["sim.dt"], "precision": chosen["sim.precision"],
                "solver": chosen["sim.solver"]}  # fmt: skip
    assert chosen["sim.solver"] == "heun"
    assert resolved["numerics"]["base"] == recorded
    ds = xr.open_zarr(out / "results.zarr")
    assert json.loads(ds.attrs["numerics"])["base"] == recorded
    table = (out / "pilot.csv").read_text().splitlines()
    assert table[0].startswith("variant,solver,dt,precision,cost,pairs") and len(table) == 2
    assert any("heun 10 ms 64-bit" in line and "chosen" in line for line in lines)
    # the same study with its step, precision and method fixed by --set computes the same numbers
    fixed = load_study(STUDY, [*SHORT, f"sim.dt={chosen['sim.dt']}",
                               f"sim.precision={chosen['sim.precision']}",
                               f"sim.solver={chosen['sim.solver']}"])  # fmt: skip
    assert not fixed.needs_pilot
    run_sweep(fixed, tmp_path / "fixed", chunk_size=CHUNK, progress=False)
    other = xr.open_zarr(tmp_path / "fixed" / "results.zarr").load()
    for name in ("position_rms_window", "peak_tilt", "diverged"):
        np.testing.assert_array_equal(ds[name].values, other[name].values)


@shares_the_sweep
def test_a_resumed_or_repeated_study_reuses_its_pilot(piloted, tmp_path):
    out, report, _ = piloted
    again = run_sweep(study(), out, chunk_size=CHUNK, progress=False)
    assert again.computed == 0 and not again.pilot.run_now
    assert again.pilot.numerics == report.pilot.numerics
    # a new folder: read from the cache under the same key
    elsewhere = run_sweep(study(), tmp_path / "elsewhere", chunk_size=CHUNK, progress=False)
    assert not elsewhere.pilot.run_now and elsewhere.pilot.key == report.pilot.key
    # a threshold changed after the run keeps the key (the pilot judged the metrics' shifts)
    changed = load_study(STUDY, [*SHORT, "metrics.position_tol=0.3"])
    assert pilot.pilot_key(changed, _devices()) == report.pilot.key
    # the pilot's own settings change it
    stricter = study(pilot={**STUDY["pilot"], "significance": 0.1})
    assert pilot.pilot_key(stricter, _devices()) != report.pilot.key


@shares_the_sweep
def test_tight_tolerances_keep_the_reference_and_say_why(tmp_path):
    strict = study(pilot={**STUDY["pilot"], "solvers": [],
                          "metric_tolerance": {"median": 1e-9, "q95": 1e-9}})  # fmt: skip
    lines = []
    report = run_sweep(strict, tmp_path / "strict", chunk_size=CHUNK, progress=False,
                       log=lines.append)  # fmt: skip
    (row,) = report.pilot.rows
    assert not row.accepted and not row.chosen and any("shifted" in r for r in row.reasons)
    assert report.pilot.numerics["base"] == {"sim.dt": 0.0025, "sim.precision": 64,
                                             "sim.solver": "rk4"}  # fmt: skip
    assert "no candidate was accepted" in report.pilot.reasons["base"]
    assert any("rejected" in line for line in lines)


def test_the_hash_covers_the_choice_not_how_it_was_made():
    plain = study()
    chosen = plain.with_numerics({"base": Numerics(0.01, 64)})
    assert chosen.digest() != plain.digest()
    assert chosen.digest(with_numerics=False) == plain.digest()
    assert study(pilot=False).digest() == plain.digest()
    # a variant the pilot left at its reference hashes as before its pilot
    assert plain.with_numerics({"base": Numerics(0.0025, 64)}).digest() == plain.digest()
    # another method is another computation; the scenario's own is not recorded, so a study
    # written before the pilot chose methods (no solver in its numerics) hashes the same
    heun = plain.with_numerics({"base": Numerics(0.01, 64, "heun")})
    assert heun.digest() not in (plain.digest(), chosen.digest())
    assert heun.numerics(0) == Numerics(0.01, 64, "heun")
    assert chosen.config.numerics["base"].solver is None
    assert heun.variant_spec(0).solver == Heun()
