"""Certificates evaluated along a study's own trajectories (the paper's Theorem 1).

The trajectories are the study's (the same noise and initial-error draws as its sweep), run
through :class:`~quadjax.engine.evaluator.TrajectoryEvaluator` with their records kept; the
quantities of each come from :func:`quadjax.analysis.theorem1.certificate`.
"""

from __future__ import annotations

import equinox as eqx
import jax
import numpy as np

from ..analysis.success import CRITERION_INPUTS, NOISE_VARIABLE
from ..analysis.theorem1 import NotApplicable, certificate, require_paper_observer
from ..config.study import Study
from .evaluator import TrajectoryEvaluator
from .kernel import stacked_params


def theorem1_quantities(study: Study, noise: bool = True, batch: int = 64) -> dict[str, np.ndarray]:
    """Theorem 1's quantities of every trajectory of a study, shaped (grid..., seed).

    With ``noise=False`` the same draws are simulated without sensor noise, as the proof
    assumes. The trajectories run at the scenario's step and precision (not a pilot's choice).
    Also returns their ``success`` under the study's criterion, so that the certificate can be
    compared with what happened. ``batch`` trajectories run at a time.
    """
    return theorem1_evaluations(study, (noise,), batch)[0]


def theorem1_evaluations(study: Study, noises=(True, False), batch: int = 64) -> list[dict]:
    """:func:`theorem1_quantities` for each setting of ``noises``, through one compiled
    program (the noise is a parameter, not part of the program)."""
    if study.n_variants > 1:
        raise NotApplicable(
            "Theorem 1 is evaluated on a study of one design; this one compares "
            f"{study.n_variants} variants (run it on each design's own study)"
        )
    require_paper_observer(study.variant_spec(0).observer)
    # At the scenario's own step and precision, whatever a pilot chose for the sweep: the
    # certificate's eigenvalues and singular values are not statistics of a batch, and in 32
    # bits this program did not finish (a 128-trajectory study of 1 s: not within 200 s, against
    # 27 s in 64 bits).
    study = study.with_numerics({label: study.scenario_numerics(v)
                                 for v, label in enumerate(study.labels)})  # fmt: skip
    params = stacked_params(study)
    quiet = eqx.tree_at(lambda p: p.noise_std, params, np.zeros_like(params.noise_std))

    def outputs(result, params):
        values = dict(jax.vmap(certificate)(result.trajectory, params))
        values.update({name: result.metrics[name] for name in CRITERION_INPUTS})
        values[NOISE_VARIABLE] = params.noise_std
        return values

    # One device: with two CPU devices the program (LAPACK's eigvalsh and SVD inside) hangs
    # when both run at once; the evaluation is a small share of `quadjax plot --theorem1`.
    evaluator = TrajectoryEvaluator(
        study, jax.local_devices()[:1], batch, outputs=outputs, save_trajectory=True, params=params
    )
    criterion = study.success_criterion()
    evaluations = []
    for noise in noises:
        evaluator.params = params if noise else quiet  # the same compiled program
        values = evaluator.evaluate_all()
        outcomes = {name: values.pop(name).ravel() for name in CRITERION_INPUTS}
        noise_std = values.pop(NOISE_VARIABLE).ravel()
        success = np.asarray(criterion.evaluate(outcomes, noise_std)).reshape(values["G"].shape)
        evaluations.append({**values, "success": success})
    return evaluations


# --- The local certificate: the one-period map's spectral radius at the reference ---

# Bumped when the certificate's computation changes, so that a kept certificate.csv is redone.
# 2: an equilibrium at the reference that the loop leaves is searched for with the plant held.
# 3: the level set's run of passes starts at the first level that passes (below it: rounding);
#    8 Newton steps, not 4 (at Theta = 0.25 four left a residual of 2e-7).
CERTIFICATE_VERSION = 3
SETTLE_SECONDS = 30.0  # noise-free time at the reference over which the Riccati state settles
EQUILIBRIUM_TOLERANCE = 1e-6  # largest offset of x* from the reference (m + rad) that counts
FIXED_POINT_TOLERANCE = 1e-9  # largest |F(x*) - x*| relative to max(1, |x*|) that counts
PLANT_RADII = np.geomspace(1e-5, 10.0, 37)  # plant-state radii of the levels tried (level set)


def certificate_spec(spec):
    """The settings the certificate runs at: the kernel's step and rate, in 64 bits; the
    one-period map reads neither the horizon nor the twin, so every study of one design, step
    and rate shares its program."""
    import dataclasses

    return dataclasses.replace(spec, precision=64, state_feedback_twin=False,
                               save_trajectory=False, t_final=spec.period)  # fmt: skip


