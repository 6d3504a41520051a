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
    assumes. The trajectories run at the scenario's step and precision (not a pilot's choice). Also returns their ``success`` under the study's criterion, so that the certificate
    can be compared with what happened. ``batch`` trajectories run at a time.
    """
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
    if not noise:
        params = eqx.tree_at(lambda p: p.noise_std, params, np.zeros_like(params.noise_std))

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
    values = evaluator.evaluate_all()
    outcomes = {name: values.pop(name).ravel() for name in CRITERION_INPUTS}
    noise_std = values.pop(NOISE_VARIABLE).ravel()
    criterion = study.success_criterion()
    success = np.asarray(criterion.evaluate(outcomes, noise_std)).reshape(values["G"].shape)
    return {**values, "success": success}
