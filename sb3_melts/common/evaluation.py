"""
Meta-evaluation on the test split of a task suite: zero-shot and few-shot returns per test task and per base
task, adaptation after task switches on non-stationary envs, and the quality of the DPMM's clusters.

Envs that report ``info["success"]`` (the Meta-World suites) also get success rates, by Meta-World's definition: an
episode succeeds when any of its steps has ``info["success"]`` true. Episodes are not cut short at the first success
(Meta-World's own evaluator terminates on success): the success rate is the same, the return covers the whole episode.

The functions (:func:`run_episode`, :func:`evaluate_tasks`, :func:`steps_to_recover`) work on any model with SB3's
``predict(obs, state, episode_start, deterministic)``; :class:`~sb3_melts.common.callbacks.MetaEvalCallback` calls
them during ``learn()``. :func:`format_return_table` and :func:`write_return_table`
(:mod:`sb3_melts.common.return_table`) turn a result into the tables ``train.py`` writes.
"""

from __future__ import annotations

import contextlib
import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_melts.common.clustering_metrics import ari, nmi
from sb3_melts.common.return_table import (  # noqa: F401  (part of this module's API)
    format_return_table,
    idle_returns,
    task_blind_returns,
    write_return_table,
)
from sb3_melts.task_inference.priors import LatentPrior


def clustering_scores(labels_true: np.ndarray, labels_pred: np.ndarray) -> tuple[float, float]:
    """ARI and NMI of predicted clusters against the true base tasks."""
    return float(ari(labels_true, labels_pred)), float(nmi(labels_true, labels_pred))


def steps_to_recover(rewards: np.ndarray, window: int = 10, fraction: float = 0.9) -> float:
    """
    Steps an agent needs after a task switch to reach the reward level it settles at.

    Let ``m[k]`` be the mean reward over the ``window`` steps ``k .. k + window - 1`` after the switch
    (step 0 is the first step rewarded by the new task), ``settled = m[-1]`` (the last full window before the
    next switch or the episode end) and ``low = min(m)``. The agent has recovered at the first ``k`` with
    ``m[k] >= settled - (1 - fraction) * (settled - low)``, i.e. once it has closed ``fraction`` of the gap
    between its worst moment after the switch and the level it settles at. An agent that adapts at once gets
    0. This measures the *speed* of adaptation; how good the settled level is shows in the segment return.

    :param rewards: the rewards of one segment, from the switch step up to (excluding) the next switch
    :param window: moving-average window in steps
    :param fraction: the share of the gap that counts as recovered, in (0, 1]
    :return: the number of steps, or NaN when the segment is shorter than ``2 * window`` (too short to tell)
    """
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction must be in (0, 1], got {fraction}")
    rewards = np.asarray(rewards, dtype=np.float64).reshape(-1)
    if rewards.size < 2 * window:
        return math.nan
    moving = np.convolve(rewards, np.ones(window) / window, mode="valid")  # (len - window + 1,)
    settled, low = moving[-1], moving.min()
    threshold = settled - (1.0 - fraction) * (settled - low)
    # tiny tolerance: a flat reward curve must count as recovered at once despite float rounding
    return float(np.argmax(moving >= threshold - 1e-12 * max(1.0, abs(settled))))


@dataclass
class EpisodeResult:
    """What one evaluation episode produced."""

    episode_return: float
    length: int
    rewards: np.ndarray
    base_task_ids: np.ndarray
    switch_steps: list[int] = field(default_factory=list)
    observations: np.ndarray | None = None
    success: bool | None = None  # whether any step had info["success"]; None when the env reports no success


def _success_value(result: EpisodeResult) -> float:
    return math.nan if result.success is None else float(result.success)


def _update_success(success: bool | None, info: dict[str, Any]) -> bool | None:
    if "success" not in info:
        return success
    return bool(success) or bool(info["success"])