def local_not_applicable(spec) -> str:
    """Why a design has no local certificate ('' where it has one)."""
    from ..model.controller import Sign
    from ..model.reference import SetPoint

    if spec.rtol is not None:
        return "adaptive steps: the one-period map is not smooth"
    if not isinstance(spec.reference, SetPoint):
        return "a moving reference: no equilibrium"
    if isinstance(spec.controller.switching, Sign):
        return "sign switching: not differentiable on the sliding surface"
    return ""


def _axis_rows(study: Study) -> list[dict]:
    """Each grid point's axis values (C order), numbers as floats, labels as strings."""
    import itertools

    rows = []
    for index in itertools.product(*(range(d.size) for d in study.dimensions)):
        row = {}
        for dim, i in zip(study.dimensions, index):
            for key, values in dim.values.items():
                numeric = np.issubdtype(np.asarray(values).dtype, np.number)
                row[key] = float(values[i]) if numeric else str(values[i])
        rows.append(row)
    return rows


def _empty_certificate(reason: str = "") -> dict:
    return dict(spectral_radius=np.nan, decay_rate=np.nan, locally_stable=False,
                level_set=np.nan, level_set_radius=np.nan, level_set_periods=np.nan,
                level_set_floor_radius=np.nan,
                residual=np.nan, reference_offset=np.nan, not_applicable=reason)  # fmt: skip


def _rows(found) -> list:
    """The points of a batched :class:`~quadjax.simulation.floquet.Linearisation`, one each."""
    return [jax.tree.map(lambda leaf, j=j: leaf[j], found) for j in range(len(found.residual))]


def _broadcast(mask: np.ndarray, like: np.ndarray) -> np.ndarray:
    return mask.reshape(mask.shape + (1,) * (np.ndim(like) - 1))


def _at_reference(point) -> bool:
    """A fixed point at the reference: finite Jacobian, offset and residual within tolerance."""
    from ..simulation import floquet

    scale = max(1.0, float(np.max(np.abs(np.asarray(floquet.flatten_state(point.state))))))
    return bool(np.isfinite(np.asarray(point.jacobian)).all()
                and float(point.reference_offset) < EQUILIBRIUM_TOLERANCE
                and float(point.residual) <= FIXED_POINT_TOLERANCE * scale)  # fmt: skip


def _variant_certificates(study: Study, variant: int, params, settle_seconds: float,
                          level_sets: bool, directions: int) -> dict[int, dict]:  # fmt: skip
    """The local certificate of each grid point of one variant (point index -> columns)."""
    return _certificates(study.variant_spec(variant), params, list(study.variant_points(variant)),
                         settle_seconds, level_sets, directions)  # fmt: skip


def _certificates(spec, params, points: list[int], settle_seconds: float, level_sets: bool,
                  directions: int) -> dict[int, dict]:  # fmt: skip
    """The local certificate of the rows ``points`` of ``params`` (stacked parameters of one
    design, ``spec``): row index -> columns."""
    from ..simulation import floquet

    spec = certificate_spec(spec)
    reason = local_not_applicable(spec)
    gusty = np.asarray(params.disturbance.gust_intensity)[points] > 0
    out = {p: _empty_certificate(reason or ("gusts: the loop is not autonomous" if gust else ""))
           for p, gust in zip(points, gusty)}  # fmt: skip
    # points that differ only in what the certificate does not read (drawn axes, the noise, the
    # initial state: it starts at the reference) share one
    read = eqx.tree_at(lambda q: (q.noise_std, q.attitude_noise_std, q.X0, q.X_hat0), params,
                       replace_fn=np.zeros_like)  # fmt: skip
    todo, first_of = [], {}
    for p in points:
        if not out[p]["not_applicable"]:
            key = b"".join(np.asarray(leaf[p]).tobytes() for leaf in jax.tree.leaves(read))
            first_of.setdefault(key, p)
            todo.append((p, first_of[key]))
    unique = sorted(set(first for _, first in todo))
    if not unique:
        return out
    periods = int(round(settle_seconds / spec.period))
    chosen = jax.tree.map(lambda leaf: leaf[np.asarray(unique)], params)
    found = jax.device_get(floquet.linearise_batch(chosen, spec, periods, False))
    missed = np.array([not _at_reference(point) for point in _rows(found)])
    if missed.any():
        # a loop driven away from its equilibrium at the reference (an unstable one: rounding
        # grows along it) is searched again with the plant and estimate held there
        held = jax.device_get(floquet.linearise_batch(chosen, spec, periods, True))
        use = missed & np.array([_at_reference(point) for point in _rows(held)])
        found = jax.tree.map(lambda a, b: np.where(_broadcast(use, a), b, a), found, held)
    found_points = _rows(found)
    like = found_points[0].state
    plant = floquet.plant_block(like)

    def mapped(vectors, p, n):
        return floquet.map_rows(vectors, p, spec, like, n)

    for j, p in enumerate(unique):
        row = out[p]
        J = np.asarray(found.jacobian[j])
        row["residual"] = float(found.residual[j])
        row["reference_offset"] = offset = float(found.reference_offset[j])
        if not _at_reference(found_points[j]):
            if offset < EQUILIBRIUM_TOLERANCE:  # at the reference, but F(x) = x not solved
                row["not_applicable"] = (f"the search at the reference does not converge "
                                         f"(residual {row['residual']:.3g})")  # fmt: skip
            else:
                row["not_applicable"] = "no equilibrium at the reference " + (
                    f"(the search ends {offset:.3g} away)" if offset < 1e3
                    else "(the search diverges)"  # NaN or unbounded
                )  # fmt: skip
            continue
        rho = float(np.max(np.abs(np.linalg.eigvals(J))))
        row.update(spectral_radius=rho, decay_rate=float(np.log(rho) / spec.period),
                   locally_stable=bool(rho < 1))  # fmt: skip
        if rho < 1 and level_sets:
            point_params = jax.tree.map(lambda leaf, j=j: leaf[j], chosen)
            x_star = np.asarray(
                floquet.flatten_state(jax.tree.map(lambda leaf, j=j: leaf[j], found.state))
            )
            n = floquet.contracting_periods(J)
            level, radius, floor = floquet.level_set_estimate(
                lambda x, point_params=point_params, n=n: mapped(x, point_params, n), x_star,
                floquet.lyapunov_matrix(np.linalg.matrix_power(J, n)), plant, PLANT_RADII,
                directions,
            )  # fmt: skip
            row.update(level_set=level, level_set_radius=radius, level_set_periods=n,
                       level_set_floor_radius=floor)  # fmt: skip
    for p, first in todo:
        out[p] = dict(out[first])
    return out


