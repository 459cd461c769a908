"""SACMelts: MELTS (Algorithm 2 of the paper) on top of SB3's SAC."""

from __future__ import annotations

import io
import json
import pathlib
import time
import warnings
import zipfile
from collections import defaultdict
from typing import Any, ClassVar, Literal, NamedTuple, TypeVar

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import open_path
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, RolloutReturn, Schedule, TrainFreq
from stable_baselines3.common.vec_env import VecEnv

from sb3_melts.common.buffers import (
    RECONSTRUCTIONS,
    MeltsReplayBuffer,
    MeltsReplayBufferSamples,
)
from sb3_melts.common.latent_buffer import LatentReplayView
from sb3_melts.common.recency import RECENCY_MODES
from sb3_melts.common.wrappers import ContextLayout, ContextObservation, add_vec_context, vec_env_has_context
from sb3_melts.melts.policies import NEXT_CONTEXTS, SAC_CONTEXTS, MeltsPolicy
from sb3_melts.task_inference.learner import TaskInferenceBatch, TaskInferenceLearner
from sb3_melts.task_inference.losses import LossWeights
from sb3_melts.task_inference.priors import KL_ASSIGNMENTS, PRIOR_NAMES, GaussianPrior, make_prior

SelfSACMelts = TypeVar("SelfSACMelts", bound="SACMelts")


class InferredTask(NamedTuple):
    """What :meth:`SACMelts.infer_task` returns."""

    mean: np.ndarray  # (latent_dim,) or (n, latent_dim): the posterior mean of z
    log_var: np.ndarray  # same shape: the posterior log-variance
    cluster: np.ndarray | int | None  # DPMM cluster of the mean; None for prior="gauss" or before the first fit


