"""The replay buffer as a backbone's own ``train()`` sees it: SB3 batches whose observations already carry z."""

from __future__ import annotations

import time
from collections.abc import Callable

import torch as th
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from sb3_melts.common.buffers import MeltsReplayBuffer, MeltsReplayBufferSamples

#: z and z' of a SAC batch, from its context rows (one batched pass, no gradient)
LatentFunction = Callable[[MeltsReplayBufferSamples], tuple[th.Tensor, th.Tensor]]


class LatentReplayView:
    """
    A view of a :class:`~sb3_melts.common.buffers.MeltsReplayBuffer` whose :meth:`sample` returns SB3's
    ``ReplayBufferSamples`` with observations ``[s, z]`` and next observations ``[s', z']``.

    The algorithm hands it to the backbone's unchanged ``train()`` (SAC, TQC, CrossQ) in place of the buffer, so
    that every gradient step reads z for s and s' from one batched latent pass over the sampled rows, and the
    actor, critics and target critics all consume the same ``[s, z]`` tensors.

    :param buffer: the replay buffer
    :param latents: z and z' of a batch (for instance ``TaskLatents.sac_latents`` on its context rows)
    :param clock: the clock of :attr:`latent_seconds`
    """

    def __init__(
        self, buffer: MeltsReplayBuffer, latents: LatentFunction, clock: Callable[[], float] = time.perf_counter
    ) -> None:
        self.buffer = buffer
        self.latents = latents
        self.clock = clock
        #: seconds spent computing latents, for the algorithm's timings
        self.latent_seconds = 0.0

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        """
        :param batch_size: number of transitions
        :param env: VecNormalize whose reward statistics normalise the rewards (as :meth:`MeltsReplayBuffer.sample`)
        :return: the batch, with z concatenated to s and z' to s'
        """
        data = self.buffer.sample(batch_size, env=env)
        start = self.clock()
        z, next_z = self.latents(data)
        self.latent_seconds += self.clock() - start
        return ReplayBufferSamples(
            observations=th.cat([data.observations, z], dim=1),
            actions=data.actions,
            next_observations=th.cat([data.next_observations, next_z], dim=1),
            dones=data.dones,
            rewards=data.rewards,
            discounts=data.discounts,
        )

    def size(self) -> int:
        """Number of stored transitions per env column (as the buffer's)."""
        return self.buffer.size()
