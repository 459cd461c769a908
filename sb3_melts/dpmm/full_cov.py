"""
Full-covariance (Normal-Wishart) components: the counterparts of the diagonal Normal-Gamma math in ``elbo.py``.

Per component, Lambda_k ~ Wishart(nu0, B0^-1) and mu_k | Lambda_k ~ N(m0, (kappa0 Lambda_k)^-1), so E[Sigma_k] =
B_k / (nu_k - D - 1). ``elbo.py`` dispatches here when the prior's scale is a (D, D) matrix; everything else (the
memoized state, births, merges, deletes) is shared with the diagonal model because the second-moment statistics are
kept as flattened D x D outer products: ``r.T @ X2`` then sums them, and the expected log-likelihood stays the
same quadratic ``const - 0.5 * X2 @ prec.T + X @ pm.T`` with ``prec`` the flattened E[Lambda].

This module imports nothing from the package (``elbo.py`` imports it).
"""

from __future__ import annotations

import numpy as np
from scipy.special import digamma, gammaln

LOG_2PI = float(np.log(2.0 * np.pi))
LOG_2 = float(np.log(2.0))
LOG_PI = float(np.log(np.pi))


def outer_moments(X: np.ndarray, X_var: np.ndarray | None = None) -> np.ndarray:
    """
    E[x x^T] per point, flattened: x x^T, plus diag(v) when the point is the distribution N(x, diag v).

    :param X: shape (N, D)
    :param X_var: per-point variances, shape (N, D), or ``None``
    :return: shape (N, D * D)
    """
    n, d = X.shape
    out = X[:, :, None] * X[:, None, :]
    if X_var is not None:
        idx = np.arange(d)
        out[:, idx, idx] += X_var
    return out.reshape(n, d * d)


def moment_floor(dim: int) -> np.ndarray:
    """Lower bound of a flattened sum of outer products: 0 on the diagonal, none off it (for round-off clipping)."""
    floor = np.full((dim, dim), -np.inf)
    np.fill_diagonal(floor, 0.0)
    return floor.reshape(dim * dim)


def prior_scale(ecov: np.ndarray, nu: float) -> np.ndarray:
    """
    B0 such that the prior's E[Sigma] = diag(ecov): B0 = diag(ecov) (nu - D - 1).

    :param ecov: the prior's expected variances, shape (D,)
    :param nu: the prior's degrees of freedom (> D + 1)
    :return: shape (D, D)
    """
    return np.diag(ecov) * (nu - ecov.shape[0] - 1.0)


def posterior(
    nu0: float, kappa0: float, m0: np.ndarray, B0: np.ndarray, N: np.ndarray, Sx: np.ndarray, Sxx: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """
    Normal-Wishart posterior of every component for its sufficient statistics.

    :param nu0: prior degrees of freedom
    :param kappa0: prior pseudo-count of the mean
    :param m0: prior mean, shape (D,)
    :param B0: prior scale, shape (D, D)
    :param N: soft counts, shape (K,)
    :param Sx: sum_n r_nk x_n, shape (K, D)
    :param Sxx: sum_n r_nk x_n x_n^T, flattened, shape (K, D * D)
    :return: nu (K,), kappa (K,), m (K, D), B (K, D, D)
    """
    K, D = Sx.shape
    nu = nu0 + N
    kappa = kappa0 + N
    m = (kappa0 * m0 + Sx) / kappa[:, None]
    B = B0 + Sxx.reshape(K, D, D) + kappa0 * np.outer(m0, m0) - kappa[:, None, None] * (m[:, :, None] * m[:, None, :])
    # B - B0 is a weighted scatter matrix (positive semi-definite); symmetrise away the round-off of the sums
    return nu, kappa, m, 0.5 * (B + np.swapaxes(B, 1, 2))


def _chol_logdet(B: np.ndarray) -> np.ndarray:
    return 2.0 * np.sum(np.log(np.diagonal(np.linalg.cholesky(B), axis1=-2, axis2=-1)), axis=-1)


def log_normalizer(nu: np.ndarray, B: np.ndarray, kappa: np.ndarray) -> np.ndarray:
    """
    c(nu, B, kappa) = -(nu D / 2) log 2 - ln Gamma_D(nu / 2) + (D / 2) log kappa + (nu / 2) log |B|, so that
    L_data = sum_k [c(prior) - c(post_k)] - N_k (D / 2) log 2 pi is the Normal-Wishart log marginal likelihood.

    :param nu: shape (K,)
    :param B: shape (K, D, D)
    :param kappa: shape (K,)
    :return: shape (K,)
    """
    D = B.shape[-1]
    log_gamma_d = 0.25 * D * (D - 1) * LOG_PI + np.sum(gammaln(0.5 * (nu[:, None] - np.arange(D)[None, :])), axis=1)
    return -0.5 * nu * D * LOG_2 - log_gamma_d + 0.5 * D * np.log(kappa) + 0.5 * nu * _chol_logdet(B)


def loglik_coefficients(
    nu: np.ndarray, kappa: np.ndarray, m: np.ndarray, B: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    E_q[log N(x | mu_k, Lambda_k^-1)] = ``const_k - 0.5 * vec(x x^T) @ prec_k + x @ pm_k``.

    :param nu: shape (K,)
    :param kappa: shape (K,)
    :param m: shape (K, D)
    :param B: shape (K, D, D)
    :return: ``const`` (K,), ``prec`` = vec(E[Lambda]) (K, D * D) and ``pm`` = E[Lambda] m (K, D)
    """
    K, D = m.shape
    prec = nu[:, None, None] * np.linalg.inv(B)
    prec = 0.5 * (prec + np.swapaxes(prec, 1, 2))
    elog_det = np.sum(digamma(0.5 * (nu[:, None] - np.arange(D)[None, :])), axis=1) + D * LOG_2 - _chol_logdet(B)
    pm = np.einsum("kde,ke->kd", prec, m)
    const = -0.5 * D * LOG_2PI + 0.5 * elog_det - 0.5 * np.sum(pm * m, axis=1) - 0.5 * D / kappa
    return const, prec.reshape(K, D * D), pm


def log_gaussians(X: np.ndarray, means: np.ndarray, covariances: np.ndarray) -> np.ndarray:
    """
    log N(x_n | means_k, covariances_k) for every point and component, by Cholesky factors.

    :param X: shape (N, D)
    :param means: shape (K, D)
    :param covariances: shape (K, D, D), positive definite
    :return: shape (N, K)
    """
    D = X.shape[1]
    L = np.linalg.cholesky(covariances)
    L_inv = np.linalg.inv(L)  # triangular, D is small
    y = np.einsum("kij,nkj->nki", L_inv, X[:, None, :] - means[None, :, :])
    log_det = 2.0 * np.sum(np.log(np.diagonal(L, axis1=-2, axis2=-1)), axis=-1)
    return -0.5 * (D * LOG_2PI + log_det[None, :] + np.sum(y * y, axis=2))
