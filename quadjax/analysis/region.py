r"""The success region of an adaptive map, estimated between its points.

A Gaussian process (scikit-learn's ``GaussianProcessRegressor``) models the logit of the success
probability over the unit box: each point contributes its smoothed rate
$\tilde p = (k + \tfrac12)/(n + 1)$ as $z = \log(\tilde p / (1 - \tilde p))$, with the observation
variance $1/((n + 1)\,\tilde p(1 - \tilde p))$ of that logit (the delta method), so a point of
many seeds weighs more than one of few. The kernel is a constant times a Matérn (ν = 3/2) with
one length scale per axis, its hyperparameters fitted by maximum likelihood. At any point x the
model gives the latent mean μ(x) and standard deviation σ(x), and

$$P\big(p(x) \ge h\big) = \Phi\big((\mu(x) - \operatorname{logit} h)/\sigma(x)\big),$$

the probability that x lies in the region at level h. The estimated boundary at level h is the
set μ(x) = logit h. :func:`region` returns a :class:`Region` whose ``predict`` evaluates it.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

# Hyperparameters are fitted on at most this many points (the ones with the most seeds first);
# the model then conditions on all points with those hyperparameters.
FIT_POINTS = 400


def logit(p):
    p = np.asarray(p, float)
    return np.log(p / (1.0 - p))


def logit_observations(successes, n) -> tuple[np.ndarray, np.ndarray]:
    """(logit of the smoothed rate, its variance) of each point."""
    k, n = np.asarray(successes, float), np.asarray(n, float)
    p = (k + 0.5) / (n + 1.0)
    return logit(p), 1.0 / ((n + 1.0) * p * (1.0 - p))


class RateModel:
    """A Gaussian process on the logit success rate of points in the unit box.

    ``unit`` is ``(P, d)``; ``theta`` (log hyperparameters, :attr:`theta`) skips the fit.
    """

    def __init__(self, unit, successes, n, theta=None):
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import ConstantKernel, Matern

        self.unit = np.asarray(unit, float)
        z, variance = logit_observations(successes, n)
        self.offset = float(np.average(z, weights=1.0 / variance))
        d = self.unit.shape[1]
        kernel = ConstantKernel(4.0, (1e-2, 1e2)) * Matern(
            length_scale=np.full(d, 0.3), length_scale_bounds=(1e-2, 10.0), nu=1.5
        )
        if theta is None:
            order = np.argsort(-np.asarray(n), kind="stable")[:FIT_POINTS]
            fit = GaussianProcessRegressor(kernel, alpha=variance[order], random_state=0)
            with warnings.catch_warnings():  # a length scale at its bound is a fit, not a fault
                warnings.simplefilter("ignore")
                fit.fit(self.unit[order], z[order] - self.offset)
            kernel = fit.kernel_
        else:
            kernel = kernel.clone_with_theta(np.asarray(theta, float))
        self.gp = GaussianProcessRegressor(kernel, alpha=variance, optimizer=None)
        self.gp.fit(self.unit, z - self.offset)

    @property
    def theta(self) -> list[float]:
        """The fitted log hyperparameters (amplitude, one length scale per axis)."""
        return [float(t) for t in self.gp.kernel_.theta]

    @property
    def length_scales(self) -> np.ndarray:
        return np.exp(np.asarray(self.theta[1:]))

    def latent(self, unit) -> tuple[np.ndarray, np.ndarray]:
        """Mean and standard deviation of the logit success probability at ``unit``."""
        mean, std = self.gp.predict(np.atleast_2d(unit), return_std=True)
        return mean + self.offset, np.maximum(std, 1e-12)

    def probability(self, unit, level: float) -> np.ndarray:
        """P(p(x) >= level) at each point of ``unit``."""
        from scipy.stats import norm

        mean, std = self.latent(unit)
        return norm.cdf((mean - logit(level)) / std)

    def cross_terms(self, candidates):
        """(prior kernel between candidates and the data, ``L⁻¹ K(X, candidates)``): what the
        posterior covariance between candidates is built from."""
        from scipy.linalg import solve_triangular

        k_cx = self.gp.kernel_(candidates, self.unit)
        return solve_triangular(self.gp.L_, k_cx.T, lower=True)

    def prior(self, a, b) -> np.ndarray:
        return self.gp.kernel_(a, b)


@dataclass
class Region:
    """An adaptive map's region at one level: ``predict`` estimates it anywhere in the box."""

    level: float
    keys: list[str]
    model: RateModel
    adaptive: object  # the study's Adaptive section (its axes convert values to the box)

    def predict(self, points: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The estimate at ``points`` (dotted key -> values, one array per axis of the box):
        ``label`` (``holds`` where the model's success probability is at least the level, else
        ``fails``), ``probability`` (that the point lies in the region, P(p >= level)) and
        ``success_rate`` (the model's estimate of p)."""
        from ..config.adaptive import to_unit

        missing = [key for key in self.keys if key not in points]
        extra = [key for key in points if key not in self.keys]
        if missing or extra:
            raise KeyError(
                f"points must give each axis of the box ({', '.join(self.keys)}); "
                + (f"missing {', '.join(missing)}" if missing else f"not axes: {', '.join(extra)}")
            )
        arrays = np.broadcast_arrays(*(np.asarray(points[key], float) for key in self.keys))
        shape = arrays[0].shape
        unit = to_unit(self.adaptive, dict(zip(self.keys, arrays)))
        mean, _ = self.model.latent(unit)
        probability = self.model.probability(unit, self.level)
        return {
            "label": np.where(mean >= logit(self.level), "holds", "fails").reshape(shape),
            "probability": probability.reshape(shape),
            "success_rate": (1.0 / (1.0 + np.exp(-mean))).reshape(shape),
        }


def region(results, level: float = 0.9) -> Region:
    """The region of an adaptive map at ``level``: a results folder (or its opened dataset).

    ``region(results, 0.9).predict({"observer.theta": [2, 4], "sensor.noise_std": [0.1, 0.1]})``
    estimates the label at any points of the box (:class:`Region`). Raises ``ResultsError`` for
    results that are not an adaptive map.
    """
    import xarray as xr

    from ..config.files import ResultsError

    if not isinstance(results, xr.Dataset):
        from ..api import open_results

        results = open_results(results)
    if "adaptive" not in results.attrs:
        raise ResultsError(
            "not an adaptive map (its study has no adaptive: section); quadjax.success and "
            "quadjax.plot read a grid's results"
        )
    info = json.loads(results.attrs["adaptive"])
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1), got {level}")
    adaptive = adaptive_section(results)
    unit = np.stack([results[f"unit_{j}"].values for j in range(len(adaptive.axes))], axis=-1)
    model = RateModel(unit, results["successes"].values, results["n"].values, info["theta"])
    return Region(float(level), list(adaptive.axes), model, adaptive)


def adaptive_section(results):
    """The ``Adaptive`` section of the study that made an adaptive map's dataset."""
    import yaml

    from ..config.adaptive import Adaptive

    return Adaptive.model_validate(yaml.safe_load(results.attrs["study"])["adaptive"])
