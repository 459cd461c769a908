"""Non-stationary task switching inside an episode, for any MELTS suite."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import load_env_creator

from melts_envs.core import TaskEnvMixin
from melts_envs.tasks import check_split

#: switch period of the ``...NS-v0`` ids when neither ``switch_every`` nor ``switch_prob`` is given
#: (the reference's non-stationary showcase used 60 steps)
DEFAULT_SWITCH_EVERY = 60


class NonStationary(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """
    Switch the task inside an episode: every ``switch_every`` steps, or with probability ``switch_prob`` before each
    step after the first. The new task is drawn uniformly from ``split`` with the env's own ``np_random`` (so
    ``reset(seed=...)`` reproduces the switch times and tasks), excluding the current task when the split has
    another one (the reference could redraw the same task); base task and target both change.

    A switch takes effect *before* the step's action is applied: the step with ``info["task_switched"] = True``
    is the first one whose reward, colour and ``info["task"]`` belong to the new task. With ``switch_every=k``
    the switches fall on steps ``k, 2k, ...`` (0-based), i.e. each task governs exactly ``k`` steps. Unlike the
    reference (whose switched spec persisted in the task dicts across episodes), every ``reset`` starts a fresh,
    stationary-drawn task (or ``options["task"]``).

    :param env: a MELTS suite env (its ``unwrapped`` must have the task API: ``set_task``, ``sample_task``)
    :param switch_every: switch period in steps (positive int)
    :param switch_prob: per-step switch probability in ``(0, 1]``; give exactly one of the two
    :param split: split to draw new tasks from; default: the env's own ``split``
    """

    def __init__(
        self,
        env: gym.Env,
        switch_every: int | None = None,
        switch_prob: float | None = None,
        split: str | None = None,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, switch_every=switch_every, switch_prob=switch_prob, split=split)
        gym.Wrapper.__init__(self, env)
        if not isinstance(env.unwrapped, TaskEnvMixin):
            raise TypeError(
                f"NonStationary needs a melts_envs suite (with tasks(), set_task(), sample_task()), "
                f"got {type(env.unwrapped).__name__}"
            )
        if (switch_every is None) == (switch_prob is None):
            raise ValueError(
                f"Give exactly one of switch_every (a positive int) or switch_prob (in (0, 1]), "
                f"got switch_every={switch_every!r}, switch_prob={switch_prob!r}"
            )
        if switch_every is not None and (
            isinstance(switch_every, bool) or not isinstance(switch_every, (int, np.integer)) or switch_every <= 0
        ):
            raise ValueError(f"switch_every must be a positive int (steps between switches), got {switch_every!r}")
        if switch_prob is not None and not (
            isinstance(switch_prob, (float, int, np.floating))
            and not isinstance(switch_prob, bool)
            and 0.0 < switch_prob <= 1.0
        ):
            raise ValueError(f"switch_prob must be a float in (0, 1] (switch probability per step), got {switch_prob!r}")
        self.switch_every = None if switch_every is None else int(switch_every)
        self.switch_prob = None if switch_prob is None else float(switch_prob)
        self.split = env.unwrapped.split if split is None else check_split(split)
        if not env.unwrapped.tasks(self.split):
            raise ValueError(f"The {self.split!r} split of this env is empty; choose a split with tasks")
        self._episode_steps = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        self._episode_steps = 0
        obs, info = self.env.reset(seed=seed, options=options)
        info["task_switched"] = False
        return obs, info

    def _switch_now(self, base: TaskEnvMixin) -> bool:
        if self._episode_steps == 0:
            return False
        if self.switch_every is not None:
            return self._episode_steps % self.switch_every == 0
        return bool(base.np_random.random() < self.switch_prob)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        base: TaskEnvMixin = self.env.unwrapped  # type: ignore[assignment]
        switched = self._switch_now(base)
        if switched:
            base.set_task(base.sample_task(self.split, exclude=base.task))
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._episode_steps += 1
        info["task_switched"] = switched
        return obs, reward, terminated, truncated, info


def make_non_stationary(
    env_entry_point: str,
    switch_every: int | None = None,
    switch_prob: float | None = None,
    **env_kwargs: Any,
) -> NonStationary:
    """
    Entry point of the ``...NS-v0`` ids: build the suite and wrap it in :class:`NonStationary` (which draws from the
    suite's ``split``). Without ``switch_every`` and ``switch_prob``, switches every 60 steps.

    :param env_entry_point: ``"module:Class"`` of the suite
    :param switch_every: switch period in steps
    :param switch_prob: per-step switch probability
    :param env_kwargs: kwargs of the suite
    :return: the wrapped env
    """
    if switch_every is None and switch_prob is None:
        switch_every = DEFAULT_SWITCH_EVERY
    env = load_env_creator(env_entry_point)(**env_kwargs)
    return NonStationary(env, switch_every=switch_every, switch_prob=switch_prob)
