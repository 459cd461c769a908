"""DPMM-VAE (paper Section V, Algorithm 1): a conv VAE whose prior is a Dirichlet process mixture refitted every epoch."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
import torch as th

from sb3_melts.deep_clustering.base import VAEClusterer
from sb3_melts.dpmm import DPMM
from sb3_melts.task_inference.priors import DPMMPrior


#: DPMM settings that differ from :class:`sb3_melts.dpmm.DPMM`'s MELTS defaults. The VAE's latents have unit scale
#: (N(0, I) warm-up), and sF, the prior's expected cluster variance per dimension, must be of the order of a digit's
#: spread in that space: at MELTS's sF = 0.1 the DPMM merges digits (K ~ 10 on digits), at 0.3 it keeps 2-3
#: sub-clusters per digit as in the paper's Fig. 9.
DEFAULT_DPMM_KWARGS: dict[str, Any] = {"sF": 0.3}


class DPMMVAE(VAEClusterer):
    """
    Simultaneous representation learning and clustering with a DPMM prior.

    The DPMM starts with one cluster; until its first fit (end of epoch 1) the KL is to N(0, I). After every epoch it
    is refitted, warm-started, on the epoch's buffered latent samples, with birth and merge moves changing K. The KL
    of each latent is then taken to its most likely cluster (``kl_assignment="hard"``, eq. 28) or to all clusters
    weighted by the responsibilities (``"soft"``, eq. 29); the responsibilities are constants.

    :param kl_assignment: ``"soft"`` or ``"hard"``
    :param dpmm_kwargs: keyword arguments of :class:`sb3_melts.dpmm.DPMM` (e.g. ``gamma0``, ``sF``), on top of
        :data:`DEFAULT_DPMM_KWARGS`
    :param kwargs: the VAE and training arguments of :class:`~sb3_melts.deep_clustering.base.VAEClusterer`
    """

    method_name = "dpmm-vae"

    def __init__(
        self,
        kl_assignment: Literal["soft", "hard"] = "soft",
        dpmm_kwargs: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        self._params.update(kl_assignment=kl_assignment, dpmm_kwargs=dpmm_kwargs)
        if kl_assignment not in ("soft", "hard"):
            raise ValueError(f"kl_assignment must be 'soft' or 'hard', got {kl_assignment!r}")
        self.kl_assignment = kl_assignment
        self.dpmm_kwargs = {**DEFAULT_DPMM_KWARGS, **(dpmm_kwargs or {})}
        DPMM(**self.dpmm_kwargs)  # a bad DPMM setting fails here, not after the warm-up epochs
        self.prior_: DPMMPrior | None = None

    def _build_prior(self) -> None:
        self.prior_ = DPMMPrior(
            self.latent_dim, kl_assignment=self.kl_assignment, dpmm_kwargs=self.dpmm_kwargs, seed=self.seed
        )

    def _kl(self, mu: th.Tensor, logvar: th.Tensor, z: th.Tensor) -> th.Tensor:
        assert self.prior_ is not None
        return self.prior_.kl(mu, logvar, z)

    def _update_prior(self, z: np.ndarray, mu: np.ndarray) -> None:
        assert self.prior_ is not None
        self.prior_.fit(z)

    def _assign(self, mu: np.ndarray) -> np.ndarray:
        assert self.prior_ is not None
        labels = self.prior_.assign(mu)
        return np.zeros(mu.shape[0], dtype=np.int64) if labels is None else np.asarray(labels, dtype=np.int64)

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """
        :param X: images in [0, 1]
        :return: (N, K) cluster responsibilities of the posterior means
        """
        mu = self.transform(X)
        assert self.prior_ is not None
        if not self.prior_.fitted:
            return np.ones((mu.shape[0], 1))
        return self.prior_.responsibilities(mu)

    def cluster_distributions(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.prior_ is None or not self.prior_.fitted:
            return np.ones(1), np.zeros((1, self.latent_dim)), np.ones((1, self.latent_dim))
        dpmm = self.prior_.dpmm
        return (
            np.asarray(dpmm.weights_, dtype=np.float64),
            np.asarray(dpmm.means_, dtype=np.float64),
            np.asarray(dpmm.covariances_, dtype=np.float64),
        )