def adaptive_certificate_table(study: Study, values: dict[str, np.ndarray],
                               settle_seconds: float = SETTLE_SECONDS, level_sets: bool = False,
                               directions: int = 64):  # fmt: skip
    """The local certificate at each point of an adaptive map (``values``: each axis key to the
    points' values, as ``points.csv`` gives them), as a ``pandas.DataFrame``: the axis values
    and the columns of :func:`local_certificate_table`. Level sets are off by default (a map
    has thousands of points); points that differ only in what the certificate does not read
    (the initial-error size) share one linearisation."""
    import pandas as pd

    from ..config.adaptive import to_unit
    from .adaptive import point_scenarios, stack_params

    unit = to_unit(study.adaptive, values)
    scenarios, _ = point_scenarios(study, unit)
    params = stack_params([scenario.params(array=np.asarray) for scenario in scenarios])
    columns = _certificates(study.variant_spec(0), params, list(range(len(scenarios))),
                            settle_seconds, level_sets, directions)  # fmt: skip
    axes = {key: np.asarray(column, float) for key, column in values.items()}
    return pd.DataFrame([{**{key: float(column[i]) for key, column in axes.items()}, **columns[i]}
                         for i in range(len(scenarios))])  # fmt: skip


def local_certificate_table(study: Study, settle_seconds: float = SETTLE_SECONDS,
                            level_sets: bool = True, directions: int = 64):  # fmt: skip
    """The local certificate of every grid point of ``study``, as a ``pandas.DataFrame``.

    Per point: its axis values, ``spectral_radius`` $\\rho$ of the noise-free one-period map's
    Jacobian at the equilibrium at the reference (:mod:`quadjax.simulation.floquet`, at the step
    the study's kernel runs and in 64 bits), ``decay_rate`` $\\ln(\\rho)/T$ (1/s),
    ``locally_stable`` ($\\rho < 1$), ``level_set``, ``level_set_radius`` and
    ``level_set_floor_radius`` (the sampled estimate of
    :func:`~quadjax.simulation.floquet.level_set_estimate` and the smallest plant radius at which
    its check passed; NaN where not stable),
    ``residual`` and ``reference_offset`` of the equilibrium found, and ``not_applicable`` (why
    there is none: empty where there is one). Axes the certificate does not read (the initial
    error, the noise) repeat its value.
    """
    import pandas as pd

    params = stacked_params(study)
    columns = {}
    for variant in range(study.n_variants):
        columns.update(_variant_certificates(study, variant, params, settle_seconds, level_sets,
                                             directions))  # fmt: skip
    rows = _axis_rows(study)
    return pd.DataFrame([{**row, **columns[p]} for p, row in enumerate(rows)])
