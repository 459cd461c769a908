"""Loss of the task-inference model: reconstruction of (s', r) from (s, a, z) plus a KL to the prior."""

from __future__ import annotations

from typing import NamedTuple

import torch as th


class LossWeights(NamedTuple):
    """
    Weights of the task-inference loss terms (the reference: 1/3, 1/3 and beta = 5e-4).

    :param state: weight of the next-state MSE (averaged over the state dims)
    :param reward: weight of the reward MSE
    :param kl: beta, the weight of the KL to the prior
    """

    state: float = 1.0 / 3.0
    reward: float = 1.0 / 3.0
    kl: float = 5e-4

    def combine(self, recon_state: th.Tensor, recon_reward: th.Tensor, kl: th.Tensor | None = None) -> th.Tensor:
        """
        The loss formula, ``w_s * recon_state + w_r * recon_reward + beta * kl`` (the KL term left out when ``None``).

        :param recon_state: state reconstruction error (a mean, or a sum over windows)
        :param recon_reward: reward reconstruction error, the same way
        :param kl: KL term, the same way
        :return: the weighted sum
        """
        total = self.state * recon_state + self.reward * recon_reward
        return total if kl is None else total + self.kl * kl


class TaskInferenceLoss(NamedTuple):
    """The total loss and its (batch-mean) terms."""

    loss: th.Tensor
    recon_state: th.Tensor
    recon_reward: th.Tensor
    kl: th.Tensor


def masked_mse(prediction: th.Tensor, target: th.Tensor, mask: th.Tensor) -> th.Tensor:
    """
    Per-sample mean squared error over the real rows (and over the feature dims).

    :param prediction: (B, L, d) or (B, L)
    :param target: same shape
    :param mask: (B, L), 1 for real rows
    :return: (B,) errors (0 for a sample without a real row)
    """
    error = (prediction - target).pow(2)
    if error.dim() == 3:
        error = error.mean(dim=-1)  # the 1 / dim(s) normalisation of eq. (37)
    return (error * mask).sum(dim=1) / mask.sum(dim=1).clamp_min(1.0)


def reconstruction_errors(
    next_obs_pred: th.Tensor, next_obs: th.Tensor, reward_pred: th.Tensor, rewards: th.Tensor, target_masks: th.Tensor
) -> tuple[th.Tensor, th.Tensor]:
    """
    :param next_obs_pred: (B, L, obs_dim) predicted s'
    :param next_obs: (B, L, obs_dim) true s'
    :param reward_pred: (B, L) predicted r
    :param rewards: (B, L) true r
    :param target_masks: (B, L) real target rows
    :return: per-window MSE of s' (averaged over the state dims) and of r, each (B,)
    """
    return masked_mse(next_obs_pred, next_obs, target_masks), masked_mse(reward_pred, rewards, target_masks)


def task_inference_loss(
    next_obs_pred: th.Tensor,
    next_obs: th.Tensor,
    reward_pred: th.Tensor,
    rewards: th.Tensor,
    target_masks: th.Tensor,
    kl: th.Tensor,
    state_weight: float = 1.0 / 3.0,
    reward_weight: float = 1.0 / 3.0,
    kl_weight: float = 5e-4,
) -> TaskInferenceLoss:
    """
    ``mean_b [ w_s * MSE_state_b + w_r * MSE_reward_b + beta * KL_b ]``.

    MSE_state is averaged over the state dims and the real target rows, MSE_reward over the rows (the reference's
    normalisation of eq. 37, with its 1/3 weights and beta = 5e-4). The reference sums over the batch instead of
    averaging; with Adam that only rescales the gradient, which Adam undoes.

    :param next_obs_pred: (B, L, obs_dim) predicted s'
    :param next_obs: (B, L, obs_dim) true s'
    :param reward_pred: (B, L) predicted r
    :param rewards: (B, L) true r
    :param target_masks: (B, L) real target rows
    :param kl: (B,) KL(q(z | window) || prior)
    :param state_weight: w_s
    :param reward_weight: w_r
    :param kl_weight: beta
    :return: the loss and its terms
    """
    state_errors, reward_errors = reconstruction_errors(next_obs_pred, next_obs, reward_pred, rewards, target_masks)
    recon_state, recon_reward = state_errors.mean(), reward_errors.mean()
    kl_mean = kl.mean()
    loss = LossWeights(state_weight, reward_weight, kl_weight).combine(recon_state, recon_reward, kl_mean)
    return TaskInferenceLoss(loss, recon_state, recon_reward, kl_mean)
