"""Dirichlet process mixture of diagonal Gaussians by memoized online VB with birth, merge and delete moves."""

from sb3_melts.dpmm.estimator import DPMM

__all__ = ["DPMM"]
