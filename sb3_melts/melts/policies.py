"""MeltsPolicy: SB3's SAC actor and critics on ``[s, z]``, with the task-inference model that infers z."""

from __future__ import annotations

import threading
from collections.abc import Hashable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, Literal

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.sac.policies import SACPolicy

from sb3_melts.common.wrappers import ContextLayout
from sb3_melts.task_inference.model import Posterior, TaskInferenceModel
from sb3_melts.task_inference.numpy_encoder import NumpyEncoderStream, NumpyTaskEncoder

SAC_CONTEXTS = ("sample", "mean")
NEXT_CONTEXTS = ("shifted", "exact", "same")


class MeltsPolicy(SACPolicy):
    """
    SAC policy conditioned on an inferred task latent z.

    The observation is a :class:`~sb3_melts.common.wrappers.ContextObservation` vector ``[s_t, window, mask]``.
    The policy owns a :class:`~sb3_melts.task_inference.model.TaskInferenceModel` (GRU context encoder, Gaussian
    task encoder, decoders) and builds SB3's stock ``Actor`` and ``ContinuousCritic`` on ``Box(obs_dim +
    latent_dim)``: they consume ``[s, z]``, so SAC's losses, target networks and entropy tuning are unchanged.
    ``predict`` needs only the observation: z is inferred from the window inside it. When acting on CPU with at most
    ``numpy_acting_max_batch`` observations and no gradient, z comes from a numpy mirror of the encoder
    (:class:`~sb3_melts.task_inference.numpy_encoder.NumpyTaskEncoder`: the same numbers to float32 round-off, about
    half the time of PyTorch's GRU at batch 1); set the attribute to 0 to always use torch. Inside
    :meth:`streaming` (``SACMelts`` collects its rollouts there) z comes from an incremental version that reuses
    each env's previous window: about a third of the mirror's time again.

    :param observation_space: the wrapped observation space
    :param action_space: action space (Box)
    :param lr_schedule: learning-rate schedule of the actor and critics
    :param net_arch: actor and critic hidden layers (SACMelts defaults to the reference's [300, 300, 300])
    :param context_size: number of transitions n_w in the window
    :param latent_dim: dimension of z
    :param encoder_hidden_dim: GRU width (``None``: 5 * row_dim, the reference's 235 on Half-Cheetah)
    :param state_decoder_arch: hidden sizes of the s' decoder (``None``: the reference's rule, [170, 170] there)
    :param reward_decoder_arch: hidden sizes of the r decoder (``None``: [170, 170, 85] there)
    :param sac_context: z given to the actor when acting stochastically and in SAC updates: ``"sample"`` (a
        reparameterised sample, the reference) or ``"mean"``. Deterministic actions always use the mean, so that
        they are reproducible (the reference samples z even then).
    :param next_context: z for s' in the Bellman target: ``"shifted"`` (one GRU pass over the rows ``p - n_w ... p``
        gives both latents), ``"exact"`` (the 16-row window of s', encoded with that of s in one batched call: twice
        the work) or ``"same"`` (z of s, as the reference)
    :param kwargs: the other keyword arguments of :class:`stable_baselines3.sac.policies.SACPolicy`
    """

    #: largest batch for which acting uses the numpy encoder (beyond it PyTorch's batched GRU is faster)
    numpy_acting_max_batch: int = 8
    #: most envs for which :meth:`streaming` uses its incremental encoder (at 64 PyTorch's GRU is as fast)
    numpy_streaming_max_envs: int = 32

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        context_size: int = 16,
        latent_dim: int = 8,
        encoder_hidden_dim: int | None = None,
        state_decoder_arch: Sequence[int] | None = None,
        reward_decoder_arch: Sequence[int] | None = None,
        sac_context: Literal["sample", "mean"] = "sample",
        next_context: Literal["shifted", "exact", "same"] = "shifted",
        **kwargs: Any,
    ) -> None:
        if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
            raise TypeError(f"MeltsPolicy needs a flat Box (ContextObservation) observation space, got {observation_space}")
        if sac_context not in SAC_CONTEXTS:
            raise ValueError(f"sac_context must be one of {SAC_CONTEXTS}, got {sac_context!r}")
        if next_context not in NEXT_CONTEXTS:
            raise ValueError(f"next_context must be one of {NEXT_CONTEXTS}, got {next_context!r}")
        if isinstance(latent_dim, bool) or not isinstance(latent_dim, (int, np.integer)) or latent_dim < 1:
            raise ValueError(f"latent_dim must be an integer >= 1, got {latent_dim!r}")
        self.layout = ContextLayout.from_flat_dim(
            int(observation_space.shape[0]), int(action_space.shape[0]), int(context_size)
        )
        self.context_size = int(context_size)
        self.latent_dim = int(latent_dim)
        self.encoder_hidden_dim = encoder_hidden_dim
        self.state_decoder_arch = None if state_decoder_arch is None else list(state_decoder_arch)
        self.reward_decoder_arch = None if reward_decoder_arch is None else list(reward_decoder_arch)
        self.sac_context = sac_context
        self.next_context = next_context
        o = self.layout.obs_dim
        # actor and critics see [s, z]: s keeps its bounds, z is unbounded
        low = np.concatenate([observation_space.low[:o], np.full(self.latent_dim, -np.inf, np.float32)])
        high = np.concatenate([observation_space.high[:o], np.full(self.latent_dim, np.inf, np.float32)])
        self.latent_observation_space = spaces.Box(low, high, dtype=np.float32)
        super().__init__(self.latent_observation_space, action_space, lr_schedule, net_arch=net_arch, **kwargs)
        # predict() and obs_to_tensor() must check and reshape the observations users pass: the wrapped ones
        self.observation_space = observation_space

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        self.task_inference = TaskInferenceModel(
            self.layout.obs_dim,
            self.layout.action_dim,
            self.latent_dim,
            hidden_dim=self.encoder_hidden_dim,
            state_decoder_arch=self.state_decoder_arch,
            reward_decoder_arch=self.reward_decoder_arch,
        )
        self._numpy_encoder: NumpyTaskEncoder | None = None  # made at the first numpy-path acting call
        self._stream: NumpyEncoderStream | None = None  # the one in use, inside streaming()
        self._streams: dict[int, NumpyEncoderStream] = {}  # by n_envs, kept between blocks (rollouts)
        self._stream_thread: int | None = None  # the thread inside streaming()

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            observation_space=self.observation_space,
            context_size=self.context_size,
            latent_dim=self.latent_dim,
            encoder_hidden_dim=self.encoder_hidden_dim,
            state_decoder_arch=self.state_decoder_arch,
            reward_decoder_arch=self.reward_decoder_arch,
            sac_context=self.sac_context,
            next_context=self.next_context,
        )
        return data

    # ------------------------------------------------------------------ observations and latents
    def split_observation(self, observation: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """
        :param observation: (B, flat_dim) ContextObservation vectors
        :return: s (B, obs_dim), window (B, n_w, row_dim), mask (B, n_w)
        """
        layout = self.layout
        obs = observation[:, : layout.obs_dim]
        window = observation[:, layout.window_slice].reshape(-1, layout.context_size, layout.row_dim)
        mask = observation[:, layout.mask_slice]
        return obs, window, mask

    def posterior(self, observation: th.Tensor) -> Posterior:
        """
        :param observation: (B, flat_dim) ContextObservation vectors
        :return: q(z | window) of each
        """
        _, window, mask = self.split_observation(observation)
        return self.task_inference.encode(window, mask)

    def latent(self, posterior: Posterior, deterministic: bool = False) -> th.Tensor:
        """
        :param posterior: q(z | window)
        :param deterministic: use the mean
        :return: z as the actor and critics get it (a sample or the mean, see ``sac_context``)
        """
        if deterministic or self.sac_context == "mean":
            return posterior.mu
        return self.task_inference.sample(posterior)

    def augment(self, observation: th.Tensor, deterministic: bool = False) -> th.Tensor:
        """
        :param observation: (B, flat_dim) ContextObservation vectors
        :param deterministic: use the mean latent
        :return: (B, obs_dim + latent_dim) ``[s, z]``
        """
        obs, window, mask = self.split_observation(observation)
        z = self.latent(self.task_inference.encode(window, mask), deterministic)
        return th.cat([obs, z], dim=1)

    def sac_latents(
        self, contexts: th.Tensor, masks: th.Tensor, next_rows: th.Tensor | None = None
    ) -> tuple[th.Tensor, th.Tensor]:
        """
        Latents of s and s' for a SAC batch, from one batched GRU call (no gradient into the encoder).

        :param contexts: (B, n_w + n, row_dim) rows ``p - n_w ... p + n - 1`` (n = 1 without n-step returns)
        :param masks: (B, n_w + n)
        :param next_rows: (B,) index of the row q whose s' the target bootstraps from (``None``: row n_w, i.e. p)
        :return: z (B, latent_dim) and z' (B, latent_dim)
        """
        model = self.task_inference
        n_w = self.context_size
        one_step = next_rows is None or contexts.shape[1] == n_w + 1
        with th.no_grad():
            if self.next_context == "same":
                z = self.latent(model.encode(contexts[:, :n_w], masks[:, :n_w]))
                return z, z
            if self.next_context == "shifted":
                post, next_post = model.encode_pair(contexts, masks, None if one_step else next_rows, n_w)
            else:  # "exact": the window of s' (the n_w rows up to q), encoded with that of s in one batched call
                if one_step:
                    next_windows, next_masks = contexts[:, 1:], masks[:, 1:]
                else:
                    rows = next_rows[:, None] + th.arange(1 - n_w, 1, device=contexts.device)  # (B, n_w)
                    next_windows = contexts.gather(1, rows[..., None].expand(-1, -1, contexts.shape[-1]))
                    next_masks = masks.gather(1, rows)
                n = contexts.shape[0]
                both = model.encode(
                    th.cat([contexts[:, :n_w], next_windows], dim=0), th.cat([masks[:, :n_w], next_masks], dim=0)
                )
                post = Posterior(both.mu[:n], both.log_var[:n])
                next_post = Posterior(both.mu[n:], both.log_var[n:])
            return self.latent(post), self.latent(next_post)

    # ------------------------------------------------------------------ acting
    def set_training_mode(self, mode: bool) -> None:
        # predict() calls this on every env step; walking every submodule each time is a measurable share of
        # collection, so skip it when actor and critic are already in that mode
        if self.actor.training == mode and self.critic.training == mode and self.training == mode:
            return
        super().set_training_mode(mode)

    def obs_to_tensor(self, observation: np.ndarray | dict[str, np.ndarray]) -> tuple[th.Tensor, bool]:  # type: ignore[override]
        shape = np.shape(observation)
        if isinstance(observation, np.ndarray) and shape and shape[-1] == self.layout.obs_dim != self.layout.flat_dim:
            raise ValueError(
                f"Unexpected observation shape {shape}: this is a plain observation of size {self.layout.obs_dim}, but "
                f"MELTS acts on ContextObservation vectors of size {self.layout.flat_dim} (the state plus the last "
                f"{self.context_size} transitions). Wrap the env with "
                f"sb3_melts.common.wrappers.ContextObservation(env, context_size={self.context_size}); SACMelts does it "
                "for the envs it is given."
            )
        return super().obs_to_tensor(observation)

    def forward(self, obs: th.Tensor, deterministic: bool = False) -> th.Tensor:
        return self._predict(obs, deterministic=deterministic)

    def _predict(self, observation: th.Tensor, deterministic: bool = False) -> th.Tensor:  # type: ignore[override]
        return self.actor(self.acting_input(observation, deterministic), deterministic)

    def _mirror(self) -> NumpyTaskEncoder:
        if self._numpy_encoder is None:
            self._numpy_encoder = NumpyTaskEncoder(self.task_inference.context_encoder, self.task_inference.task_encoder)
        return self._numpy_encoder

    def _encoder_weights_key(self) -> Hashable:
        # changes with every write to the encoder's weights that torch counts (load_state_dict, set_parameters,
        # optimizers without a fused kernel, new storage) and with every step of a TaskInferenceLearner (its fused
        # kernels leave the parameters' version counters alone; it bumps the model's weights_version)
        params = self._mirror()._params
        return (tuple(p.data_ptr() for p in params), tuple(p._version for p in params), self.task_inference.weights_version)

    @contextmanager
    def streaming(self, n_envs: int) -> Iterator[None]:
        """
        Infer z incrementally while acting on ``n_envs`` envs, one step at a time.

        Inside the block, acting on a batch of ``n_envs`` observations (on CPU, in float32, without gradient)
        reuses the GRU states of each env's previous window
        (:class:`~sb3_melts.task_inference.numpy_encoder.NumpyEncoderStream`): about a third of the time of reading
        the whole window again, the same z to float32 round-off. Row b of each batch must come from
        env b; any window that does not continue the previous one (a reset, another env) is read in full, so a
        mismatch costs time, never correctness. ``SACMelts`` collects its rollouts inside this block; the states are
        kept from one block to the next, so a rollout of one step (``train_freq=1``) still reuses them when the
        gradient steps in between left the encoder alone.

        The states are rebuilt whenever the encoder's weights change through torch's counted writes or the steps of a
        :class:`~sb3_melts.task_inference.learner.TaskInferenceLearner`. Writes torch does not count
        (``p.data.copy_()``, another optimizer's fused kernel) are not seen: do not make them inside the block. Only
        the thread that entered the block acts through the stream; other threads acting meanwhile read whole windows.

        :param n_envs: number of envs acted on together (a VecEnv's ``num_envs``)
        """
        previous = self._stream, self._stream_thread
        stream = self._streams.get(n_envs)
        if stream is None:
            seed = int(th.randint(0, 2**62, ()).item())
            stream = self._streams[n_envs] = NumpyEncoderStream(self._mirror(), n_envs, self._encoder_weights_key, seed)
        # only this thread acts through the stream: another thread's predict meanwhile takes the stateless path
        self._stream, self._stream_thread = stream, threading.get_ident()
        try:
            yield
        finally:
            self._stream, self._stream_thread = previous

    def acting_input(self, observation: th.Tensor, deterministic: bool = False) -> th.Tensor:
        """
        ``augment`` for acting: the numpy encoder when it applies (CPU, no gradient, a small batch or a batch of the
        envs of :meth:`streaming`), else torch.

        :param observation: (B, flat_dim) ContextObservation vectors
        :param deterministic: use the mean latent
        :return: (B, obs_dim + latent_dim) ``[s, z]``
        """
        stream = self._stream
        batch = observation.shape[0]
        streamed = (
            stream is not None
            and batch == stream.n_streams <= self.numpy_streaming_max_envs
            and threading.get_ident() == self._stream_thread
        )
        mirror = self._mirror()
        if (
            (batch > self.numpy_acting_max_batch and not streamed)
            or th.is_grad_enabled()
            or observation.dtype != th.float32
            or not NumpyTaskEncoder.supports(observation.device)
            or mirror.dtype != th.float32
        ):
            return self.augment(observation, deterministic)
        layout = self.layout
        o = layout.obs_dim
        flat = observation.numpy()
        window = flat[:, layout.window_slice].reshape(batch, layout.context_size, layout.row_dim)
        mu, log_var = (stream if streamed else mirror).encode(window, flat[:, layout.mask_slice])
        out = np.empty((batch, o + self.latent_dim), np.float32)
        out[:, :o] = flat[:, :o]
        if deterministic or self.sac_context == "mean":
            out[:, o:] = mu
        else:
            # a stream draws from its own generator, seeded from torch's when it starts; elsewhere torch's generator,
            # as the torch path draws it. SB3's seeding governs both
            noise = stream.normal(mu.shape) if streamed else th.randn(mu.shape).numpy()
            np.multiply(log_var, 0.5, out=log_var)
            np.exp(log_var, out=log_var)
            np.multiply(log_var, noise, out=out[:, o:])
            out[:, o:] += mu
        return th.from_numpy(out)


MlpPolicy = MeltsPolicy
