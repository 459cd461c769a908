"""The task API shared by every MELTS suite (mixed into gymnasium envs)."""

from __future__ import annotations

from typing import Any

import numpy as np

from melts_envs.tasks import Task, TaskSet, check_split

REWARD_MODES: tuple[str, ...] = ("reference", "paper")


def check_reward_mode(reward_mode: str, allowed: tuple[str, ...] = REWARD_MODES) -> str:
    """
    :param reward_mode: the requested reward mode
    :param allowed: the modes the suite offers
    :return: ``reward_mode`` if allowed
    """
    if reward_mode not in allowed:
        raise ValueError(f"Unknown reward_mode {reward_mode!r}; this suite offers {list(allowed)}")
    return reward_mode


class TaskEnvMixin:
    """
    Task bookkeeping for a suite env: the split, the current task, seeded task draws and the task entries of ``info``.

    The env class must set ``self.task_set`` (a :class:`TaskSet`) and call :meth:`_init_task_api` in its constructor,
    then call :meth:`_reset_task` from ``reset`` (after seeding) and put :meth:`_task_info` into every ``info``.
    """

    task_set: TaskSet
    np_random: np.random.Generator

    def _init_task_api(self, task_set: TaskSet, split: str) -> None:
        self.task_set = task_set
        self._split = check_split(split)
        tasks = task_set.tasks(self._split)
        if not tasks:
            raise ValueError(f"The {self._split!r} split is empty (n_test=0); use split='train' or n_test >= 1")
        self._task: Task = tasks[0]

    @property
    def base_tasks(self) -> tuple[str, ...]:
        """:return: the base task names in id order (index == ``base_task_id``)."""
        return self.task_set.names

    @property
    def task(self) -> Task:
        """:return: the current task."""
        return self._task

    @property
    def split(self) -> str:
        """:return: the split reset draws tasks from (``"train"`` or ``"test"``)."""
        return self._split

    def tasks(self, split: str = "train") -> list[Task]:
        """
        :param split: ``"train"`` or ``"test"``
        :return: the tasks of that split (fixed by the ``task_seed`` kwarg)
        """
        return self.task_set.tasks(split)

    def make_task(self, base_task: str, target: float | tuple[float, ...]) -> Task:
        """
        Build a task with a custom target (checked against the base task's range), e.g. for ``reset(options=...)``.

        :param base_task: base task name (one of ``self.base_tasks``)
        :param target: the target value(s)
        :return: the task
        """
        return self.task_set.make_task(base_task, target)

    def sample_task(self, split: str | None = None, exclude: Task | None = None) -> Task:
        """
        Draw a task uniformly from a split with the env's own ``np_random``.

        :param split: the split, default: the env's ``split``
        :param exclude: a task not to draw (ignored when it is the only task of the split)
        :return: the task
        """
        candidates = self.task_set.tasks(self._split if split is None else split)
        if exclude is not None:
            others = [t for t in candidates if t != exclude]
            if others:
                candidates = others
        if len(candidates) == 0:
            raise ValueError(f"The {split or self._split!r} split of this suite is empty; use a split with tasks")
        return candidates[int(self.np_random.integers(len(candidates)))]

    def set_task(self, task: Task) -> None:
        """
        Switch to ``task`` now (also inside an episode; the state is kept).

        :param task: a task of this suite
        """
        self._task = self.task_set.validate(task)
        self._on_task_change()

    def _on_task_change(self) -> None:
        """Hook for subclasses (e.g. recolouring the model)."""

    def _reset_task(self, options: dict[str, Any] | None) -> None:
        if options is not None and not isinstance(options, dict):
            raise TypeError(f"reset options must be a dict or None, got {type(options).__name__}")
        if options and options.get("task") is not None:
            self.set_task(options["task"])
        else:
            self.set_task(self.sample_task())

    def _task_info(self) -> dict[str, Any]:
        return {"task": self._task, "base_task_id": self._task.base_task_id}
