"""
Deep clustering of images with a DPMM-VAE (paper Section V, Algorithm 1) and its fixed-K baselines.

>>> from sb3_melts.deep_clustering import DPMMVAE, load_digits_dataset
>>> data = load_digits_dataset()
>>> model = DPMMVAE(kl_assignment="soft", epochs=60, seed=0).fit(data.images)
>>> clusters = model.predict(data.images)
"""

from __future__ import annotations

from sb3_melts.deep_clustering.base import NotFittedError, VAEClusterer
from sb3_melts.deep_clustering.baselines import GMVAE, GaussVAE
from sb3_melts.deep_clustering.dpmm_vae import DPMMVAE
from sb3_melts.deep_clustering.datasets import ImageDataset, load_dataset, load_digits_dataset, load_mnist, read_idx, write_idx
from sb3_melts.deep_clustering.networks import ConvVAE

__all__ = [
    "DPMMVAE",
    "GMVAE",
    "ConvVAE",
    "GaussVAE",
    "ImageDataset",
    "NotFittedError",
    "VAEClusterer",
    "load_dataset",
    "load_digits_dataset",
    "load_mnist",
    "read_idx",
    "write_idx",
]
