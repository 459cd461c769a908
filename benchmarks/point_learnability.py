"""Is MeltsPoint-v0 learnable, and does knowing the task matter? Plain SB3 SAC with three observations.

- ``blind``: the env's observation only (a task-blind learner);
- ``context``: the observation plus the last ``k`` transitions (s, a, r), zero-padded at the episode start: the
  information a context encoder gets, without any encoder;
- ``oracle``: the observation plus the true task (one-hot base task and zero-padded target).

Each run trains for ``--steps`` env steps on the train split and reports the mean return over the 30 test tasks
(deterministic actions). Writes ``benchmarks/results/point_learnability.md``.

Usage::

    python benchmarks/point_learnability.py --steps 10000
"""

from __future__ import annotations

import argparse
import datetime
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import SAC

import melts_envs  # noqa: F401  (registers the ids)
from melts_envs.point import point_oracle_action


class TaskInObservation(gym.ObservationWrapper):
    """Append the one-hot base task and the (zero-padded to 2) target to the observation."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._n_base = len(env.unwrapped.base_tasks)
        dim = env.observation_space.shape[0] + self._n_base + 2
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (dim,), np.float32)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        task = self.env.unwrapped.task
        extra = np.zeros(self._n_base + 2, np.float32)
        extra[task.base_task_id] = 1.0
        extra[self._n_base : self._n_base + len(task.target)] = task.target
        return np.concatenate([observation, extra]).astype(np.float32)


class RecentTransitions(gym.Wrapper):
    """Append the last ``k`` transitions (s, a, r) of the episode, zero-padded at its start."""

    def __init__(self, env: gym.Env, k: int = 8) -> None:
        super().__init__(env)
        self._k = k
        obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
        self._row = obs_dim + act_dim + 1
        self._history = np.zeros((k, self._row), np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim + k * self._row,), np.float32)
        self._last_obs = np.zeros(obs_dim, np.float32)

    def _augment(self, obs: np.ndarray) -> np.ndarray:
        return np.concatenate([obs, self._history.ravel()]).astype(np.float32)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._history[:] = 0.0
        self._last_obs = obs
        return self._augment(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._history = np.roll(self._history, -1, axis=0)
        self._history[-1] = np.concatenate([self._last_obs, np.asarray(action, np.float32), [reward]])
        self._last_obs = obs
        return self._augment(obs), reward, terminated, truncated, info


WRAPPERS = {"blind": lambda e: e, "context": RecentTransitions, "oracle": TaskInObservation}


def evaluate(model: SAC | None, variant: str) -> float:
    env = WRAPPERS[variant](gym.make("MeltsPoint-v0", split="test"))
    returns = []
    for i, task in enumerate(env.unwrapped.tasks("test")):
        obs, _ = env.reset(seed=10_000 + i, options={"task": task})
        total, done = 0.0, False
        while not done:
            if model is None:
                action = point_oracle_action(env.unwrapped._obs(), env.unwrapped.task)
            else:
                action = model.predict(obs, deterministic=True)[0]
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--variants", nargs="+", default=["blind", "context", "oracle"], choices=list(WRAPPERS))
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "point_learnability.md")
    args = parser.parse_args()
    th.set_num_threads(1)
    rows = [("scripted oracle (`point_oracle_action`)", evaluate(None, "oracle"), 0.0)]
    for variant in args.variants:
        env = WRAPPERS[variant](gym.make("MeltsPoint-v0"))
        model = SAC(
            "MlpPolicy",
            env,
            seed=args.seed,
            learning_starts=1000,
            policy_kwargs={"net_arch": [64, 64]},
            device="cpu",
            verbose=0,
        )
        start = time.perf_counter()
        model.learn(args.steps)
        seconds = time.perf_counter() - start
        score = evaluate(model, variant)
        rows.append((f"SAC, {variant} observation", score, seconds))
        print(f"{variant}: test return {score:.1f} after {args.steps} steps ({seconds:.0f} s)", flush=True)
    lines = [
        "# MeltsPoint-v0 learnability (plain SB3 SAC, defaults except net_arch [64, 64])",
        "",
        f"Command: `python benchmarks/point_learnability.py --steps {args.steps} --seed {args.seed}`  ",
        f"Date: {datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}, 2-core CPU shared with other jobs, torch threads 1.",
        "",
        "Mean return over the 30 test tasks (50-step episodes, deterministic actions).",
        "",
        "| policy | test return | train time (s) |",
        "| --- | ---: | ---: |",
    ]
    lines += [f"| {name} | {score:.1f} | {seconds:.0f} |" for name, score, seconds in rows]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