def run_episode(
    model: Any,
    env: gym.Env,
    task: Any = None,
    seed: int | None = None,
    deterministic: bool = True,
    state: Any = None,
    episode_start: bool = True,
    keep_observations: bool = False,
) -> tuple[EpisodeResult, Any]:
    """
    Roll out one episode with ``model.predict``.

    :param model: anything with SB3's ``predict(obs, state=, episode_start=, deterministic=)``
    :param env: a (non-vectorised) gymnasium env, wrapped as the model expects (e.g. ``ContextObservation``)
    :param task: the task to set through ``reset(options={"task": task})``; None lets the env draw one
    :param seed: seed of the reset (initial-state noise); None continues the env's generator
    :param deterministic: deterministic actions
    :param state: the model's recurrent state carried in from a previous episode (few-shot), None for none
    :param episode_start: whether the model should treat the first step as an episode start
    :param keep_observations: also return the observations (for task inference on them)
    :return: the episode's result and the model's state at the end
    """
    obs, info = env.reset(seed=seed, options=None if task is None else {"task": task})
    rewards, base_ids, switches, observations = [], [], [], []
    success: bool | None = None
    start = np.array([episode_start])
    done = False
    while not done:
        if keep_observations:
            observations.append(np.asarray(obs).copy())
        action, state = model.predict(obs, state=state, episode_start=start, deterministic=deterministic)
        start = np.array([False])
        obs, reward, terminated, truncated, info = env.step(action)
        if info.get("task_switched", False):
            switches.append(len(rewards))
        rewards.append(float(reward))
        base_ids.append(int(info.get("base_task_id", -1)))
        success = _update_success(success, info)
        done = bool(terminated or truncated)
    result = EpisodeResult(
        episode_return=float(np.sum(rewards)),
        length=len(rewards),
        rewards=np.asarray(rewards),
        base_task_ids=np.asarray(base_ids, dtype=np.int64),
        switch_steps=switches,
        observations=np.stack(observations) if keep_observations and observations else None,
        success=success,
    )
    return result, state


def run_episodes_batched(
    model: Any,
    envs: list[gym.Env],
    tasks: list[Any],
    seeds: list[int],
    deterministic: bool = True,
    keep_observations: bool = False,
) -> list[EpisodeResult]:
    """
    Roll out one episode per task, ``len(envs)`` of them in lock-step with one batched ``predict`` per step.

    For SB3 models, whose ``predict`` takes a batch of observations and keeps no state; each episode sees exactly
    what :func:`run_episode` would show it (same reset seed, same task), only the forward passes are shared.

    :param model: an SB3 model (batched, stateless ``predict``)
    :param envs: independent copies of the evaluation env
    :param tasks: the tasks, one episode each
    :param seeds: reset seed per task
    :return: one :class:`EpisodeResult` per task, in order
    """
    results: list[EpisodeResult] = []
    streaming = getattr(getattr(model, "policy", None), "streaming", None)  # SACMelts: z reuses the last window's work
    for chunk in range(0, len(tasks), len(envs)):
        chunk_tasks, chunk_seeds = tasks[chunk : chunk + len(envs)], seeds[chunk : chunk + len(envs)]
        n = len(chunk_tasks)
        with streaming(n) if callable(streaming) else contextlib.nullcontext():
            results.extend(_run_chunk(model, envs[:n], chunk_tasks, chunk_seeds, deterministic, keep_observations))
    return results


def _run_chunk(
    model: Any, envs: list[gym.Env], tasks: list[Any], seeds: list[int], deterministic: bool, keep_observations: bool
) -> list[EpisodeResult]:
    # one episode per env, in lock-step
    n = len(tasks)
    obs = [envs[k].reset(seed=seeds[k], options={"task": tasks[k]})[0] for k in range(n)]
    rewards: list[list[float]] = [[] for _ in range(n)]
    base_ids: list[list[int]] = [[] for _ in range(n)]
    switches: list[list[int]] = [[] for _ in range(n)]
    observations: list[list[np.ndarray]] = [[] for _ in range(n)]
    successes: list[bool | None] = [None] * n
    active = list(range(n))
    while active:
        batch = np.stack([np.asarray(obs[k]) for k in active])
        if keep_observations:
            for k in active:
                observations[k].append(np.asarray(obs[k]).copy())
        actions, _ = model.predict(batch, deterministic=deterministic)
        still = []
        for row, k in enumerate(active):
            obs[k], reward, terminated, truncated, info = envs[k].step(actions[row])
            if info.get("task_switched", False):
                switches[k].append(len(rewards[k]))
            rewards[k].append(float(reward))
            base_ids[k].append(int(info.get("base_task_id", -1)))
            successes[k] = _update_success(successes[k], info)
            if not (terminated or truncated):
                still.append(k)
        active = still
    return [
        EpisodeResult(
            episode_return=float(np.sum(rewards[k])),
            length=len(rewards[k]),
            rewards=np.asarray(rewards[k]),
            base_task_ids=np.asarray(base_ids[k], dtype=np.int64),
            switch_steps=switches[k],
            observations=np.stack(observations[k]) if keep_observations and observations[k] else None,
            success=successes[k],
        )
        for k in range(n)
    ]


