"""ELBO terms of the DP mixture of diagonal Gaussians against scipy.stats densities and brute-force integration."""

import numpy as np
import pytest
from scipy import integrate, stats
from scipy.special import digamma

from sb3_melts.dpmm.elbo import (
    elbo_alloc,
    elbo_data,
    elbo_terms,
    entropy_of_resp,
    expected_log_pi,
    expected_loglik,
    expected_weights,
    global_step,
    local_step,
    make_prior,
    pair_merge_data_gain,
)


def _stats(X, R):
    return R.sum(0), R.T @ X, R.T @ (X * X)


def _integrate_mu_lambda(f, mu_lo, mu_hi, n=1201):
    """Brute-force 2-D Simpson quadrature of f(mu, lambda) over mu and lambda = exp(t) (vectorised grid)."""
    mu = np.linspace(mu_lo, mu_hi, n)
    t = np.linspace(-9.0, 5.0, n)
    M, T = np.meshgrid(mu, t, indexing="ij")
    lam = np.exp(T)
    vals = f(M, lam) * lam  # d lambda = lambda dt
    return integrate.simpson(integrate.simpson(vals, x=t, axis=1), x=mu)


def test_prior_matches_bnpy_diag_gauss():
    prior = make_prior(8, 0.1)
    assert prior.nu == 10.0 and prior.kappa == 1e-4
    np.testing.assert_allclose(prior.m, 0.0)
    np.testing.assert_allclose(prior.beta / (prior.nu - 2), 0.1)  # E[sigma^2] = sF
    assert make_prior(3, 1.0, nu0=1.0).nu == 5.0  # raised to D + 2
    X = np.random.default_rng(0).normal(0, [1.0, 3.0], (500, 2))
    cov_prior = make_prior(2, 0.5, ecov_mat="covdata", X=X)
    np.testing.assert_allclose(cov_prior.beta / (cov_prior.nu - 2), 0.5 * X.var(0))
    with pytest.raises(ValueError, match="ecov_mat"):
        make_prior(2, 0.5, ecov_mat="diag")


def test_expected_loglik_matches_scipy_expectations():
    """E_q[log N(x | mu, 1/lambda)] under the Normal-Gamma posterior, by scipy.stats expectations per dimension."""
    rng = np.random.default_rng(1)
    X = rng.normal(size=(40, 2))
    R = rng.dirichlet(np.ones(3), size=40)
    prior = make_prior(2, 0.3, kappa0=0.5)
    post = global_step(prior, 5.0, *_stats(X, R))
    ours = expected_loglik(X, post)
    x = np.array([0.7, -1.2])
    for k in range(3):
        total = 0.0
        for d in range(2):
            q_lam = stats.gamma(a=post.nu[k] / 2, scale=2.0 / post.beta[k, d])
            e_log_lam = q_lam.expect(np.log)
            e_lam = q_lam.mean()
            # E[lambda (x - mu)^2] = E[lambda] (x - m)^2 + 1 / kappa, since Var[mu | lambda] = 1 / (kappa lambda)
            total += 0.5 * e_log_lam - 0.5 * np.log(2 * np.pi) - 0.5 * (e_lam * (x[d] - post.m[k, d]) ** 2 + 1 / post.kappa[k])
        np.testing.assert_allclose(expected_loglik(x[None, :], post)[0, k], total, rtol=1e-7)
    assert ours.shape == (40, 3)


def test_expected_loglik_matches_brute_force_integration():
    prior = make_prior(1, 0.5, kappa0=2.0)
    post = global_step(prior, 1.0, np.array([3.0]), np.array([[1.5]]), np.array([[2.0]]))
    nu, kappa, m, beta = post.nu[0], post.kappa[0], post.m[0, 0], post.beta[0, 0]
    x = 0.3

    def integrand(mu, lam):
        q = stats.gamma.pdf(lam, a=nu / 2, scale=2 / beta) * stats.norm.pdf(mu, m, 1 / np.sqrt(kappa * lam))
        return q * stats.norm.logpdf(x, mu, 1 / np.sqrt(lam))

    val = _integrate_mu_lambda(integrand, m - 10.0, m + 10.0, n=801)
    np.testing.assert_allclose(expected_loglik(np.array([[x]]), post)[0, 0], val, rtol=1e-5)


