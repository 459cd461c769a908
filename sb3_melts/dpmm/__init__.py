"""Dirichlet process mixture of diagonal Gaussians by memoized online VB with birth, merge and delete moves."""

from sb3_melts.dpmm.estimator import DPMM, MELTS_BNPY_PRIOR

__all__ = ["DPMM", "MELTS_BNPY_PRIOR"]