@dataclass
class MetaEvalResult:
    """The numbers of one meta-evaluation (see :func:`evaluate_tasks`)."""

    tasks: list[Any]
    returns: np.ndarray  # (n_tasks,) zero-shot return, mean over n_episodes
    few_shot_returns: np.ndarray | None  # (n_tasks,) or None when few_shot == 0
    base_tasks: tuple[str, ...]
    switch_returns: list[float] = field(default_factory=list)  # one per task switch
    switch_recovery: list[float] = field(default_factory=list)  # steps to recover per switch (NaN: too short)
    latents: np.ndarray | None = None  # (N, latent_dim) posterior means
    latent_log_vars: np.ndarray | None = None  # (N, latent_dim) their posterior log-variances
    latent_base_task_ids: np.ndarray | None = None  # (N,)
    latent_clusters: np.ndarray | None = None  # (N,) or None without a DPMM
    episode_returns: np.ndarray | None = None  # (n_tasks, n_episodes) every zero-shot episode's return
    episode_lengths: np.ndarray | None = None  # (n_tasks, n_episodes) and its length
    # the paper's Fig. 15 protocol: replay-buffer windows of the train tasks (see buffer_latents); None without one
    buffer_latents: np.ndarray | None = None  # (M, latent_dim)
    buffer_base_task_ids: np.ndarray | None = None  # (M,)
    buffer_clusters: np.ndarray | None = None  # (M,) or None without a DPMM
    # envs that report info["success"]: the share of each task's zero-shot episodes that succeeded, else None
    successes: np.ndarray | None = None  # (n_tasks,)
    few_shot_successes: np.ndarray | None = None  # (n_tasks,) 0/1, None without few-shot or success

    @property
    def mean(self) -> float:
        return float(np.mean(self.returns))

    @property
    def success_rate(self) -> float:
        """The zero-shot success rate over the test tasks (NaN when the env reports no success)."""
        return math.nan if self.successes is None else float(np.mean(self.successes))

    def per_base_task(self, returns: np.ndarray | None = None) -> dict[str, float]:
        """Mean return (or of the per-task values given, e.g. ``successes``) per base task (NaN without test tasks)."""
        returns = self.returns if returns is None else returns
        ids = np.array([int(task.base_task_id) for task in self.tasks])
        return {
            name: float(np.mean(returns[ids == i])) if np.any(ids == i) else math.nan for i, name in enumerate(self.base_tasks)
        }


