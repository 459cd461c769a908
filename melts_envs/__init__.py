"""MELTS meta-RL task suites for gymnasium.

Importing this package registers every id (``gym.make("melts_envs:MeltsCheetah8-v0")`` imports it for you).
"""

from gymnasium.envs.registration import register, registry

from melts_envs.tasks import BaseTask, Task, TaskSet

__all__ = ["REGISTERED_IDS", "BaseTask", "Task", "TaskSet"]

#: every id this package registers, in documentation order
REGISTERED_IDS: list[str] = []


def _register(env_id: str, entry_point: str, max_episode_steps: int, **kwargs: object) -> None:
    REGISTERED_IDS.append(env_id)
    if env_id in registry:  # re-import (e.g. importlib.reload) must not warn
        return
    register(id=env_id, entry_point=entry_point, max_episode_steps=max_episode_steps, kwargs=kwargs)


_register("MeltsPoint-v0", "melts_envs.point:MeltsPointEnv", max_episode_steps=50)
