"""
The training loop shared by every deep-clustering model: the paper's Algorithm 1 with the prior left abstract.

Per mini-batch: encode, sample z, buffer it, take the KL to the current prior and step on recon + beta * KL.
At the end of the epoch the prior is updated from the buffered latents (the DPMM refit of lines 9-15; a GMM fit or a
mixture initialisation for the baselines) and the buffer is emptied. Subclasses supply the KL, the end-of-epoch
update, the cluster assignment and the cluster distributions used for sampling.
"""

from __future__ import annotations

import math
import numbers
import time
from abc import ABC, abstractmethod
from typing import Any, Literal

import numpy as np
import torch as th
from stable_baselines3.common.utils import get_device

from sb3_melts.deep_clustering.datasets import ImageDataset, check_images
from sb3_melts.deep_clustering.networks import ConvVAE

RECON_LOSSES = ("mse", "bce")


def _is_real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def check_count(name: str, value: Any, least: int = 1) -> int:
    """
    :param name: the argument's name, for the error message
    :param value: the value to check
    :param least: the smallest valid value
    :return: ``value`` as an int
    :raises ValueError: when ``value`` is not an integer >= ``least`` (floats such as 2.5 are not rounded)
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < least:
        raise ValueError(f"{name} must be an int >= {least}, got {value!r}")
    return int(value)


class NotFittedError(RuntimeError):
    """Raised when a model is used for inference before any training epoch."""


class VAEClusterer(ABC):
    """
    A convolutional VAE whose latent space is clustered by its prior (scikit-learn style estimator).

    :param latent_dim: dimension of z
    :param beta: weight of the KL term against the per-image reconstruction loss (a sum over pixels). With the
        squared error, beta = 2 sigma^2 of a Gaussian pixel likelihood: 0.02 is sigma = 0.1 on [0, 1] pixels
    :param learning_rate: Adam learning rate
    :param batch_size: mini-batch size
    :param epochs: epochs run by :meth:`fit` when it is not given ``epochs``
    :param warmup_epochs: epochs trained against N(0, I) before the prior is first updated. 1 is Algorithm 1 as
        printed (the mixture is fitted at the end of the first epoch). A mixture fitted on the first epoch's latents,
        which carry little cluster structure yet, can lock in a poor start (GMVAE's one-time initialisation; a DPMM
        fit that finds one cluster), so the default trains 10 epochs as a plain VAE first
    :param recon_loss: ``"mse"`` (the paper: sum of squared errors per image) or ``"bce"`` (binary cross-entropy)
    :param channels: channels of the two conv layers
    :param hidden_dim: width of the fully connected layers
    :param seed: seed of the weights, the batch order and the reparametrisation noise
    :param device: ``"auto"`` (CUDA when available), ``"cpu"``, ``"cuda"`` or a ``th.device``
    :param verbose: 1 prints one line per epoch
    """

    #: short name used in reports
    method_name = "vae"

    def __init__(
        self,
        latent_dim: int = 10,
        beta: float = 0.02,
        learning_rate: float = 1e-3,
        batch_size: int = 32,
        epochs: int = 60,
        warmup_epochs: int = 10,
        recon_loss: Literal["mse", "bce"] = "mse",
        channels: tuple[int, int] = (32, 64),
        hidden_dim: int = 256,
        seed: int | None = None,
        device: th.device | str = "auto",
        verbose: int = 0,
    ) -> None:
        # the arguments as given, for get_params / sklearn.base.clone (the attributes below are converted)
        self._params: dict[str, Any] = {
            "latent_dim": latent_dim, "beta": beta, "learning_rate": learning_rate, "batch_size": batch_size,
            "epochs": epochs, "warmup_epochs": warmup_epochs, "recon_loss": recon_loss, "channels": channels,
            "hidden_dim": hidden_dim, "seed": seed, "device": device, "verbose": verbose,
        }  # fmt: skip
        for name, value in (("latent_dim", latent_dim), ("batch_size", batch_size), ("epochs", epochs),
                            ("warmup_epochs", warmup_epochs), ("hidden_dim", hidden_dim)):  # fmt: skip
            check_count(name, value)
        if not (_is_real(beta) and beta >= 0):
            raise ValueError(f"beta must be a finite number >= 0, got {beta!r}")
        if not (_is_real(learning_rate) and learning_rate > 0):
            raise ValueError(f"learning_rate must be a finite number > 0, got {learning_rate!r}")
        if recon_loss not in RECON_LOSSES:
            raise ValueError(f"recon_loss must be one of {RECON_LOSSES}, got {recon_loss!r}")
        channels = tuple(channels)
        if len(channels) != 2:
            raise ValueError(f"channels must be two ints (the two conv layers), got {channels!r}")
        for value in channels:
            check_count("channels", value)
        self.latent_dim = int(latent_dim)
        self.beta = float(beta)
        self.learning_rate = float(learning_rate)
        self.batch_size = int(batch_size)
        self.epochs = int(epochs)
        self.warmup_epochs = int(warmup_epochs)
        self.recon_loss = recon_loss
        self.channels = (int(channels[0]), int(channels[1]))
        self.hidden_dim = int(hidden_dim)
        self.seed = seed
        self.device = get_device(device)
        self.verbose = int(verbose)
        self.vae_: ConvVAE | None = None
        self.image_shape_: tuple[int, int, int] | None = None
        self.history_: list[dict[str, float]] = []
        self.n_epochs_ = 0

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """
        :param deep: ignored (no nested estimators); scikit-learn signature
        :return: the constructor arguments as given, so that ``sklearn.base.clone`` builds an untrained copy
        """
        return dict(self._params)

    def set_params(self, **params: Any) -> VAEClusterer:
        """
        Change constructor arguments of an untrained model (validated as in the constructor).

        :param params: constructor arguments
        :return: self
        """
        unknown = sorted(set(params) - set(self._params))
        if unknown:
            raise ValueError(f"Invalid parameter(s) {unknown} for {type(self).__name__}; valid: {sorted(self._params)}")
        if self.n_epochs_ > 0:
            raise RuntimeError(f"This {type(self).__name__} is trained; set_params would discard it: build a new model")
        fresh = type(self)(**{**self._params, **params})  # validated first, so a rejected value changes nothing
        self.__dict__.update(fresh.__dict__)
        return self

    # ------------------------------------------------------------------ hooks for the priors
    @abstractmethod
    def _kl(self, mu: th.Tensor, logvar: th.Tensor, z: th.Tensor) -> th.Tensor:
        """(B,) KL of each posterior to the current prior (differentiable in mu and logvar)."""

    @abstractmethod
    def _update_prior(self, z: np.ndarray, mu: np.ndarray) -> None:
        """Update the prior from the epoch's sampled latents z and posterior means mu (after the warm-up)."""

    def _end_of_epoch(self, z: np.ndarray, mu: np.ndarray) -> None:
        """Called after every epoch with its buffered latents (``n_epochs_`` already counts the epoch)."""
        if self.n_epochs_ >= self.warmup_epochs:
            self._update_prior(z, mu)

    @abstractmethod
    def _assign(self, mu: np.ndarray) -> np.ndarray:
        """(N,) cluster of each latent mean."""

    @abstractmethod
    def cluster_distributions(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(weights (K,), means (K, D), variances (K, D))`` of the clusters in latent space."""

    def _prior_parameters(self) -> list[th.nn.Parameter]:
        """Learnable prior parameters optimised with the VAE (none by default)."""
        return []

    def _build_prior(self) -> None:  # noqa: B027 - optional hook, most priors need no construction
        """Create the prior once the data shape is known (called before the first epoch)."""

    # ------------------------------------------------------------------ training
    def _setup(self, image_shape: tuple[int, int, int]) -> None:
        # Weights drawn from the user's seed without touching the global torch RNG.
        with th.random.fork_rng(devices=[]):
            if self.seed is not None:
                # the CPU generator only (the weights are drawn on the CPU): th.manual_seed would also reseed every
                # CUDA device, which fork_rng(devices=[]) does not restore
                th.default_generator.manual_seed(self.seed)
            self.vae_ = ConvVAE(image_shape, self.latent_dim, self.channels, self.hidden_dim).to(self.device)  # type: ignore[arg-type]
        self.image_shape_ = image_shape
        self._generator = th.Generator(device=self.device)
        self._generator.manual_seed(self.seed if self.seed is not None else int(th.randint(0, 2**31 - 1, (1,)).item()))
        self._build_prior()
        params = list(self.vae_.parameters()) + self._prior_parameters()
        self.optimizer_ = th.optim.Adam(params, lr=self.learning_rate)

    def _as_tensor(self, images: np.ndarray | ImageDataset) -> th.Tensor:
        arr = check_images(images, self.image_shape_)
        return th.as_tensor(arr, device=self.device)

    def _recon(self, x_hat: th.Tensor, x: th.Tensor) -> th.Tensor:
        if self.recon_loss == "mse":
            return (x_hat - x).pow(2).flatten(1).sum(dim=1)
        return th.nn.functional.binary_cross_entropy(x_hat, x, reduction="none").flatten(1).sum(dim=1)

    def train_epoch(self, images: np.ndarray | ImageDataset) -> dict[str, float]:
        """
        One epoch of Algorithm 1: mini-batch VAE steps against the current prior, then the prior update.

        :param images: (N, 1, H, W) or (N, H, W) images in [0, 1], or an :class:`ImageDataset`; the set may change
            from one epoch to the next (the dynamic-classes experiment), the image shape may not
        :return: the epoch's mean loss, reconstruction and KL, the number of clusters after the update and timings
        """
        arr = check_images(images, self.image_shape_)
        if self.vae_ is None:
            self._setup(tuple(arr.shape[1:]))  # type: ignore[arg-type]
        assert self.vae_ is not None
        x_all = th.as_tensor(arr, device=self.device)
        n = x_all.shape[0]
        self.vae_.train()
        t0 = time.perf_counter()
        perm = th.randperm(n, generator=self._generator, device=self.device)
        z_buffer, mu_buffer = [], []
        sums = {"loss": 0.0, "recon": 0.0, "kl": 0.0}
        for start in range(0, n, self.batch_size):
            x = x_all[perm[start : start + self.batch_size]]
            x_hat, z, mu, logvar = self.vae_(x, self._generator)
            z_buffer.append(z.detach())
            mu_buffer.append(mu.detach())
            recon = self._recon(x_hat, x)
            kl = self._kl(mu, logvar, z.detach())
            loss = (recon + self.beta * kl).mean()
            self.optimizer_.zero_grad()
            loss.backward()
            self.optimizer_.step()
            b = x.shape[0]
            sums["loss"] += loss.item() * b
            sums["recon"] += recon.mean().item() * b
            sums["kl"] += kl.mean().item() * b
        t_vae = time.perf_counter() - t0
        self.n_epochs_ += 1
        stats = {k: v / n for k, v in sums.items()}
        # checked before the prior update, which would otherwise fail on NaN latents with a message about its input
        if not np.isfinite(stats["loss"]):
            raise FloatingPointError(
                f"{self.method_name}: the loss became {stats['loss']} in epoch {self.n_epochs_}; lower learning_rate or beta"
            )
        z_epoch = th.cat(z_buffer).cpu().numpy().astype(np.float64)
        self._end_of_epoch(z_epoch, th.cat(mu_buffer).cpu().numpy().astype(np.float64))
        t_prior = time.perf_counter() - t0 - t_vae
        stats.update(epoch=self.n_epochs_, n_clusters=self.n_clusters_, time_vae=t_vae, time_prior=t_prior)
        self.history_.append(stats)
        if self.verbose:
            print(
                f"[{self.method_name}] epoch {self.n_epochs_:3d}  loss {stats['loss']:.3f}  recon {stats['recon']:.3f}  "
                f"kl {stats['kl']:.3f}  K {stats['n_clusters']}  ({t_vae:.2f}s vae, {t_prior:.2f}s prior)"
            )
        return stats

    def fit(self, X: np.ndarray | ImageDataset, y: Any = None, epochs: int | None = None) -> VAEClusterer:
        """
        Train for ``epochs`` epochs (``self.epochs`` by default); a second call continues from the current state.

        :param X: images in [0, 1], (N, 1, H, W) or (N, H, W), or an :class:`ImageDataset`
        :param y: ignored (unsupervised); accepted for scikit-learn compatibility
        :param epochs: number of epochs
        :return: self
        """
        epochs = self.epochs if epochs is None else check_count("epochs", epochs)
        arr = check_images(X, self.image_shape_)
        for _ in range(epochs):
            self.train_epoch(arr)
        return self

    # ------------------------------------------------------------------ inference
    def _check_fitted(self) -> None:
        if self.vae_ is None or self.n_epochs_ == 0:
            raise NotFittedError(f"This {type(self).__name__} is not fitted yet; call fit() or train_epoch() first")

    @th.no_grad()
    def transform(self, X: np.ndarray | ImageDataset, batch_size: int = 1024) -> np.ndarray:
        """
        :param X: images in [0, 1]
        :param batch_size: images per forward pass
        :return: (N, latent_dim) posterior means
        """
        self._check_fitted()
        assert self.vae_ is not None
        x_all = self._as_tensor(X)
        self.vae_.eval()
        mus = [self.vae_.encode(x_all[i : i + batch_size])[0] for i in range(0, x_all.shape[0], batch_size)]
        return th.cat(mus).cpu().numpy().astype(np.float64)

    def predict(self, X: np.ndarray | ImageDataset) -> np.ndarray:
        """
        :param X: images in [0, 1]
        :return: (N,) cluster of each image (of its posterior mean)
        """
        return self._assign(self.transform(X))

    def fit_predict(self, X: np.ndarray | ImageDataset, y: Any = None) -> np.ndarray:
        """
        :param X: images in [0, 1]
        :param y: ignored (unsupervised)
        :return: (N,) cluster of each image after :meth:`fit`
        """
        return self.fit(X).predict(X)

    @th.no_grad()
    def reconstruct(self, X: np.ndarray | ImageDataset) -> np.ndarray:
        """
        :param X: images in [0, 1]
        :return: decoded posterior means, same shape as the (N, 1, H, W) images
        """
        self._check_fitted()
        assert self.vae_ is not None
        return self.vae_.decode(th.as_tensor(self.transform(X), dtype=th.float32, device=self.device)).cpu().numpy()

    @th.no_grad()
    def decode(self, z: np.ndarray) -> np.ndarray:
        """
        :param z: (N, latent_dim) latents
        :return: (N, 1, H, W) decoded images
        """
        self._check_fitted()
        assert self.vae_ is not None
        z = np.asarray(z, dtype=np.float32)
        if z.ndim != 2 or z.shape[1] != self.latent_dim:
            raise ValueError(f"z must have shape (N, {self.latent_dim}), got {z.shape}")
        self.vae_.eval()
        return self.vae_.decode(th.as_tensor(z, device=self.device)).cpu().numpy()

    def sample(
        self, n_per_cluster: int = 8, clusters: list[int] | None = None, seed: int | None = None
    ) -> dict[int, np.ndarray]:
        """
        Generate images from individual clusters: z ~ N(mean_k, diag variances_k), decoded (the paper's Fig. 10).

        :param n_per_cluster: images per cluster
        :param clusters: which clusters (all by default, largest weight first)
        :param seed: seed of the latent draws
        :return: dict cluster -> (n_per_cluster, 1, H, W) images
        """
        self._check_fitted()
        check_count("n_per_cluster", n_per_cluster)
        weights, means, variances = self.cluster_distributions()
        k = means.shape[0]
        if clusters is None:
            clusters = [int(c) for c in np.argsort(-weights)]
        bad = [c for c in clusters if not 0 <= c < k]
        if bad:
            raise ValueError(f"clusters {bad} do not exist; the model has {k} clusters (0..{k - 1})")
        rng = np.random.default_rng(seed)
        out = {}
        for c in clusters:
            z = means[c] + np.sqrt(variances[c]) * rng.standard_normal((n_per_cluster, self.latent_dim))
            out[c] = self.decode(z)
        return out

    @property
    def n_clusters_(self) -> int:
        """Number of clusters of the current prior."""
        return int(self.cluster_distributions()[0].shape[0])