def _infer_task(model: Any, observations: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """
    Latent means, log-variances and (with a DPMM) clusters from ``model.infer_task`` (which returns an
    :class:`~sb3_melts.melts.algorithm.InferredTask`); (None, None, None) for models without it.
    """
    infer = getattr(model, "infer_task", None)
    if infer is None or observations.size == 0:
        return None, None, None
    inferred = infer(observations)  # an InferredTask of the MELTS algorithms: mean, log_var, cluster
    mean, cluster = np.asarray(inferred.mean, dtype=np.float64), inferred.cluster
    if cluster is not None:
        cluster = np.asarray(cluster).reshape(-1).astype(np.int64)
    return mean, np.asarray(inferred.log_var, dtype=np.float64), cluster


def evaluate_tasks(
    model: Any,
    env: gym.Env,
    tasks: list[Any] | None = None,
    n_episodes: int = 1,
    few_shot: int = 0,
    seed: int = 0,
    deterministic: bool = True,
    recovery_window: int = 10,
    recovery_fraction: float = 0.9,
    latent_points: int = 800,
    latent_skip: int = 0,
    parallel_envs: list[gym.Env] | None = None,
) -> MetaEvalResult:
    """
    Meta-evaluate a model on every task of a split.

    Zero-shot (the paper's protocol): for each task, ``n_episodes`` fresh episodes with deterministic actions,
    the task set through ``reset(options={"task": task})``; the model must infer the task inside the episode.
    Episode ``j`` of task ``i`` is reset with seed ``seed + 1000 * j + i``, so every evaluation of a run sees the
    same initial states and numbers are comparable over training.

    Few-shot (PEARL's protocol, ``few_shot = k > 0``): ``k`` exploration episodes with stochastic actions on the
    same task, then one deterministic episode whose return is reported. The model's recurrent ``state`` from
    ``predict`` is carried across the ``k + 1`` episodes (``episode_start`` is only True at the first). For
    stateless models (SAC, and SACMelts, whose context lives in the observation and is cleared at every reset)
    the exploration episodes cannot inform the last one, so few-shot equals zero-shot up to the seeds; the
    option exists to compare with models that carry memory across episodes.

    Non-stationary envs (``info["task_switched"]``): every switch contributes the return of its segment (from
    the switch to the next switch or the episode end) and :func:`steps_to_recover`.

    Task inference: when the model has ``infer_task``, the latent means (and DPMM clusters) of up to
    ``latent_points`` observations, spread evenly over the zero-shot episodes, are returned with their true base
    task. ``latent_skip`` drops the first steps of each episode, whose context window is still (partly) empty.

    ``parallel_envs`` (copies of ``env``; only for SB3 models, whose ``predict`` is batched and stateless) runs the
    zero-shot episodes in lock-step (:func:`run_episodes_batched`): same numbers, far fewer forward passes.

    :return: a :class:`MetaEvalResult`
    """
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    if few_shot < 0:
        raise ValueError(f"few_shot must be >= 0, got {few_shot}")
    unwrapped = env.unwrapped
    tasks = list(unwrapped.tasks("test")) if tasks is None else list(tasks)
    if not tasks:
        raise ValueError("evaluate_tasks got an empty task list")
    base_tasks = tuple(getattr(unwrapped, "base_tasks", ()))
    wants_latents = getattr(model, "infer_task", None) is not None and latent_points > 0
    returns = np.zeros(len(tasks))
    episode_returns = np.zeros((len(tasks), n_episodes))
    episode_lengths = np.zeros((len(tasks), n_episodes), dtype=np.int64)
    few = np.zeros(len(tasks)) if few_shot > 0 else None
    episode_successes = np.full((len(tasks), n_episodes), np.nan)  # NaN: the env reported no success
    few_successes = np.full(len(tasks), np.nan)
    switch_returns: list[float] = []
    switch_recovery: list[float] = []
    kept_obs, kept_ids = [], []
    zero_shot: dict[tuple[int, int], EpisodeResult] = {}
    if parallel_envs:
        for j in range(n_episodes):
            seeds = [seed + 1000 * j + i for i in range(len(tasks))]
            batch = run_episodes_batched(model, parallel_envs, tasks, seeds, deterministic, keep_observations=wants_latents)
            zero_shot.update({(i, j): r for i, r in enumerate(batch)})
    for i, task in enumerate(tasks):
        for j in range(n_episodes):
            if (i, j) in zero_shot:
                result = zero_shot[(i, j)]
            else:
                result, _ = run_episode(
                    model, env, task, seed=seed + 1000 * j + i, deterministic=deterministic, keep_observations=wants_latents
                )
            episode_returns[i, j], episode_lengths[i, j] = result.episode_return, result.length
            episode_successes[i, j] = _success_value(result)
            # only the segments that start at a switch (the first one starts at the reset)
            bounds = [*result.switch_steps, result.length]
            for start, stop in itertools.pairwise(bounds):
                switch_returns.append(float(result.rewards[start:stop].sum()))
                switch_recovery.append(steps_to_recover(result.rewards[start:stop], recovery_window, recovery_fraction))
            if wants_latents and result.observations is not None and result.length > latent_skip:
                kept_obs.append(result.observations[latent_skip:])
                kept_ids.append(result.base_task_ids[latent_skip:])
        returns[i] = float(np.mean(episode_returns[i]))
        if few is not None:
            state, start = None, True
            for j in range(few_shot):
                _, state = run_episode(
                    model, env, task, seed=seed + 500_000 + 1000 * j + i, deterministic=False, state=state, episode_start=start
                )
                start = False
            result, _ = run_episode(
                model,
                env,
                task,
                seed=seed + 500_000 + 1000 * few_shot + i,
                deterministic=True,
                state=state,
                episode_start=start,
            )
            few[i] = result.episode_return
            few_successes[i] = _success_value(result)
    latents = log_vars = latent_ids = clusters = None
    if kept_obs:
        observations, ids = np.concatenate(kept_obs), np.concatenate(kept_ids)
        pick = np.unique(np.linspace(0, len(observations) - 1, min(latent_points, len(observations))).astype(np.int64))
        latents, log_vars, clusters = _infer_task(model, observations[pick])
        latent_ids = ids[pick] if latents is not None else None
    return MetaEvalResult(
        tasks=tasks,
        returns=returns,
        few_shot_returns=few,
        base_tasks=base_tasks,
        switch_returns=switch_returns,
        switch_recovery=switch_recovery,
        latents=latents,
        latent_log_vars=log_vars,
        latent_base_task_ids=latent_ids,
        latent_clusters=clusters,
        episode_returns=episode_returns,
        episode_lengths=episode_lengths,
        successes=None if np.isnan(episode_successes).all() else np.nanmean(episode_successes, axis=1),
        few_shot_successes=None if few is None or np.isnan(few_successes).all() else few_successes,
    )


def buffer_latents(
    model: Any, n_points: int = 800, seed: int = 0
) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """
    The paper's protocol for its cluster plots (Fig. 15): the latent means (and DPMM clusters) of ``n_points``
    replay-buffer windows drawn uniformly without replacement, with the true base task the buffer stored for each.
    The buffer holds the training envs' transitions, i.e. windows of the train tasks at every stage of their episodes.

    Each window is packed back into the observation the policy saw (``[s_t, window, mask]``) and goes through
    ``model.infer_task``, as in acting. The draw uses its own generator (``seed``), never the model's or the buffer's.

    :param model: a MELTS model (``infer_task`` and a ``MeltsReplayBuffer`` that stores base-task ids)
    :param n_points: number of windows (fewer when the buffer holds fewer transitions)
    :param seed: seed of the draw
    :return: (latents (M, latent_dim), base-task ids (M,), clusters (M,) or None); (None, None, None) for a model
        without task inference or a buffer without base-task ids
    """
    buffer = getattr(model, "replay_buffer", None)
    layout = getattr(buffer, "layout", None)
    if getattr(model, "infer_task", None) is None or layout is None or not buffer.store_task_ids or n_points <= 0:
        return None, None, None
    total = buffer.size() * buffer.n_envs
    if total == 0:
        return None, None, None
    flat = np.sort(np.random.default_rng(seed).choice(total, size=min(n_points, total), replace=False))
    batch_inds, env_inds = np.divmod(flat, buffer.n_envs)
    samples = buffer._get_samples(batch_inds, env_inds)  # SB3's sampling method, on indices drawn here
    n_w = layout.window_rows
    observations = np.zeros((len(flat), layout.flat_dim), dtype=np.float32)
    observations[:, : layout.obs_dim] = samples.observations.cpu().numpy()
    observations[:, layout.window_slice] = samples.contexts[:, :n_w].cpu().numpy().reshape(len(flat), -1)
    observations[:, layout.mask_slice] = samples.context_masks[:, :n_w].cpu().numpy()
    latents, _, clusters = _infer_task(model, observations)
    return latents, samples.task_ids.cpu().numpy().astype(np.int64), clusters


def dpmm_n_components(model: Any) -> int | None:
    """
    The number of clusters of a model whose prior is a mixture (a fittable
    :class:`~sb3_melts.task_inference.priors.LatentPrior`, the DPMM: 1 until its first fit), else None.
    """
    prior = getattr(model, "prior", None)
    if not isinstance(prior, LatentPrior) or not prior.fittable:
        return None
    return int(prior.n_components)