def test_data_term_is_log_marginal_likelihood_by_brute_force():
    """With hard assignments, L_data is log p(x_1..n) with mu and lambda integrated out numerically."""
    x = np.array([0.4, -0.3, 1.1])
    prior = make_prior(1, 0.5, kappa0=0.8)
    N = np.array([3.0])
    post = global_step(prior, 1.0, N, np.array([[x.sum()]]), np.array([[np.sum(x**2)]]))
    ours = elbo_data(prior, post, N)

    def integrand(mu, lam):
        p_prior = stats.gamma.pdf(lam, a=prior.nu / 2, scale=2 / prior.beta[0]) * stats.norm.pdf(
            mu, prior.m[0], 1 / np.sqrt(prior.kappa * lam)
        )
        loglik = sum(stats.norm.logpdf(xn, mu, 1 / np.sqrt(lam)) for xn in x)
        return p_prior * np.exp(loglik)

    val = _integrate_mu_lambda(integrand, -10.0, 10.0, n=1001)
    np.testing.assert_allclose(ours, np.log(val), rtol=1e-6)


def test_alloc_term_matches_scipy_beta():
    """L_alloc = E[log p(z | u)] + E[log Beta(u | 1, gamma0)] + H[q(u)] at the optimal q(u)."""
    gamma0 = 2.5
    N = np.array([4.0, 2.5, 0.5])
    eta1, eta0 = 1 + N, gamma0 + np.array([3.0, 0.5, 0.0])
    total = 0.0
    for k in range(3):
        q = stats.beta(eta1[k], eta0[k])
        total += q.expect(lambda u: stats.beta(1.0, gamma0).logpdf(u)) + q.entropy()
    e_log_u = digamma(eta1) - digamma(eta1 + eta0)
    e_log_1mu = digamma(eta0) - digamma(eta1 + eta0)
    e_log_pi = e_log_u + np.concatenate(([0.0], np.cumsum(e_log_1mu)[:-1]))
    np.testing.assert_allclose(e_log_pi, expected_log_pi(eta1, eta0))
    total += np.sum(N * e_log_pi)
    np.testing.assert_allclose(elbo_alloc(N, gamma0), total, rtol=1e-7)
    # the vectorised form over several candidate count vectors
    batch = elbo_alloc(np.stack([N, N[::-1]]), gamma0)
    np.testing.assert_allclose(batch, [elbo_alloc(N, gamma0), elbo_alloc(N[::-1], gamma0)])
    # sorting by size raises L_alloc (why the sort move exists)
    assert elbo_alloc(N, gamma0) > elbo_alloc(N[::-1], gamma0)


def test_weights_and_entropy():
    w = expected_weights(np.array([5.0, 3.0]), np.array([4.0, 1.0]))
    np.testing.assert_allclose(w.sum(), 1.0)
    e_u = np.array([5 / 9, 3 / 4])
    np.testing.assert_allclose(w, [e_u[0], (1 - e_u[0]) * e_u[1]] / (e_u[0] + (1 - e_u[0]) * e_u[1]))
    R = np.array([[1.0, 0.0], [0.5, 0.5]])
    np.testing.assert_allclose(entropy_of_resp(R), [0.5 * np.log(2), 0.5 * np.log(2)])


def test_global_step_maximises_elbo_and_local_step_is_a_coordinate_ascent():
    rng = np.random.default_rng(3)
    X = np.concatenate([rng.normal(-3, 1, (60, 2)), rng.normal(3, 1, (60, 2))])
    prior = make_prior(2, 0.1)
    R = rng.dirichlet(np.ones(2), size=120)
    L0 = elbo_terms(prior, 5.0, *_stats(X, R), entropy_of_resp(R))["total"]
    post = global_step(prior, 5.0, *_stats(X, R))
    R1, log_r = local_step(X, post)
    np.testing.assert_allclose(R1.sum(1), 1.0)
    np.testing.assert_allclose(np.exp(log_r), R1)
    L1 = elbo_terms(prior, 5.0, *_stats(X, R1), entropy_of_resp(R1))["total"]
    assert L1 > L0


def test_pair_merge_data_gain_is_the_change_of_l_data():
    rng = np.random.default_rng(4)
    X = rng.normal(size=(30, 2))
    R = rng.dirichlet(np.ones(3), size=30)
    prior = make_prior(2, 0.2)
    N, Sx, Sxx = _stats(X, R)
    gain = pair_merge_data_gain(prior, N, Sx, Sxx)
    before = elbo_data(prior, global_step(prior, 1.0, N, Sx, Sxx), N)
    Nm, Sxm, Sxxm = np.array([N[0] + N[2], N[1]]), np.stack([Sx[0] + Sx[2], Sx[1]]), np.stack([Sxx[0] + Sxx[2], Sxx[1]])
    after = elbo_data(prior, global_step(prior, 1.0, Nm, Sxm, Sxxm), Nm)
    np.testing.assert_allclose(gain[0, 2], after - before, rtol=1e-9)
    assert np.isneginf(gain[2, 0])