def _positive_int(name: str, value: Any, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _optional_positive_int(name: str, value: Any) -> int | None:
    return None if value is None else _positive_int(name, value)


def _choice(name: str, value: Any, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")
    return value


def _set_once(name: str, kwargs: dict[str, Any] | None, values: dict[str, Any]) -> dict[str, Any]:
    """``kwargs`` with ``values`` added; a key the caller set there to another value is refused."""
    out = dict(kwargs or {})
    for key, value in values.items():
        if key in out and out[key] != value:
            raise ValueError(f"Pass {key} to SACMelts directly, not in {name}")
        out[key] = value
    return out


def add_context(env: GymEnv | str | None, context_size: int) -> GymEnv | None:
    """
    Put the context window into an env's observations if it has none.

    :param env: an env id, a ``gym.Env`` or a VecEnv (see :func:`~sb3_melts.common.wrappers.add_vec_context`)
    :param context_size: number of transitions in the window
    :return: the env with a :class:`ContextObservation` (VecEnvs: on each sub-env of a plain ``DummyVecEnv``, else a
        :class:`~sb3_melts.common.wrappers.VecContextObservation` around the VecEnv)
    :raises TypeError: for unsupported spaces; ValueError for a window with another ``context_size`` or a VecEnv
        whose ``VecNormalize`` has no window under it
    """
    if env is None:
        return None
    if isinstance(env, str):
        try:
            env = gym.make(env, render_mode="rgb_array")
        except TypeError:
            env = gym.make(env)
    if isinstance(env, VecEnv):
        return add_vec_context(env, context_size)
    if not isinstance(env, gym.Env):
        raise TypeError(f"env must be an env id, a gymnasium.Env or a VecEnv, got {type(env).__name__}")
    if is_wrapped(env, ContextObservation):
        size = env.get_wrapper_attr("context_size")
        if size != context_size:
            raise ValueError(f"The env's ContextObservation has context_size {size}, the model {context_size}")
        return env
    return ContextObservation(env, context_size)


class SACMelts(SAC):
    """
    MELTS: context-based meta-RL with task inference (a GRU-VAE over recent transitions) and SAC on ``[s, z]``.

    Paper: "Context-Based Meta-Reinforcement Learning With Bayesian Nonparametric Models" (MELTS), Algorithm 2.
    Every ``train()`` call does, in order: task-inference steps (recency-weighted windows, reconstruction of
    ``(s', r)`` from ``(s, a, z)``, KL to the prior), a DPMM refit when one is due (``prior="dpmm"``), then SB3's
    SAC gradient steps with ``z`` (detached) from the window of each sampled state.

    The env is wrapped by :class:`~sb3_melts.common.wrappers.ContextObservation`, so the observation carries the
    last ``context_size`` transitions and ``predict(obs)``, ``evaluate_policy`` and ``EvalCallback`` infer the task
    with nothing else. The replay buffer (:class:`~sb3_melts.common.buffers.MeltsReplayBuffer`) keeps one copy of
    each transition and rebuilds the windows.

    The defaults are the reference code's c8 settings, with its ratios per env step: for every 16,000 env steps,
    2,048 SAC steps (batch 256) and 128 task-inference steps (batch 4,096); ``sb3_melts.melts.presets`` has the
    full ``REFERENCE`` configuration and a ``CPU_SIZED`` one.

    :param policy: ``"MlpPolicy"`` or a :class:`MeltsPolicy` subclass
    :param env: an env id, a ``gym.Env``, or a VecEnv of plain envs (``SubprocVecEnv`` included; SACMelts adds the
        window itself), or one that has it already (under ``VecNormalize(norm_obs=False)``, say)
    :param learning_rate: Adam learning rate of the actor and critics
    :param buffer_size: replay buffer capacity (the reference: 10^7)
    :param learning_starts: env steps of uniform random actions before training
    :param batch_size: SAC batch size
    :param tau: Polyak coefficient
    :param gamma: discount factor
    :param train_freq: collect this many steps (per env) between ``train()`` calls
    :param gradient_steps: SAC gradient steps per ``train()`` call (-1: as many as env steps collected)
    :param action_noise: action noise, as in SAC
    :param replay_buffer_class: ``None`` (MeltsReplayBuffer) or a subclass of it
    :param replay_buffer_kwargs: extra keyword arguments of the buffer
    :param optimize_memory_usage: not supported (the buffer already stores each transition once)
    :param n_steps: n-step returns for the critics (SB3's rule; z' is inferred from the window of the s' that the
        return bootstraps from)
    :param ent_coef: entropy coefficient (the reference: fixed 0.2; ``"auto"`` learns it as in SAC)
    :param target_update_interval: as in SAC
    :param target_entropy: as in SAC
    :param use_sde: as in SAC
    :param sde_sample_freq: as in SAC
    :param use_sde_at_warmup: as in SAC
    :param stats_window_size: as in SAC
    :param tensorboard_log: tensorboard folder; the task-inference keys are ``train/recon_state``,
        ``train/recon_reward``, ``train/kl``, ``train/task_inference_loss``, ``train/z_mean_abs``, ``train/z_std``,
        ``train/n_clusters`` and the cluster weights
    :param policy_kwargs: extra keyword arguments of the policy (e.g. ``net_arch``)
    :param verbose: verbosity
    :param seed: seed of every random draw (torch, numpy, the buffer's generator, the DPMM)
    :param device: ``"auto"`` (CUDA when present), ``"cpu"``, ...
    :param context_size: number of transitions n_w in the window (the reference: 16)
    :param latent_dim: dimension of z (the reference: 8)
    :param prior: ``"gauss"`` (N(0, I), MELTS-Gauss) or ``"dpmm"`` (Dirichlet process mixture, MELTS-DPMM)
    :param kl_assignment: with ``prior="dpmm"``: ``"soft"`` (eq. 29) or ``"hard"`` (eq. 28)
    :param dpmm_kwargs: keyword arguments of :class:`sb3_melts.dpmm.DPMM` (its defaults are MELTS's)
    :param prior_fit_start: first DPMM fit once this many env steps are done (the reference: epoch 100, 1.6 M steps)
    :param prior_fit_interval: env steps between DPMM refits (the reference: once per 16,000-step epoch)
    :param prior_fit_n_latents: fit on the latent samples of the latest task-inference steps, up to this many
        (the reference: the 4,096 of the last step)
    :param task_inference_batch_size: windows per task-inference step (the reference: 4,096)
    :param task_inference_ratio: task-inference steps per SAC gradient step; fractions accumulate over calls
        (the reference: 128 / 2,048 = 1/16)
    :param task_inference_lr: Adam learning rate of the encoder and decoders
    :param reconstruction: ``"episode"`` (the reference: every transition of the window's episode, from one z) or
        ``"window"`` (the window's transitions and the current one: use it when tasks switch inside episodes)
    :param max_reconstruction_steps: cap on the episode length reconstructed (default: the longest episode seen)
    :param reconstruction_rows: with ``reconstruction="episode"``, decode this many of the episode's transitions per
        window, drawn uniformly without replacement at each step (an unbiased estimate of the same per-window mean
        error, for a fraction of the decoder work on long episodes); ``None``: all of them, as the reference
    :param decode_chunk_rows: decode at most about this many target rows at a time (whole windows per chunk),
        accumulating the gradients: the same step, with the activations of one chunk alive instead of the whole
        batch's (a reference step decodes 4,096 x 200 rows: a 5 GB peak in one pass, 1.5 GB in chunks, and on CPU
        fresh tensors of that size cost more in page faults than in arithmetic). ``None``: one pass
    :param state_loss_weight: weight of the next-state MSE (per dim) in the loss (the reference: 1/3)
    :param reward_loss_weight: weight of the reward MSE (the reference: 1/3)
    :param kl_weight: beta of the KL term (the reference: 5e-4)
    :param recency: task-inference sampling weights: ``"linear"`` (the reference, newest 0.9 to oldest 0.1),
        ``"paper"`` (eq. 31) or ``"uniform"``
    :param sac_context: ``"sample"`` (the reference) or ``"mean"``: z given to SAC and to the stochastic actor
    :param next_context: z of s' in the Bellman target: ``"shifted"``, ``"exact"`` or ``"same"`` (the reference; see
        :class:`MeltsPolicy`)
    :param encoder_hidden_dim: GRU width (``None``: 5 * row_dim, the reference's 235 on Half-Cheetah)
    :param _init_setup_model: build the networks now (``load`` passes False)
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MeltsPolicy}
    policy: MeltsPolicy
    replay_buffer: MeltsReplayBuffer

    def __init__(
        self,
        policy: str | type[MeltsPolicy],
        env: GymEnv | str | None,
        learning_rate: float | Schedule = 3e-4,
        buffer_size: int = 1_000_000,
        learning_starts: int = 1000,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = (1000, "step"),
        gradient_steps: int = 128,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        ent_coef: str | float = 0.2,
        target_update_interval: int = 1,
        target_entropy: str | float = "auto",
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        use_sde_at_warmup: bool = False,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        context_size: int = 16,
        latent_dim: int = 8,
        prior: Literal["gauss", "dpmm"] = "gauss",
        kl_assignment: Literal["soft", "hard"] = "soft",
        dpmm_kwargs: dict[str, Any] | None = None,
        prior_fit_start: int = 1_600_000,
        prior_fit_interval: int = 16_000,
        prior_fit_n_latents: int = 4096,
        task_inference_batch_size: int = 4096,
        task_inference_ratio: float = 1.0 / 16.0,
        task_inference_lr: float = 3e-4,
        reconstruction: Literal["episode", "window"] = "episode",
        max_reconstruction_steps: int | None = None,
        reconstruction_rows: int | None = None,
        decode_chunk_rows: int | None = 32_768,
        state_loss_weight: float = 1.0 / 3.0,
        reward_loss_weight: float = 1.0 / 3.0,
        kl_weight: float = 5e-4,
        recency: Literal["linear", "paper", "uniform"] = "linear",
        sac_context: Literal["sample", "mean"] = "sample",
        next_context: Literal["shifted", "exact", "same"] = "shifted",
        encoder_hidden_dim: int | None = None,
        _init_setup_model: bool = True,
    ) -> None:
        self.context_size = _positive_int("context_size", context_size)
        self.latent_dim = _positive_int("latent_dim", latent_dim)
        self.prior_name = _choice("prior", prior, PRIOR_NAMES)
        self.kl_assignment = _choice("kl_assignment", kl_assignment, KL_ASSIGNMENTS)
        if dpmm_kwargs and prior != "dpmm":
            raise ValueError("dpmm_kwargs were given but prior='gauss' has no DPMM; use prior='dpmm'")
        self.dpmm_kwargs = dict(dpmm_kwargs or {})
        self.prior_fit_start = _positive_int("prior_fit_start", prior_fit_start, minimum=0)
        self.prior_fit_interval = _positive_int("prior_fit_interval", prior_fit_interval)
        self.prior_fit_n_latents = _positive_int("prior_fit_n_latents", prior_fit_n_latents, minimum=2)
        self.task_inference_batch_size = _positive_int("task_inference_batch_size", task_inference_batch_size)
        if not task_inference_ratio >= 0:
            raise ValueError(f"task_inference_ratio must be >= 0, got {task_inference_ratio}")
        self.task_inference_ratio = float(task_inference_ratio)
        self.reconstruction = _choice("reconstruction", reconstruction, RECONSTRUCTIONS)
        self.max_reconstruction_steps = _optional_positive_int("max_reconstruction_steps", max_reconstruction_steps)
        reconstruction_rows = _optional_positive_int("reconstruction_rows", reconstruction_rows)
        if reconstruction_rows is not None and self.reconstruction != "episode":
            raise ValueError(
                f"reconstruction_rows subsamples the episode's transitions: it needs reconstruction='episode', got "
                f"reconstruction={self.reconstruction!r} (whose targets are the window's own n_w + 1 rows)"
            )
        self.reconstruction_rows = reconstruction_rows
        self.decode_chunk_rows = _optional_positive_int("decode_chunk_rows", decode_chunk_rows)
        weights = {"state_loss_weight": state_loss_weight, "reward_loss_weight": reward_loss_weight, "kl_weight": kl_weight}
        for name, weight in weights.items():
            if not weight >= 0:
                raise ValueError(f"{name} must be >= 0, got {weight}")
        self.state_loss_weight = float(state_loss_weight)
        self.reward_loss_weight = float(reward_loss_weight)
        self.kl_weight = float(kl_weight)
        self.recency = _choice("recency", recency, RECENCY_MODES)
        _choice("sac_context", sac_context, SAC_CONTEXTS)
        _choice("next_context", next_context, NEXT_CONTEXTS)
        if optimize_memory_usage:
            raise ValueError(
                "SACMelts does not support optimize_memory_usage=True: MeltsReplayBuffer already stores each transition once"
            )
        if replay_buffer_class is None:
            replay_buffer_class = MeltsReplayBuffer
        elif not (isinstance(replay_buffer_class, type) and issubclass(replay_buffer_class, MeltsReplayBuffer)):
            raise ValueError(f"replay_buffer_class must be MeltsReplayBuffer or a subclass, got {replay_buffer_class}")

        melts_policy_kwargs = dict(
            context_size=self.context_size,
            latent_dim=self.latent_dim,
            encoder_hidden_dim=encoder_hidden_dim,
            sac_context=sac_context,
            next_context=next_context,
        )
        policy_kwargs = _set_once("policy_kwargs", policy_kwargs, melts_policy_kwargs)
        policy_kwargs.setdefault("net_arch", [300, 300, 300])

        replay_buffer_kwargs = _set_once(
            "replay_buffer_kwargs",
            replay_buffer_kwargs,
            dict(context_size=self.context_size, recency=self.recency, n_steps=n_steps, gamma=gamma),
        )

        if not task_inference_lr > 0:
            raise ValueError(f"task_inference_lr must be positive, got {task_inference_lr}")
        self.task_inference_lr = float(task_inference_lr)
        # persistent non-torch state lives here, not in _setup_model (load() re-runs _setup_model after restoring it)
        self._prior_state: dict[str, Any] | None = None

        if _init_setup_model:  # load() passes an env it has already wrapped, and restores context_size afterwards
            env = add_context(env, self.context_size)
        super().__init__(
            policy=policy,
            env=env,  # type: ignore[arg-type]
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=False,
            n_steps=n_steps,
            ent_coef=ent_coef,
            target_update_interval=target_update_interval,
            target_entropy=target_entropy,
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
            use_sde_at_warmup=use_sde_at_warmup,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------ setup
    @staticmethod
    def _wrap_env(env: GymEnv, verbose: int = 0, monitor_wrapper: bool = True) -> VecEnv:
        if isinstance(env, VecEnv):
            if not vec_env_has_context(env):
                raise ValueError(
                    "The VecEnv needs the context window: wrap it with VecContextObservation(venv, context_size=...) "
                    "(SACMelts does it itself for VecEnvs given to it), or ContextObservation on every sub-env"
                )
        elif not is_wrapped(env, ContextObservation):
            raise ValueError("The env needs a ContextObservation wrapper (SACMelts adds it to ids and gym.Envs itself)")
        return SAC._wrap_env(env, verbose, monitor_wrapper)

    def _setup_model(self) -> None:
        with warnings.catch_warnings():
            # MeltsReplayBuffer computes the n-step returns itself (n_steps is in its kwargs)
            warnings.filterwarnings("ignore", message=r"`n_steps=\d+` is ignored because a custom", category=UserWarning)
            super()._setup_model()
        if self.observation_space is not None and self.action_space is not None:
            flat_dim, action_dim = int(self.observation_space.shape[0]), int(self.action_space.shape[0])
            ContextLayout.from_flat_dim(flat_dim, action_dim, self.context_size)
        self._check_vec_normalize()
        self.replay_buffer.seed(self.seed)
        self.task_inference = self.policy.task_inference
        self.prior: GaussianPrior = make_prior(
            self.prior_name, self.latent_dim, kl_assignment=self.kl_assignment, dpmm_kwargs=self.dpmm_kwargs, seed=self.seed
        )
        if self._prior_state is not None:
            self.prior.load_state_dict(self._prior_state)
        self.task_learner = TaskInferenceLearner(
            self.task_inference,
            self.prior,
            lr=self.task_inference_lr,
            weights=LossWeights(self.state_loss_weight, self.reward_loss_weight, self.kl_weight),
            decode_chunk_rows=self.decode_chunk_rows,
            ratio=self.task_inference_ratio,
            fit_start=self.prior_fit_start,
            fit_interval=self.prior_fit_interval,
            fit_n_latents=self.prior_fit_n_latents,
        )
        self.timings: defaultdict[str, float] = defaultdict(float)

    def _check_vec_normalize(self) -> None:
        venv = self._vec_normalize_env
        if venv is not None and venv.norm_obs:
            raise ValueError(
                "SACMelts does not support VecNormalize(norm_obs=True): it would normalise each window slot and the mask "
                "separately from the windows the replay buffer rebuilds. Use VecNormalize(venv, norm_obs=False, "
                "norm_reward=True) (rewards inside the window stay raw, as in the reference)."
            )

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        super().set_env(add_context(env, self.context_size), force_reset=force_reset)  # type: ignore[arg-type]
        self._check_vec_normalize()

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfSACMelts],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | str | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfSACMelts:
        if env is not None:
            env = add_context(env, _saved_context_size(path))
        return super().load(
            path,
            env=env,
            device=device,
            custom_objects=custom_objects,
            print_system_info=print_system_info,
            force_reset=force_reset,
            **kwargs,
        )

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, Any]:
        env_will_reset = reset_num_timesteps or self._last_obs is None
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        if env_will_reset:
            # the envs were just reset: the buffer must not continue the previous episodes' windows
            self.replay_buffer.start_new_episodes()
        return result

    def learn(
        self: SelfSACMelts,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "SACMelts",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfSACMelts:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def collect_rollouts(
        self,
        env: VecEnv,
        callback: BaseCallback,
        train_freq: TrainFreq,
        replay_buffer: ReplayBuffer,
        action_noise: ActionNoise | None = None,
        learning_starts: int = 0,
        log_interval: int | None = None,
    ) -> RolloutReturn:
        # the weights stay fixed during a rollout, so each env's next z can reuse its previous window's GRU states
        with self.policy.streaming(env.num_envs):
            return super().collect_rollouts(
                env, callback, train_freq, replay_buffer, action_noise, learning_starts, log_interval
            )

    # ------------------------------------------------------------------ training
    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        self.policy.set_training_mode(True)
        learner = self.task_learner
        n_task_inference = learner.steps_due(gradient_steps)
        if n_task_inference > 0:
            start = time.perf_counter()
            stats = learner.train(n_task_inference, self._task_inference_batch)
            self.timings["task_inference"] += time.perf_counter() - start
            for key, value in stats.items():
                self.logger.record(f"train/{key}", value)
            self.logger.record("train/task_inference_steps", learner.n_steps, exclude="tensorboard")
        if learner.fit_due(self.num_timesteps):
            start = time.perf_counter()
            fit = learner.fit_prior(self.num_timesteps)
            self.timings["prior_fit"] += time.perf_counter() - start
            self.logger.record("train/n_clusters", fit.n_components)
            self.logger.record("train/cluster_weight_max", float(fit.weights[0]))
            self.logger.record("train/cluster_weight_min", float(fit.weights[-1]))
            self.logger.record(
                "train/cluster_weights", np.array2string(fit.weights, precision=3), exclude=("tensorboard", "csv")
            )
        self.train_backbone(gradient_steps, batch_size)

    def _task_inference_batch(self) -> TaskInferenceBatch:
        return self.replay_buffer.sample_task_inference(
            self.task_inference_batch_size,
            reconstruction=self.reconstruction,
            max_episode_steps=self.max_reconstruction_steps,
            n_rows=self.reconstruction_rows,
        )

    def train_backbone(self, gradient_steps: int, batch_size: int) -> None:
        """
        The backbone's own ``train()`` (SB3's SAC update), on batches whose observations are ``[s, z]`` and
        ``[s', z']``: the replay buffer is replaced by a :class:`~sb3_melts.common.latent_buffer.LatentReplayView`
        for the duration of the call.

        :param gradient_steps: number of gradient steps
        :param batch_size: batch size
        """
        start = time.perf_counter()
        buffer = self.replay_buffer
        view = LatentReplayView(buffer, self._sac_latents)
        self.replay_buffer = view  # type: ignore[assignment]
        try:
            super().train(gradient_steps, batch_size)
        finally:
            self.replay_buffer = buffer
        self.timings["sac"] += time.perf_counter() - start
        self.timings["sac_context"] += view.latent_seconds

    def _sac_latents(self, data: MeltsReplayBufferSamples) -> tuple[th.Tensor, th.Tensor]:
        return self.policy.sac_latents(data.contexts, data.context_masks, data.next_rows)

    # ------------------------------------------------------------------ inference
    def infer_task(self, observation: np.ndarray) -> InferredTask:
        """
        The task the model infers from the window inside an observation.

        :param observation: one ContextObservation vector or a batch (n, flat_dim)
        :return: the posterior mean and log-variance of z and, with a fitted DPMM prior, the cluster of the mean
        """
        obs_tensor, vectorized = self.policy.obs_to_tensor(observation)
        with th.no_grad():
            posterior = self.policy.posterior(obs_tensor)  # type: ignore[arg-type]
        mean = posterior.mu.cpu().numpy()
        log_var = posterior.log_var.cpu().numpy()
        cluster = self.prior.assign(mean)
        if not vectorized:
            return InferredTask(mean[0], log_var[0], None if cluster is None else int(cluster[0]))
        return InferredTask(mean, log_var, cluster)

    # ------------------------------------------------------------------ saving
    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: list[str] | None = None,
        include: list[str] | None = None,
    ) -> None:
        # the prior goes into the zip as plain arrays (its state_dict), not as a pickled object
        self._prior_state = self.prior.state_dict()
        super().save(path, exclude=exclude, include=include)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "task_inference", "task_learner", "prior", "timings"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        # the learner's state: its two optimizers, the latent pool of the next prior fit and its counters
        return [*state_dicts, "task_learner"], variables


def _saved_context_size(path: str | pathlib.Path | io.BufferedIOBase) -> int:
    """Read ``context_size`` from a saved model's JSON data without loading the rest."""
    if isinstance(path, (str, pathlib.Path)):
        with open_path(path, "r", verbose=0, suffix="zip") as file, zipfile.ZipFile(file) as archive:
            data = json.loads(archive.read("data").decode())
    else:  # a file object of the caller: read it, rewind it, leave it open for SAC.load
        start = path.tell()
        with zipfile.ZipFile(path) as archive:  # type: ignore[arg-type]
            data = json.loads(archive.read("data").decode())
        path.seek(start)
    if "context_size" not in data:
        raise ValueError(f"{path} is not a SACMelts model (no context_size in its data)")
    return int(data["context_size"])
