"""
Memoized state of a fit: the data split into fixed batches, the responsibilities and per-batch sufficient statistics.

Every batch keeps its own statistics (N, Sx, Sxx, entropy); a visit to a batch swaps its old statistics for new ones,
so one lap costs one pass over the data and the whole-data statistics are always exact for the stored
responsibilities. Unlike bnpy, the responsibilities themselves are stored as well (N x K floats): this makes every
move (birth, merge, delete) exact on the whole data set, not only on the batch where it was proposed.
"""

from __future__ import annotations

import numpy as np

from sb3_melts.dpmm import full_cov
from sb3_melts.dpmm.elbo import NormalGammaPrior, Posterior, elbo, entropy_of_resp, local_step


def state_X2(X: np.ndarray, X_var: np.ndarray | None, full: bool = False) -> np.ndarray:
    """
    E[x^2] per point and dimension: x^2, plus the variance when the points are distributions; with ``full``, the
    flattened E[x x^T] (N, D * D) instead.
    """
    if full:
        return full_cov.outer_moments(X, X_var)
    return X * X if X_var is None else X * X + X_var


class MemoState:
    """
    Data in batch order, responsibilities, per-batch statistics and the current whole-data ELBO.

    :param X: data already permuted into batch order, shape (N, D), float64
    :param bounds: batch boundaries, ``bounds[b]:bounds[b + 1]`` is batch b
    :param resp: initial responsibilities, shape (N, K), rows summing to 1
    :param uids: stable ids of the K components (used by move bookkeeping)
    :param prior: the Normal-Gamma prior
    :param gamma0: DP concentration
    :param X_var: per-point variances of the data (each point a diagonal Gaussian q(x_n)), in the order of ``X``, or
        ``None`` for points. Only E_q[x^2] = x^2 + var enters the model, so the second moments ``X2`` carry the
        variances and every statistic, local step and move uses them unchanged.
    """

    def __init__(
        self,
        X: np.ndarray,
        bounds: np.ndarray,
        resp: np.ndarray,
        uids: np.ndarray,
        prior: NormalGammaPrior,
        gamma0: float,
        X_var: np.ndarray | None = None,
    ) -> None:
        self.X = X
        self.X2 = state_X2(X, X_var, prior.full)
        self.bounds = bounds
        self.prior = prior
        self.gamma0 = gamma0
        self.R = np.ascontiguousarray(resp, dtype=np.float64)
        self.uids = np.asarray(uids, dtype=np.int64)
        B, K, D = self.n_batches, self.R.shape[1], X.shape[1]
        self.Nb = np.zeros((B, K))
        self.Sxb = np.zeros((B, K, D))
        self.Sxxb = np.zeros((B, K, self.X2.shape[1]))
        self.Hb = np.zeros((B, K))
        self.recompute_all()

    # ----------------------------------------------------------------------------------------------------------------
    @property
    def n_batches(self) -> int:
        return len(self.bounds) - 1

    @property
    def n_components(self) -> int:
        return int(self.R.shape[1])

    def batch(self, b: int) -> slice:
        return slice(int(self.bounds[b]), int(self.bounds[b + 1]))

    # ----------------------------------------------------------------------------------------------------------------
    def _store_batch_stats(self, b: int, r: np.ndarray, log_r: np.ndarray | None = None) -> None:
        sl = self.batch(b)
        self.Nb[b] = r.sum(0)
        self.Sxb[b] = r.T @ self.X[sl]
        self.Sxxb[b] = r.T @ self.X2[sl]
        if log_r is None:
            self.Hb[b] = entropy_of_resp(r)
        else:
            self.Hb[b] = -np.sum(r * log_r, axis=0)

    def recompute_all(self) -> None:
        """Recompute every batch's statistics from the stored responsibilities, then the ELBO."""
        for b in range(self.n_batches):
            self._store_batch_stats(b, self.R[self.batch(b)])
        self.refresh()

    def recompute_columns(self, cols: np.ndarray) -> None:
        """Recompute the per-batch statistics of some columns from the stored responsibilities, then the ELBO."""
        for b in range(self.n_batches):
            sl = self.batch(b)
            r = self.R[sl][:, cols]
            self.Nb[b, cols] = r.sum(0)
            self.Sxb[b, cols] = r.T @ self.X[sl]
            self.Sxxb[b, cols] = r.T @ self.X2[sl]
            self.Hb[b, cols] = -np.sum(r * np.log(np.maximum(r, 1e-300)), axis=0)
        self.refresh()

    def refresh(self) -> None:
        """Whole-data statistics, optimal global parameters and ELBO for the stored batch statistics."""
        self.N = np.maximum(self.Nb.sum(0), 0.0)
        self.Sx = self.Sxb.sum(0)
        self.Sxx = self.Sxxb.sum(0)
        self.H = self.Hb.sum(0)
        self.L, self.post = elbo(self.prior, self.gamma0, self.N, self.Sx, self.Sxx, self.H)

    def visit(self, b: int) -> None:
        """Memoized update of batch b: local step at the current global parameters, swap its statistics, global step."""
        sl = self.batch(b)
        r, log_r = local_step(self.X[sl], self.post, self.X2[sl])
        self.R[sl] = r
        self._store_batch_stats(b, r, log_r)
        self.refresh()

    # ----------------------------------------------------------------------------------------------------------------
    def permute(self, order: np.ndarray) -> None:
        """Reorder (or subset) the components; statistics are permuted, not recomputed."""
        self.R = np.ascontiguousarray(self.R[:, order])
        self.uids = self.uids[order]
        self.Nb, self.Sxb, self.Sxxb, self.Hb = self.Nb[:, order], self.Sxb[:, order], self.Sxxb[:, order], self.Hb[:, order]
        self.refresh()

    def sorted_order(self, N: np.ndarray | None = None) -> np.ndarray:
        """Components by decreasing size (stable), the order that maximises L_alloc in practice."""
        return np.argsort(-(self.N if N is None else N), kind="stable")

    def elbo_of(self, N: np.ndarray, Sx: np.ndarray, Sxx: np.ndarray, H: np.ndarray) -> tuple[float, Posterior]:
        """ELBO of candidate whole-data statistics (in the given order)."""
        return elbo(self.prior, self.gamma0, N, Sx, Sxx, H)
