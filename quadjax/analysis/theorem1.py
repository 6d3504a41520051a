r"""The sufficient conditions of the paper's Theorem 1 (section 5), evaluated along trajectories.

The proof of Theorem 1 bounds the estimation error through $V_1 = e^T S e$ and the sliding
variables through $V_2 = \tfrac12\hat\sigma^T\hat\sigma$, and asks for

$$\gamma_\Theta = \Theta - \frac{2\mu_\varphi\rho_1}{\lambda_{\min}(S)} > 0 \quad (37),\qquad
  G = k_1 - \rho_2\, b\, \|C\|^2 \|e(0)\| > 0 \quad (43).$$

The paper never evaluates them. Here every quantity is taken along one simulated trajectory,
over its sensor samples up to the end (or up to its divergence):

- $S = P^{-1}$ is block diagonal (two lateral 4x4 blocks, two vertical 2x2 blocks, see
  :mod:`quadjax.model.observer`), so its eigenvalues are the inverses of those of the blocks of
  $P$: $\lambda_{\min}(S(t)) = 1/\lambda_{\max}(P(t))$, $\|S(t)\| = 1/\lambda_{\min}(P(t))$,
  $\|S^{-1}(t)\| = \lambda_{\max}(P(t))$ (spectral norms).
- $\rho_1 = \sup_t \|S(t)\|$, $\rho_2 = \sup_t \|S^{-1}(t)\|$, and the $\lambda_{\min}(S)$ of
  (37) is $\inf_t \lambda_{\min}(S(t))$: the bound must hold at every time.
- $b = \sqrt{\sup_t \lambda_{\max}(S(t)) / \inf_t \lambda_{\min}(S(t))}$, which bounds the
  ratio of (39) for a time-varying $S$.
- $\mu_\varphi = \sup_t \max(\|\partial\varphi/\partial\mathcal Z(\mathcal Z(t), u(t))\|,
  \|\partial\varphi/\partial\mathcal Z(\hat{\mathcal Z}(t), u(t))\|)$: the Jacobian of
  $\varphi$ by automatic differentiation at the true and the estimated state of every sample
  (the region of flight actually visited; points between them are not sampled).
- $\|C\| = 1$ ($C$ selects four coordinates), $\|e(0)\| = \|\hat{\mathcal Z}(0) - \Phi(X_0)\|$,
  $k_1 = \min(k_\xi, k_\psi)$.

A grid point is *certified* when both conditions hold for every seed of it (its worst seed).

Theorem 1 concerns the paper's observer (``observer.kind: riccati``) only: for any other the
functions here raise :class:`NotApplicable`, whose message says so. Its evaluation on every
trajectory of a study is :func:`quadjax.engine.certificates.theorem1_quantities`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..model.coordinates import canonical_nonlinearity, to_canonical
from ..model.observer import ObserverState, RiccatiObserver

OUTPUT_MATRIX_NORM = 1.0  # ||C||: C picks 4 of the 12 canonical coordinates


class NotApplicable(ValueError):
    """Theorem 1 asked of a design it does not concern (a one-line message)."""


def _not_applicable(what: str) -> NotApplicable:
    return NotApplicable(
        f"Theorem 1 concerns the paper's observer (observer.kind: riccati), not {what}"
    )


def require_paper_observer(observer) -> None:
    """Raise :class:`NotApplicable` unless ``observer`` (a spec's observer) is the paper's."""
    if not isinstance(observer, RiccatiObserver):
        from ..config.choices import CHOICES

        raise _not_applicable(f"observer.kind: {CHOICES['observer.kind'].name_of(observer)}")


def phi_jacobian_norm(Z, u, model):
    r"""$\|\partial\varphi/\partial\mathcal Z\|_2$ at one point (largest singular value)."""
    jacobian = jax.jacfwd(canonical_nonlinearity)(Z, u, model)
    return jnp.linalg.norm(jacobian, 2)


def _nanmax(x, axis=0):
    return jnp.max(jnp.where(jnp.isfinite(x), x, -jnp.inf), axis=axis)


def _nanmin(x, axis=0):
    return jnp.min(jnp.where(jnp.isfinite(x), x, jnp.inf), axis=axis)


def certificate(records, params) -> dict:
    """Theorem 1's quantities of one trajectory from its records (module docstring).

    **Arguments:** ``records``, the per-sample records of one trajectory
    (``simulate(...).trajectory``: ``X``, ``u`` and the observer's state ``observer`` with
    ``Z_hat``, ``P_lateral``, ``P_vertical``), NaN after a divergence; ``params``, its
    :class:`~quadjax.ClosedLoopParams`.

    **Returns:** a dict of scalars: ``gamma_theta``, ``G`` and their ingredients ``mu_phi``,
    ``rho1``, ``rho2``, ``lambda_min_S``, ``b``, ``e0``, ``k1``.
    """
    observer = records["observer"]
    if not isinstance(observer, ObserverState):
        raise _not_applicable(f"an observer whose state is a {type(observer).__name__}")
    eig_lateral = jnp.linalg.eigvalsh(observer.P_lateral)  # (T, 4), ascending
    eig_vertical = jnp.linalg.eigvalsh(observer.P_vertical)  # (T, 2)
    p_max = jnp.maximum(eig_lateral[:, -1], eig_vertical[:, -1])
    p_min = jnp.minimum(eig_lateral[:, 0], eig_vertical[:, 0])
    rho1 = _nanmax(1.0 / p_min)  # sup ||S||
    lambda_min_S = _nanmin(1.0 / p_max)  # inf lambda_min(S)
    rho2 = _nanmax(p_max)  # sup ||S^{-1}||
    b = jnp.sqrt(rho1 / lambda_min_S)
    Z = jax.vmap(to_canonical)(records["X"])
    norm = jax.vmap(phi_jacobian_norm, in_axes=(0, 0, None))
    mu_phi = jnp.maximum(
        _nanmax(norm(Z, records["u"], params.model)),
        _nanmax(norm(observer.Z_hat, records["u"], params.model)),
    )
    e0 = jnp.linalg.norm(observer.Z_hat[0] - Z[0])
    k1 = jnp.minimum(params.controller.k_xi, params.controller.k_psi)
    theta = params.observer.theta
    return {
        "gamma_theta": theta - 2.0 * mu_phi * rho1 / lambda_min_S,
        "G": k1 - rho2 * b * OUTPUT_MATRIX_NORM**2 * e0,
        "mu_phi": mu_phi,
        "rho1": rho1,
        "rho2": rho2,
        "lambda_min_S": lambda_min_S,
        "b": b,
        "e0": e0,
        "k1": k1,
    }


def certified_table(study, quantities: dict) -> "pandas.DataFrame":  # noqa: F821
    """Per grid point: its axis values, the worst seed's ``gamma_theta`` and ``G``,
    ``certified`` and the empirical ``success_rate``."""
    import itertools

    import pandas as pd

    rows = []
    for index in itertools.product(*(range(d.size) for d in study.dimensions)):
        row = {key: float(values[i]) for dim, i in zip(study.dimensions, index)
               for key, values in dim.values.items()}  # fmt: skip
        gamma = float(np.nanmin(quantities["gamma_theta"][index]))
        G = float(np.nanmin(quantities["G"][index]))
        row.update(gamma_theta=gamma, G=G, certified=bool(gamma > 0 and G > 0),
                   success_rate=float(np.mean(quantities["success"][index])))  # fmt: skip
        rows.append(row)
    return pd.DataFrame(rows)
