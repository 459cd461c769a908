"""
The DP mixture of Gaussians: Normal-Gamma prior, global (posterior) step, local step and ELBO terms.

All functions are pure numpy (float64) and vectorised over the K components. The notation follows
``docs/reference.md#34-bnpys-memoized-vb`` (bnpy's ``DPMixtureModel`` + ``DiagGaussObsModel``):

* stick-breaking u_k ~ Beta(1, gamma0), q(u_k) = Beta(eta1_k, eta0_k);
* per dimension d an independent Normal-Gamma: lambda_kd ~ Gamma(nu0 / 2, rate beta0_d / 2),
  mu_kd | lambda_kd ~ N(m0_d, 1 / (kappa0 lambda_kd)); the posterior has the same form with (nu_k, kappa_k, m_k, beta_k).

The ELBO is L = L_data + L_alloc + L_entropy, each evaluated at the optimal global parameters of the given sufficient
statistics (so the linear "slack" terms of the bound vanish).

Full covariances (``covariance_type="full"``): the prior's ``beta`` is then a (D, D) Wishart scale matrix, the second
moments are flattened outer products (``state_X2(..., full=True)``) and the functions below hand the Normal-Wishart
parts to ``full_cov.py``; nothing else changes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import digamma, gammaln

from sb3_melts.dpmm import full_cov

LOG_2PI = float(np.log(2.0 * np.pi))
LOG_2 = float(np.log(2.0))


@dataclass(frozen=True)
class NormalGammaPrior:
    """
    Diagonal Normal-Gamma prior shared by all components, or the Normal-Wishart prior when ``beta`` is a matrix.

    :param nu: degrees of freedom (scalar, shared by all dimensions)
    :param kappa: pseudo-count of the mean (scalar)
    :param m: prior mean, shape (D,)
    :param beta: prior rate, shape (D,); E[sigma^2_d] = beta_d / (nu - 2). Full covariances: the Wishart scale
        matrix B0, shape (D, D); E[Sigma] = B0 / (nu - D - 1)
    """

    nu: float
    kappa: float
    m: np.ndarray
    beta: np.ndarray

    @property
    def dim(self) -> int:
        return int(self.m.shape[0])

    @property
    def full(self) -> bool:
        return self.beta.ndim == 2


def make_prior(
    dim: int,
    s_f: float,
    kappa0: float = 1e-4,
    nu0: float | None = None,
    ecov_mat: str = "eye",
    X: np.ndarray | None = None,
    covariance_type: str = "diag",
) -> NormalGammaPrior:
    """
    Build bnpy's DiagGauss prior: nu0 = max(nu0, D + 2), m0 = 0, beta0 = diag(E[Sigma]) * (nu0 - 2).

    :param dim: data dimension D
    :param s_f: scale of the prior expected covariance (bnpy's ``sF``)
    :param kappa0: prior pseudo-count of the mean
    :param nu0: prior degrees of freedom; ``None`` gives D + 2 (values below D + 2 are raised to it, as bnpy does)
    :param ecov_mat: ``"eye"`` (E[Sigma] = sF * I) or ``"covdata"`` (E[Sigma] = sF * diag(var(X)))
    :param X: the data, needed for ``ecov_mat="covdata"``
    :param covariance_type: ``"diag"`` (Normal-Gamma) or ``"full"`` (Normal-Wishart with the same E[Sigma], diagonal)
    :return: the prior
    """
    nu = float(dim + 2) if nu0 is None else max(float(nu0), float(dim + 2))
    if ecov_mat == "eye":
        ecov = np.full(dim, float(s_f))
    elif ecov_mat == "covdata":
        if X is None:
            raise ValueError("ecov_mat='covdata' needs the data X to compute the prior covariance")
        var = np.var(X, axis=0) if X.shape[0] > 1 else np.ones(dim)
        # A constant dimension would give a zero prior rate (an improper prior): fall back to sF there.
        var = np.where(var > 1e-12, var, 1.0)
        ecov = float(s_f) * var
    else:
        raise ValueError(f"ecov_mat must be 'eye' or 'covdata', got {ecov_mat!r}")
    beta = full_cov.prior_scale(ecov, nu) if covariance_type == "full" else ecov * (nu - 2.0)
    return NormalGammaPrior(nu=nu, kappa=float(kappa0), m=np.zeros(dim), beta=beta)


@dataclass
class Posterior:
    """
    Per-component Normal-Gamma posteriors and stick-breaking Beta posteriors.

    Shapes: ``nu``, ``kappa``, ``eta1``, ``eta0``: (K,); ``m``, ``beta``: (K, D) (``beta``: (K, D, D) when full).
    """

    nu: np.ndarray
    kappa: np.ndarray
    m: np.ndarray
    beta: np.ndarray
    eta1: np.ndarray
    eta0: np.ndarray

    @property
    def n_components(self) -> int:
        return int(self.nu.shape[0])

    @property
    def full(self) -> bool:
        return self.beta.ndim == 3

    @property
    def expected_cov(self) -> np.ndarray:
        """E[Sigma_k]: shape (K, D) of variances (diagonal) or (K, D, D) (full)."""
        if self.full:
            return self.beta / (self.nu[:, None, None] - self.beta.shape[-1] - 1.0)
        return self.beta / (self.nu[:, None] - 2.0)

    @property
    def expected_var(self) -> np.ndarray:
        """E[sigma^2_kd] = beta_kd / (nu_k - 2) (the diagonal of E[Sigma_k] when full), shape (K, D)."""
        return np.diagonal(self.expected_cov, axis1=1, axis2=2) if self.full else self.expected_cov


def stick_params(counts: np.ndarray, gamma0: float) -> tuple[np.ndarray, np.ndarray]:
    """
    Optimal q(u_k) = Beta(eta1_k, eta0_k) for the given soft counts: eta1 = 1 + N_k, eta0 = gamma0 + sum_{j>k} N_j.

    :param counts: soft counts N_k, shape (..., K)
    :param gamma0: DP concentration
    :return: eta1, eta0 with the shape of ``counts``
    """
    tail = np.sum(counts, axis=-1, keepdims=True) - np.cumsum(counts, axis=-1)
    return 1.0 + counts, gamma0 + np.maximum(tail, 0.0)


def global_step(prior: NormalGammaPrior, gamma0: float, N: np.ndarray, Sx: np.ndarray, Sxx: np.ndarray) -> Posterior:
    """
    Optimal global variational parameters for the sufficient statistics (bnpy's global step).

    :param prior: the Normal-Gamma prior
    :param gamma0: DP concentration
    :param N: soft counts, shape (K,)
    :param Sx: sum_n r_nk x_n, shape (K, D)
    :param Sxx: sum_n r_nk x_n^2 (elementwise), shape (K, D); full: the flattened sum of outer products (K, D * D)
    :return: the posterior
    """
    if prior.full:
        nu, kappa, m, B = full_cov.posterior(prior.nu, prior.kappa, prior.m, prior.beta, N, Sx, Sxx)
        return Posterior(nu, kappa, m, B, *stick_params(N, gamma0))
    nu = prior.nu + N
    kappa = prior.kappa + N
    m = (prior.kappa * prior.m + Sx) / kappa[:, None]
    beta = prior.beta + Sxx + prior.kappa * prior.m**2 - kappa[:, None] * m**2
    # Mathematically beta >= beta0 (Cauchy-Schwarz on the prior-augmented weighted data); clip only round-off.
    beta = np.maximum(beta, prior.beta)
    eta1, eta0 = stick_params(N, gamma0)
    return Posterior(nu=nu, kappa=kappa, m=m, beta=beta, eta1=eta1, eta0=eta0)


def expected_log_pi(eta1: np.ndarray, eta0: np.ndarray) -> np.ndarray:
    """
    E_q[log pi_k] = E[log u_k] + sum_{j<k} E[log(1 - u_j)].

    :param eta1: Beta parameters, shape (K,)
    :param eta0: Beta parameters, shape (K,)
    :return: shape (K,)
    """
    dsum = digamma(eta1 + eta0)
    elog_u = digamma(eta1) - dsum
    elog_1mu = digamma(eta0) - dsum
    return elog_u + np.concatenate(([0.0], np.cumsum(elog_1mu)[:-1]))


def expected_weights(eta1: np.ndarray, eta0: np.ndarray) -> np.ndarray:
    """
    E_q[pi_k] = E[u_k] prod_{j<k} E[1 - u_j], renormalised over the K active components.

    :param eta1: Beta parameters, shape (K,)
    :param eta0: Beta parameters, shape (K,)
    :return: shape (K,), sums to 1
    """
    e_u = eta1 / (eta1 + eta0)
    w = e_u * np.concatenate(([1.0], np.cumprod(1.0 - e_u)[:-1]))
    return w / w.sum()


def expected_loglik(X: np.ndarray, post: Posterior, X2: np.ndarray | None = None) -> np.ndarray:
    """
    E_q[log N(x_n | mu_k, diag(1 / lambda_k))] for every point and component (bnpy's local step), as BLAS products.

    :param X: data, shape (N, D)
    :param post: posterior
    :param X2: the second moments ``X ** 2`` if already computed; for points that are distributions q(x_n) with
        diagonal variances v_n, ``X ** 2 + v``, which makes this E_q(x_n)[E_q[log N(x_n | mu_k, lambda_k)]]
    :return: shape (N, K)
    """
    if X2 is None:
        X2 = X * X
    const, prec, pm = loglik_coefficients(post)
    return const[None, :] - 0.5 * (X2 @ prec.T) + X @ pm.T


def loglik_coefficients(post: Posterior) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    :func:`expected_loglik` as a quadratic in the point: ``const_k - 0.5 * x2 @ prec_k + x @ pm_k``.

    :param post: posterior
    :return: ``const`` (K,), ``prec`` = E[lambda] (K, D) and ``pm`` = E[lambda] * m (K, D); full: ``prec`` is the
        flattened E[Lambda] (K, D * D), for the flattened outer products ``x2``
    """
    if post.full:
        return full_cov.loglik_coefficients(post.nu, post.kappa, post.m, post.beta)
    D = post.m.shape[1]
    elog_lam = digamma(post.nu / 2.0)[:, None] + LOG_2 - np.log(post.beta)  # (K, D)
    prec = post.nu[:, None] / post.beta  # E[lambda], (K, D)
    pm = prec * post.m
    const = -0.5 * D * LOG_2PI + 0.5 * elog_lam.sum(1) - 0.5 * (pm * post.m).sum(1) - 0.5 * D / post.kappa
    return const, prec, pm


def log_normalizer(nu: np.ndarray, beta: np.ndarray, kappa: np.ndarray) -> np.ndarray:
    """
    bnpy's c(nu, beta, kappa) = -(nu/2) log 2 - lnGamma(nu/2) + (1/2) log kappa + (nu/2) log beta, summed over d.

    :param nu: shape (K,)
    :param beta: shape (K, D), or (K, D, D) for full covariances (then Normal-Wishart's normaliser)
    :param kappa: shape (K,)
    :return: shape (K,)
    """
    if beta.ndim == 3:
        return full_cov.log_normalizer(nu, beta, kappa)
    D = beta.shape[-1]
    return D * (-0.5 * nu * LOG_2 - gammaln(0.5 * nu) + 0.5 * np.log(kappa)) + 0.5 * nu * np.log(beta).sum(-1)


def elbo_data(prior: NormalGammaPrior, post: Posterior, N: np.ndarray) -> float:
    """
    L_data = sum_k [c(prior) - c(post_k)] - N_k (D/2) log 2 pi: the Normal-Gamma log marginal likelihood at soft stats.

    :param prior: the prior
    :param post: the optimal posterior for the stats
    :param N: soft counts, shape (K,)
    :return: the value
    """
    D = prior.dim
    c0 = float(log_normalizer(np.array([prior.nu]), prior.beta[None, :], np.array([prior.kappa]))[0])
    ck = log_normalizer(post.nu, post.beta, post.kappa)
    return float(np.sum(c0 - ck) - 0.5 * D * LOG_2PI * np.sum(N))


def log_beta_normalizer(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """c_B(a, b) = lnGamma(a + b) - lnGamma(a) - lnGamma(b) (the log normaliser of Beta(a, b))."""
    return gammaln(a + b) - gammaln(a) - gammaln(b)


def elbo_alloc(N: np.ndarray, gamma0: float) -> np.ndarray | float:
    """
    L_alloc = sum_k [c_B(1, gamma0) - c_B(eta1_k, eta0_k)] at the optimal stick posteriors (order-dependent).

    :param N: soft counts, shape (K,) or (P, K) for P candidate states at once
    :param gamma0: DP concentration
    :return: a float, or shape (P,)
    """
    eta1, eta0 = stick_params(N, gamma0)
    val = np.sum(np.log(gamma0) - log_beta_normalizer(eta1, eta0), axis=-1)
    return float(val) if np.ndim(val) == 0 else val


def entropy_of_resp(resp: np.ndarray) -> np.ndarray:
    """
    -sum_n r_nk log r_nk per column (0 log 0 = 0).

    :param resp: shape (N, K)
    :return: shape (K,)
    """
    return -np.sum(resp * np.log(np.maximum(resp, 1e-300)), axis=0)


def elbo(
    prior: NormalGammaPrior, gamma0: float, N: np.ndarray, Sx: np.ndarray, Sxx: np.ndarray, H: np.ndarray
) -> tuple[float, Posterior]:
    """
    Full ELBO at the optimal global parameters of the statistics, in the components' current order.

    :param prior: the prior
    :param gamma0: DP concentration
    :param N: soft counts, shape (K,)
    :param Sx: shape (K, D)
    :param Sxx: shape (K, D)
    :param H: per-component assignment entropy, shape (K,)
    :return: the ELBO and the posterior it was evaluated at
    """
    post = global_step(prior, gamma0, N, Sx, Sxx)
    return elbo_data(prior, post, N) + elbo_alloc(N, gamma0) + float(np.sum(H)), post


def elbo_terms(
    prior: NormalGammaPrior, gamma0: float, N: np.ndarray, Sx: np.ndarray, Sxx: np.ndarray, H: np.ndarray
) -> dict[str, float]:
    """
    The three ELBO terms separately (for diagnostics and tests).

    :return: dict with keys ``data``, ``alloc``, ``entropy``, ``total``
    """
    post = global_step(prior, gamma0, N, Sx, Sxx)
    data = elbo_data(prior, post, N)
    alloc = float(elbo_alloc(N, gamma0))
    ent = float(np.sum(H))
    return {"data": data, "alloc": alloc, "entropy": ent, "total": data + alloc + ent}


def local_step(X: np.ndarray, post: Posterior, X2: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """
    Optimal responsibilities r_nk proportional to exp(E[log pi_k] + E[log N(x_n | k)]), normalised over the K
    active components.

    :param X: data, shape (N, D)
    :param post: posterior
    :param X2: the second moments (``X ** 2``, plus the points' variances when they are distributions)
    :return: resp (N, K) and log-resp (N, K)
    """
    log_r = expected_loglik(X, post, X2) + expected_log_pi(post.eta1, post.eta0)[None, :]
    return normalize_log_rows(log_r)


def normalize_log_rows(log_p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """
    Row-wise softmax with one exponential: returns (p, log p) for unnormalised log-probabilities (changed in place).

    :param log_p: shape (N, K)
    :return: probabilities and their logs
    """
    log_p -= np.max(log_p, axis=1, keepdims=True)
    p = np.exp(log_p)
    norm = np.sum(p, axis=1, keepdims=True)
    p /= norm
    log_p -= np.log(norm)
    return p, log_p


def pair_merge_data_gain(prior: NormalGammaPrior, N: np.ndarray, Sx: np.ndarray, Sxx: np.ndarray) -> np.ndarray:
    """
    Change of L_data when rows a and b are merged, for every pair: c_a + c_b - c_0 - c_ab (bnpy's 'obsmodel_elbo').

    :return: (K, K) matrix, meaningful for a < b (the rest is -inf)
    """
    K = N.shape[0]
    out = np.full((K, K), -np.inf)
    if K < 2:
        return out
    ia, ib = np.triu_indices(K, 1)
    post_single = global_step(prior, 1.0, N, Sx, Sxx)
    c_single = log_normalizer(post_single.nu, post_single.beta, post_single.kappa)
    post_pair = global_step(prior, 1.0, N[ia] + N[ib], Sx[ia] + Sx[ib], Sxx[ia] + Sxx[ib])
    c_pair = log_normalizer(post_pair.nu, post_pair.beta, post_pair.kappa)
    c0 = float(log_normalizer(np.array([prior.nu]), prior.beta[None, :], np.array([prior.kappa]))[0])
    out[ia, ib] = c_single[ia] + c_single[ib] - c0 - c_pair
    return out


def plugin_log_density(X: np.ndarray, weights: np.ndarray, means: np.ndarray, covariances: np.ndarray) -> np.ndarray:
    """
    log sum_k weights_k N(x | means_k, covariances_k) per point.

    :param X: shape (N, D)
    :param weights: shape (K,)
    :param means: shape (K, D)
    :param covariances: shape (K, D) (variances) or (K, D, D)
    :return: shape (N,)
    """
    if covariances.ndim == 3:
        log_p = full_cov.log_gaussians(X, means, covariances) + np.log(weights)[None, :]
    else:
        log_det = np.sum(np.log(covariances), axis=1)
        prec = 1.0 / covariances
        quad = (X * X) @ prec.T - 2.0 * X @ (means * prec).T + np.sum(means**2 * prec, axis=1)[None, :]
        log_p = np.log(weights)[None, :] - 0.5 * (X.shape[1] * LOG_2PI + log_det[None, :] + quad)
    top = np.max(log_p, axis=1, keepdims=True)
    return (top + np.log(np.sum(np.exp(log_p - top), axis=1, keepdims=True)))[:, 0]
