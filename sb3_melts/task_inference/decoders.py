"""Decoders of the task-inference model: next state and reward from (s, a, z)."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch as th
from torch import nn


class TransitionDecoder(nn.Module):
    """
    An MLP from ``(s, a, z)`` to a target (the next state, or the reward), ReLU hidden layers, linear output.

    The first layer is split into a part on ``(s, a)`` and a part on ``z``: when one latent decodes many transitions
    (a whole episode), ``W_z z`` is computed once per latent and broadcast instead of concatenating z to every row.
    It is the same function and parameter count as one linear layer on ``concat(s, a, z)``.

    :param obs_dim: dimension of s
    :param action_dim: dimension of a
    :param latent_dim: dimension of z
    :param output_dim: dimension of the prediction
    :param net_arch: hidden layer sizes (the reference: [170, 170] for s', [170, 170, 85] for r on Half-Cheetah)
    """

    def __init__(self, obs_dim: int, action_dim: int, latent_dim: int, output_dim: int, net_arch: Sequence[int]) -> None:
        super().__init__()
        if len(net_arch) < 1 or any(int(h) < 1 for h in net_arch):
            raise ValueError(f"net_arch must be a non-empty list of positive layer sizes, got {list(net_arch)}")
        sizes = [int(h) for h in net_arch]
        self.input_sa = nn.Linear(obs_dim + action_dim, sizes[0])
        self.input_z = nn.Linear(latent_dim, sizes[0], bias=False)
        layers: list[nn.Module] = [nn.ReLU()]
        for n_in, n_out in itertools.pairwise(sizes):
            layers += [nn.Linear(n_in, n_out), nn.ReLU()]
        layers.append(nn.Linear(sizes[-1], output_dim))
        self.body = nn.Sequential(*layers)

    def forward(self, obs: th.Tensor, actions: th.Tensor, latents: th.Tensor) -> th.Tensor:
        """
        :param obs: (B, L, obs_dim) or (B, obs_dim)
        :param actions: (B, L, action_dim) or (B, action_dim)
        :param latents: (B, latent_dim): one latent per leading index, shared over L
        :return: (B, L, output_dim) or (B, output_dim)
        """
        hidden = self.input_sa(th.cat([obs, actions], dim=-1))
        z_part = self.input_z(latents)
        if hidden.dim() == 3:
            z_part = z_part.unsqueeze(1)
        return self.body(hidden + z_part)


def reference_decoder_arch(input_dim: int) -> tuple[list[int], list[int]]:
    """
    The reference's decoder widths from its ``net_complex_enc_dec = 5`` rule.

    :param input_dim: size of ``(s, a, z)``
    :return: the state decoder's and the reward decoder's hidden sizes ([170, 170] and [170, 170, 85] for 34 inputs)
    """
    width = int(input_dim * 5.0)
    return [width, width], [width, width, int(input_dim * 2.5)]
