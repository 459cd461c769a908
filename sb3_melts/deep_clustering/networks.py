"""
The convolutional VAE of the deep-clustering experiments: two conv layers as the paper's backbone (Section VII-A).

The strides adapt to the image size so one class serves 8x8 digits and 28x28 MNIST: images of at least 16 pixels a
side are downsampled twice (28 -> 14 -> 7), smaller ones once (8 -> 8 -> 4). The decoder mirrors the encoder and asks
its transposed convolutions for the exact input size, so odd sizes round-trip too, down to one pixel (a row of
tabular features is a 1 x n_features image).
"""

from __future__ import annotations

import torch as th
from torch import nn


def conv_strides(height: int, width: int) -> tuple[int, int]:
    """
    :param height: image height
    :param width: image width
    :return: the strides of the two conv layers
    """
    return (2, 2) if min(height, width) >= 16 else (1, 2)


class ConvEncoder(nn.Module):
    """
    x (B, 1, H, W) -> (mu, logvar), each (B, latent_dim).

    :param image_shape: (1, H, W)
    :param latent_dim: dimension of z
    :param channels: channels of the two conv layers
    :param hidden_dim: width of the fully connected layer after the convolutions
    """

    def __init__(
        self, image_shape: tuple[int, int, int], latent_dim: int, channels: tuple[int, int] = (32, 64), hidden_dim: int = 256
    ) -> None:
        super().__init__()
        c, h, w = image_shape
        s1, s2 = conv_strides(h, w)
        self.conv = nn.Sequential(
            nn.Conv2d(c, channels[0], kernel_size=3, stride=s1, padding=1),
            nn.ReLU(),
            nn.Conv2d(channels[0], channels[1], kernel_size=3, stride=s2, padding=1),
            nn.ReLU(),
        )
        with th.no_grad():
            self.feature_shape: tuple[int, int, int] = tuple(self.conv(th.zeros(1, c, h, w)).shape[1:])  # type: ignore[assignment]
        n_features = int(th.tensor(self.feature_shape).prod())
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(n_features, hidden_dim), nn.ReLU())
        self.mu = nn.Linear(hidden_dim, latent_dim)
        self.logvar = nn.Linear(hidden_dim, latent_dim)

    def forward(self, x: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        h = self.fc(self.conv(x))
        # Bounded log-variance: an unbounded one can reach exp overflow in the first steps of a large learning rate.
        return self.mu(h), self.logvar(h).clamp(-12.0, 6.0)


class ConvDecoder(nn.Module):
    """
    z (B, latent_dim) -> pixel means (B, 1, H, W) in (0, 1).

    :param image_shape: (1, H, W)
    :param latent_dim: dimension of z
    :param feature_shape: shape of the encoder's conv output, which the decoder starts from
    :param channels: channels of the encoder's two conv layers (mirrored here)
    :param hidden_dim: width of the fully connected layer before the convolutions
    :param output_range: (low, high) of the decoded values: a sigmoid scaled to it ((0, 1) for images)
    """

    def __init__(
        self,
        image_shape: tuple[int, int, int],
        latent_dim: int,
        feature_shape: tuple[int, int, int],
        channels: tuple[int, int] = (32, 64),
        hidden_dim: int = 256,
        output_range: tuple[float, float] = (0.0, 1.0),
    ) -> None:
        super().__init__()
        self.low, self.span = float(output_range[0]), float(output_range[1] - output_range[0])
        c, h, w = image_shape
        s1, s2 = conv_strides(h, w)
        self.image_shape = image_shape
        self.feature_shape = feature_shape
        # The spatial size between the two transposed convolutions: the encoder's size after its first layer.
        self.mid_size = ((h - 1) // s1 + 1, (w - 1) // s1 + 1)
        n_features = int(th.tensor(feature_shape).prod())
        self.fc = nn.Sequential(nn.Linear(latent_dim, hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, n_features), nn.ReLU())
        self.deconv1 = nn.ConvTranspose2d(channels[1], channels[0], kernel_size=3, stride=s2, padding=1)
        self.deconv2 = nn.ConvTranspose2d(channels[0], c, kernel_size=3, stride=s1, padding=1)

    def forward(self, z: th.Tensor) -> th.Tensor:
        h = self.fc(z).view(-1, *self.feature_shape)
        h = th.relu(self.deconv1(h, output_size=self.mid_size))
        out = th.sigmoid(self.deconv2(h, output_size=self.image_shape[1:]))
        return out if (self.low, self.span) == (0.0, 1.0) else self.low + self.span * out


class ConvVAE(nn.Module):
    """
    Encoder, reparametrised sampling and decoder.

    :param image_shape: (1, H, W)
    :param latent_dim: dimension of z
    :param channels: channels of the two conv layers
    :param hidden_dim: width of the fully connected layers
    :param output_range: (low, high) of the decoded values ((0, 1) for images in [0, 1])
    """

    def __init__(
        self,
        image_shape: tuple[int, int, int],
        latent_dim: int,
        channels: tuple[int, int] = (32, 64),
        hidden_dim: int = 256,
        output_range: tuple[float, float] = (0.0, 1.0),
    ) -> None:
        super().__init__()
        if len(image_shape) != 3:
            raise ValueError(f"image_shape must be (channels, height, width), got {image_shape}")
        if latent_dim < 1:
            raise ValueError(f"latent_dim must be >= 1, got {latent_dim}")
        self.image_shape = tuple(int(s) for s in image_shape)
        self.latent_dim = int(latent_dim)
        self.encoder = ConvEncoder(self.image_shape, latent_dim, channels, hidden_dim)  # type: ignore[arg-type]
        self.decoder = ConvDecoder(
            self.image_shape,
            latent_dim,
            self.encoder.feature_shape,
            channels,
            hidden_dim,
            output_range,  # type: ignore[arg-type]
        )

    def encode(self, x: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        return self.encoder(x)

    def decode(self, z: th.Tensor) -> th.Tensor:
        return self.decoder(z)

    @staticmethod
    def reparametrize(mu: th.Tensor, logvar: th.Tensor, generator: th.Generator | None = None) -> th.Tensor:
        eps = th.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
        return mu + (0.5 * logvar).exp() * eps

    def forward(
        self, x: th.Tensor, generator: th.Generator | None = None
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
        """
        :param x: (B, 1, H, W) images
        :param generator: source of the reparametrisation noise
        :return: ``(reconstruction, z, mu, logvar)``
        """
        mu, logvar = self.encode(x)
        z = self.reparametrize(mu, logvar, generator)
        return self.decode(z), z, mu, logvar
