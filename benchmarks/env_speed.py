"""Environment throughput: every melts_envs suite next to the gymnasium env it builds on, in the same run.

Each pair is stepped with the same pre-drawn uniform random actions through ``gym.make`` (same wrapper stack,
the peer with the suite's time limit), resetting on termination/truncation. Suite and peer alternate over
several rounds and the best round of each counts; time is this process's CPU time, so load from other
processes on a shared machine hurts neither.
Overhead = peer steps/s / suite steps/s (target: < 1.2). Also measures MeltsPoint-v0's raw speed and the
return gap between a task-aware scripted oracle and the best task-blind scripted policy.

Usage::

    python benchmarks/env_speed.py                 # full run, writes benchmarks/results/env_speed.md
    python benchmarks/env_speed.py --steps 500 --rounds 2 --out /tmp/env_speed.md   # quick look
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np

import melts_envs  # noqa: F401  (registers the ids)
from melts_envs import Task
from melts_envs.point import point_oracle_action

PAIRS: list[tuple[str, str]] = [
    ("MeltsCheetah8-v0", "HalfCheetah-v5"),
    ("MeltsCheetahVel-v0", "HalfCheetah-v5"),
    ("MeltsCheetahDir-v0", "HalfCheetah-v5"),
    ("MeltsCheetahGoal2-v0", "HalfCheetah-v5"),
    ("MeltsCheetah4Seq-v0", "HalfCheetah-v5"),
    ("MeltsCheetah8NS-v0", "HalfCheetah-v5"),
    ("MeltsHopperVel-v0", "Hopper-v5"),
    ("MeltsHopperVelNS-v0", "Hopper-v5"),
    ("MeltsWalkerVel-v0", "Walker2d-v5"),
    ("MeltsAntGoalVel-v0", "Ant-v5"),
    ("MeltsAntGoalVelNS-v0", "Ant-v5"),
]


def steps_per_second(env: gym.Env, actions: np.ndarray, seed: int = 0) -> float:
    """
    :param env: the env to step
    :param actions: actions to apply in order
    :param seed: reset seed
    :return: environment steps per CPU second of this process, resets included
    """
    env.reset(seed=seed)
    # CPU time, not wall time: the machine is shared, and time spent preempted must not count (MuJoCo is single-threaded)
    start = time.process_time()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return len(actions) / (time.process_time() - start)


def compare(suite_id: str, peer_id: str, n_steps: int, rounds: int) -> tuple[float, float]:
    """
    :return: best-round steps/s of the suite and of the peer
    """
    suite = gym.make(suite_id)
    # same time limit for the peer, so both reset equally often
    peer = gym.make(peer_id, max_episode_steps=suite.spec.max_episode_steps)
    actions = np.random.default_rng(0).uniform(-1, 1, (n_steps, *suite.action_space.shape)).astype(np.float32)
    best_suite = best_peer = 0.0
    for _ in range(rounds):
        best_peer = max(best_peer, steps_per_second(peer, actions))
        best_suite = max(best_suite, steps_per_second(suite, actions))
    suite.close()
    peer.close()
    return best_suite, best_peer


def point_raw_speed(n_steps: int, rounds: int) -> tuple[float, float]:
    """:return: best-round steps/s of MeltsPoint-v0 unwrapped and through gym.make."""
    made = gym.make("MeltsPoint-v0")
    actions = np.random.default_rng(0).uniform(-1, 1, (n_steps, 2)).astype(np.float32)
    raw = max(steps_per_second(made.unwrapped, actions) for _ in range(rounds))
    wrapped = max(steps_per_second(made, actions) for _ in range(rounds))
    return raw, wrapped


def point_mean_return(policy: Callable[[np.ndarray, Task], np.ndarray], split: str = "test") -> np.ndarray:
    """:return: mean return per base task of ``policy`` over every task of ``split``, one episode each."""
    env = gym.make("MeltsPoint-v0", split=split)
    returns: dict[int, list[float]] = {}
    for i, task in enumerate(env.unwrapped.tasks(split)):
        obs, _ = env.reset(seed=i, options={"task": task})
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(policy(obs, task))
            total += float(reward)
            done = terminated or truncated
        returns.setdefault(task.base_task_id, []).append(total)
    return np.array([np.mean(returns[k]) for k in sorted(returns)])


def point_gap_rows() -> list[tuple[str, np.ndarray]]:
    """Scripted policies on MeltsPoint-v0's test split: the oracle and task-blind candidates (best listed)."""
    blind: dict[str, Callable[[np.ndarray, Task], np.ndarray]] = {"idle (a = 0)": lambda o, t: np.zeros(2, np.float32)}
    for radius in (0.5, 1.0, 1.5, 2.0):
        blind[f"go to ({radius}, 0)"] = lambda o, t, r=radius: point_oracle_action(o, Task("goal", 0, (r, 0.0)))
    for radius in (1.0, 1.5, 2.0):
        blind[f"go to ring r={radius}"] = lambda o, t, r=radius: point_oracle_action(o, Task("ring", 2, r))
    for speed in (0.1, 0.2, 0.4):
        blind[f"constant velocity ({speed}, 0)"] = lambda o, t, s=speed: np.array([s, 0.0], np.float32)
    rows = [("oracle (knows the task)", point_mean_return(point_oracle_action))]
    rows += [(name, point_mean_return(policy)) for name, policy in blind.items()]
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=2000, help="steps per round and env")
    parser.add_argument("--rounds", type=int, default=6, help="alternating rounds (best counts)")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "env_speed.md")
    args = parser.parse_args()
    warnings.filterwarnings("ignore")

    lines = [
        "# melts_envs throughput",
        "",
        f"Command: `python benchmarks/{Path(__file__).name} --steps {args.steps} --rounds {args.rounds}`  ",
        f"Date: {datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}  ",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPU cores ({platform.processor() or 'cpu'}), "
        f"Python {platform.python_version()}, mujoco {mujoco.__version__}, gymnasium {gym.__version__}, "
        f"numpy {np.__version__}  ",
        "Method: same random actions through `gym.make` for suite and peer (peer with the suite's time limit), "
        "resets included, "
        f"alternating rounds, best of {args.rounds}, steps per CPU second of the process (`time.process_time`). "
        "Other processes shared the cores: compare ratios, not absolutes.",
        "",
        "| suite | steps/s | peer | peer steps/s | overhead (peer/suite) |",
        "| --- | ---: | --- | ---: | ---: |",
    ]
    worst = 0.0
    for suite_id, peer_id in PAIRS:
        suite_rate, peer_rate = compare(suite_id, peer_id, args.steps, args.rounds)
        overhead = peer_rate / suite_rate
        worst = max(worst, overhead)
        row = f"| {suite_id} | {suite_rate:,.0f} | {peer_id} | {peer_rate:,.0f} | {overhead:.2f}x |"
        print(row, flush=True)
        lines.append(row)
    raw, wrapped = point_raw_speed(max(args.steps, 20_000), args.rounds)
    lines += [
        "",
        f"Worst overhead: {worst:.2f}x (target < 1.2x).",
        "",
        f"MeltsPoint-v0: {raw:,.0f} steps/s unwrapped, {wrapped:,.0f} steps/s through `gym.make` "
        "(TimeLimit, OrderEnforcing, PassiveEnvChecker).",
        "",
        "## MeltsPoint-v0: task-aware oracle vs task-blind scripted policies",
        "",
        "Mean return over the 30 test tasks (one 50-step episode each), per base task. A policy that ignores the task",
        "can at best reach the best task-blind row; a context-based learner can approach the oracle.",
        "",
        "| policy | goal | velocity | ring | mean |",
        "| --- | ---: | ---: | ---: | ---: |",
    ]
    print(f"worst overhead {worst:.2f}x; MeltsPoint raw {raw:,.0f} steps/s, wrapped {wrapped:,.0f} steps/s")
    rows = point_gap_rows()
    best_blind = max(rows[1:], key=lambda r: r[1].mean())
    for name, per_base in rows:
        mark = " (best task-blind)" if name == best_blind[0] else ""
        lines.append(f"| {name}{mark} | " + " | ".join(f"{x:.1f}" for x in per_base) + f" | {per_base.mean():.1f} |")
    gap = rows[0][1].mean() - best_blind[1].mean()
    lines += ["", f"Gap oracle - best task-blind: {gap:.1f} return per episode."]
    print(f"point oracle {rows[0][1].mean():.1f}, best task-blind {best_blind[0]} {best_blind[1].mean():.1f}, gap {gap:.1f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")
    if worst >= 1.2:
        sys.exit(f"overhead {worst:.2f}x exceeds the 1.2x target")


if __name__ == "__main__":
    main()
