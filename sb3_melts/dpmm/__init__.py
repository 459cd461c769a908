"""Dirichlet process mixture of diagonal or full-covariance Gaussians by memoized online VB with birth, merge, delete moves."""

from sb3_melts.dpmm.estimator import DPMM, MELTS_BNPY_PRIOR

__all__ = ["DPMM", "MELTS_BNPY_PRIOR"]
