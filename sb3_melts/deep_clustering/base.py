"""
The training loop shared by every deep-clustering model: the paper's Algorithm 1 with the prior left abstract.

Per mini-batch: encode, sample z, buffer it, take the KL to the current prior and step on recon + beta * KL.
At the end of the epoch the prior is updated from the buffered latents (the DPMM refit of lines 9-15; a GMM fit or a
mixture initialisation for the baselines) and the buffer is emptied. Subclasses supply the KL, the end-of-epoch
update, the cluster assignment and the cluster distributions used for sampling.

The models are scikit-learn estimators (clusterers and transformers): ``fit(X)`` takes images (N, H, W) or
(N, 1, H, W), or a 2-D array (n_samples, n_features) of flattened images (``image_shape``) or tabular rows.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from numbers import Integral, Real
from typing import Any, Literal

import numpy as np
import torch as th
from scipy import sparse
from sklearn.base import BaseEstimator, ClusterMixin, TransformerMixin, _fit_context
from sklearn.exceptions import NotFittedError
from sklearn.utils._param_validation import Interval, StrOptions
from sklearn.utils.validation import check_is_fitted, validate_data
from stable_baselines3.common.utils import get_device

from sb3_melts.deep_clustering.datasets import ImageDataset, check_images, check_unit_range
from sb3_melts.deep_clustering.networks import ConvVAE

RECON_LOSSES = ("mse", "bce")

__all__ = ["RECON_LOSSES", "NotFittedError", "VAEClusterer", "check_count"]


def check_count(name: str, value: Any, least: int = 1) -> int:
    """
    :param name: the argument's name, for the error message
    :param value: the value to check
    :param least: the smallest valid value
    :return: ``value`` as an int
    :raises ValueError: when ``value`` is not an integer >= ``least`` (floats such as 2.5 are not rounded)
    """
    if isinstance(value, bool) or not isinstance(value, Integral) or value < least:
        raise ValueError(f"{name} must be an int >= {least}, got {value!r}")
    return int(value)


def _pair_of_counts(name: str, value: Any) -> tuple[int, int]:
    pair = tuple(value)
    if len(pair) != 2:
        raise ValueError(f"{name} must be two ints, got {value!r}")
    return check_count(name, pair[0]), check_count(name, pair[1])


class VAEClusterer(ClusterMixin, TransformerMixin, BaseEstimator, ABC):
    """
    A convolutional VAE whose latent space is clustered by its prior (a scikit-learn clusterer and transformer:
    ``transform`` gives the posterior means, ``predict`` their clusters).

    :param latent_dim: dimension of z
    :param beta: weight of the KL term against the per-image reconstruction loss (a sum over pixels). With the
        squared error, beta = 2 sigma^2 of a Gaussian pixel likelihood: 0.02 is sigma = 0.1 on [0, 1] pixels
    :param learning_rate: Adam learning rate
    :param batch_size: mini-batch size
    :param epochs: epochs run by :meth:`fit`
    :param warmup_epochs: epochs trained against N(0, I) before the prior is first updated. 1 is Algorithm 1 as
        printed (the mixture is fitted at the end of the first epoch). A mixture fitted on the first epoch's latents,
        which carry little cluster structure yet, can lock in a poor start (GMVAE's one-time initialisation; a DPMM
        fit that finds one cluster), so the default trains 10 epochs as a plain VAE first
    :param recon_loss: ``"mse"`` (the paper: sum of squared errors per image) or ``"bce"`` (binary cross-entropy,
        values in [0, 1] only). With ``"mse"`` the decoder's sigmoid spans [min(0, X.min()), max(1, X.max())] of the
        first fit's data, which is [0, 1] for images
    :param channels: channels of the two conv layers
    :param hidden_dim: width of the fully connected layers
    :param image_shape: (H, W) of the images when ``X`` is 2-D (n_samples, H * W); ``None``: square images when
        n_features is a square of at least 16 (64 -> 8 x 8, 784 -> 28 x 28), otherwise rows of 1 x n_features
    :param warm_start: whether a second :meth:`fit` continues training the current model (a new one otherwise)
    :param random_state: seed of the weights, the batch order, the reparametrisation noise and the prior's draws
    :param device: ``"auto"`` (CUDA when available), ``"cpu"``, ``"cuda"`` or a ``th.device``
    :param verbose: 1 prints one line per epoch
    """

    #: short name used in reports
    method_name = "vae"

    _parameter_constraints: dict[str, list[Any]] = {
        "latent_dim": [Interval(Integral, 1, None, closed="left")],
        "beta": [Interval(Real, 0, None, closed="left")],
        "learning_rate": [Interval(Real, 0, None, closed="neither")],
        "batch_size": [Interval(Integral, 1, None, closed="left")],
        "epochs": [Interval(Integral, 1, None, closed="left")],
        "warmup_epochs": [Interval(Integral, 1, None, closed="left")],
        "recon_loss": [StrOptions(set(RECON_LOSSES))],
        "channels": [tuple, list],
        "hidden_dim": [Interval(Integral, 1, None, closed="left")],
        "image_shape": [tuple, list, None],
        "warm_start": ["boolean"],
        "random_state": ["random_state"],
        "device": [str, th.device],
        "verbose": ["verbose"],
    }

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
        image_shape: tuple[int, int] | None = None,
        warm_start: bool = False,
        random_state: int | None = None,
        device: th.device | str = "auto",
        verbose: int = 0,
    ) -> None:
        self.latent_dim = latent_dim
        self.beta = beta
        self.learning_rate = learning_rate
        self.batch_size = batch_size
        self.epochs = epochs
        self.warmup_epochs = warmup_epochs
        self.recon_loss = recon_loss
        self.channels = channels
        self.hidden_dim = hidden_dim
        self.image_shape = image_shape
        self.warm_start = warm_start
        self.random_state = random_state
        self.device = device
        self.verbose = verbose

    # ------------------------------------------------------------------ hooks for the priors
    @abstractmethod
    def _kl(self, mu: th.Tensor, logvar: th.Tensor, z: th.Tensor) -> th.Tensor:
        """(B,) KL of each posterior to the current prior (differentiable in mu and logvar)."""

    @abstractmethod
    def _update_prior(self, z: np.ndarray, mu: np.ndarray, var: np.ndarray) -> None:
        """Update the prior from the epoch's sampled latents z and posterior means and variances (after the warm-up)."""

    def _end_of_epoch(self, z: np.ndarray, mu: np.ndarray, var: np.ndarray) -> None:
        """Called after every epoch with its buffered latents (``n_epochs_`` already counts the epoch)."""
        if self.n_epochs_ >= self.warmup_epochs:
            self._update_prior(z, mu, var)

    @abstractmethod
    def _assign(self, mu: np.ndarray) -> np.ndarray:
        """(N,) cluster of each latent mean."""

    @abstractmethod
    def cluster_distributions(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(weights (K,), means (K, D), variances (K, D) or full covariances (K, D, D))`` of the clusters in latent space."""

    def _prior_parameters(self) -> list[th.nn.Parameter]:
        """Learnable prior parameters optimised with the VAE (none by default)."""
        return []

    def _build_prior(self) -> None:  # optional hook: most priors need no construction
        """Create the prior once the data shape is known (called before the first epoch)."""

    def _check_prior_settings(self) -> None:  # optional hook
        """Validate the prior's own settings (called at the start of every fit, before anything changes)."""

    # ------------------------------------------------------------------ input
    def _check_settings(self) -> None:
        _pair_of_counts("channels", self.channels)
        if self.image_shape is not None:
            _pair_of_counts("image_shape", self.image_shape)
        self._check_prior_settings()

    def _shape_of_rows(self, n_features: int) -> tuple[int, int, int]:
        if self.image_shape is not None:
            h, w = _pair_of_counts("image_shape", self.image_shape)
            if h * w != n_features:
                raise ValueError(f"image_shape={(h, w)} has {h * w} pixels, but X has {n_features} features")
            return (1, h, w)
        side = math.isqrt(n_features)
        return (1, side, side) if side * side == n_features and side >= 4 else (1, 1, n_features)

    def _validate_input(self, X: Any, reset: bool) -> np.ndarray:
        """Images (N, 1, H, W) float32 from images or 2-D rows; sets or checks ``n_features_in_`` and the shape."""
        if isinstance(X, ImageDataset):
            X = X.images
        shape = None
        if not isinstance(X, np.ndarray) and not sparse.issparse(X):
            X = np.asarray(X)  # lists, and objects that only convert (scikit-learn's "not an array")
        if X.ndim in (3, 4):
            images = check_images(X, unit_range=False)
            shape = tuple(int(s) for s in images.shape[1:])
            if not reset and shape != self.image_shape_:
                raise ValueError(f"images have shape {shape} per image, the model expects {self.image_shape_}")
            X = images.reshape(images.shape[0], -1)
        rows = validate_data(self, X, reset=reset, dtype=np.float32)
        if reset:
            self.image_shape_ = shape if shape is not None else self._shape_of_rows(rows.shape[1])
            lo, hi = float(rows.min()), float(rows.max())
            self.output_range_ = (0.0, 1.0) if self.recon_loss == "bce" else (min(0.0, lo), max(1.0, hi))
        if self.recon_loss == "bce":
            check_unit_range(rows, "with recon_loss='bce' the values")
        return rows.reshape(-1, *self.image_shape_)

    # ------------------------------------------------------------------ training
    def _torch_seed(self) -> int:
        rs = self.random_state
        if isinstance(rs, np.random.RandomState):
            return int(rs.randint(np.iinfo(np.int32).max))
        return int(rs) if rs is not None else int(th.randint(0, 2**31 - 1, (1,)).item())

    def _setup(self) -> None:
        self.device_ = get_device(self.device)
        self.seed_ = self._torch_seed()
        # Weights drawn from the user's seed without touching the global torch RNG.
        with th.random.fork_rng(devices=[]):
            # the CPU generator only (the weights are drawn on the CPU): th.manual_seed would also reseed every
            # CUDA device, which fork_rng(devices=[]) does not restore
            th.default_generator.manual_seed(self.seed_)
            self.vae_ = ConvVAE(
                self.image_shape_, int(self.latent_dim), _pair_of_counts("channels", self.channels), int(self.hidden_dim),
                self.output_range_,
            ).to(self.device_)  # fmt: skip
        self._generator = th.Generator(device=self.device_)
        self._generator.manual_seed(self.seed_)
        self.history_: list[dict[str, float]] = []
        self.n_epochs_ = 0
        self._build_prior()
        params = list(self.vae_.parameters()) + self._prior_parameters()
        self.optimizer_ = th.optim.Adam(params, lr=float(self.learning_rate))

    def _recon(self, x_hat: th.Tensor, x: th.Tensor) -> th.Tensor:
        if self.recon_loss == "mse":
            return (x_hat - x).pow(2).flatten(1).sum(dim=1)
        return th.nn.functional.binary_cross_entropy(x_hat, x, reduction="none").flatten(1).sum(dim=1)

    def _epoch(self, arr: np.ndarray) -> dict[str, float]:
        x_all = th.as_tensor(arr, device=self.device_)
        n = x_all.shape[0]
        self.vae_.train()
        t0 = time.perf_counter()
        perm = th.randperm(n, generator=self._generator, device=self.device_)
        z_buffer, mu_buffer, logvar_buffer = [], [], []
        sums = {"loss": 0.0, "recon": 0.0, "kl": 0.0}
        for start in range(0, n, int(self.batch_size)):
            x = x_all[perm[start : start + int(self.batch_size)]]
            x_hat, z, mu, logvar = self.vae_(x, self._generator)
            z_buffer.append(z.detach())
            mu_buffer.append(mu.detach())
            logvar_buffer.append(logvar.detach())
            recon = self._recon(x_hat, x)
            kl = self._kl(mu, logvar, z.detach())
            loss = (recon + float(self.beta) * kl).mean()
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

        def cat(buffer: list[th.Tensor]) -> np.ndarray:
            return th.cat(buffer).cpu().numpy().astype(np.float64)

        self._end_of_epoch(cat(z_buffer), cat(mu_buffer), np.exp(cat(logvar_buffer)))
        t_prior = time.perf_counter() - t0 - t_vae
        stats.update(epoch=self.n_epochs_, n_clusters=self.n_clusters_, time_vae=t_vae, time_prior=t_prior)
        self.history_.append(stats)
        if self.verbose:
            print(
                f"[{self.method_name}] epoch {self.n_epochs_:3d}  loss {stats['loss']:.3f}  recon {stats['recon']:.3f}  "
                f"kl {stats['kl']:.3f}  K {stats['n_clusters']}  ({t_vae:.2f}s vae, {t_prior:.2f}s prior)"
            )
        return stats

    @_fit_context(prefer_skip_nested_validation=True)
    def fit(self, X: Any, y: Any = None) -> VAEClusterer:
        """
        Train for ``epochs`` epochs: a new model, or (``warm_start=True``) more epochs of the current one.

        :param X: images (N, H, W) or (N, 1, H, W), an :class:`ImageDataset`, or a 2-D array (n_samples, n_features)
            of flattened images (see ``image_shape``)
        :param y: ignored (unsupervised); accepted for scikit-learn compatibility
        :return: self
        """
        self._check_settings()
        warm = self.warm_start and hasattr(self, "vae_")
        arr = self._validate_input(X, reset=not warm)
        if not warm:
            self._setup()
        for _ in range(int(self.epochs)):
            self._epoch(arr)
        self.labels_ = self._assign(self._encode(arr))
        return self

    @_fit_context(prefer_skip_nested_validation=True)
    def partial_fit(self, X: Any, y: Any = None) -> VAEClusterer:
        """
        One epoch of Algorithm 1 on X (the first call builds the model): the set may change from call to call (the
        dynamic-classes experiment feeds a growing one), the image shape may not.

        :param X: as in :meth:`fit`
        :param y: ignored
        :return: self
        """
        self._check_settings()
        fitted = hasattr(self, "vae_")
        arr = self._validate_input(X, reset=not fitted)
        if not fitted:
            self._setup()
        self._epoch(arr)
        self.labels_ = self._assign(self._encode(arr))
        return self

    def train_epoch(self, images: Any) -> dict[str, float]:
        """
        :meth:`partial_fit`, returning the epoch's statistics.

        :param images: as in :meth:`fit`
        :return: the epoch's mean loss, reconstruction and KL, the number of clusters after the update and timings
        """
        return self.partial_fit(images).history_[-1]

    # ------------------------------------------------------------------ inference
    @th.no_grad()
    def _encode(self, arr: np.ndarray, batch_size: int = 1024) -> np.ndarray:
        x_all = th.as_tensor(arr, device=self.device_)
        self.vae_.eval()
        mus = [self.vae_.encode(x_all[i : i + batch_size])[0] for i in range(0, x_all.shape[0], batch_size)]
        return th.cat(mus).cpu().numpy().astype(np.float64)

    def transform(self, X: Any, batch_size: int = 1024) -> np.ndarray:
        """
        :param X: as in :meth:`fit`
        :param batch_size: images per forward pass
        :return: (N, latent_dim) posterior means
        """
        check_is_fitted(self)
        return self._encode(self._validate_input(X, reset=False), check_count("batch_size", batch_size))

    def predict(self, X: Any) -> np.ndarray:
        """
        :param X: as in :meth:`fit`
        :return: (N,) cluster of each image (of its posterior mean)
        """
        return self._assign(self.transform(X))

    @th.no_grad()
    def reconstruct(self, X: Any) -> np.ndarray:
        """
        :param X: as in :meth:`fit`
        :return: decoded posterior means, (N, 1, H, W)
        """
        mu = th.as_tensor(self.transform(X), dtype=th.float32, device=self.device_)
        return self.vae_.decode(mu).cpu().numpy()

    @th.no_grad()
    def decode(self, z: np.ndarray) -> np.ndarray:
        """
        :param z: (N, latent_dim) latents
        :return: (N, 1, H, W) decoded images
        """
        check_is_fitted(self)
        z = np.asarray(z, dtype=np.float32)
        if z.ndim != 2 or z.shape[1] != self.latent_dim:
            raise ValueError(f"z must have shape (N, {self.latent_dim}), got {z.shape}")
        self.vae_.eval()
        return self.vae_.decode(th.as_tensor(z, device=self.device_)).cpu().numpy()

    def sample(
        self, n_per_cluster: int = 8, clusters: list[int] | None = None, seed: int | None = None
    ) -> dict[int, np.ndarray]:
        """
        Generate images from individual clusters: z ~ N(mean_k, variances_k), decoded (the paper's Fig. 10).

        :param n_per_cluster: images per cluster
        :param clusters: which clusters (all by default, largest weight first)
        :param seed: seed of the latent draws
        :return: dict cluster -> (n_per_cluster, 1, H, W) images
        """
        check_is_fitted(self)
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
            eps = rng.standard_normal((n_per_cluster, int(self.latent_dim)))
            # variances: (K, D) diagonal, or (K, D, D) full covariances (a DPMM-VAE with covariance_type="full")
            z = means[c] + (eps @ np.linalg.cholesky(variances[c]).T if variances.ndim == 3 else np.sqrt(variances[c]) * eps)
            out[c] = self.decode(z)
        return out

    @property
    def n_clusters_(self) -> int:
        """Number of clusters of the current prior."""
        return int(self.cluster_distributions()[0].shape[0])
